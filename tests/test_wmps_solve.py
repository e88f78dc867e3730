"""Single-epoch wMPS pose solver, covariance, Cramér-Rao bound and epochs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dockpose.geometry.transforms import Pose
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.body import Body
from dockpose.wmps.bounds import pose_crb, pose_crb_grid
from dockpose.wmps.network import Network
from dockpose.wmps.noise import ARCSEC_RAD, DEFAULT_ANGLE_SIGMA_RAD
from dockpose.wmps.pipeline import MeasureSettings, measure_poses
from dockpose.wmps.solve import (
    METHODS,
    EpochConstraints,
    initial_pose_linear,
    normal_matrix,
    solve_pose,
)
from dockpose.wmps.sync import constraints_latest
from dockpose.wmps.synthetic import (
    random_body,
    random_network,
    random_pose,
    static_events,
    static_hits,
)
from tests.conftest import assert_pose_close

SIG = DEFAULT_ANGLE_SIGMA_RAD


def _cons(net, body, pose, rng=None, sigma=0.0, visible=None):
    hits = static_hits(net, body, pose, rng, angle_sigma_rad=sigma, visible=visible)
    return EpochConstraints.from_hits(hits, net, body)


NONE = MeasureSettings(mode="none")


def _sd_user(series):
    """sds of ``[x, y, z (mm), rx, ry, rz (deg)]`` of a MeasuredPoses."""
    sd = series.std_xyz_mm_euler_rad()
    sd[:, 3:] = np.rad2deg(sd[:, 3:])
    return sd


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


@pytest.mark.parametrize("method", METHODS)
def test_noise_free_poses_are_exact_cold_start(rng, method):
    for trial in range(8):
        net = random_network(rng, n_transmitters=int(rng.integers(3, 7)))
        body = random_body(rng, n_receivers=int(rng.integers(4, 8)))
        pose = random_pose(rng)
        cons = _cons(net, body, pose)
        sol = solve_pose(cons, method=method)
        assert sol.status == "ok", sol.message
        assert_pose_close(sol.pose, pose, msg=f"{method} trial {trial}")
        assert sol.rms_mm < 1e-6
        assert sol.n_constraints == len(cons)
        assert sol.n_receivers == len(body)
        np.testing.assert_array_equal(sol.receivers_used, np.arange(len(body)))
        np.testing.assert_array_equal(sol.transmitters_used, np.unique(cons.transmitter_index))


@pytest.mark.parametrize("method", METHODS)
def test_noise_free_poses_are_exact_from_a_rough_prior(rng, method):
    for trial in range(6):
        net = random_network(rng)
        body = random_body(rng)
        pose = random_pose(rng)
        prior = Pose(
            Rotation.from_rotvec(rng.normal(size=3) * 0.05).as_matrix() @ pose.R,
            pose.t_mm + rng.normal(size=3) * 50.0,
        )
        sol = solve_pose(_cons(net, body, pose), prior=prior, method=method)
        assert sol.status == "ok" and sol.used_prior
        assert_pose_close(sol.pose, pose, msg=f"{method} trial {trial}")


def test_linear_initial_value_is_exact_on_noise_free_data(rng):
    for _ in range(5):
        net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
        init, status = initial_pose_linear(_cons(net, body, pose))
        assert status == "ok"
        assert_pose_close(init, pose, atol_mm=1e-6, atol_deg=1e-7)


def test_coplanar_body_uses_the_planar_initial_value(rng):
    net = random_network(rng)
    pos = rng.uniform(-1000, 1000, size=(6, 3))
    pos[:, 2] = 0.0  # a flat ring of receivers
    body = Body([f"R{i}" for i in range(6)], pos)
    for _ in range(4):
        pose = random_pose(rng)
        cons = _cons(net, body, pose)
        init, status = initial_pose_linear(cons)
        assert status == "ok"
        assert_pose_close(init, pose, atol_mm=1e-6, atol_deg=1e-7)
        assert_pose_close(solve_pose(cons).pose, pose)


def test_too_few_constraints_and_no_data(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    cons = _cons(net, body, pose)
    few = cons.select(np.arange(8))
    sol = solve_pose(few)
    assert sol.status == "too_few_constraints" and sol.pose is None
    assert solve_pose(cons.select(np.arange(5)), prior=pose).status == "too_few_constraints"
    # with a prior, 8 constraints are enough to try
    assert solve_pose(few, prior=pose).status in ("ok", "degenerate_geometry")
    empty = solve_pose(cons.select(np.zeros(len(cons), bool)))
    assert empty.status == "no_data" and empty.pose is None and np.isnan(empty.rms_mm)


def test_collinear_receivers_are_degenerate(rng):
    net = random_network(rng)
    s = np.linspace(-1000, 1000, 5)[:, None]
    body = Body([f"R{i}" for i in range(5)], s * np.array([[0.6, 0.8, 0.0]]))
    pose = random_pose(rng)
    cons = _cons(net, body, pose)
    cold = solve_pose(cons)
    assert cold.status == "degenerate_geometry" and cold.pose is None
    warm = solve_pose(cons, prior=pose)
    assert warm.status == "degenerate_geometry" and warm.pose is None


def test_one_transmitter_is_degenerate_for_the_linear_initial_value(rng):
    net = random_network(rng)
    body, pose = random_body(rng, n_receivers=8), random_pose(rng)
    visible = np.zeros((len(body), len(net)), bool)
    visible[:, 0] = True
    cons = _cons(net, body, pose, visible=visible)
    assert len(cons) >= 12
    sol = solve_pose(cons)
    assert sol.status == "degenerate_geometry" and sol.pose is None
    assert sol.n_transmitters == 1
    np.testing.assert_array_equal(sol.transmitters_used, [0])
    # from a prior (the tracked pose) it is a PnP-like problem: solved, with its honest covariance
    start = Pose(pose.R, pose.t_mm + [3.0, -2.0, 1.0])
    z = []
    for _ in range(40):
        sol = solve_pose(_cons(net, body, pose, rng, SIG, visible=visible), prior=start)
        assert sol.status == "ok", sol.message
        z.append((sol.pose.t_mm - pose.t_mm) / sol.std_user()[:3])
    rms_z = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((rms_z > 0.6) & (rms_z < 1.5)), rms_z


def test_unknown_method_is_refused(rng):
    cons = _cons(random_network(rng), random_body(rng), random_pose(rng))
    with pytest.raises(ValueError):
        solve_pose(cons, method="gradient")


def test_covariance_at_the_truth_equals_the_crb(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    sol = solve_pose(_cons(net, body, pose), angle_sigma_rad=SIG)
    crb = pose_crb(net, body, pose, SIG, use_coverage=False)
    np.testing.assert_allclose(sol.cov_user(), crb, rtol=1e-6, atol=1e-14)
    # the grid variant agrees with the single-pose one
    grid = pose_crb_grid(
        net, body, np.stack([pose.R] * 2), np.stack([pose.t_mm] * 2), SIG, None, False
    )
    np.testing.assert_allclose(grid[1], crb, rtol=1e-10)


def test_normal_matrix_matches_numeric_jacobian(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    cons = _cons(net, body, pose, rng, sigma=SIG)
    H, M, rw, w = normal_matrix(cons, pose, SIG)
    c = body.positions_bcs_mm.mean(axis=0)
    h = 1e-6

    def res(p):
        R = Rotation.from_rotvec(p[:3]).as_matrix() @ pose.R
        # rotation about the receivers' centroid, then translation
        t = pose.t_mm + p[3:] + pose.R @ c - R @ c
        return cons.distances_mm(Pose(R, t)) * w

    J = np.column_stack([(res(h * e) - res(-h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-5)
    np.testing.assert_allclose(rw, res(np.zeros(6)), atol=1e-9)


def _monte_carlo(rng, n, method="manifold", warm=True):
    net = random_network(rng, n_transmitters=6)
    body = random_body(rng, n_receivers=6)
    pose = random_pose(rng)
    errs, sds = [], []
    prior = None
    for _ in range(n):
        sol = solve_pose(_cons(net, body, pose, rng, sigma=SIG), prior=prior, method=method)
        assert sol.status == "ok"
        prior = sol.pose if warm else None
        e = sol.pose.xyz_euler_deg() - pose.xyz_euler_deg()
        e[3:] = _wrap_deg(e[3:])
        errs.append(e)
        sds.append(sol.std_user())
    crb = pose_crb(net, body, pose, SIG, use_coverage=False)
    return np.array(errs), np.array(sds), crb


def test_noisy_errors_reach_the_crb_and_sds_match_the_errors(rng):
    errs, sds, crb = _monte_carlo(rng, 400)
    rmse = np.sqrt(np.mean(errs**2, axis=0))
    crb_sd = np.sqrt(np.diag(crb))
    assert np.all(rmse <= 1.1 * crb_sd), rmse / crb_sd
    # normalised squared error (Mahalanobis against the CRB): ~ chi2(6) / 6
    nees = np.mean(np.einsum("ki,ij,kj->k", errs, np.linalg.inv(crb), errs)) / 6
    assert 0.9 < nees < 1.1, nees
    ratio = np.mean(sds, axis=0) / rmse
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio


def test_paper_method_agrees_with_manifold_on_noisy_data(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    for _ in range(5):
        cons = _cons(net, body, pose, rng, sigma=SIG)
        a = solve_pose(cons)
        b = solve_pose(cons, method="paper")
        assert b.status == "ok"
        sd = a.std_user()
        d = a.pose.xyz_euler_deg() - b.pose.xyz_euler_deg()
        assert np.all(np.abs(d) < 0.01 * sd), d / sd


def test_variance_factor_scaling(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    cons = _cons(net, body, pose, rng, sigma=SIG)
    a = solve_pose(cons, angle_sigma_rad=SIG)
    b = solve_pose(cons, angle_sigma_rad=SIG, scale_by_variance_factor=True)
    assert 0.3 < a.variance_factor < 3.0
    np.testing.assert_allclose(b.cov_tangent, a.cov_tangent * a.variance_factor, rtol=1e-9)
    # a wrong sigma shows up in the variance factor, not in the pose
    c = solve_pose(cons, angle_sigma_rad=SIG / 2)
    np.testing.assert_allclose(c.variance_factor, 4 * a.variance_factor, rtol=1e-6)
    assert_pose_close(c.pose, a.pose, atol_mm=1e-6, atol_deg=1e-7)


def test_epochs_on_static_events(rng):
    net = random_network(rng, n_transmitters=5)
    body = random_body(rng, n_receivers=6)
    pose = random_pose(rng)
    events, _ = static_events(
        net, body, pose, 3.0, rng, angle_sigma_rad=SIG, speed_wander_rev_min=1.0
    )
    hits = hits_from_events(events, net)
    nodes = np.arange(0.1, 3.0, 0.05)
    series = measure_poses(hits, net, body, nodes, NONE)
    assert series.status_counts() == {"ok": len(nodes)}
    X = series.xyz_euler_deg()
    err = X - pose.xyz_euler_deg()
    err[:, 3:] = _wrap_deg(err[:, 3:])
    crb_sd = np.sqrt(np.diag(pose_crb(net, body, pose, SIG, use_coverage=False)))
    assert np.all(np.abs(err) < 5 * crb_sd)
    np.testing.assert_allclose(_sd_user(series).mean(axis=0), crb_sd, rtol=0.1)
    assert np.all(series.n_used == len(body) * len(net) * 2)


def test_epochs_report_nodes_without_data_and_stale_hits(rng):
    net = random_network(rng, n_transmitters=4)
    body = random_body(rng)
    pose = random_pose(rng)
    events, _ = static_events(net, body, pose, 1.0, rng)
    hits = hits_from_events(events, net)
    nodes = np.array([-0.5, 0.5, 1.5, 3.0])  # before the data, inside, stale after it
    cons = constraints_latest(hits, net, nodes)
    assert np.bincount(cons.node_index, minlength=4)[[0, 2, 3]].sum() == 0
    series = measure_poses(hits, net, body, nodes, NONE)
    assert series.status == ["no_data", "ok", "no_data", "no_data"]
    X = series.xyz_euler_deg()
    assert np.all(np.isnan(X[[0, 2, 3]])) and np.all(np.isfinite(X[1]))
    assert_pose_close(series.pose(1), pose)


def test_arcsec_constant():
    assert np.isclose(ARCSEC_RAD * 3600 * 180, np.pi)
    assert isinstance(Network, type)


def test_paper_roof_network_and_table3_body_are_exact(rng):
    """Paper Table 1 roof network with the nearly coplanar Table 3 body."""
    from dockpose.configs import config_path
    from dockpose.io.wmps_files import read_body, read_network

    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/table3_body.yaml"))
    sv = np.linalg.svd(body.positions_bcs_mm - body.positions_bcs_mm.mean(0), compute_uv=False)
    assert sv[2] / sv[0] < 0.05  # the planar-ish case
    for xyz in ([20000, 15000, 1500], [12000, 20000, 800], [30000, 10000, 2000]):
        pose = Pose.from_euler_deg(xyz, rng.uniform(-20, 20, 3) + [0, 0, 90])
        for method in METHODS:
            sol = solve_pose(_cons(net, body, pose), method=method)
            assert sol.status == "ok", sol.message
            assert_pose_close(sol.pose, pose, msg=method)


def test_point_alignment_fallback_initial_value(rng):
    from dockpose.wmps.solve import initial_pose_from_points

    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    init = initial_pose_from_points(_cons(net, body, pose))
    assert_pose_close(init, pose, atol_mm=1e-6, atol_deg=1e-7)
    s = np.linspace(-1, 1, 4)[:, None] * [[500.0, 100.0, 0.0]]
    line = Body([f"R{i}" for i in range(4)], s)
    assert initial_pose_from_points(_cons(net, line, pose)) is None


def test_not_converged_is_a_status(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    sol = solve_pose(_cons(net, body, pose, rng, SIG), max_iter=0)
    assert sol.status == "not_converged" and sol.pose is None


def test_a_bad_prior_is_recovered_from_the_linear_value(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    cons = _cons(net, body, pose, rng, SIG)
    bad = Pose(Rotation.from_rotvec([0.0, 0.0, 3.0]).as_matrix() @ pose.R, pose.t_mm + 3000.0)
    sol = solve_pose(cons, prior=bad)
    assert sol.status == "ok"
    assert_pose_close(sol.pose, pose, atol_mm=0.2, atol_deg=0.02)
    assert np.sqrt(sol.variance_factor) < 2.0


def test_end_to_end_on_simulated_events_reaches_the_crb():
    """The simulator's events (paper noise model) through angles, epochs and solver."""
    from dockpose.configs import config_path
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.wmps.noise import NoiseModel
    from dockpose.wmps.simulate import simulate_events
    from dockpose.wmps.trajectory import StaticTrajectory

    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_body.yaml"))
    pose = Pose.from_xyz_euler_deg([3500.0, 4200.0, 600.0, 1.0, -2.0, 35.0])
    sim = simulate_events(
        net, body, StaticTrajectory(pose), 0.0, 20.0, NoiseModel.paper(), np.random.default_rng(5)
    )
    hits = hits_from_events(sim.events, net)
    nodes = np.arange(0.1, 20.0, 0.05)
    series = measure_poses(hits, net, body, nodes, NONE)
    assert series.ok.all()
    err = series.xyz_euler_deg() - pose.xyz_euler_deg()
    err[:, 3:] = _wrap_deg(err[:, 3:])
    crb = pose_crb(net, body, pose, SIG)
    rmse = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rmse <= 1.1 * np.sqrt(np.diag(crb))), rmse / np.sqrt(np.diag(crb))
    ratio = _sd_user(series).mean(axis=0) / rmse
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
