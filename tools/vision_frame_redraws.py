"""One frame of the random family, rendered again: with fresh noise, or noise-free and shifted.

Usage::

    PYTHONPATH=$PWD/src .venv/bin/python tools/vision_frame_redraws.py OUT \
        --seed 1 --design 154 --case bar_occluded --frame 1 --draws 30
    PYTHONPATH=$PWD/src .venv/bin/python tools/vision_frame_redraws.py OUT \
        --seed 1 --design 154 --case bar_occluded --frame 1 --shifts 0,0.25,0.5,0.75

The frame is drawn exactly as ``benchmarks/bench_vision_family.py --seed S`` draws
it (same design, pose, prior and degradation: the cases before it are rendered
into ``OUT/_skip`` to replay the random stream), then rendered by the independent
renderer (:mod:`dockpose.testing.stranger_vision`):

- ``--draws N``: ``N`` times with fresh sensor noise into ``OUT/noisy`` and once
  noise-free into ``OUT/quiet``; both are measured as the bench measures
  (``dockpose vision measure`` with its defaults) and the spread of the ``ok``
  frames' errors is compared with their reported sds per axis (is one frame's
  error a tail event, or does the frame carry a bias?).
- ``--shifts``: noise-free, with the camera's principal point moved by each
  fraction of a pixel in u and v (the scene moves by that much in the image, so
  every edge's sub-pixel phase changes); prints the fitted edges of one
  petal against the true ones (``tools/vision_edge_errors.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

import dockpose.testing.stranger_vision as stranger
from dockpose.testing.vision_scores import score_files
from dockpose.vision.family import CASES, FamilyRanges, draw_design

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import vision_edge_errors  # noqa: E402

import bench_vision_family as bench  # noqa: E402


def family_frame(seed: int, design_index: int, case: str, frame: int, scratch: Path):
    """``(design, FrameCase, Degradation)`` of one bench frame.

    The cases before ``case`` are rendered into ``scratch`` to replay the stream.
    """
    if case not in CASES:
        raise SystemExit(f"unknown case {case!r}; one of {', '.join(CASES)}")
    ranges = dataclasses.replace(FamilyRanges(), image_sizes=bench.SMALL_SIZES)
    rng = np.random.default_rng([seed, design_index])
    design = draw_design(rng, ranges)
    for c in CASES:
        frames, degs = bench.draw_case(rng, design, ranges, c, 2)
        if c == case:
            return design, frames[frame], degs[frame]
        # the renderer draws its noise from the same stream
        stranger.write_case(scratch / c, design, frames, degs, rng)
    raise AssertionError("unreachable")


def _summary(folder: Path, name: str) -> list[str]:
    paths = bench._existing_case(folder)
    bench.measure_case(paths, in_process=True, name=name)
    s = score_files(folder / name, paths["truth"])
    ok = s.ok
    out = [f"{folder.name}: {int(ok.sum())} of {len(ok)} ok; statuses {sorted(set(s.status))}"]
    e, sd = s.error[ok], s.sd[ok]
    fmt = lambda a: " ".join(f"{x:.4f}" for x in a)  # noqa: E731
    if ok.sum() >= 3:
        rms_sd = np.sqrt((sd**2).mean(axis=0))
        out += [
            "  axes x y z (mm) rx ry rz (deg)",
            "  mean error        " + fmt(e.mean(axis=0)),
            "  sd of the errors  " + fmt(e.std(axis=0, ddof=1)),
            "  RMS reported sd   " + fmt(rms_sd),
            "  RMS(e)/RMS(sd)    " + fmt(np.sqrt((e**2).mean(axis=0)) / rms_sd),
            "  max abs(e)/sd     " + fmt(np.abs(e / sd).max(axis=0)),
        ]
    elif ok.any():
        out += ["  error " + fmt(e[0]), "  sd    " + fmt(sd[0])]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path, help="folder for the renders (created)")
    ap.add_argument("--seed", type=int, required=True, help="the bench's --seed")
    ap.add_argument("--design", type=int, required=True, help="design index (dNN)")
    ap.add_argument("--case", required=True)
    ap.add_argument("--frame", type=int, default=0, choices=[0, 1])
    ap.add_argument("--draws", type=int, default=0, help="noisy renders of the frame")
    ap.add_argument("--shifts", default=None, help="comma-separated principal-point shifts, px")
    ap.add_argument("--mechanism", default="active", choices=["active", "passive"])
    ap.add_argument("--petal", type=int, default=0, help="petal whose edges --shifts prints")
    args = ap.parse_args(argv)
    design, frame, deg = family_frame(
        args.seed, args.design, args.case, args.frame, args.out / "_skip"
    )
    quiet = dataclasses.replace(deg, read_noise_dn=0.0, full_well_e=1e12)
    if args.draws > 0:
        rng = np.random.default_rng(123)
        n = args.draws
        stranger.write_case(args.out / "noisy", design, [frame] * n, [deg] * n, rng)
        stranger.write_case(args.out / "quiet", design, [frame], [quiet], np.random.default_rng(0))
        for sub in ("quiet", "noisy"):
            print("\n".join(_summary(args.out / sub, "poses_redraw.csv")))
    for du in [float(x) for x in args.shifts.split(",")] if args.shifts else []:
        cam = design.camera
        K = cam.K.copy()
        K[0, 2] += du
        K[1, 2] += du
        moved = dataclasses.replace(design, camera=dataclasses.replace(cam, K=K))
        folder = args.out / f"shift_{du:+.3f}"
        stranger.write_case(folder, moved, [frame], [quiet], np.random.default_rng(0))
        lines = vision_edge_errors.edge_errors(folder, args.mechanism, [0], False)
        print(f"shift {du:+.3f} px: {lines[args.petal]}")


if __name__ == "__main__":
    main()
