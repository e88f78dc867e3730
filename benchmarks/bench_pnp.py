"""PnP comparison: dockpose.vision.pnp against OpenCV (SQPnP, IPPE, IPPE+LM, EPnP) and PoseLib.

Same correspondences for every solver: 4, 5 and 6 COPLANAR points laid out like
the petal tip vertices (two per petal, three petals 120 deg apart on a 300 mm
ring, 9 deg either side of each petal's centre line), the mechanism 400-550 mm
in front of the camera at docking-range attitudes (|rx|, |ry|, |rz| <= 5 deg,
|x|, |y| <= 25 mm), 0.1 px Gaussian pixel noise, f = 1454.5 px (paper 001's camera).

Reported per solver: median rotation error (deg), median translation error (mm),
gross-failure rate (rotation error > 1 deg OR translation error > 5 mm, or no
pose), RMS rotation and translation errors over the solved poses (gross failures
included), and time per solve (us, best of three timing passes in this process,
solvers interleaved case by case, after one warm-up call each (dockpose's
numba kernels load from their cache or compile on the first call), and as a
ratio to OpenCV IPPE).

"dockpose warm start" starts the refinement from a pose ~0.3 deg / ~2 mm off the
truth (as the previous frame at 200 Hz would be) and falls back to the full
solve when the chi-square test on the residual fails.

Run:  .venv/bin/python benchmarks/bench_pnp.py [--trials 2000] [--seed 1]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import poselib

from dockpose.geometry import Pose, R_from_euler_zyx, R_from_rotvec
from dockpose.geometry.transforms import pose_error
from dockpose.vision.camera import Camera
from dockpose.vision.pnp import solve_pnp

SIGMA_PX = 0.1
GROSS_DEG = 1.0
GROSS_MM = 5.0


def petal_vertices() -> np.ndarray:
    pts = []
    for centre in (90.0, 210.0, 330.0):
        for side in (-9.0, 9.0):
            a = np.deg2rad(centre + side)
            pts.append([150.0 * np.cos(a), 150.0 * np.sin(a), 0.0])
    return np.array(pts)


def make_cases(rng, n: int, trials: int, cam: Camera):
    pts = petal_vertices()[:n]
    cases = []
    for _ in range(trials):
        ang = np.deg2rad(rng.uniform(-5.0, 5.0, 3))
        truth = Pose(
            R_from_euler_zyx(*ang), [*rng.uniform(-25.0, 25.0, 2), rng.uniform(400.0, 550.0)]
        )
        uv = cam.project_from(truth, pts) + rng.normal(0.0, SIGMA_PX, (n, 2))
        # a warm start like the previous frame's pose: ~0.3 deg and ~2 mm off
        start = Pose(
            R_from_rotvec(rng.normal(0.0, 0.003, 3)) @ truth.R,
            truth.t_mm + rng.normal(0.0, 1.2, 3),
        )
        cases.append((truth, pts, uv, cam.normalized_from_pixels(uv), start))
    return cases


def solvers(cam: Camera):
    K = cam.K
    f = cam.focal_px
    pl_camera = {
        "model": "SIMPLE_PINHOLE",
        "width": cam.width,
        "height": cam.height,
        "params": [f, K[0, 2], K[1, 2]],
    }
    # tight threshold (no outliers here) and plain least-squares refinement
    pl_ransac = {"max_reproj_error": 1.0, "min_iterations": 20, "max_iterations": 1000}
    pl_bundle = {"loss_type": "TRIVIAL"}

    def ours(pts, uv, xy, start):
        r = solve_pnp(pts, xy, refine="lm", sigma_px=SIGMA_PX, focal_px=f)
        return r.pose_obj2C if r.status == "ok" else None

    def ours_warm(pts, uv, xy, start):
        r = solve_pnp(pts, xy, sigma_px=SIGMA_PX, focal_px=f, initial_pose_obj2C=start)
        return r.pose_obj2C if r.status == "ok" else None

    def ours_closed(pts, uv, xy, start):
        r = solve_pnp(pts, xy, refine=None)
        return r.pose_obj2C if r.status == "ok" else None

    def cv_flag(flag, lm=False):
        def run(pts, uv, xy, start):
            ok, rvec, tvec = cv2.solvePnP(pts, uv, K, None, flags=flag)
            if not ok:
                return None
            if lm:
                rvec, tvec = cv2.solvePnPRefineLM(pts, uv, K, None, rvec, tvec)
            return Pose(cv2.Rodrigues(rvec)[0], tvec.ravel())

        return run

    def pl(pts, uv, xy, start):
        pose, info = poselib.estimate_absolute_pose(uv, pts, pl_camera, pl_ransac, pl_bundle)
        if info.get("num_inliers", 0) < 4:
            return None
        return Pose(pose.R, pose.t)

    return {
        "dockpose (paper 001, LM)": ours,
        "dockpose closed form only": ours_closed,
        "dockpose warm start (0.3 deg, 2 mm off)": ours_warm,
        "OpenCV SOLVEPNP_SQPNP": cv_flag(cv2.SOLVEPNP_SQPNP),
        "OpenCV SOLVEPNP_IPPE": cv_flag(cv2.SOLVEPNP_IPPE),
        "OpenCV IPPE + solvePnPRefineLM": cv_flag(cv2.SOLVEPNP_IPPE, lm=True),
        "OpenCV SOLVEPNP_EPNP": cv_flag(cv2.SOLVEPNP_EPNP),
        "PoseLib estimate_absolute_pose": pl,
    }


def evaluate(run, cases):
    rot, tr, gross = [], [], 0
    for truth, pts, uv, xy, start in cases:
        try:
            est = run(pts, uv, xy, start)
        except cv2.error:
            est = None
        if est is None:
            gross += 1
            rot.append(np.inf)
            tr.append(np.inf)
            continue
        dt, da = pose_error(est, truth)
        da = np.rad2deg(da)
        rot.append(da)
        tr.append(dt)
        gross += int(da > GROSS_DEG or dt > GROSS_MM)
    rot, tr = np.array(rot), np.array(tr)
    fin = np.isfinite(rot)
    rms_rot = np.sqrt(np.mean(rot[fin] ** 2)) if fin.any() else np.inf
    rms_tr = np.sqrt(np.mean(tr[fin] ** 2)) if fin.any() else np.inf
    return np.median(rot), np.median(tr), gross / len(cases), rms_rot, rms_tr


def timing(all_runs, cases, passes=3):
    """Mean time per solve (us) of each solver: best of ``passes`` passes.

    Within a pass the solvers take turns on each case (interleaved), so a change
    of the machine's load affects all of them alike.
    """
    names = list(all_runs)
    best = dict.fromkeys(names, np.inf)
    clock = time.perf_counter
    _truth, pts, uv, xy, start = cases[0]
    for name in names:  # warm-up: loads (or compiles) dockpose's numba kernels
        try:
            all_runs[name](pts, uv, xy, start)
        except cv2.error:
            pass
    for _ in range(passes):
        total = dict.fromkeys(names, 0.0)
        for _truth, pts, uv, xy, start in cases:
            for name in names:
                run = all_runs[name]
                t0 = clock()
                try:
                    run(pts, uv, xy, start)
                except cv2.error:
                    pass
                total[name] += clock() - t0
        for name in names:
            best[name] = min(best[name], total[name] / len(cases) * 1e6)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--timing-trials", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    cam = Camera.paper_default()
    rng = np.random.default_rng(args.seed)
    runs = solvers(cam)
    print(
        f"{args.trials} poses per row, {SIGMA_PX} px noise, f = {cam.focal_px:.1f} px; "
        f"gross failure: rotation > {GROSS_DEG} deg or translation > {GROSS_MM} mm or no pose"
    )
    for n in (4, 5, 6):
        cases = make_cases(rng, n, args.trials, cam)
        times = timing(runs, cases[: args.timing_trials])
        base = times["OpenCV SOLVEPNP_IPPE"]
        print(f"\n{n} coplanar petal vertices")
        print(
            "| solver | median rot (deg) | median trans (mm) | gross failures | "
            "RMS rot (deg) | RMS trans (mm) | time/solve (us) | time / IPPE |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for name, run in runs.items():
            mr, mt, g, rr, rt = evaluate(run, cases)
            print(
                f"| {name} | {mr:.4f} | {mt:.3f} | {100 * g:.2f} % | {rr:.4f} | {rt:.3f} | "
                f"{times[name]:.0f} | {times[name] / base:.2f} |"
            )


if __name__ == "__main__":
    main()
