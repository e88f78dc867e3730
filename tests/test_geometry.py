"""Geometry core: the paper's Euler convention, transforms, planes."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.geometry import (
    Pose,
    R_from_euler_zyx,
    R_from_quat_wxyz,
    R_nearest_from_matrix,
    euler_zyx_from_R,
    plane_in_b_from_plane_in_a,
    plane_rotated_about_z,
    quat_wxyz_from_R,
)
from tests.conftest import assert_pose_close

angle = st.floats(-3.0, 3.0)
small = st.floats(-1.5, 1.5)


def paper_matrix(theta, gamma, psi):
    """The matrix printed in paper 000, section 3.1, transcribed term by term.

    theta: rotation about x, gamma: about y, psi: about z.
    """
    c, s = np.cos, np.sin
    return np.array(
        [
            [
                c(gamma) * c(psi),
                c(psi) * s(theta) * s(gamma) - c(theta) * s(psi),
                s(theta) * s(psi) + c(theta) * c(psi) * s(gamma),
            ],
            [
                c(gamma) * s(psi),
                c(theta) * c(psi) + s(theta) * s(gamma) * s(psi),
                c(theta) * s(gamma) * s(psi) - c(psi) * s(theta),
            ],
            [-s(gamma), c(gamma) * s(theta), c(theta) * c(gamma)],
        ]
    )


@settings(max_examples=200, deadline=None)
@given(angle, small, angle)
def test_euler_matches_paper_matrix(rx, ry, rz):
    np.testing.assert_allclose(R_from_euler_zyx(rx, ry, rz), paper_matrix(rx, ry, rz), atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(angle, small, angle)
def test_euler_round_trip(rx, ry, rz):
    R = R_from_euler_zyx(rx, ry, rz)
    np.testing.assert_allclose(R_from_euler_zyx(*euler_zyx_from_R(R)), R, atol=1e-12)


def test_euler_vectorised():
    rx, ry, rz = np.array([0.1, -0.2]), np.array([0.3, 0.0]), np.array([-1.0, 2.0])
    R = R_from_euler_zyx(rx, ry, rz)
    assert R.shape == (2, 3, 3)
    np.testing.assert_allclose(euler_zyx_from_R(R), np.stack([rx, ry, rz], axis=1), atol=1e-13)


def test_quaternion_is_scalar_first():
    R = R_from_euler_zyx(0.0, 0.0, np.pi / 2)
    q = quat_wxyz_from_R(R)
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    np.testing.assert_allclose(R_from_quat_wxyz(q), R, atol=1e-15)


def test_nearest_rotation(rng):
    R = R_from_euler_zyx(0.3, -0.2, 1.1)
    M = R + 1e-3 * rng.normal(size=(3, 3))
    Rn = R_nearest_from_matrix(M)
    np.testing.assert_allclose(Rn.T @ Rn, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(Rn), 1.0)
    assert np.abs(Rn - R).max() < 5e-3
    # a reflection is mapped to a proper rotation
    assert np.isclose(np.linalg.det(R_nearest_from_matrix(-np.eye(3))), 1.0)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3), angle, small, angle)
def test_pose_inverse_and_compose(t, rx, ry, rz):
    a2b = Pose(R_from_euler_zyx(rx, ry, rz), t)
    assert_pose_close(a2b @ a2b.inverse(), Pose.identity(), atol_mm=1e-8, atol_deg=1e-9)
    x = np.array([[1.0, 2.0, 3.0], [-400.0, 10.0, 7.0]])
    np.testing.assert_allclose(a2b.inverse().apply(a2b.apply(x)), x, atol=1e-7)


def test_pose_euler_deg_columns():
    row = [1.0, -2.0, 3.0, 10.0, -20.0, 30.0]
    np.testing.assert_allclose(Pose.from_xyz_euler_deg(row).xyz_euler_deg(), row, atol=1e-12)


def test_plane_rotation_matches_eq_2_2():
    p = np.array([0.0, -0.866025, 0.5, 0.0])
    th = 0.7
    M = np.array(
        [
            [np.cos(th), -np.sin(th), 0, 0],
            [np.sin(th), np.cos(th), 0, 0],
            [0, 0, 1, 0],
            [0, 0, 0, 1],
        ]
    )
    np.testing.assert_allclose(plane_rotated_about_z(p, th), M @ p, atol=1e-15)


def test_plane_frame_change_keeps_points_on_plane(rng):
    plane_a = np.array([0.2, -0.5, 0.3, 12.0])
    plane_a[:3] /= np.linalg.norm(plane_a[:3])
    a2b = Pose(R_from_euler_zyx(0.4, 0.1, -0.9), [100.0, -50.0, 3000.0])
    # a point on plane A
    u = rng.normal(size=3)
    u -= plane_a[:3] * (plane_a[:3] @ u)
    x_a = u - plane_a[:3] * plane_a[3]
    assert abs(plane_a[:3] @ x_a + plane_a[3]) < 1e-12
    plane_b = plane_in_b_from_plane_in_a(plane_a, a2b.R, a2b.t_mm)
    x_b = a2b.apply(x_a)
    assert abs(plane_b[:3] @ x_b + plane_b[3]) < 1e-9
    assert np.isclose(np.linalg.norm(plane_b[:3]), 1.0)


def test_pose_series_interpolation_exact_at_knots_and_smooth():
    from dockpose.geometry.series import PoseSeries

    times = np.linspace(0.0, 10.0, 11)
    rows = np.stack(
        [100 * times, 50 * np.sin(times), 0 * times, 2 * times, -times, 10 * np.sin(times / 3)],
        axis=1,
    )
    s = PoseSeries.from_xyz_euler_deg(times, rows)
    np.testing.assert_allclose(s.interpolate(times).xyz_euler_deg(), rows, atol=1e-9)
    mid = s.interpolate([0.5, 5.5])
    np.testing.assert_allclose(mid.t_mm[:, 0], [50.0, 550.0], atol=1e-9)  # linear x
    assert np.all(np.abs(mid.xyz_euler_deg()[:, 3] - [1.0, 11.0]) < 0.05)
    import pytest

    with pytest.raises(ValueError, match="outside"):
        s.interpolate([11.0])
