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
   The lean manifold LM is the compiled kernel
   (:func:`dockpose.wmps.kernels.epoch_lm_kernel`); the numpy LM it replaced
   (``solve.py`` / ``motion.py`` of revision ce1f046, read with ``git show``
   into a temporary folder and imported from there, so the repository holds
   no second copy) is timed in the same process, alone and inside
   ``solve_pose``, with ratios.
4. Head angles of a long recording (``hits_from_events``) and the whole node
   pipeline (``measure_poses`` in mode ``none``: builder, warm solves, covariances).
5. Motion node fit (``fit_node``, constant-acceleration model, 0.5 s windows
   of simulated hits of a 1 m/s AGV, lever weights, tracking start): nodes/s
   of the compiled kernel and of the frozen numpy fit, same inputs, ratio and
   the largest pose difference.

``--speed`` runs sections 3 and 5 only.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dockpose.geometry.transforms import Pose, pose_error
from dockpose.wmps import solve as solve_module
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.bounds import pose_crb
from dockpose.wmps.motion import fit_node
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD
from dockpose.wmps.solve import METHODS, EpochConstraints, solve_pose
from dockpose.wmps.synthetic import (
    random_body,
    random_network,
    random_pose,
    static_events,
    static_hits,
)

SIG = DEFAULT_ANGLE_SIGMA_RAD
#: the revision whose numpy epoch LM and node fit are the speed baseline
BASELINE_REV = "ce1f046"


def load_baseline(rev: str = BASELINE_REV):
    """The numpy ``solve`` and ``motion`` modules of ``rev``, imported beside today's.

    Returns a namespace with ``_lm_manifold`` and ``fit_node`` (None when git or
    the revision is not available: the comparison is then skipped).
    """
    import types

    from _baseline import modules_at

    mods = modules_at(rev, (("solve", "wmps/solve.py"), ("motion", "wmps/motion.py")))
    if mods is None:
        return None
    return types.SimpleNamespace(
        _lm_manifold=mods["solve"]._lm_manifold, fit_node=mods["motion"].fit_node
    )


baseline = load_baseline()


def measure_epochs(hits, net, body, nodes, method="manifold", angle_sigma_rad=SIG):
    """``--sync none`` through the one pipeline (latest revolution, single-epoch solves)."""
    from dockpose.wmps.noise import MeasurementNoise
    from dockpose.wmps.pipeline import MeasureSettings, measure_poses

    noise = MeasurementNoise.from_network(net, angle_sigma_rad=angle_sigma_rad)
    return measure_poses(hits, net, body, nodes, MeasureSettings(mode="none", method=method), noise)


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
    std_user = series.std_xyz_mm_euler_rad()[ok]
    std_user[:, 3:] = np.rad2deg(std_user[:, 3:])
    sd = np.nanmean(std_user, axis=0)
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
        series = measure_epochs(hits, net, body, nodes, method=m, angle_sigma_rad=SIG)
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
        series = measure_epochs(hits, net, body, nodes, method=m, angle_sigma_rad=SIG)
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
    kernel_vs_baseline(cons[:n_epochs], first, repeats)


def _time_solves(cons, prior, repeats, fn):
    best = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        for c in cons:
            fn(c, prior)
        best = min(best, (time.process_time() - t0) / len(cons))
    return best


def kernel_vs_baseline(cons, prior, repeats):
    """The compiled LM against the frozen numpy LM: alone, and inside solve_pose."""
    if baseline is None:
        print(f"   (baseline revision {BASELINE_REV} not available: no kernel/numpy ratio)")
        return
    lm_k = solve_module._lm_manifold
    lm_b = baseline._lm_manifold
    worst = 0.0
    for c in cons[:200]:
        a = lm_k(c, prior.R, prior.t_mm, SIG, 50, 1e-6)
        b = lm_b(c, prior.R, prior.t_mm, SIG, 50, 1e-6)
        worst = max(worst, float(np.abs(a[1] - b[1]).max()))
    t_lm_k = _time_solves(cons, prior, repeats, lambda c, p: lm_k(c, p.R, p.t_mm, SIG, 50, 1e-6))
    t_lm_b = _time_solves(cons, prior, repeats, lambda c, p: lm_b(c, p.R, p.t_mm, SIG, 50, 1e-6))
    t_sp_k = _time_solves(cons, prior, repeats, lambda c, p: solve_pose(c, prior=p))
    solve_module._REFINERS["manifold"] = lm_b
    try:
        t_sp_b = _time_solves(cons, prior, repeats, lambda c, p: solve_pose(c, prior=p))
    finally:
        solve_module._REFINERS["manifold"] = lm_k
    print("   compiled LM kernel vs the numpy LM it replaced (same process, same epochs):")
    print(
        f"     LM alone:   kernel {t_lm_k * 1e6:7.1f} us = {1 / t_lm_k:7.0f}/s, numpy "
        f"{t_lm_b * 1e6:7.1f} us = {1 / t_lm_b:6.0f}/s, speed-up x{t_lm_b / t_lm_k:.1f}"
    )
    print(
        f"     solve_pose: kernel {t_sp_k * 1e6:7.1f} us = {1 / t_sp_k:7.0f}/s, numpy "
        f"{t_sp_b * 1e6:7.1f} us = {1 / t_sp_b:6.0f}/s, speed-up x{t_sp_b / t_sp_k:.1f}"
    )
    print(f"     largest |t_kernel - t_numpy| over 200 epochs: {worst:.1e} mm")


