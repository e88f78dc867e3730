"""The cubic (``jerk``) motion model and the nested-window test of the ``motion`` mode."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dockpose.configs import config_path
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps.kernels import node_fit_kernel, node_fit_poly_kernel
from dockpose.wmps.motion import fit_node
from dockpose.wmps.pipeline import MeasureSettings, PoseMeasurer, measure_poses
from dockpose.wmps.sync import node_times
from tests.conftest import assert_pose_close
from tests.test_wmps_motion import BODY, P0, R0, XB, constant_accel
from tests.test_wmps_sync import _network, make_hits

OMEGA = np.array([0.001, -0.002, 0.4])
V = np.array([1800.0, -900.0, 1.0])
ALPHA = np.array([0.0, 0.0, 1.5])
A = np.array([1500.0, 800.0, 0.0])
ZETA = np.array([0.0, 0.0, 8.0])  # rad/s^3
J = np.array([9000.0, -6000.0, 0.0])  # mm/s^3


def constant_jerk(t):
    t = np.atleast_1d(np.asarray(t, float))[:, None]
    u = t * OMEGA + t**2 / 2 * ALPHA + t**3 / 6 * ZETA
    R = Rotation.from_rotvec(u).as_matrix() @ R0
    return R, P0 + t * V + t**2 / 2 * A + t**3 / 6 * J


@pytest.fixture(scope="module")
def jerk_hits():
    net = _network()
    return net, make_hits(net, XB, constant_jerk, -0.4, 0.4)


def test_poly_kernel_equals_the_node_fit_kernel_up_to_accel(rng):
    # the jerk kernel's lower orders are the accel kernel's model (no screw)
    net = _network()
    pose_at = constant_accel(R0, P0, OMEGA, V, ALPHA, A)
    hits = make_hits(net, XB, pose_at, -0.25, 0.25)
    cons_rows = len(hits)
    assert cons_rows > 100
    from dockpose.wmps.pipeline import build_constraints

    cons = build_constraints(hits, net, np.array([0.0]), MeasureSettings(window_s=0.4))
    x_b = np.ascontiguousarray(XB[cons.receiver_index])
    n_g = np.ascontiguousarray(cons.plane_gcs[:, :3])
    d_g = np.ascontiguousarray(cons.plane_gcs[:, 3])
    dt = np.ascontiguousarray(cons.dt_s)
    R_init = Rotation.from_rotvec(rng.normal(0, 2e-3, 3)).as_matrix() @ pose_at(0.0)[0][0]
    p_init = pose_at(0.0)[1][0] + rng.normal(0, 2.0, 3)
    for npar in (6, 12, 18):
        a = node_fit_kernel(
            x_b, n_g, d_g, dt, R_init, p_init, np.zeros(18), npar, 30, np.empty((6, 6)), False
        )
        b = node_fit_poly_kernel(
            x_b, n_g, d_g, dt, R_init, p_init, np.zeros(24), npar, 30, np.empty((6, 6))
        )
        np.testing.assert_allclose(a[0], b[0], atol=1e-12)
        np.testing.assert_allclose(a[1], b[1], atol=1e-9)
        np.testing.assert_allclose(a[2], b[2][:18], rtol=1e-9, atol=1e-7)
        assert a[6] == b[6]


def test_jerk_model_is_exact_on_constant_jerk(jerk_hits):
    net, hits = jerk_hits
    nodes = node_times(-0.1, 0.1, 20.0)
    R, p = constant_jerk(nodes)
    est = measure_poses(hits, net, BODY, nodes, MeasureSettings(model="jerk", window_s=0.5))
    assert est.ok.all(), est.status_counts()
    for k in range(len(nodes)):
        assert_pose_close(est.pose(k), Pose(R[k], p[k]), atol_mm=1e-6, atol_deg=1e-6)
    # the accel model leaves the cubic terms: refused on the full window, so it passes
    # only on shorter ones (fewer rows)
    acc = measure_poses(hits, net, BODY, nodes, MeasureSettings(model="accel", window_s=0.5))
    assert np.all(acc.n_used[acc.ok] < 0.7 * est.n_used[acc.ok])


def test_fit_node_returns_the_jerk_terms(jerk_hits):
    net, hits = jerk_hits
    from dockpose.wmps.pipeline import build_constraints

    cons = build_constraints(hits, net, np.array([0.0]), MeasureSettings(window_s=0.5))
    R, p = constant_jerk(0.0)
    init = Pose(Rotation.from_rotvec([0, 0, 1e-3]).as_matrix() @ R[0], p[0] + 1.0)
    fit = fit_node(XB[cons.receiver_index], cons.plane_gcs, cons.dt_s, init, "jerk")
    assert fit.status == "ok"
    np.testing.assert_allclose(fit.zeta_rad_s3, ZETA, atol=1e-4)
    np.testing.assert_allclose(fit.j_mm_s3, J, atol=1e-2)
    np.testing.assert_allclose(fit.a_mm_s2, A, atol=1e-3)


@pytest.fixture(scope="module")
def turn():
    """The faults benchmark's accelerating turn (3 m/s +-2 m/s^2, 90 deg), 1 s of nodes."""
    from dockpose.wmps.angles import hits_from_events
    from dockpose.wmps.noise import NoiseModel
    from dockpose.wmps.simulate import simulate_events
    from dockpose.wmps.trajectory import ManoeuvreTrajectory, StaticTrajectory

    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    traj = ManoeuvreTrajectory(duration_s=10.0, turn_start_s=0.3, turn_duration_s=2.0)
    nodes = node_times(0.5, 1.5, 20.0)
    out = {}
    for name, tr in (
        ("turn", traj),
        ("parked", StaticTrajectory(Pose(*[a[0] for a in traj.pose_at([1.0])]))),
    ):
        sim = simulate_events(net, body, tr, 0.0, 2.0, NoiseModel.paper(), np.random.default_rng(5))
        out[name] = (hits_from_events(sim.events, net), sim.truth)
    return net, body, nodes, out


