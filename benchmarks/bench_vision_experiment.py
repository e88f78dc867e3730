"""Paper 001 Table 3 experiment (8 groups x 243 poses): error ranges, measured share, sweep.

Usage::

    .venv/bin/python benchmarks/bench_vision_experiment.py [--limit N] [--sweep-frames M]

Renders every pose from its true pose (commanded pose + platform error, 1 mm /
0.2 deg per axis), measures it from the commanded poses only, and prints the
error ranges per axis and group next to paper fig. 11, the bars (every axis
within +-0.5 mm and +-0.1 deg, >= 99 % of the frames measured) and the noise
sweep.  The figures go to ``out/bench_vision_experiment/``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from dockpose.experiments.vision_experiment import (
    AXES,
    BLUR_LEVELS,
    NOISE_LEVELS,
    PAPER_RANGES,
    VisionExperimentConfig,
    noise_sweep,
    run_vision_experiment,
)
from dockpose.plots.vision_figures import fig11_errors, noise_sweep_figure


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--limit", type=int, default=None, help="poses per group (default all 243)")
    ap.add_argument("--sweep-frames", type=int, default=24)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("out/bench_vision_experiment"))
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    cfg = VisionExperimentConfig(limit=args.limit, seed=args.seed)
    t0 = time.perf_counter()
    res = run_vision_experiment(cfg)
    wall = time.perf_counter() - t0
    n = len(res.frames)
    n_ok = int(res.ok.sum())
    print(f"frames {n}, measured {n_ok} ({100 * n_ok / n:.2f} %), run {wall:.0f} s wall")
    print(f"measurement only: {res.measure_time_s / n * 1e3:.1f} ms/frame wall (shared machine)")
    table = res.group_table()
    print("\nerror ranges [min, max] over all groups: ours | paper fig. 11")
    allrow = table[-1]
    worst = []
    for a in AXES:
        lo, hi = allrow[a]["min"], allrow[a]["max"]
        worst.append(max(abs(lo), abs(hi)))
        print(
            f"  {a:7s} [{lo:+.3f}, {hi:+.3f}] (std {allrow[a]['std']:.4f}) | "
            f"[{PAPER_RANGES[a][0]:+.2f}, {PAPER_RANGES[a][1]:+.2f}]"
        )
    print("\nper group: max |error| per axis")
    print("  group  ok/n     " + " ".join(f"{a:>8s}" for a in AXES))
    for row in table[:-1]:
        cells = " ".join(f"{max(abs(row[a]['min']), abs(row[a]['max'])):8.4f}" for a in AXES)
        print(f"  {row['group']:>5}  {row['measured']:>3}/{row['frames']:<3} {cells}")
    pos_ok = max(worst[:3]) <= 0.5
    ang_ok = max(worst[3:]) <= 0.1
    share_ok = n_ok / n >= 0.99
    print(
        f"\nbars: |E_xyz| <= 0.5 mm: {pos_ok} ({max(worst[:3]):.3f}); "
        f"|E_rxyz| <= 0.1 deg: {ang_ok} ({max(worst[3:]):.4f}); "
        f">= 99 % measured: {share_ok}"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    fig11_errors(
        args.out / "fig11_errors.png",
        res.groups,
        res.errors,
        [PAPER_RANGES[a] for a in AXES],
        "dockpose: measured - true P2A per Table 3 group",
    )
    if args.sweep_frames:
        rows = noise_sweep(cfg, args.sweep_frames, NOISE_LEVELS + BLUR_LEVELS)
        print(f"\nnoise sweep ({args.sweep_frames} frames per level): RMS error per axis")
        print("  level         ok/n  " + " ".join(f"{a:>8s}" for a in AXES) + "  max|E_xyz|")
        for r in rows:
            cells = " ".join(f"{v:8.4f}" for v in r.rms)
            worst_mm = np.max(r.max_abs[:3])
            print(f"  {r.label:12s} {r.measured:>3}/{r.frames:<3} {cells}  {worst_mm:8.4f}")
        noise_sweep_figure(
            args.out / "noise_sweep.png",
            [r.label for r in rows],
            [r.rms for r in rows],
            [r.measured / max(r.frames, 1) for r in rows],
        )
    print(f"\nfigures in {args.out}/")


if __name__ == "__main__":
    main()
