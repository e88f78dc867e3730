"""The vision chain on a seeded random family of designs, through the documented files.

Usage::

    PYTHONPATH=$PWD/src .venv/bin/python benchmarks/bench_vision_family.py \
        [--designs 12] [--frames-per-design 2] [--seed 1[,2,...]] [--cases clean,blur] [--full]
        [--keep DIR [--reuse [--score-only]]] [--intervals] [--poses-name NAME]
        [--save-scores FILE] [--by-mechanism]

For each of ``--designs`` random designs of the family
(:mod:`dockpose.vision.family`: mechanisms, camera with distortion, mounting,
docking range) and each case (clean: 2 DN read noise, ``p*`` nominal; the true
``P2A`` at the edges of the docking conditions; each image fault of issue 9
item 4), ``--frames-per-design`` frames are rendered by the independent
renderer (:mod:`dockpose.testing.stranger_vision`) and written as a stranger's
tool would (camera and mechanism YAML, frames and truth CSV, PNGs).  The first
folder is measured by the ``dockpose vision measure`` command in a separate
process, the others by the same command run in this process (the kernels stay
compiled); every poses file is read back with :func:`dockpose.io.vision_files.read_poses`.

Printed per case, over all its frames: the share measured (status ``ok``),
position error RMS and worst (mm), angle error RMS and worst (deg), RMS(error) /
RMS(reported sd) per axis, the share of frames whose 95 % interval holds the
truth per axis, the worst sd-normalised error, and the confident-wrong frames
(``ok`` with an axis more than 5 of its sd off); then the statuses by count.

``--intervals`` adds, per case, the 90 % sampling intervals of RMS(error) /
RMS(sd) and of the coverage from resampling the designs (frames of one design
are not independent), the effective number of frames behind RMS(error) /
RMS(sd) (a frame whose sd is several times the others' carries that ratio
almost alone) and RMS(error / sd).

``--score-only`` scores the poses files an earlier run left in the ``--keep``
folders (``--poses-name``) without measuring again (several versions of the
chain compared on the same renders).  ``--by-mechanism`` re-measures each frame
in this process and splits its ``P2A`` error and sd into the active's and the
passive's parts (each alone, the other at its true pose): which mechanism a
case's miscalibration comes from.

A change tuned on one ``--seed`` is only checked on the frames it was tuned on:
score every change on a second seed too (a fresh sample of the same family).
Sessions 1-8 tuned the chain on seed 1, and seed 2 showed frames and misses that
seed 1 had not (BENCHMARKS.md, "Vision: a second, fresh family sample").

``--seed 1,2,3,4`` pools several samples into one table (``--designs`` designs
of each; with ``--keep``, seed N's folders go to ``DIR/seedN/``).  The per-axis
RMS(error) / RMS(sd) of one sample of 192 designs rests on 10-180 frames
(``--intervals``' n_eff) and its 90 % interval is often +-0.1 wide: a pooled
sample tells a miscalibration from a sampling excursion.

Default: 12 designs x 2 frames per case on image sizes up to 1600 x 1200 (a few
minutes).  ``--full``: 30 designs x 3 frames on every family image size up to
2048 x 2048.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from dockpose.testing.stranger_vision import write_case
from dockpose.testing.vision_scores import Z95, FrameScores, score_files, summarise
from dockpose.vision.family import CASES, FamilyRanges, degradation, draw_design, draw_frame

SMALL_SIZES = ((1024, 1024), (1280, 1024), (1600, 1200))


def _existing_case(folder: Path) -> dict | None:
    """The paths of a case folder written before (``--reuse``), or None."""
    names = ("camera", "active", "passive", "frames", "truth")
    paths = {k: folder / f"{k}.{'csv' if k in ('frames', 'truth') else 'yaml'}" for k in names}
    return paths if all(p.is_file() for p in paths.values()) else None


def draw_case(rng, design, ranges, case: str, per_design: int):
    """One case's frames and their degradations, ``(frames, degradations)``, from ``rng``.

    The bench's draw order (``write_case`` then renders from the same stream);
    ``prior_edge`` frames put the prior at the edge of the docking conditions.
    """
    frames = [
        draw_frame(rng, design, ranges, at_edge=case == "prior_edge") for _ in range(per_design)
    ]
    return frames, [degradation(rng, case, design) for _ in frames]


def make_cases(root: Path, n_designs: int, per_design: int, seed: int, cases, ranges, reuse=False):
    """Render every (design, case) folder; returns ``[(design index, case, paths)]``.

    With ``reuse``, a folder that already holds a complete case is measured as it
    is (not rendered again).  Design ``i`` of ``seed`` is drawn from
    ``default_rng([seed, i])``: the first designs of a larger sample are a
    smaller sample's.
    """
    out = []
    for i in range(n_designs):
        rng = np.random.default_rng([seed, i])
        design = draw_design(rng, ranges)
        for case in cases:
            old = _existing_case(root / f"d{i:02d}" / case) if reuse else None
            if old is not None:
                out.append((i, case, old))
                continue
            frames, degs = draw_case(rng, design, ranges, case, per_design)
            paths = write_case(root / f"d{i:02d}" / case, design, frames, degs, rng)
            out.append((i, case, paths))
    return out


def _argv(paths, out):
    return [
        "vision",
        "measure",
        "--camera",
        str(paths["camera"]),
        "--active",
        str(paths["active"]),
        "--passive",
        str(paths["passive"]),
        "--frames",
        str(paths["frames"]),
        "--out",
        str(out),
        "--quiet",
    ]


def measure_case(paths, in_process: bool, name: str = "poses.csv") -> Path:
    """Run ``dockpose vision measure`` on one folder; returns the poses file (``name`` there)."""
    out = paths["frames"].parent / name
    if in_process:
        from dockpose.cli.main import cli

        cli.main(args=_argv(paths, out), prog_name="dockpose", standalone_mode=False)
    else:
        cmd = [sys.executable, "-m", "dockpose", *_argv(paths, out)]
        subprocess.run(cmd, check=True)
    return out


def _save_crop(path, img, box, true_px, meas_px, pred_px):
    """The ROI ``box`` of ``img`` (0..1) as a PNG: true vertices green, found red, prior blue."""
    import cv2

    x0, y0, x1, y1 = box
    crop = np.clip(img[y0:y1, x0:x1] * 255.0, 0, 255).astype(np.uint8)
    scale = max(1, int(400 / max(crop.shape)))
    big = cv2.cvtColor(cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST),
                       cv2.COLOR_GRAY2BGR)  # fmt: skip
    for pts, colour in ((true_px, (0, 255, 0)), (meas_px, (0, 0, 255)), (pred_px, (255, 0, 0))):
        for u, v in pts:
            if np.isfinite(u) and np.isfinite(v):
                c = (int((u - x0 + 0.5) * scale), int((v - y0 + 0.5) * scale))
                cv2.circle(big, c, 4, colour, 1)
    cv2.imwrite(str(path), big)


def diagnose(paths, scores: FrameScores, crops: Path | None = None) -> list[str]:
    """Which step failed, for each frame not ok or ok beyond 5 sd (one line each).

    Re-measures the frame from the files with ``measure_frame`` (one frame, no
    tracking from the previous one) and compares each mechanism's vertices with
    their true ideal projections: found / expected, right (within 1 px) and wrong,
    and the petals with a true vertex outside their ROI.  With
    ``crops``, saves the ROI of the first failing petal of each failing mechanism.
    """
    from dockpose.cli.vision_measure import default_measure_params
    from dockpose.geometry.transforms import Pose
    from dockpose.io.poses_csv import read_truth
    from dockpose.io.vision_files import read_camera, read_frames, read_image, read_mechanism
    from dockpose.vision.correspond import ideal_px_from_camera_mm
    from dockpose.vision.measure import measure_frame

    cam = read_camera(paths["camera"])
    params = default_measure_params(paths["passive"])  # what the bench measured with
    mechs = {"active": read_mechanism(paths["active"]), "passive": read_mechanism(paths["passive"])}
    table = read_frames(paths["frames"])
    truth = read_truth(paths["truth"])
    bad = ~scores.ok | ~np.all(scores.z <= 5.0, axis=1)
    lines = []
    for k in np.nonzero(bad)[0]:
        img = read_image(table.images[k])
        m = measure_frame(
            img, cam, mechs["active"], mechs["passive"], table.A2A_home[k], table.P2A[k], params,
        )  # fmt: skip
        parts = []
        A2C_pred = cam.A_home2C @ table.A2A_home[k]
        for key, mm, M2C, M2C_pred in (
            ("active", m.active, Pose.from_xyz_euler_deg(truth.columns6("a2c_")[k]), A2C_pred),
            (
                "passive",
                m.passive,
                Pose.from_xyz_euler_deg(truth.columns6("p2c_")[k]),
                A2C_pred @ table.P2A[k],
            ),
        ):
            mech = mechs[key]
            x_C = M2C.apply(mech.vertices_mm())
            ideal = ideal_px_from_camera_mm(cam.K, x_C)
            real = cam.project(x_C)
            off = np.linalg.norm(mm.vertices_px - ideal, axis=1)
            found = np.isfinite(off)
            n_right = int(np.sum(off[found] <= 1.0))
            roi_miss = []
            for r in mm.rois:
                x0, y0, x1, y1 = r.box
                v = real[2 * r.petal_index : 2 * r.petal_index + 2]
                inside = (v[:, 0] >= x0) & (v[:, 0] < x1) & (v[:, 1] >= y0) & (v[:, 1] < y1)
                if not inside.all():
                    roi_miss.append(r.petal_id)
            if crops is not None and mm.status != "ok" and mm.rois:
                miss = [
                    r
                    for r in mm.rois
                    if not np.all(off[2 * r.petal_index : 2 * r.petal_index + 2] <= 1.0)
                ]
                r = (miss or mm.rois)[0]
                sl = slice(2 * r.petal_index, 2 * r.petal_index + 2)
                meas_real = cam.pixels_from_normalized(
                    (mm.vertices_px[sl] - cam.K[:2, 2]) / np.diag(cam.K)[:2]
                )
                name = f"{paths['frames'].parent.parent.name}_{paths['frames'].parent.name}"
                pred = cam.project_from(M2C_pred, mech.vertices_mm()[sl])
                out = crops / f"{name}_f{k}_{key}_{r.petal_id}.png"
                _save_crop(out, img, r.box, real[sl], meas_real, pred)
            n_found = int(found.sum())
            why = f"found {n_found}/{len(found)} right {n_right} wrong {n_found - n_right}"
            good = found & (off <= 1.0)
            if good.any():
                why += f", right ones' error RMS {np.sqrt(np.mean(off[good] ** 2) / 2):.3f} px/axis"
            if roi_miss:
                why += f", roi misses {','.join(roi_miss)}"
            parts.append(
                f"{key}: {mm.status} {why}; chi2/dof {getattr(mm, 'chi2', np.nan):.1f}/"
                f"{getattr(mm, 'dof', 0)} sigma {mm.sigma_px:.3f}"
            )
        head = f"frame {k} {scores.status[k]} pos {scores.position_mm[k]:.2f} mm | "
        lines.append(head + " | ".join(parts))
    return lines


def by_mechanism(paths) -> dict:
    """Each mechanism's part of a case folder's ``P2A`` errors and sds (``--by-mechanism``).

    Re-measures every frame with ``measure_frame`` (one frame at a time, as
    :func:`diagnose`, not tracked from the previous frame) and, for the ``ok``
    ones, gives the error and sd ``P2A = inverse(A2C) P2C`` (eq. 21) would have
    with only the active (or only the passive) mechanism as measured and the
    other at its true pose, each covariance scaled by the mechanism's own
    variance factor as the chain scales it.

    Returns
    -------
    dict of ndarray, shape (n_ok, 6)
        ``e_active``, ``sd_active``, ``e_passive``, ``sd_passive``, in
        ``(x, y, z mm, rx, ry, rz deg)``.
    """
    from dockpose.cli.vision_measure import default_measure_params
    from dockpose.experiments.vision_experiment import pose_errors
    from dockpose.geometry.transforms import Pose
    from dockpose.io.poses_csv import read_truth
    from dockpose.io.vision_files import read_camera, read_frames, read_image, read_mechanism
    from dockpose.vision.consistency import mechanism_variance_factors
    from dockpose.vision.measure import measure_frame
    from dockpose.vision.relative import relative_pose

    cam = read_camera(paths["camera"])
    act, pas = read_mechanism(paths["active"]), read_mechanism(paths["passive"])
    table = read_frames(paths["frames"])
    truth = read_truth(paths["truth"])
    params = default_measure_params(paths["passive"])  # what the bench measured with
    out = {k: [] for k in ("e_active", "sd_active", "e_passive", "sd_passive")}
    none = np.zeros((6, 6))
    for k in range(len(table.images)):
        m = measure_frame(
            read_image(table.images[k]), cam, act, pas, table.A2A_home[k], table.P2A[k], params
        )
        if m.status != "ok":
            continue
        A_true = Pose.from_xyz_euler_deg(truth.columns6("a2c_")[k])
        P_true = Pose.from_xyz_euler_deg(truth.columns6("p2c_")[k])
        P2A_true = A_true.inverse() @ P_true
        f_a, f_p = mechanism_variance_factors(
            (m.active.chi2, m.passive.chi2),
            (m.active.dof, m.passive.dof),
            params.variance_factor_floor,
        )
        A, P = m.active.pose_M2C, m.passive.pose_M2C
        out["e_active"].append(pose_errors(A.inverse() @ P_true, P2A_true))
        out["sd_active"].append(relative_pose(A, P, f_a * m.active.cov_6x6, none).std_user)
        out["e_passive"].append(pose_errors(A_true.inverse() @ P, P2A_true))
        out["sd_passive"].append(relative_pose(A, P, none, f_p * m.passive.cov_6x6).std_user)
    return {k: np.array(v, dtype=float).reshape(-1, 6) for k, v in out.items()}


def print_by_mechanism(parts, cases):
    """Per case: RMS(e)/RMS(sd) and RMS(e/sd) of the active's and the passive's parts of P2A."""
    print(
        "\nby mechanism (each alone, the other at its true pose): RMS(e)/RMS(sd) x y z rx ry rz"
        " active | passive | the active's share of the variance"
    )
    rows = {}
    for case in cases:
        d = {k: np.concatenate([p[k] for p in parts[case]]) for k in parts[case][0]}
        rows[case] = d
        ra = np.sqrt((d["e_active"] ** 2).sum(0) / (d["sd_active"] ** 2).sum(0))
        rp = np.sqrt((d["e_passive"] ** 2).sum(0) / (d["sd_passive"] ** 2).sum(0))
        va, vp = (d["sd_active"] ** 2).sum(0), (d["sd_passive"] ** 2).sum(0)
        print(
            f"  {case:14s} {' '.join(f'{v:.2f}' for v in ra)} | {' '.join(f'{v:.2f}' for v in rp)}"
            f" | {' '.join(f'{v:.2f}' for v in va / (va + vp))}"
        )
    print("by mechanism, every frame weighted equally: RMS(e/sd) active | passive")
    for case in cases:
        d = rows[case]
        za = np.sqrt(np.mean((d["e_active"] / d["sd_active"]) ** 2, axis=0))
        zp = np.sqrt(np.mean((d["e_passive"] / d["sd_passive"]) ** 2, axis=0))
        a, b = (" ".join(f"{v:.2f}" for v in z) for z in (za, zp))
        print(f"  {case:14s} {a} | {b}")


def design_intervals(parts, n_boot: int = 2000, seed: int = 0, level: float = 0.90):
    """Sampling intervals of a case's RMS(error)/RMS(sd) and 95 % coverage per axis.

    ``parts`` holds one :class:`FrameScores` per design.  Frames of one design
    share its camera, mechanisms and image sizes, so they are not independent:
    the designs are resampled with replacement (a cluster bootstrap) and the
    statistics recomputed over their ``ok`` frames.

    Returns
    -------
    (ratio_lo, ratio_hi, cover_lo, cover_hi) : ndarrays, shape (6,)
        The central ``level`` interval of each statistic (NaN without ok frames).
    """
    rng = np.random.default_rng(seed)
    sums = []  # per design: n ok, sum e^2, sum sd^2, covered (6,) each
    for r in parts:
        ok = r.ok
        e, sd = r.error[ok], r.sd[ok]
        sums.append((ok.sum(), (e**2).sum(0), (sd**2).sum(0), (np.abs(e) <= Z95 * sd).sum(0)))
    n = np.array([x[0] for x in sums], dtype=float)
    e2, s2, cov = (np.array([x[i] for x in sums]).reshape(-1, 6) for i in (1, 2, 3))
    if len(parts) == 0 or n.sum() == 0:
        nan = np.full(6, np.nan)
        return nan, nan, nan, nan
    idx = rng.integers(0, len(parts), size=(n_boot, len(parts)))
    w = np.zeros((n_boot, len(parts)))
    np.add.at(w, (np.arange(n_boot)[:, None], idx), 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.sqrt((w @ e2) / (w @ s2))
        cover = (w @ cov) / (w @ n)[:, None]
    q = (0.5 - level / 2, 0.5 + level / 2)
    r_lo, r_hi = np.nanquantile(ratio, q, axis=0)
    c_lo, c_hi = np.nanquantile(cover, q, axis=0)
    return r_lo, r_hi, c_lo, c_hi


def print_intervals(rows, cases):
    """Per case, the 90 % design-bootstrap intervals of the honesty figures (one line each).

    Then per case and axis the effective number of frames behind RMS(e)/RMS(sd),
    ``n_eff = (sum sd^2)^2 / sum sd^4`` (frames whose sd is several times the
    others' carry that ratio almost alone), and RMS(e / sd), the same question
    asked of every frame with equal weight.
    """
    print(
        "\nsampling intervals (90 %, designs resampled): RMS(e)/RMS(sd) lo-hi x y z rx ry rz"
        " | 95 % coverage lo-hi x y z rx ry rz"
    )
    for case in cases:
        r_lo, r_hi, c_lo, c_hi = design_intervals(rows[case])
        ratio = " ".join(f"{a:.2f}-{b:.2f}" for a, b in zip(r_lo, r_hi, strict=True))
        cover = " ".join(f"{a:.2f}-{b:.2f}" for a, b in zip(c_lo, c_hi, strict=True))
        print(f"  {case:14s} {ratio} | {cover}")
    print("\nframes behind RMS(e)/RMS(sd) (n_eff) x y z rx ry rz | RMS(e/sd) x y z rx ry rz")
    for case in cases:
        s = FrameScores.concat(rows[case])
        ok = s.ok
        if not ok.any():
            continue
        s2 = s.sd[ok] ** 2
        n_eff = s2.sum(0) ** 2 / (s2**2).sum(0)
        rz = np.sqrt(np.mean((s.error[ok] / s.sd[ok]) ** 2, axis=0))
        print(
            f"  {case:14s} {' '.join(f'{v:.0f}' for v in n_eff)} | "
            f"{' '.join(f'{v:.2f}' for v in rz)}"
        )


def print_table(stats, cases):
    head = (
        f"| {'case':14s} | ok | pos RMS mm | pos max mm | ang RMS deg | ang max deg "
        "| RMS(e)/RMS(sd) x y z rx ry rz | 95 % coverage x y z rx ry rz | max abs(e)/sd "
        "| confident-wrong |"
    )
    print(head)
    print("|" + "|".join("---" for _ in range(10)) + "|")
    for case in cases:
        s = stats[case]
        share = f"{s['ok']}/{s['n']}"
        if s["ok"]:
            print(
                f"| {case:14s} | {share} | {s['pos_rms']:.3f} | {s['pos_max']:.3f} "
                f"| {s['ang_rms']:.4f} | {s['ang_max']:.4f} "
                f"| {' '.join(f'{v:.2f}' for v in s['ratio'])} "
                f"| {' '.join(f'{v:.2f}' for v in s['cover'])} "
                f"| {s['zmax']:.1f} | {s['wrong']} |"
            )
        else:
            print(f"| {case:14s} | {share} | - | - | - | - | - | - | - | 0 |")
    print("\nstatuses by count:")
    for case in cases:
        st = ", ".join(f"{k} {v}" for k, v in stats[case]["status"].most_common())
        print(f"  {case:14s} {st}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--designs", type=int, default=None, help="random designs (12; --full 30)")
    ap.add_argument(
        "--frames-per-design", type=int, default=None, help="frames per design and case (2; 3)"
    )
    ap.add_argument(
        "--seed",
        default="1",
        help="the family sample; a comma-separated list pools several (DIR/seedN with --keep)",
    )
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of cases")
    ap.add_argument("--full", action="store_true", help="30 designs x 3 frames, all image sizes")
    ap.add_argument("--keep", type=Path, default=None, help="write the case folders here")
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="with --keep: measure the case folders already there instead of rendering them",
    )
    ap.add_argument("--per-design", action="store_true", help="also print one row per design")
    ap.add_argument(
        "--diagnose", action="store_true", help="say which step failed for each failing frame"
    )
    ap.add_argument("--crops", type=Path, default=None, help="with --diagnose: save ROI crops here")
    ap.add_argument(
        "--intervals",
        action="store_true",
        help="also print each case's 90 %% sampling intervals (designs resampled)",
    )
    ap.add_argument(
        "--poses-name",
        default="poses.csv",
        help="name of the poses file written in each case folder (runs of several versions)",
    )
    ap.add_argument(
        "--save-scores", type=Path, default=None, help="write every frame's scores here (.npz)"
    )
    ap.add_argument(
        "--score-only",
        action="store_true",
        help="with --keep --reuse: score the poses files there (--poses-name), measure nothing",
    )
    ap.add_argument(
        "--by-mechanism",
        action="store_true",
        help="also split each case's P2A errors and sds into the two mechanisms' parts"
        " (re-measures every frame in this process)",
    )
    args = ap.parse_args(argv)
    if args.score_only and not (args.keep and args.reuse):
        ap.error("--score-only needs --keep DIR --reuse (the poses files written before)")
    cases = [c for c in args.cases.split(",") if c]
    unknown = set(cases) - set(CASES)
    if unknown:
        ap.error(f"unknown case(s) {sorted(unknown)}; cases are {', '.join(CASES)}")
    try:
        seeds = [int(v) for v in str(args.seed).split(",") if v.strip()]
    except ValueError:
        ap.error(f"--seed: expected integers separated by commas, got {args.seed!r}")
    if not seeds or len(set(seeds)) != len(seeds):
        ap.error(f"--seed: expected distinct integers separated by commas, got {args.seed!r}")
    n_designs = args.designs or (30 if args.full else 12)
    per = args.frames_per_design or (3 if args.full else 2)
    ranges = FamilyRanges() if args.full else replace(FamilyRanges(), image_sizes=SMALL_SIZES)

    def label(key):
        seed, i = key
        return f"d{i:02d}" if len(seeds) == 1 else f"s{seed}/d{i:02d}"

    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        t0 = time.perf_counter()
        folders = []
        for seed in seeds:
            sub = root if len(seeds) == 1 else root / f"seed{seed}"
            made = make_cases(
                sub, n_designs, per, seed, cases, ranges, reuse=args.reuse and bool(args.keep)
            )
            folders += [((seed, i), case, paths) for i, case, paths in made]

        t1 = time.perf_counter()
        rows: dict = {c: [] for c in cases}
        per_design: dict = {}
        diag = []
        mech_parts: dict = {c: [] for c in cases}
        for k, (i, case, paths) in enumerate(folders):
            if args.score_only:
                poses = paths["frames"].parent / args.poses_name
            else:
                poses = measure_case(paths, in_process=k > 0, name=args.poses_name)
            if args.by_mechanism:
                mech_parts[case].append(by_mechanism(paths))
            r = score_files(poses, paths["truth"])
            rows[case].append(r)
            per_design[(i, case)] = r
            if args.diagnose:
                if args.crops:
                    args.crops.mkdir(parents=True, exist_ok=True)
                diag += [f"{label(i)} {case}: {line}" for line in diagnose(paths, r, args.crops)]
        t2 = time.perf_counter()
    n_frames = sum(len(r.status) for rr in rows.values() for r in rr)
    print(
        f"{n_designs * len(seeds)} designs x {per} frames x {len(cases)} cases = {n_frames} "
        f"frames (seed {','.join(map(str, seeds))}); render {t1 - t0:.0f} s, "
        f"measure {t2 - t1:.0f} s"
    )
    stats = {c: summarise(FrameScores.concat(rows[c])) for c in cases}
    print_table(stats, cases)
    if args.intervals:
        print_intervals(rows, cases)
    if args.by_mechanism:
        print_by_mechanism(mech_parts, cases)
    if args.save_scores:
        keys = sorted(per_design)
        allr = FrameScores.concat([per_design[k] for k in keys])
        np.savez(
            args.save_scores,
            seed=np.concatenate([[i[0]] * len(per_design[(i, c)].status) for i, c in keys]),
            design=np.concatenate([[i[1]] * len(per_design[(i, c)].status) for i, c in keys]),
            case=np.concatenate([[c] * len(per_design[(i, c)].status) for i, c in keys]),
            status=np.array(allr.status),
            error=allr.error,
            sd=allr.sd,
        )
    if args.per_design:
        print("\nper design (ok / frames, worst position error mm):")
        for (i, case), r in sorted(per_design.items()):
            ok = r.ok
            worst = f"{np.nanmax(r.position_mm[ok]):.2f}" if ok.any() else "-"
            print(f"  {label(i)} {case:14s} {ok.sum()}/{len(ok)} {worst} {', '.join(r.status)}")
    if diag:
        print("\nfailing frames (not ok, or ok beyond 5 sd):")
        for line in diag:
            print("  " + line)


if __name__ == "__main__":
    main()