def node_fits(rng, duration_s, repeats):
    """Motion node fits: compiled kernel vs the frozen numpy fit on the same nodes."""
    if baseline is None:
        print(f"5. (baseline revision {BASELINE_REV} not available: node-fit ratio skipped)")
        return
    from scipy.spatial.transform import Rotation

    from dockpose.configs import config_path
    from dockpose.experiments.accuracy import agv_trajectory
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.wmps.noise import NoiseModel
    from dockpose.wmps.simulate import simulate_events
    from dockpose.wmps.sync import constraints_window

    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    traj = agv_trajectory(1000.0)
    sim = simulate_events(net, body, traj, 0.0, duration_s + 1.0, NoiseModel.paper(), rng)
    hits = hits_from_events(sim.events, net)
    nodes = np.arange(0.5, duration_s + 0.5, 0.05)
    cons = constraints_window(hits, net, nodes, before_s=0.25, after_s=0.25)
    b = cons.bounds()
    R_true, t_true = traj.pose_at(nodes)
    problems = []
    for k in range(len(nodes)):
        sl = slice(b[k], b[k + 1])
        planes = cons.plane_gcs[sl]
        sweep = np.cross(cons.axis_gcs[sl], planes[:, :3])
        offset = np.einsum("ci,ci->c", sweep, cons.centre_gcs_mm[sl])
        dR = Rotation.from_rotvec(rng.normal(0, 1e-4, 3)).as_matrix()
        init = Pose(dR @ R_true[k], t_true[k] + rng.normal(0, 0.3, 3))
        kw = {"sweep_gcs": sweep, "sweep_offset_mm": offset}
        problems.append(
            (body.positions_bcs_mm[cons.receiver_index[sl]], planes, cons.dt_s[sl], init, kw)
        )
    n_rows = np.mean([len(p[2]) for p in problems])
    worst = 0.0
    for x_b, planes, dt, init, kw in problems:
        a = fit_node(x_b, planes, dt, init, "accel", **kw)
        c = baseline.fit_node(x_b, planes, dt, init, "accel", **kw)
        assert a.status == c.status
        if a.pose is not None:
            worst = max(worst, float(np.abs(a.pose.t_mm - c.pose.t_mm).max()))
    times = {}
    for name, fn in (("kernel", fit_node), ("numpy", baseline.fit_node)):
        best = np.inf
        for _ in range(repeats):
            t0 = time.process_time()
            for x_b, planes, dt, init, kw in problems:
                fn(x_b, planes, dt, init, "accel", **kw)
            best = min(best, (time.process_time() - t0) / len(problems))
        times[name] = best
    tk, tn = times["kernel"], times["numpy"]
    print(
        f"5. motion node fit (accel model, 0.5 s window, {n_rows:.0f} rows/node, 1 m/s AGV, "
        f"{len(problems)} nodes), CPU time, best of {repeats}:"
    )
    print(
        f"   kernel {tk * 1e3:6.2f} ms = {1 / tk:6.0f} nodes/s, numpy {tn * 1e3:6.2f} ms = "
        f"{1 / tn:5.0f} nodes/s, speed-up x{tn / tk:.1f}; largest |t_kernel - t_numpy| "
        f"{worst:.1e} mm"
    )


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
    series = measure_epochs(hits, net, body, nodes, angle_sigma_rad=SIG)
    t_pipe = time.process_time() - t0
    print(
        f"4. angles: {len(events):,} events ({len(hits):,} hits, 10 tx x 6 rx, "
        f"{duration_s:.0f} s) in {t_ang:.2f} s CPU = {len(events) / t_ang / 1e6:.2f} M events/s"
    )
    n_ok = int(series.ok.sum())
    print(
        f"   measure_poses --sync none (hit filter, latest-revolution builder, warm solves, gate): "
        f"{len(nodes)} nodes ({n_ok} ok) in {t_pipe:.2f} s CPU = {len(nodes) / t_pipe:.0f} nodes/s"
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller run")
    ap.add_argument("--seed", type=int, default=2018)
    ap.add_argument("--speed", action="store_true", help="speed sections (3 and 5) only")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    if args.speed:
        speed(rng, 500 if args.quick else 2000, 2 if args.quick else 3)
        node_fits(rng, 2.0 if args.quick else 5.0, 2 if args.quick else 3)
        return
    exactness(rng, 10 if args.quick else 50)
    efficiency_synthetic(rng, 10.0 if args.quick else 30.0)
    efficiency_simulator(rng, 10.0 if args.quick else 30.0)
    speed(rng, 500 if args.quick else 2000, 2 if args.quick else 3)
    speed(rng, 500 if args.quick else 2000, 2 if args.quick else 3, moving=True)
    angles_and_pipeline(rng, 30.0 if args.quick else 300.0)
    node_fits(rng, 2.0 if args.quick else 5.0, 2 if args.quick else 3)


if __name__ == "__main__":
    main()
