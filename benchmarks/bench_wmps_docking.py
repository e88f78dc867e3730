"""Experiment 2 end to end (paper 000 5.2): wall time and the figures of the bar.

Simulates the 39.5 m approach under the ten roof transmitters, measures it on the
causal path (plus the smoothed motion mode and ``none``) and prints the report:
coverage, RMSE by phase, unsolved nodes, the largest jump, the docking command.

    .venv/bin/python benchmarks/bench_wmps_docking.py [--start-distance M]
"""

from __future__ import annotations

import argparse
import time

from dockpose.experiments.docking import format_docking, run_docking


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--start-distance", type=float, default=39.5, help="approach start, m (paper: 39.5)"
    )
    dist_m = ap.parse_args().start_distance
    t0 = time.perf_counter()
    r = run_docking(seed=1, start_distance_mm=dist_m * 1000.0, causal=True)
    wall = time.perf_counter() - t0
    print(format_docking(r))
    unsolved = {lab: int((~s.ok).sum()) for lab, s in r.series.items()}
    print(f"# bench_wmps_docking: wall {wall:.0f} s (bar: < 600 s); unsolved {unsolved}")


if __name__ == "__main__":
    main()
