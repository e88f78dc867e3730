"""Speed of the wMPS simulator on the paper's docking experiment (paper 000, 5.2).

Ten roof transmitters (Table 1, 25-43 rev/s), the six Table 3 receivers on the
tracker, the 40 m approach at 0.2 / 0.1 / 0.03 m/s (~541 s) with paper noise.
Prints the wall time, the event count, events per second, and two ratios
measured in the same process: moving vs. static body (the cost of solving the
moving-receiver crossings) and simulation vs. writing the events file.  A second
run widens every transmitter's coverage to the whole hemisphere below it (all
ten reach all six receivers all the time): the ~3.4 million event upper bound.

Run: ``.venv/bin/python benchmarks/bench_wmps_simulate.py [--duration S] [--repeat N]``
(times are the best of ``--repeat`` runs, default 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from dockpose.configs import config_path
from dockpose.geometry.rotations import R_from_euler_zyx
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network, write_events
from dockpose.wmps.network import Network
from dockpose.wmps.noise import NoiseModel
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.trajectory import ApproachTrajectory, StaticTrajectory
from dockpose.wmps.transmitter import CoverageModel


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="s (default: whole approach)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=2, help="best of N runs (shared machine)")
    args = ap.parse_args()

    cpu = {}

    def timed(network, trajectory):
        best, res = np.inf, None
        c0 = time.process_time()
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            res = simulate_events(
                network,
                body,
                trajectory,
                0.0,
                duration,
                NoiseModel(),
                np.random.default_rng(args.seed),
            )
            best = min(best, time.perf_counter() - t0)
        cpu[id(res)] = (time.process_time() - c0) / args.repeat
        return res, best

    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/table3_body.yaml"))
    # Table 3 frame: y up (receivers "arranged horizontally"); heading along -X of the GCS
    mount = R_from_euler_zyx(np.pi / 2, 0.0, 0.0)
    traj = ApproachTrajectory(
        [39000.0, 16000.0, 1500.0],
        [-1.0, 0.0, 0.0],
        R_mount=mount,
        wobble_amp_rad=np.deg2rad([0.2, 0.2, 0.5]),
        sway_mm=100.0,
    )
    duration = traj.t_end_s if args.duration is None else args.duration
    static = StaticTrajectory(Pose(traj.pose_at([0.0])[0][0], [21000.0, 16000.0, 1500.0]))

    simulate_events(net, body, traj, 0.0, 10.0, NoiseModel(), np.random.default_rng(0))  # warm-up
    res, t_moving = timed(net, traj)
    res_static, t_static = timed(net, static)
    wide = CoverageModel(kind="roof", cone_half_angle_rad=np.pi / 2, blind_half_angle_rad=0.0)
    net_wide = Network([dataclasses.replace(tx, coverage=wide) for tx in net])
    res_wide, t_wide = timed(net_wide, traj)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_events(Path(tmp) / "events.csv", res.events)
        t_csv = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_events(Path(tmp) / "events.parquet", res.events)
        t_pq = time.perf_counter() - t0

    n = len(res.events)
    st = res.stats
    print(
        f"docking approach: {duration:.1f} s simulated, {len(net)} transmitters, "
        f"{len(body)} receivers"
    )
    print(
        f"events: {n} ({int(st.syncs.sum())} syncs, {int(st.hits.sum())} hits, "
        f"{st.hits_dropped} dropped), unconverged crossings: {st.unconverged}"
    )
    print(f"transmitters that hit each receiver at some time: {(st.hits > 0).sum(1).tolist()}")
    print(
        f"simulate (moving body): {t_moving:.2f} s wall (CPU {cpu[id(res)]:.2f} s), "
        f"{n / t_moving / 1e6:.2f} M events/s"
    )
    print(
        f"simulate (static body, {len(res_static.events)} events): {t_static:.2f} s wall "
        f"(CPU {cpu[id(res_static)]:.2f} s); "
        f"moving / static time ratio: {t_moving / t_static:.2f}"
    )
    n_w = len(res_wide.events)
    print(
        f"full coverage: {n_w} events, unconverged {res_wide.stats.unconverged}: "
        f"{t_wide:.2f} s wall (CPU {cpu[id(res_wide)]:.2f} s), {n_w / t_wide / 1e6:.2f} M events/s"
    )
    print(
        f"write events.csv: {t_csv:.2f} s (simulate / write-csv ratio {t_moving / t_csv:.2f}); "
        f"events.parquet: {t_pq:.2f} s"
    )


if __name__ == "__main__":
    main()
