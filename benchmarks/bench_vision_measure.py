"""Throughput, step shares and accuracy of the per-frame vision measurement.

Usage::

    .venv/bin/python benchmarks/bench_vision_measure.py [--frames N] [--repeats R]
        [--throughput-only]

1. Throughput of ``measure_frame`` (ROI prediction to relative pose), with the
   default tracking seeds and with the paper's Hough path (``seed="hough"``), on
   in-memory 2048 x 2048 frames of the Table 3 grid (default sensor noise,
   commanded poses with platform errors), on one core (``cv2.setNumThreads(1)``),
   as uint8 arrays and as the float32 arrays a frames folder gives: CPU time
   (``time.process_time``) per round, the median and the best of ``--repeats``
   rounds (other jobs on a shared machine slow a round down, never speed it up),
   each also as a ratio to a baseline timed in the same round (a 3x3 median
   filter + Canny over the whole frame, what the paper's ROIs avoid).
2. The share of each step (timings as ratios in one process) for both seeds, and
   the frames where tracking fell back to Hough.
3. The noise model (``docs/vision-uncertainty.md``): on ``--calib-frames``
   renders (noise-free, default noise, a quarter of the full well) the RMS of
   the vertices' coordinate errors against their true projections over the RMS
   of the sds propagated from the edge fits, the mean whitened squared error
   per petal (4 expected), the chi-square / dof per mechanism (1 expected); then
   the reported sds of ``P2A``: RMS of error / sd per axis (want ~1), the 95 %
   coverage per axis and the worst sd-normalised error.
4. Accuracy of the variants: the paper's Hough lines, + sub-pixel edges,
   + perspective bias correction (from the commanded pose / from a first PnP),
   on noise-free and noisy renders: vertex error against the true projections
   (px) and pose error (mm, deg).
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from dockpose.experiments.vision_experiment import (
    VisionExperimentConfig,
    experiment_frames,
    pose_errors,
)
from dockpose.vision.camera import Camera
from dockpose.vision.correspond import ideal_px_from_camera_mm, mechanism_geometry
from dockpose.vision.measure import STEPS, MeasureParams, measure_frame, measure_vertices
from dockpose.vision.mechanism import default_active, default_passive
from dockpose.vision.render import RenderParams, render_frame, scene_poses
from dockpose.vision.roi import camera_poses_from_commanded
from dockpose.vision.vertices import centre_line_bias_all_px


def _timed(fn, repeats):
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.process_time() - c0) / repeats, (time.perf_counter() - w0) / repeats


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=16, help="frames (spread over the 8 groups)")
    ap.add_argument("--repeats", type=int, default=5, help="timing rounds")
    ap.add_argument("--calib-frames", type=int, default=32, help="frames of the calibration")
    ap.add_argument(
        "--throughput-only", action="store_true", help="item 1 only (no shares, noise, accuracy)"
    )
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    cam = Camera.paper_default()
    act, pas = default_active(), default_passive()
    per_group = max(1, int(np.ceil(args.frames / 8)))
    frames = experiment_frames(VisionExperimentConfig(limit=per_group, seed=7))[: args.frames]
    rng = np.random.default_rng(7)
    noisy, clean = [], []
    for f in frames:
        noisy.append(render_frame(cam, act, pas, f.A2A_home_true, f.P2A_true, RenderParams(), rng))
        clean.append(
            render_frame(
                cam, act, pas, f.A2A_home_true, f.P2A_true, RenderParams().noise_free(), rng
            )
        )
    params = MeasureParams()

    # ---- throughput: default (tracking seeds) and the paper's Hough path
    def run_all(prm, images=noisy):
        for f, img in zip(frames, images, strict=True):
            measure_frame(img, cam, act, pas, f.A2A_home_cmd, f.P2A_cmd, prm)

    def baseline():
        for img in noisy:
            cv2.Canny(cv2.medianBlur(img, 3), 40, 100)

    n = len(frames)
    # what a frames folder gives the measurement (io.vision_files.read_image)
    as_read = [np.divide(img, np.float32(255), dtype=np.float32) for img in noisy]
    hough = MeasureParams(seed="hough")
    estimate = MeasureParams(bias_correction="estimate")  # the commands' default: two PnPs
    cases = (
        ("seed=track (default), uint8 in memory", params, noisy),
        ("seed=track (default), float32 as read", params, as_read),
        ("seed=track, bias from a first estimate (the CLI's), uint8", estimate, noisy),
        ("seed=hough (paper path), uint8", hough, noisy),
    )
    print(
        f"{n} frames 2048x2048, {args.repeats} rounds, one OpenCV thread; CPU time per frame: "
        "median and best round (the best is the least disturbed by other jobs); each round "
        "times the baseline (full-frame median 3x3 + Canny) and every case back to back"
    )
    for _, prm, images in cases:
        run_all(prm, images)  # warm-up (caches, imports)
    per_round = {label: [] for label, _, _ in cases}
    base_rounds = []
    for _ in range(args.repeats):
        base_rounds.append(_timed(baseline, 1)[0] / n)
        for label, prm, images in cases:
            per_round[label].append(_timed(lambda p=prm, im=images: run_all(p, im), 1)[0] / n)
    bmed, bbest = float(np.median(base_rounds)), min(base_rounds)
    print(f"baseline: {bmed * 1e3:.2f} ms CPU/frame (best {bbest * 1e3:.2f})")
    for label, _, _ in cases:
        cpu = np.array(per_round[label])
        ratios = cpu / np.array(base_rounds)
        print(
            f"measure_frame {label}: {np.median(cpu) * 1e3:.2f} ms CPU/frame = "
            f"{1.0 / np.median(cpu):.0f} frames/s (best {1.0 / cpu.min():.0f}); "
            f"/ baseline = {np.median(ratios):.3f} (range {ratios.min():.3f}-{ratios.max():.3f})"
        )
    track = np.array(per_round[cases[0][0]])
    fps_med, fps_best = 1.0 / np.median(track), 1.0 / track.min()
    verdict = (
        "met"
        if fps_med >= 300.0
        else ("met in the best round only" if fps_best >= 300.0 else "NOT met")
    )
    print(
        f"paper: 13.5 Hz; bar: >= 300 frames/s on one core (tracking, uint8 in memory): "
        f"{verdict} (median {fps_med:.0f}, best {fps_best:.0f})"
    )

    if args.throughput_only:
        return
    # ---- step shares, and how many frames needed the Hough fallback
    for label, prm in (("track", params), ("hough", hough)):
        t: dict = {}
        fallback = 0
        for f, img in zip(frames, noisy, strict=True):
            before = t.get("hough", 0.0)
            measure_frame(img, cam, act, pas, f.A2A_home_cmd, f.P2A_cmd, prm, timings=t)
            fallback += prm.seed == "track" and t.get("hough", 0.0) > before
        tot = sum(t.values())
        print(
            f"step shares seed={label} (wall, one process): "
            + ", ".join(f"{k} {t.get(k, 0) / tot:.2f}" for k in STEPS)
            + (f"; frames with a Hough fallback: {fallback}/{n}" if label == "track" else "")
        )
        print(
            f"  ms/frame seed={label}: "
            + ", ".join(f"{k} {t.get(k, 0) / n * 1e3:.2f}" for k in STEPS if t.get(k, 0) > 0)
        )

    # ---- calibration of the vertex noise model, and error / std per axis
    calibrate(cam, act, pas, args.calib_frames)

    # ---- accuracy of the variants
    variants = (
        (
            "paper: Hough lines, eq. 13",
            MeasureParams(subpixel=False, bias_correction=False, seed="hough"),
        ),
        ("Hough seeds, sub-px, bias cmd", MeasureParams(seed="hough")),
        ("track: sub-pixel edges", MeasureParams(bias_correction=False)),
        ("track: + bias cmd (default)", MeasureParams(bias_correction="commanded")),
        ("track: + bias 1st PnP (2 PnPs)", MeasureParams(bias_correction="estimate")),
    )
    print("\naccuracy (vertex error vs true projection; pose error vs truth; max over frames)")
    print(f"  {'variant':30s} {'image':10s} {'v mean px':>9s} {'v max px':>9s} "
          f"{'max mm':>8s} {'max deg':>8s} {'ok':>5s}")  # fmt: skip
    for name, prm in variants:
        for label, images in (("noise-free", clean), ("noisy", noisy)):
            ve, pe, ok = [], [], 0
            for f, img in zip(frames, images, strict=True):
                m = measure_frame(img, cam, act, pas, f.A2A_home_cmd, f.P2A_cmd, prm)
                A2C, P2C = scene_poses(cam, f.A2A_home_true, f.P2A_true)
                for mm, mech, M2C in ((m.active, act, A2C), (m.passive, pas, P2C)):
                    tv = ideal_px_from_camera_mm(cam.K, M2C.apply(mech.vertices_mm()))
                    d = np.linalg.norm(mm.vertices_px - tv, axis=1)
                    ve.extend(d[np.isfinite(d)].tolist())
                if m.P2A is not None:
                    ok += 1
                    e = m.P2A.xyz_euler_deg() - f.P2A_true.xyz_euler_deg()
                    pe.append(np.abs(e))
            pe = np.array(pe).reshape(-1, 6)
            v_txt = f"{np.mean(ve):9.4f} {np.max(ve):9.4f}" if ve else f"{'-':>9s} {'-':>9s}"
            p_txt = f"{'-':>8s} {'-':>8s}"
            if ok:
                p_txt = f"{pe[:, :3].max():8.4f} {pe[:, 3:].max():8.4f}"
            print(f"  {name:30s} {label:10s} {v_txt} {p_txt} {ok:>2}/{n}")


def calibrate(cam, act, pas, n_frames):
    """Print the check of the vertex noise model and of the reported sds (see the docstring)."""
    per_group = max(1, int(np.ceil(n_frames / 8)))
    frames = experiment_frames(VisionExperimentConfig(limit=per_group, seed=11))[:n_frames]
    params = MeasureParams()
    print(f"\nnoise model and reported sds on {len(frames)} frames (errors vs truth)")
    for label, rp in (
        ("noise-free", RenderParams().noise_free()),
        ("default noise", RenderParams()),
        ("full well / 4", RenderParams(full_well_e=2500.0)),
    ):
        rng = np.random.default_rng(11)
        e2, s2, white, chi, z = [], [], [], [], []
        statuses = []
        for f in frames:
            img = render_frame(cam, act, pas, f.A2A_home_true, f.P2A_true, rp, rng)
            A2C, P2C = scene_poses(cam, f.A2A_home_true, f.P2A_true)
            # vertices and their propagated covariance, tracked from the commanded poses,
            # against the true projections plus the true perspective bias
            A2Cp, P2Cp = camera_poses_from_commanded(cam.A_home2C, f.A2A_home_cmd, f.P2A_cmd)
            per_mech = measure_vertices(img, cam, (act, pas), (A2Cp, P2Cp), params)
            pairs = zip(per_mech, (act, pas), (A2C, P2C), strict=True)
            for (verts, _, rois, cov4, *_), mech, M2C in pairs:
                origins = np.array([r.centre_uv_px if r.inside else (0.0, 0.0) for r in rois])
                bias = centre_line_bias_all_px(cam.K, mechanism_geometry(mech), M2C, origins)
                tv = ideal_px_from_camera_mm(cam.K, M2C.apply(mech.vertices_mm())) + bias
                e = (verts - tv).reshape(-1, 4)
                for k in range(len(e)):
                    if np.isfinite(e[k]).all() and np.isfinite(cov4[k]).all():
                        e2.append(e[k] ** 2)
                        s2.append(np.diag(cov4[k]))
                        white.append(e[k] @ np.linalg.solve(cov4[k], e[k]))
            m = measure_frame(img, cam, act, pas, f.A2A_home_cmd, f.P2A_cmd, params)
            statuses.append(m.status)
            for mm in (m.active, m.passive):
                if mm.dof > 0:
                    chi.append(mm.chi2 / mm.dof)
            if m.P2A is not None:
                z.append(pose_errors(m.P2A, f.P2A_true) / m.std_user_or_nan())
        ratio = np.sqrt(np.mean(e2) / np.mean(s2))
        z = np.array(z).reshape(-1, 6)
        zr = np.sqrt(np.mean(np.square(z), axis=0))
        cover = np.mean(np.abs(z) <= 1.96, axis=0)
        print(
            f"  {label:14s} vertex error RMS {np.sqrt(np.mean(e2)):.4f} px / model sd RMS "
            f"{np.sqrt(np.mean(s2)):.4f} px = {ratio:.2f}, whitened per petal {np.mean(white):.2f} "
            f"(4); chi2/dof per mechanism {np.mean(chi):.2f}; ok {statuses.count('ok')}/"
            f"{len(frames)}"
        )
        print(
            "    RMS(error/sd) x y z rx ry rz: " + " ".join(f"{v:.2f}" for v in zr)
            + "; 95 % coverage: " + " ".join(f"{v:.2f}" for v in cover)
            + f"; worst |error|/sd {np.abs(z).max():.2f}"
        )  # fmt: skip


if __name__ == "__main__":
    main()
