"""Continuous-time pose + twist estimation and the four sync modes on moving bodies."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dockpose.configs import config_path
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network
from dockpose.status import Status
from dockpose.wmps.body import Body
from dockpose.wmps.motion import fit_node, init_from_point_fixes
from dockpose.wmps.pipeline import MeasureSettings, measure_poses
from dockpose.wmps.sync import node_times
from tests.conftest import assert_pose_close
from tests.test_wmps_sync import _network, make_hits

XB = np.array(
    [
        [600.0, 0.0, 1300.0],
        [300.0, 520.0, 1700.0],
        [-300.0, 520.0, 1400.0],
        [-600.0, 0.0, 1750.0],
        [-300.0, -520.0, 1350.0],
        [300.0, -520.0, 1650.0],
    ]
)
BODY = Body([f"R{i + 1}" for i in range(6)], XB)


@pytest.fixture(scope="module")
def field_8x8():
    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    return net, body


def constant_twist(R0, p0, omega, v):
    """R(t) = Exp(omega t) R0, p(t) = p0 + v t: the motion model with constant twist."""

    def pose_at(t):
        t = np.atleast_1d(np.asarray(t, float))
        R = Rotation.from_rotvec(t[:, None] * omega).as_matrix() @ R0
        return R, p0 + t[:, None] * v

    return pose_at


def constant_accel(R0, p0, omega, v, alpha, a):
    def pose_at(t):
        t = np.atleast_1d(np.asarray(t, float))
        u = t[:, None] * omega + 0.5 * t[:, None] ** 2 * alpha
        R = Rotation.from_rotvec(u).as_matrix() @ R0
        return R, p0 + t[:, None] * v + 0.5 * t[:, None] ** 2 * a

    return pose_at


R0 = Rotation.from_euler("ZYX", [0.7, 0.004, -0.003]).as_matrix()
P0 = np.array([3500.0, 4200.0, 5.0])
OMEGA = np.array([0.001, -0.002, 0.05])
V = np.array([180.0, -90.0, 1.0])


@pytest.fixture(scope="module")
def moving_hits():
    net = _network()
    pose_at = constant_twist(R0, P0, OMEGA, V)
    return net, pose_at, make_hits(net, XB, pose_at, 0.0, 1.2)


@pytest.mark.parametrize("causal", [False, True])
def test_motion_exact_on_noise_free_constant_twist(moving_hits, causal):
    net, pose_at, hits = moving_hits
    nodes = node_times(0.3, 0.9, 20.0)
    s = MeasureSettings(mode="motion", causal=causal, latency_s=0.0, window_s=0.2)
    est = measure_poses(hits, net, BODY, nodes, s)
    assert all(st == Status.OK for st in est.status)
    R, p = pose_at(nodes)
    for k in range(len(nodes)):
        assert_pose_close(est.pose(k), Pose(R[k], p[k]), atol_mm=1e-6, atol_deg=1e-7)
    np.testing.assert_allclose(est.v_mm_s, np.tile(V, (len(nodes), 1)), atol=1e-4)
    assert np.all(est.n_rejected == 0)
    np.testing.assert_allclose(est.omega_rad_s, np.tile(OMEGA, (len(nodes), 1)), atol=1e-7)
    if causal:
        assert est.max_lookahead_s <= 1e-12
    assert np.all(est.residual_rms_mm < 1e-6)


def test_accel_model_exact_on_constant_acceleration():
    net = _network()
    pose_at = constant_accel(R0, P0, OMEGA, V, np.array([0.0, 0.0, 0.2]), np.array([300, 0, 0]))
    hits = make_hits(net, XB, pose_at, 0.0, 0.8)
    nodes = node_times(0.3, 0.5, 20.0)
    est = measure_poses(hits, net, BODY, nodes, MeasureSettings(model="accel", window_s=0.3))
    R, p = pose_at(nodes)
    for k in range(len(nodes)):
        assert_pose_close(est.pose(k), Pose(R[k], p[k]), atol_mm=1e-6, atol_deg=1e-7)


def test_static_modes_exact_on_static_body():
    net = _network()
    pose_at = constant_twist(R0, P0, np.zeros(3), np.zeros(3))
    hits = make_hits(net, XB, pose_at, 0.0, 0.6)
    nodes = node_times(0.2, 0.4, 20.0)
    for mode in ("none", "lagrange1", "lagrange2", "motion"):
        est = measure_poses(hits, net, BODY, nodes, MeasureSettings(mode=mode))
        for k in range(len(nodes)):
            assert_pose_close(est.pose(k), Pose(R0, P0), atol_mm=1e-6, atol_deg=1e-7, msg=mode)


def test_modes_ranked_on_moving_body(moving_hits):
    # no sync shows the dynamic error; Lagrange removes most of it; motion all of it
    net, pose_at, hits = moving_hits
    nodes = node_times(0.3, 0.9, 20.0)
    R, p = pose_at(nodes)
    err = {}
    for mode in ("none", "lagrange1", "lagrange2", "motion"):
        est = measure_poses(hits, net, BODY, nodes, MeasureSettings(mode=mode))
        if mode == "none":
            # the dynamic error is far beyond the angle noise: refused by the gate ...
            assert not est.ok.any() and set(est.status) == {Status.INCONSISTENT}
            assert np.all(np.isnan(est.t_mm))
            # ... and partly measured when the run's variance factor scales the noise model
            est = measure_poses(
                hits, net, BODY, nodes, MeasureSettings(mode=mode, noise_scale="run")
            )
            assert est.ok.any() and est.variance_factor_run > 10.0
        err[mode] = np.sqrt(np.nanmean(np.sum((est.t_mm - p) ** 2, axis=1)))
    assert err["none"] > 1.0  # mm: scans up to a revolution apart at 0.2 m/s
    assert err["lagrange1"] < 0.05 * err["none"]
    assert err["motion"] < 1e-6


def test_too_few_constraints_reported():
    fit = fit_node(XB[:2], np.tile([0, 0, 1, -1.0], (2, 1)), np.zeros(2), Pose.identity())
    assert fit.status == Status.TOO_FEW_CONSTRAINTS and fit.pose is None


def test_unsolvable_node_has_status_not_stale_pose(moving_hits):
    net, pose_at, hits = moving_hits
    nodes = np.array([0.5, 5.0])  # the second node is long after the data end
    est = measure_poses(hits, net, BODY, nodes, MeasureSettings(mode="motion"))
    assert est.status[0] == Status.OK and est.status[1] != Status.OK
    assert np.all(np.isnan(est.t_mm[1]))


def test_init_from_point_fixes_exact(moving_hits):
    net, pose_at, hits = moving_hits
    static = constant_twist(R0, P0, np.zeros(3), np.zeros(3))
    h = make_hits(net, XB, static, 0.0, 0.1)
    from dockpose.wmps.sync import planes_gcs_from_angles

    planes = planes_gcs_from_angles(net, h.transmitter_index, h.plane_index, h.theta_rad)
    pose = init_from_point_fixes(XB, planes, h.receiver_index)
    assert_pose_close(pose, Pose(R0, P0), atol_mm=1e-6, atol_deg=1e-6)


def test_hit_with_gap_period_is_rejected_and_counted(moving_hits):
    # a hit whose "revolution" spans a coverage gap (spec rule s1 - s0 = 22 s) has a
    # meaningless angle: it is not used, and the count is reported
    from dataclasses import replace

    net, pose_at, hits = moving_hits
    period = hits.period_s.copy()
    theta = hits.theta_rad.copy()
    i = len(hits) // 2
    period[i] = 22.0
    theta[i] = 0.001
    bad = replace(hits, period_s=period, theta_rad=theta)
    nodes = node_times(0.3, 0.9, 20.0)
    est = measure_poses(bad, net, BODY, nodes, MeasureSettings())
    assert est.hit_filter.removed["period"] == 1
    R, p = pose_at(nodes)
    for k in range(len(nodes)):
        assert_pose_close(est.pose(k), Pose(R[k], p[k]), atol_mm=1e-6, atol_deg=1e-7)


@pytest.mark.parametrize("speed_mm_s, radius_mm", [(3000.0, 2500.0), (1500.0, 1200.0)])
def test_screw_model_is_exact_on_a_circle(field_8x8, speed_mm_s, radius_mm):
    # a vehicle on a circle is a constant body twist: the screw model fits a full
    # 0.5 s window exactly, the polynomial one leaves a cubic error of millimetres
    from dockpose.wmps.angles import hits_from_events
    from dockpose.wmps.noise import NoiseModel
    from dockpose.wmps.simulate import simulate_events
    from dockpose.wmps.trajectory import CircularTrajectory

    net, body = field_8x8
    traj = CircularTrajectory((4000.0, 4000.0), radius_mm, speed_mm_s, phase0_rad=0.7)
    rng = np.random.default_rng(3)
    sim = simulate_events(net, body, traj, 0.0, 1.4, NoiseModel.none(), rng)
    hits = hits_from_events(sim.events, net)
    nodes = node_times(0.5, 0.9, 20.0)
    R, p = traj.pose_at(nodes)
    est = measure_poses(hits, net, body, nodes, MeasureSettings(mode="motion", model="screw"))
    assert est.ok.all(), est.status_counts()
    assert np.abs(est.t_mm - p).max() < 1e-4
    acc = measure_poses(hits, net, body, nodes, MeasureSettings(mode="motion", model="accel"))
    # the cubic error fails the gate on the full window: accel passes only on shorter ones
    assert np.all(acc.n_used < 0.5 * est.n_used), (acc.n_used, est.n_used)
    # auto: the gate picks the screw model at the full window
    auto = measure_poses(hits, net, body, nodes, MeasureSettings(mode="motion"))
    assert auto.ok.all() and np.all(auto.n_used == est.n_used)
    assert np.abs(auto.t_mm - p).max() < 1e-4


def test_auto_keeps_the_polynomial_model_where_it_is_exact(moving_hits):
    # constant spatial twist (velocity fixed in the GCS while turning): accel is exact,
    # screw is not; auto keeps accel
    net, pose_at, hits = moving_hits
    nodes = node_times(0.3, 0.9, 20.0)
    R, p = pose_at(nodes)
    auto = measure_poses(hits, net, BODY, nodes, MeasureSettings(mode="motion"))
    assert auto.ok.all()
    assert np.abs(auto.t_mm - p).max() < 1e-6
