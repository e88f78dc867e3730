"""Motion models of the body: static, pose series, curvilinear AGV path, docking approach."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dockpose.geometry.series import PoseSeries
from dockpose.geometry.transforms import Pose
from dockpose.wmps.trajectory import (
    PAPER_DOCKING_LEGS,
    ApproachTrajectory,
    CurvilinearTrajectory,
    SeriesTrajectory,
    StaticTrajectory,
)


def assert_rotations(R):
    np.testing.assert_allclose(
        np.einsum("kji,kjl->kil", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_static(rng):
    pose = Pose.from_euler_deg([1.0, 2.0, 3.0], [10.0, -20.0, 30.0])
    traj = StaticTrajectory(pose)
    R, t = traj.pose_at(rng.uniform(-5, 5, 7))
    np.testing.assert_allclose(R, np.tile(pose.R, (7, 1, 1)))
    np.testing.assert_allclose(t, np.tile(pose.t_mm, (7, 1)))
    v, w = traj.velocity_at([0.0, 1.0])
    assert not v.any() and not w.any()


@pytest.mark.parametrize("n", [1, 2, 7])
def test_series_matches_pose_series_interpolate(rng, n):
    times = np.sort(rng.uniform(0, 10, n)) if n > 1 else np.array([1.0])
    R = Rotation.from_rotvec(rng.normal(scale=0.5, size=(n, 3))).as_matrix()
    series = PoseSeries(times, rng.uniform(-1000, 1000, (n, 3)), R)
    traj = SeriesTrajectory(series)
    q = np.linspace(times[0], times[-1] + (n == 1), 50)
    R_got, t_got = traj.pose_at(q)
    ref = series.interpolate(q)
    np.testing.assert_allclose(t_got, ref.t_mm, atol=1e-9)
    np.testing.assert_allclose(R_got, ref.R, atol=1e-12)
    # exact at the knots
    R_k, t_k = traj.pose_at(times)
    np.testing.assert_allclose(t_k, series.t_mm, atol=1e-9)
    np.testing.assert_allclose(R_k, series.R, atol=1e-12)
    if n > 1:
        assert traj.time_range_s == (times[0], times[-1])
        with pytest.raises(ValueError):
            traj.check_covers(times[0] - 1.0, times[-1])


def test_curvilinear_constant_speed_along_tangent():
    traj = CurvilinearTrajectory(
        [[1000, 1000], [7000, 1500], [6500, 7000], [1500, 6000]], speed_mm_s=200.0, z_mm=900.0
    )
    t = np.linspace(0.0, traj.length_mm / 200.0, 400)
    R, pos = traj.pose_at(t)
    assert_rotations(R)
    np.testing.assert_allclose(pos[:, 2], 900.0)
    v, w = traj.velocity_at(t)
    speed = np.linalg.norm(v, axis=1)
    np.testing.assert_allclose(speed, 200.0, rtol=2e-3)
    # body x axis along the direction of travel, z up
    np.testing.assert_allclose(
        np.einsum("ki,ki->k", R[:, :, 0], v / speed[:, None]), 1.0, atol=1e-4
    )
    np.testing.assert_allclose(R[:, :, 2], np.tile([0, 0, 1.0], (len(t), 1)), atol=1e-12)
    assert np.abs(w[:, 2]).max() > 0.01  # it turns
    # a closed loop comes back to where it started
    R0, p0 = traj.pose_at([0.0])
    R1, p1 = traj.pose_at([traj.length_mm / 200.0])
    np.testing.assert_allclose(p1, p0, atol=1e-6)
    np.testing.assert_allclose(R1, R0, atol=1e-9)


def test_curvilinear_open_stops_at_end():
    traj = CurvilinearTrajectory([[0, 0], [1000, 500], [2000, 0]], speed_mm_s=100.0, closed=False)
    end = traj.length_mm / 100.0
    _, p = traj.pose_at([end, end + 5.0])
    np.testing.assert_allclose(p[0], p[1])
    np.testing.assert_allclose(p[0, :2], [2000, 0], atol=1e-6)


def test_paper_docking_approach_profile():
    traj = ApproachTrajectory([38000.0, 15000.0, 1500.0], [-1.0, 0.0, 0.0])
    assert traj.length_mm == pytest.approx(sum(L for L, _ in PAPER_DOCKING_LEGS))
    assert 520.0 < traj.t_end_s < 560.0  # the paper's ~550 s approach
    t = np.linspace(0.0, traj.t_end_s + 10.0, 20001)
    s, v = traj.distance_at(t)
    assert np.all(np.diff(s) >= -1e-9)
    # speed: 200 mm/s at the start, 100 after 15 m, 30 after 30 m, rest at the end
    for dist, speed in [(1000.0, 200.0), (20000.0, 100.0), (35000.0, 30.0)]:
        assert v[np.searchsorted(s, dist)] == pytest.approx(speed)
    assert v[-1] == 0.0 and s[-1] == pytest.approx(traj.length_mm)
    assert np.abs(np.diff(v)).max() <= 50.0 * (t[1] - t[0]) + 1e-9  # ramps, no jumps
    R, pos = traj.pose_at(t[:5])
    np.testing.assert_allclose(pos[0], [38000.0, 15000.0, 1500.0])
    np.testing.assert_allclose(R[0][:, 0], [-1.0, 0.0, 0.0], atol=1e-12)  # x along travel
    # analytic speed agrees with the numerical derivative of the pose
    vel, _ = traj.velocity_at(t[100:110])
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), v[100:110], rtol=1e-6)


def test_approach_too_short_leg_is_rejected():
    with pytest.raises(ValueError, match="too short"):
        ApproachTrajectory(
            [0, 0, 0], [1, 0, 0], legs=[(1000.0, 200.0), (1.0, 10.0)], accel_mm_s2=1.0
        )


def test_approach_wobble_and_sway():
    amp = np.deg2rad([1.0, 2.0, 3.0])
    traj = ApproachTrajectory(
        [0, 0, 0],
        [1, 1, 0],
        legs=[(5000.0, 500.0)],
        wobble_amp_rad=amp,
        wobble_period_s=[1.0, 1.5, 2.0],
        sway_mm=50.0,
        sway_period_s=1.2,
    )
    t = np.linspace(0, 6, 3001)
    R, pos = traj.pose_at(t)
    assert_rotations(R)
    rxryrz = Rotation.from_matrix(R).as_euler("ZYX")[:, ::-1]
    rxryrz[:, 2] -= np.pi / 4
    np.testing.assert_allclose(np.abs(rxryrz).max(0), amp, rtol=1e-3)
    lateral = pos @ np.array([-1.0, 1.0, 0.0]) / np.sqrt(2)
    assert np.abs(lateral).max() == pytest.approx(50.0, rel=1e-3)


@settings(max_examples=25, deadline=None)
@given(
    t=st.lists(st.floats(0.0, 30.0), min_size=1, max_size=20),
    x=st.tuples(*[st.floats(-2000, 2000)] * 3),
)
def test_positions_gcs_is_the_pose_applied(t, x):
    traj = ApproachTrajectory(
        [100.0, 200.0, 300.0],
        [0.3, -1.0, 0.1],
        legs=[(4000.0, 300.0)],
        wobble_amp_rad=[0.01, 0.02, 0.03],
        sway_mm=20.0,
    )
    R, tr = traj.pose_at(t)
    got = traj.positions_gcs(t, np.array(x))
    want = np.einsum("kij,j->ki", R, np.array(x)) + tr
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_circular_speed_yaw_rate_and_heading_along_velocity():
    from dockpose.wmps.trajectory import CircularTrajectory

    traj = CircularTrajectory((4000.0, 4000.0), 2500.0, 3000.0, z_mm=100.0)
    t = np.linspace(0.0, 3.0, 31)
    R, p = traj.pose_at(t)
    assert_rotations(R)
    np.testing.assert_allclose(np.linalg.norm(p[:, :2] - 4000.0, axis=1), 2500.0, rtol=1e-12)
    v, w = traj.velocity_at(t)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 3000.0, rtol=1e-6)
    np.testing.assert_allclose(np.rad2deg(w[:, 2]), 68.7549, rtol=1e-5)  # 3 m/s on 2.5 m
    # body x axis along the velocity
    np.testing.assert_allclose(R[:, :, 0], v / np.linalg.norm(v, axis=1)[:, None], atol=1e-6)


def test_manoeuvre_speed_swing_accel_and_turn():
    from dockpose.wmps.trajectory import ManoeuvreTrajectory

    traj = ManoeuvreTrajectory(speed_mm_s=3000.0, accel_mm_s2=2000.0, turn_rad=np.pi / 2)
    t = np.linspace(0.01, 2.59, 400)
    R, _ = traj.pose_at(t)
    assert_rotations(R)
    v, w = traj.velocity_at(t, step_s=1e-3)
    speed = np.linalg.norm(v, axis=1)
    np.testing.assert_allclose(speed, traj.speed_at(t), rtol=1e-4)
    acc = np.gradient(speed, t)
    assert 1900.0 < np.max(np.abs(acc)) < 2050.0
    np.testing.assert_allclose(R[:, :, 0], v / speed[:, None], atol=1e-4)
    heading = traj.heading_at([0.0, 2.6])
    np.testing.assert_allclose(heading[1] - heading[0], np.pi / 2, atol=1e-12)
    assert np.rad2deg(np.max(w[:, 2])) == pytest.approx(90.0, rel=0.02)  # peak: 2 x 45 deg/s
