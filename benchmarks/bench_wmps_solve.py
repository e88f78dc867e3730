"""wMPS single-epoch solver: exactness, statistical efficiency (vs the CRB) and speed.

Run: ``.venv/bin/python benchmarks/bench_wmps_solve.py`` (about a minute;
``--quick`` for a smaller run).  Prints every figure that BENCHMARKS.md quotes.

1. Noise-free exactness: random networks, bodies and poses, cold start, every
   method; the largest position (mm) and angle (deg) error.
2. Static body, 2 arcsec angle noise, 20 Hz nodes, latest-revolution epochs:
   per-component RMSE / CRB and mean reported sd / RMSE, on synthetic events
   (:mod:`dockpose.wmps.synthetic`) and end to end on the simulator's events
   (:func:`dockpose.wmps.simulate.simulate_events`, paper noise model, built-in
   8 x 8 m field and AGV body).
3. Speed, 6 receivers x 6 transmitters (72 constraints), warm-started from the
   previous epoch (the real-time path): CPU time per solve
   (``time.process_time``, one process, one core) for the lean manifold LM, the
   paper's 12-unknown penalty form (scipy LM) and the manifold problem through
   ``scipy.optimize.least_squares``, measured in the same process, with ratios.
4. Head angles of a long recording (``hits_from_events``) and the whole node
   pipeline (``measure_epochs``: builder, warm solves, covariances).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dockpose.geometry.transforms import Pose, pose_error
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.bounds import pose_crb
from dockpose.wmps.epochs import measure_epochs
from dockpose.wmps.solve import DEFAULT_SIGMA_THETA_RAD, METHODS, EpochConstraints, solve_pose
from dockpose.wmps.synthetic import (
    random_body,
    random_network,
    random_pose,
    static_events,
    static_hits,
)

SIG = DEFAULT_SIGMA_THETA_RAD


def exactness(rng, n_trials):
    worst = {m: [0.0, 0.0] for m in METHODS}
    for _ in range(n_trials):
        net = random_network(rng, n_transmitters=int(rng.integers(3, 8)))
        body = random_body(rng, n_receivers=int(rng.integers(4, 9)))
        pose = random_pose(rng)
        cons = EpochConstraints.from_hits(static_hits(net, body, pose), net, body)
        for m in METHODS:
            sol = solve_pose(cons, method=m)
            assert sol.status == "ok", sol.message
            dt, da = pose_error(sol.pose, pose)
            worst[m][0] = max(worst[m][0], dt)
            worst[m][1] = max(worst[m][1], np.rad2deg(da))
    print(f"1. noise-free exactness over {n_trials} random networks/bodies/poses (cold start):")
    for m, (dt, da) in worst.items():
        print(f"   {m:9s} max |dt| = {dt:.2e} mm, max angle = {da:.2e} deg")


def _stats(series, truth_row, crb):
    X = series.xyz_euler_deg()
    ok = series.ok
    err = X[ok] - truth_row
    err[:, 3:] = (err[:, 3:] + 180.0) % 360.0 - 180.0
    rmse = np.sqrt(np.mean(err**2, axis=0))
    sd = np.nanmean(series.sd_user()[ok], axis=0)
    crb_sd = np.sqrt(np.diag(crb))
    return ok.sum(), rmse, rmse / crb_sd, sd / rmse


def _print_stats(label, n_ok, n, rmse, r_crb, r_sd):
    names = ("x", "y", "z", "rx", "ry", "rz")
    print(f"   {label}: {n_ok}/{n} epochs ok")
    print("     RMSE      " + " ".join(f"{n_}={v:.4f}" for n_, v in zip(names, rmse, strict=True)))
    print("     RMSE/CRB  " + " ".join(f"{v:.3f}" for v in r_crb) + f"   (max {r_crb.max():.3f})")
    print(
        "     sd/RMSE   "
        + " ".join(f"{v:.3f}" for v in r_sd)
        + f"   (worst |1-ratio| {np.abs(1 - r_sd).max():.3f})"
    )


def efficiency_synthetic(rng, duration_s):
    net = random_network(rng, n_transmitters=6)
    body = random_body(rng, n_receivers=6)
    pose = random_pose(rng)
    events, _ = static_events(net, body, pose, duration_s, rng, SIG, speed_wander_rev_min=1.0)
    hits = hits_from_events(events, net)
    nodes = np.arange(0.1, duration_s, 0.05)
    crb = pose_crb(net, body, pose, SIG, use_coverage=False)
    print(f"2a. static body, synthetic events, 2 arcsec, 20 Hz, {len(nodes)} epochs, 6 rx x 6 tx")
    print("    units: mm and deg")
    for m in ("manifold", "paper"):
        series = measure_epochs(hits, net, body, nodes, method=m, sigma_theta_rad=SIG)
        n_ok, rmse, r_crb, r_sd = _stats(series, pose.xyz_euler_deg(), crb)
        _print_stats(m, n_ok, len(nodes), rmse, r_crb, r_sd)


def efficiency_simulator(rng, duration_s):
    from dockpose.configs import config_path
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.wmps.noise import NoiseModel
    from dockpose.wmps.simulate import simulate_events
    from dockpose.wmps.trajectory import StaticTrajectory

    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_body.yaml"))
    pose = Pose.from_xyz_euler_deg([3500.0, 4200.0, 600.0, 1.0, -2.0, 35.0])
    sim = simulate_events(
        net, body, StaticTrajectory(pose), 0.0, duration_s, NoiseModel.paper(), rng
    )
    hits = hits_from_events(sim.events, net)
    nodes = np.arange(0.1, duration_s, 0.05)
    crb = pose_crb(net, body, pose, SIG)
    print(
        f"2b. end to end on simulate_events (paper noise: 2 arcsec, 10 ns sync jitter, "
        f"+-1 rev/min, 0.1 % dropouts), built-in 8x8 m field ({len(net)} tx) and AGV body "
        f"({len(body)} rx), {len(nodes)} epochs at 20 Hz"
    )
    for m in ("manifold", "paper"):
        series = measure_epochs(hits, net, body, nodes, method=m, sigma_theta_rad=SIG)
        n_ok, rmse, r_crb, r_sd = _stats(series, pose.xyz_euler_deg(), crb)
        _print_stats(m, n_ok, len(nodes), rmse, r_crb, r_sd)


def _moving_poses(pose, n, rate_hz=20.0, v_mm_s=100.0, w_deg_s=2.0):
    """Poses along a straight line with a steady turn (a docking approach), 20 Hz."""
    from scipy.spatial.transform import Rotation

    out = []
    for k in range(n):
        t = k / rate_hz
        R = Rotation.from_rotvec([0.0, 0.0, np.deg2rad(w_deg_s) * t]).as_matrix() @ pose.R
        out.append(Pose(R, pose.t_mm + np.array([v_mm_s * t, 0.0, 0.0]) * 0.1))
    return out


def speed(rng, n_epochs, repeats, moving=False):
    net = random_network(rng, n_transmitters=6)
    body = random_body(rng, n_receivers=6)
    pose = random_pose(rng)
    poses = _moving_poses(pose, n_epochs) if moving else [pose] * n_epochs
    cons = [
        EpochConstraints.from_hits(static_hits(net, body, p, rng, SIG), net, body) for p in poses
    ]
    assert all(len(c) == 72 for c in cons)
    first = solve_pose(cons[0]).pose
    results = {}
    for m in METHODS:
        n = n_epochs if m == "manifold" else max(n_epochs // 4, 50)
        best = np.inf
        its = []
        for _ in range(repeats):
            prior = first
            t0 = time.process_time()
            for c in cons[:n]:
                sol = solve_pose(c, prior=prior, method=m)
                prior = sol.pose
                its.append(sol.iterations)
            best = min(best, (time.process_time() - t0) / n)
        results[m] = (best, float(np.mean(its)))
    t0 = time.process_time()
    for c in cons[:200]:
        solve_pose(c)
    cold = (time.process_time() - t0) / 200
    what = "moving body (10 mm/s, 2 deg/s)" if moving else "static body"
    print(
        f"3. speed, 72 constraints (6 rx x 6 tx), {what}, warm start, CPU time, best of {repeats}"
    )
    base = results["manifold"][0]
    for m, (t, it) in results.items():
        print(
            f"   {m:9s} {t * 1e6:8.1f} us/solve = {1 / t:7.0f} solves/s  "
            f"(x{t / base:.1f} of manifold; mean iterations/evaluations {it:.1f})"
        )
    print(f"   manifold cold start (SVD initial value + LM): {cold * 1e6:.1f} us/solve")


def angles_and_pipeline(rng, duration_s):
    """Head angles for a long recording and the whole node pipeline (builder + solves)."""
    net = random_network(rng, n_transmitters=10)
    body = random_body(rng, n_receivers=6)
    pose = random_pose(rng)
    events, _ = static_events(net, body, pose, duration_s, rng, SIG, speed_wander_rev_min=1.0)
    t0 = time.process_time()
    hits = hits_from_events(events, net)
    t_ang = time.process_time() - t0
    nodes = np.arange(0.1, duration_s, 0.05)
    t0 = time.process_time()
    series = measure_epochs(hits, net, body, nodes, sigma_theta_rad=SIG)
    t_pipe = time.process_time() - t0
    print(
        f"4. angles: {len(events):,} events ({len(hits):,} hits, 10 tx x 6 rx, "
        f"{duration_s:.0f} s) in {t_ang:.2f} s CPU = {len(events) / t_ang / 1e6:.2f} M events/s"
    )
    n_ok = int(series.ok.sum())
    print(
        f"   measure_epochs (latest-revolution builder + warm solves, 120 constraints): "
        f"{len(nodes)} nodes ({n_ok} ok) in {t_pipe:.2f} s CPU = {len(nodes) / t_pipe:.0f} nodes/s"
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller run")
    ap.add_argument("--seed", type=int, default=2018)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    exactness(rng, 10 if args.quick else 50)
    efficiency_synthetic(rng, 10.0 if args.quick else 30.0)
    efficiency_simulator(rng, 10.0 if args.quick else 30.0)
    speed(rng, 500 if args.quick else 2000, 2 if args.quick else 3)
    speed(rng, 500 if args.quick else 2000, 2 if args.quick else 3, moving=True)
    angles_and_pipeline(rng, 30.0 if args.quick else 300.0)


if __name__ == "__main__":
    main()
