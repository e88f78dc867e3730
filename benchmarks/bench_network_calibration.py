"""How many scale-bar stations does network calibration need?

    .venv/bin/python benchmarks/bench_network_calibration.py [--quick] [--figure docs/figures/x.png]

(100-3200 stations, three seeds; about 7 min on the shared 2-core machine.)

The "true" network is Table 1 with every transmitter but T1 (the anchor)
disturbed by 50 mm (1-sigma per axis) and 0.5 deg; the nominal Table 1 layout
is the calibration's starting point.  A 2 m bar with two receivers is set up at
N random static stations (centres over the area under the transmitters,
z 0-3 m, random directions; 0.2 s of events each, 2 arcsec head-angle noise,
1 rev/min speed wander), the events go through the spec's angle rule and the
calibration.  Then the Table 3 body is measured at test poses (z = 1.5 m,
random yaw) from the same noisy hits (project simulator ``static_hits``)
with the true network and with the calibrated one (project solver
``solve_pose``); the ratio of the RMS pose errors is the figure of merit
(target: <= 1.2).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dockpose.configs import config_path
from dockpose.geometry import Pose, R_from_euler_zyx
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps import network_calibration as NC
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.body import Body
from dockpose.wmps.layout import reach_mask
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD
from dockpose.wmps.solve import EpochConstraints, solve_pose
from dockpose.wmps.sync import planes_gcs_from_angles
from dockpose.wmps.synthetic import static_hits

CORE = (8000.0, 34000.0, 6000.0, 26000.0)
SIG = DEFAULT_ANGLE_SIGMA_RAD
BAR = Body(["B1", "B2"], [[-1000.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])


def test_poses(n, rng):
    out = []
    for _ in range(n):
        t = np.array([rng.uniform(*CORE[:2]), rng.uniform(*CORE[2:]), 1500.0])
        out.append(Pose(R_from_euler_zyx(np.pi / 2, 0.0, rng.uniform(-np.pi, np.pi)), t))
    return out


def pose_errors(true_net, nets, body, poses, trials, rng):
    """RMS position (mm) and orientation (arcsec) error for each network in ``nets``."""
    e_t = {k: [] for k in nets}
    e_r = {k: [] for k in nets}
    for pose in poses:
        vis = reach_mask(true_net, pose.apply(body.positions_bcs_mm)).T
        for _ in range(trials):
            h = static_hits(true_net, body, pose, rng, SIG, visible=vis)
            for name, net in nets.items():
                planes = planes_gcs_from_angles(
                    net, h.transmitter_index, h.plane_index, h.theta_rad
                )
                cons = EpochConstraints.from_planes(
                    net, body, planes, h.receiver_index, h.transmitter_index
                )
                sol = solve_pose(cons, prior=pose, angle_sigma_rad=SIG)
                if sol.status != "ok":
                    continue
                e_t[name].append(np.sum((sol.pose.t_mm - pose.t_mm) ** 2))
                from scipy.spatial.transform import Rotation

                rv = Rotation.from_matrix(sol.pose.R @ pose.R.T).as_rotvec()
                e_r[name].append(np.sum(np.rad2deg(rv) ** 2) * 3600.0**2)
    return {k: (np.sqrt(np.mean(e_t[k])), np.sqrt(np.mean(e_r[k]))) for k in nets}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--figure", help="write the error-vs-stations figure here")
    args = ap.parse_args()
    nominal = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/table3_body.yaml"))
    counts = [50, 100, 200] if args.quick else [100, 200, 400, 800, 1600, 3200]
    seeds = [1] if args.quick else [1, 2, 3]
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        true = NC.perturbed_network(nominal, rng, 50.0, 0.5, keep="T1")
        poses = test_poses(10 if args.quick else 20, rng)
        trials = 3 if args.quick else 5
        base = pose_errors(true, {"true": true, "nominal": nominal}, body, poses, trials,
                           np.random.default_rng(100 + seed))  # fmt: skip
        print(
            f"[seed {seed}] pose error with the true network: {base['true'][0]:.4f} mm, "
            f"{base['true'][1]:.2f} arcsec; with the nominal (uncalibrated) one: "
            f"{base['nominal'][0]:.2f} mm, {base['nominal'][1]:.1f} arcsec"
        )
        for n in counts:
            bar_poses = NC.random_bar_poses(n, CORE, (0.0, 3000.0), rng)
            ev = NC.simulate_bar_events(true, BAR, bar_poses, rng, SIG)
            t0 = time.perf_counter()
            obs = NC.bar_observations(hits_from_events(ev, nominal), ev.times_s)
            try:
                cal = NC.calibrate_network(obs, nominal, BAR)
            except Exception as exc:  # report, do not hide
                print(f"  {n:4d} stations: calibration failed: {exc}")
                continue
            dt = time.perf_counter() - t0
            dp = [
                np.linalg.norm(a.p_lcs_in_gcs_mm - b.p_lcs_in_gcs_mm)
                for a, b in zip(cal.network, true, strict=True)
            ]
            pred = np.sqrt(
                np.mean([np.sum(np.square(cal.sigmas[t.id]["position_mm"])) for t in true][1:])
            )
            # paired: the same noisy hits for both networks
            e = pose_errors(true, {"true": true, "cal": cal.network}, body, poses, trials,
                            np.random.default_rng(100 + seed))  # fmt: skip
            ratio_t = e["cal"][0] / e["true"][0]
            ratio_r = e["cal"][1] / e["true"][1]
            used = obs.n_stations - len(cal.skipped_stations)
            print(
                f"  {n:4d} stations ({used} used) in {dt:5.1f} s: transmitter position error RMS "
                f"{np.sqrt(np.mean(np.square(dp[1:]))):.3f} mm (predicted {pred:.3f}, "
                f"max {max(dp):.3f}); "
                f"chi2/dof {cal.chi2_per_dof:.2f}; pose error ratio calibrated/true: "
                f"position {ratio_t:.3f}, orientation {ratio_r:.3f}"
            )
            rows.append((seed, n, used, ratio_t, ratio_r))
    rows = np.array(rows)
    for n in counts:
        sel = rows[:, 1] == n
        if sel.any():
            print(
                f"[summary] {n:4d} stations: worst ratio over seeds: position "
                f"{rows[sel, 3].max():.3f}, orientation {rows[sel, 4].max():.3f}"
            )
    meets = [bool((rows[rows[:, 1] == n][:, 3:] <= 1.2).all()) for n in counts]
    # the fewest stations from which on every larger count meets the target too
    first = None
    for j in range(len(counts) - 1, -1, -1):
        if not meets[j]:
            break
        first = counts[j]
    print("[summary] counts meeting <= 1.2 (position and orientation) for every seed:",
          [n for n, m in zip(counts, meets, strict=True) if m])  # fmt: skip
    print("[summary] fewest stations from which on every count meets it:", first)
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4), dpi=90)
        for seed in seeds:
            s = rows[rows[:, 0] == seed]
            ax.plot(s[:, 1], s[:, 3], "o-", label=f"position, seed {seed}")
            ax.plot(s[:, 1], s[:, 4], "s--", label=f"orientation, seed {seed}")
        ax.axhline(1.2, color="k", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("bar stations")
        ax.set_ylabel("pose error: calibrated / true network")
        ax.legend(fontsize=7)
        ax.set_title("Scale-bar network calibration (Table 1, 2 m bar)", fontsize=10)
        fig.tight_layout()
        fig.savefig(args.figure)


if __name__ == "__main__":
    main()
