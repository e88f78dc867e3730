"""Run the quick form of every benchmark, one after the other (``make bench``).

Each ``benchmarks/bench_*.py`` runs in its own process with the arguments of
:data:`QUICK` (a benchmark not listed there gets ``--quick``); its output is
passed through, and one verdict line per benchmark (exit code and wall time)
ends the run.  The full-size figures of BENCHMARKS.md come from running a
benchmark alone without these arguments.

Usage::

    .venv/bin/python benchmarks/run_all.py [--list] [NAME ...]

``NAME`` selects benchmarks by a part of their file name (e.g. ``io_events``).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: Arguments of the quick form of each benchmark (small sizes, same code paths).
QUICK: dict[str, list[str]] = {
    "bench_io_events.py": ["--rows", "200000"],
    "bench_layout.py": ["--quick"],
    "bench_live.py": ["--seconds", "2", "--minutes", "0.2", "--frames", "4"],
    "bench_network_calibration.py": ["--quick"],
    "bench_pnp.py": ["--trials", "200", "--timing-trials", "50"],
    "bench_vision_acquire.py": ["--frames", "2"],
    "bench_vision_family.py": ["--designs", "2"],
    "bench_vision_experiment.py": ["--limit", "2", "--sweep-frames", "2", "--out", "{tmp}/vexp"],
    "bench_vision_measure.py": ["--frames", "8", "--repeats", "1", "--calib-frames", "8"],
    "bench_vision_render.py": ["2"],
    "bench_wmps_docking.py": ["--start-distance", "3"],
    "bench_wmps_dynamic.py": ["--quick"],
    "bench_wmps_simulate.py": ["--duration", "5", "--repeat", "1"],
    "bench_wmps_solve.py": ["--quick"],
}


def benchmarks(selected: list[str]) -> list[Path]:
    """The benchmark scripts, in name order, filtered by ``selected`` name parts."""
    scripts = sorted(HERE.glob("bench_*.py"))
    if selected:
        scripts = [s for s in scripts if any(part in s.name for part in selected)]
    return scripts


def run(script: Path, tmp: str) -> tuple[int, float]:
    """Run one benchmark's quick form; returns (exit code, wall time s)."""
    args = [a.format(tmp=tmp) for a in QUICK.get(script.name, ["--quick"])]
    print(f"=== {script.name} {' '.join(args)}", flush=True)
    t0 = time.perf_counter()
    code = subprocess.call([sys.executable, str(script), *args], cwd=HERE.parent)
    return code, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="run only benchmarks whose file name contains one")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and their arguments")
    opts = ap.parse_args(argv)
    scripts = benchmarks(opts.names)
    if opts.list:
        for s in scripts:
            print(s.name, " ".join(QUICK.get(s.name, ["--quick"])))
        return 0
    results = []
    with tempfile.TemporaryDirectory(prefix="dockpose_bench_") as tmp:
        for s in scripts:
            results.append((s.name, *run(s, tmp)))
    print("=== summary")
    for name, code, secs in results:
        print(f"{'ok  ' if code == 0 else 'FAIL'} {name:34s} {secs:7.1f} s")
    failed = sum(code != 0 for _, code, _ in results)
    print(f"done: {len(results)} benchmarks ({len(results) - failed} ok, {failed} failed)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