def _scores(est, truth):
    from dockpose.evaluate import pose_errors

    err = pose_errors(est.times_s, est.xyz_euler_deg(), est.ok, truth)
    e = np.concatenate([err.d_xyz_mm, err.d_rxryrz_deg], axis=1)
    sd = est.std_xyz_mm_euler_rad()[err.index].copy()
    sd[:, 3:] = np.rad2deg(sd[:, 3:])
    rmse = float(np.sqrt(np.mean(np.sum(err.d_xyz_mm**2, axis=1))))
    return rmse, np.abs(e / sd)


def test_auto_on_the_accelerating_turn_within_2x_static_and_honest(turn):
    net, body, nodes, data = turn
    res = {}
    for name, (hits, truth) in data.items():
        est = measure_poses(hits, net, body, nodes, MeasureSettings())
        assert est.ok.all(), (name, est.status_counts())
        res[name] = _scores(est, truth)
    (turn_rmse, z), (parked_rmse, _) = res["turn"], res["parked"]
    assert turn_rmse < 2.0 * parked_rmse, (turn_rmse, parked_rmse)
    assert z.max() < 4.0
    # the sds are about right on every axis (RMS z between 0.5 and 1.5 over 21 nodes)
    rz = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rz > 0.5) & (rz < 1.5)), rz


def test_nested_check_refuses_a_biased_longer_window(turn, monkeypatch):
    # without the nested-window test the window grows to where the gate passes but the
    # fourth-order error biases the pose: the test keeps the honest shorter window
    import dockpose.wmps.pipeline as pl

    net, body, nodes, data = turn
    hits, truth = data["turn"]
    with_check = PoseMeasurer(net, body, MeasureSettings()).measure(hits, nodes)
    monkeypatch.setattr(pl, "_nested_differ", lambda long, short: False)
    without = PoseMeasurer(net, body, MeasureSettings()).measure(hits, nodes)
    z_with, z_without = _scores(with_check, truth)[1], _scores(without, truth)[1]
    assert z_without.max() > 4.5 > 3.5 > z_with.max(), (z_without.max(), z_with.max())
    assert with_check.n_used.mean() < without.n_used.mean()
