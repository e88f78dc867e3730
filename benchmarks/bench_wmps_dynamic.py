"""Choose the motion mode's window and model by measurement (paper 000 5.1 field).

Total position RMSE (mm) and orientation RMSE (deg) against the true pose, on
four 2.5 s segments spread along the AGV path, for a static AGV and at 0.2 and
1 m/s, for the paper's modes and for the motion mode with several window
lengths and both motion models, smoothing and causal (latency 0).

    .venv/bin/python benchmarks/bench_wmps_dynamic.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dockpose.configs import config_path
from dockpose.experiments.accuracy import speed_sweep
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps.pipeline import MeasureSettings


def main(quick: bool = False) -> None:
    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    settings = {
        "none": MeasureSettings(mode="none", noise_scale="run"),
        "lagrange1": MeasureSettings(mode="lagrange1"),
        "lagrange2": MeasureSettings(mode="lagrange2"),
    }
    windows = (0.1, 0.2, 0.3, 0.5) if not quick else (0.2,)
    for w in windows:
        settings[f"vel w={w}"] = MeasureSettings(mode="motion", window_s=w, model="velocity")
    for w in (0.2, 0.3, 0.5, 0.8) if not quick else (0.3,):
        settings[f"acc w={w}"] = MeasureSettings(mode="motion", window_s=w, model="accel")
    settings["jerk w=0.5"] = MeasureSettings(mode="motion", window_s=0.5, model="jerk")
    settings["auto w=0.5 (default)"] = MeasureSettings(mode="motion", window_s=0.5)
    for w in (0.3, 0.5) if not quick else (0.3,):
        settings[f"acc w={w} causal"] = MeasureSettings(
            mode="motion", window_s=w, model="accel", causal=True, latency_s=0.0
        )
    settings["lagrange2 causal"] = MeasureSettings(mode="lagrange2", causal=True, latency_s=0.0)
    speeds = (200.0, 1000.0)
    t0 = time.perf_counter()
    sw = speed_sweep(net, body, speeds, settings, seed=7)
    secs = time.perf_counter() - t0
    print(f"# bench_wmps_dynamic: 4 segments x 2.5 s per speed, seed 7, {secs:.0f} s")
    print(f"{'setting':<22}{'static':>18}{'0.2 m/s':>18}{'1 m/s':>18}{'1m/s / static':>15}")
    for k, lab in enumerate(sw.labels):
        row = f"{lab:<22}"
        row += f"{sw.static_position_rmse_mm[k]:>10.4f} {sw.static_orientation_rmse_deg[k]:>7.4f}"
        for i in range(len(speeds)):
            row += f"{sw.position_rmse_mm[i, k]:>10.4f} {sw.orientation_rmse_deg[i, k]:>7.4f}"
        row += f"{sw.position_rmse_mm[1, k] / sw.static_position_rmse_mm[k]:>14.2f}x"
        print(row)
    print("(each cell: total position RMSE mm, orientation RMSE deg; against the true pose)")
    assert np.all(np.isfinite(sw.position_rmse_mm))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one window per model, fewer speeds")
    main(quick=ap.parse_args().quick)
