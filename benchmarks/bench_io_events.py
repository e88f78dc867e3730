"""Speed of the wMPS events file reader and writer (spec wmps-data.md, events file).

Writes and reads an events file of ``--rows`` rows (default 3 million, about a
minute of a ten-transmitter network) as CSV and Parquet, and reads a copy with
one bad row near the end (strict: the error naming the line; skip: the report).
Ratios are against a bare ``pyarrow.csv.read_csv`` of the same file in the same
process (the parsing floor; the rest is validation and id mapping).

Run: ``.venv/bin/python benchmarks/bench_io_events.py [--rows N]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.csv as pcsv

from dockpose.configs import config_path
from dockpose.errors import InputError
from dockpose.io.wmps_files import read_body, read_events, read_network, write_events
from dockpose.wmps.observations import EventTable


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=3_000_000)
    args = ap.parse_args()
    n = args.rows
    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/table3_body.yaml"))
    rng = np.random.default_rng(1)
    ev = EventTable(
        np.sort(rng.uniform(0.0, n / 50_000.0, n)),
        rng.integers(0, len(body), n),
        rng.integers(0, len(net), n),
        rng.integers(0, 3, n),
        body.receiver_ids,
        net.ids,
    )
    with tempfile.TemporaryDirectory() as tmp:
        csv_path = Path(tmp) / "events.csv"
        pq_path = Path(tmp) / "events.parquet"
        t_wcsv, _ = timed(lambda: write_events(csv_path, ev))
        t_wpq, _ = timed(lambda: write_events(pq_path, ev))
        t_raw, _ = timed(lambda: pcsv.read_csv(csv_path))
        t_rcsv, (back, _) = timed(lambda: read_events(csv_path, net, body))
        t_rpq, _ = timed(lambda: read_events(pq_path, net, body))
        assert np.max(np.abs(back.times_s - ev.times_s)) <= 0.5e-12 + 1e-13
        lines = csv_path.read_text().splitlines()
        k = int(0.9 * n)
        lines[k] = "x" + lines[k]
        bad_path = Path(tmp) / "bad.csv"
        bad_path.write_text("\n".join(lines) + "\n")
        del lines

        def strict():
            try:
                read_events(bad_path, net, body)
            except InputError as exc:
                return str(exc)
            raise AssertionError("bad row not found")

        t_bad, msg = timed(strict)
        t_skip, (_, report) = timed(lambda: read_events(bad_path, net, body, skip_bad_rows=True))
        size_mb = csv_path.stat().st_size / 1e6
    print(f"rows: {n}  (CSV {size_mb:.0f} MB)")
    print(f"write CSV      {t_wcsv:6.2f} s   ({n / t_wcsv / 1e6:.2f} M rows/s)")
    print(f"write Parquet  {t_wpq:6.2f} s")
    print(f"bare pyarrow read_csv {t_raw:6.2f} s  (baseline)")
    print(f"read CSV       {t_rcsv:6.2f} s   ratio to baseline {t_rcsv / t_raw:.2f}")
    print(f"read Parquet   {t_rpq:6.2f} s   ratio to baseline {t_rpq / t_raw:.2f}")
    print(f"bad row, strict {t_bad:5.2f} s   ratio {t_bad / t_raw:.2f}: {msg}")
    print(
        f"bad row, skip   {t_skip:5.2f} s   ratio {t_skip / t_raw:.2f}: skipped {report.n_skipped}"
    )


if __name__ == "__main__":
    main()
