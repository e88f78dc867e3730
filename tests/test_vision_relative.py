"""Relative pose P2A = inv(A2C) @ P2C (paper 001 eq. 21) and its covariance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.geometry import Pose, R_from_euler_zyx, R_from_rotvec, rotvec_from_R
from dockpose.vision.pnp import solve_pnp
from dockpose.vision.relative import (
    cov_user_from_cov_left,
    relative_from_pnp,
    relative_pose,
    relative_pose_jacobians,
)
from tests.conftest import assert_pose_close

F_PX = 1454.545


def _pose(rx, ry, rz, t):
    return Pose(R_from_euler_zyx(rx, ry, rz), t)


def _random_cov(rng, rot_std=1e-3, t_std=0.2):
    s = np.r_[[rot_std] * 3, [t_std] * 3]
    L = s[:, None] * rng.normal(size=(6, 6)) / np.sqrt(6)
    return L @ L.T


def _perturb(pose, xi):
    return Pose(R_from_rotvec(xi[:3]) @ pose.R, pose.t_mm + xi[3:])


@settings(max_examples=50, deadline=None)
@given(
    a=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    p=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
)
def test_composition_is_exact(a, p):
    A2C = _pose(*a[:3], np.array(a[3:]) * 100 + [0, 0, 400])
    P2C = _pose(*p[:3], np.array(p[3:]) * 100 + [0, 0, 500])
    rel = relative_pose(A2C, P2C)
    assert rel.ok and rel.cov_6x6 is None
    # A2C @ P2A must give back P2C
    assert_pose_close(A2C @ rel.pose_P2A, P2C, atol_mm=1e-9, atol_deg=1e-9)
    pts = np.array([[10.0, 20.0, 30.0], [-50.0, 5.0, 1.0]])
    assert np.allclose(A2C.apply(rel.pose_P2A.apply(pts)), P2C.apply(pts), atol=1e-9)


def test_paper_table3_pose_round_trip():
    """A known P2A (paper Table 3, group 1 corner) survives the camera-frame round trip."""
    P2A = Pose.from_xyz_euler_deg([25.0, -25.0, 110.0, 5.0, -5.0, 5.0])
    A2C = Pose.from_xyz_euler_deg([3.0, -2.0, 400.0, 1.0, 0.5, -30.0])
    rel = relative_pose(A2C, A2C @ P2A)
    assert np.allclose(rel.pose_P2A.xyz_euler_deg(), P2A.xyz_euler_deg(), atol=1e-9)


def test_jacobians_match_finite_differences():
    A2C = _pose(0.1, -0.05, 0.3, [10.0, -20.0, 450.0])
    P2C = _pose(0.12, -0.02, 0.25, [15.0, -10.0, 560.0])
    J_A, J_P = relative_pose_jacobians(A2C, P2C)
    base = A2C.inverse() @ P2C
    h = 1e-6

    def xi(p):
        return np.r_[rotvec_from_R(p.R @ base.R.T), p.t_mm - base.t_mm]

    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        num_A = xi(_perturb(A2C, e).inverse() @ P2C) / h
        num_P = xi(A2C.inverse() @ _perturb(P2C, e)) / h
        assert np.allclose(num_A, J_A[:, k], atol=1e-4), k
        assert np.allclose(num_P, J_P[:, k], atol=1e-4), k


def test_covariance_consistent_with_monte_carlo(rng):
    A2C = _pose(0.02, -0.04, 0.3, [10.0, -20.0, 420.0])
    P2C = _pose(0.05, -0.02, 0.25, [15.0, -10.0, 530.0])
    Ca, Cp = _random_cov(rng), _random_cov(rng)
    rel = relative_pose(A2C, P2C, Ca, Cp)
    n = 6000
    xa = rng.multivariate_normal(np.zeros(6), Ca, n)
    xp = rng.multivariate_normal(np.zeros(6), Cp, n)
    rows = np.array(
        [(_perturb(A2C, xa[i]).inverse() @ _perturb(P2C, xp[i])).xyz_euler_deg() for i in range(n)]
    )
    ratio = rows.std(axis=0) / rel.std_user
    assert np.all(np.abs(ratio - 1.0) < 0.05), ratio
    # the frame-A covariance itself
    xis = np.array(
        [
            np.r_[
                rotvec_from_R(
                    (_perturb(A2C, xa[i]).inverse() @ _perturb(P2C, xp[i])).R @ rel.pose_P2A.R.T
                ),
                (_perturb(A2C, xa[i]).inverse() @ _perturb(P2C, xp[i])).t_mm - rel.pose_P2A.t_mm,
            ]
            for i in range(2000)
        ]
    )
    ratio_A = xis.std(axis=0) / np.sqrt(np.diag(rel.cov_6x6))
    assert np.all(np.abs(ratio_A - 1.0) < 0.08), ratio_A


def test_cross_covariance_of_identical_errors_cancels():
    """If both poses carry the very same camera-frame error, P2A does not see it."""
    A2C = _pose(0.0, 0.0, 0.0, [0.0, 0.0, 400.0])
    P2C = _pose(0.0, 0.0, 0.0, [0.0, 0.0, 510.0])
    C = np.diag([1e-6, 1e-6, 1e-6, 0.01, 0.01, 0.01])
    indep = relative_pose(A2C, P2C, C, C)
    # translation-only common error: fully cancels in the relative translation
    Ct = np.diag([0.0, 0.0, 0.0, 0.01, 0.01, 0.01])
    common = relative_pose(A2C, P2C, Ct, Ct, cross_cov=Ct)
    assert np.allclose(common.cov_6x6, 0.0, atol=1e-15)
    assert np.all(indep.std_user > 0)


def test_user_covariance_angles_in_degrees():
    pose = _pose(0.0, 0.0, 0.0, [0.0, 0.0, 100.0])
    C = np.diag([np.deg2rad(0.1) ** 2, np.deg2rad(0.2) ** 2, np.deg2rad(0.3) ** 2, 1.0, 4.0, 9.0])
    _, std = cov_user_from_cov_left(pose, C)
    # at zero angles the left increments are the Euler increments
    assert np.allclose(std, [1.0, 2.0, 3.0, 0.1, 0.2, 0.3])


@pytest.mark.parametrize(
    "angles_deg", [(10.0, -20.0, 35.0), (-150.0, 60.0, -100.0), (170.0, -80.0, 5.0)]
)
def test_user_covariance_matches_finite_differences_of_scipy_euler(angles_deg):
    """The analytic Euler-angle Jacobian equals central differences of scipy's angles.

    ``cov_user = G C G^T``; with C the identity in one coordinate at a time, the
    diagonal of ``cov_user`` holds the squared column of G, which is compared to
    ``d(x, y, z, rx, ry, rz) / d xi_k`` from left perturbations of the pose.
    """
    pose = Pose.from_xyz_euler_deg([5.0, -7.0, 300.0, *angles_deg])
    h = 1e-6
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = h
        plus = _perturb(pose, xi).xyz_euler_deg()
        minus = _perturb(pose, -xi).xyz_euler_deg()
        column = (plus - minus) / (2 * h)
        C = np.zeros((6, 6))
        C[k, k] = 1.0
        cov_user, std = cov_user_from_cov_left(pose, C)
        assert np.allclose(cov_user, np.outer(column, column), rtol=1e-6, atol=1e-6), k
        assert np.allclose(std, np.abs(column), rtol=1e-6, atol=1e-6), k


def test_user_covariance_is_infinite_at_gimbal_lock():
    pose = Pose(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), [0, 0, 100.0])
    cov_user, std = cov_user_from_cov_left(pose, np.eye(6))
    assert np.allclose(std[:3], 1.0)
    assert not np.isfinite(std[3:]).any()


def _petals(n):
    out = []
    for c in (90.0, 210.0, 330.0):
        for s in (-9.0, 9.0):
            a = np.deg2rad(c + s)
            out.append([150.0 * np.cos(a), 150.0 * np.sin(a), 0.0])
    return np.array(out)[:n]


def test_from_pnp_end_to_end_noise_free_and_statuses():
    A2C = Pose.from_xyz_euler_deg([2.0, -3.0, 400.0, 1.0, -0.5, 20.0])
    P2A = Pose.from_xyz_euler_deg([10.0, -5.0, 100.0, 2.0, -1.5, 3.0])
    P2C = A2C @ P2A
    pts = _petals(6)

    def xy(pose, p):
        q = pose.apply(p)
        return q[:, :2] / q[:, 2:3]

    ra = solve_pnp(pts, xy(A2C, pts), sigma_px=0.1, focal_px=F_PX)
    rp = solve_pnp(pts[:4], xy(P2C, pts[:4]), sigma_px=0.1, focal_px=F_PX)
    rel = relative_from_pnp(ra, rp)
    assert rel.ok
    assert_pose_close(rel.pose_P2A, P2A, atol_mm=1e-9, atol_deg=1e-8)
    assert rel.std_user.shape == (6,) and np.all(rel.std_user > 0)
    bad = solve_pnp(pts[:3], xy(P2C, pts[:3]))
    failed = relative_from_pnp(ra, bad)
    assert failed.status == "passive:too_few_points" and failed.pose_P2A is None


def test_from_pnp_std_matches_monte_carlo(rng):
    """The whole chain: pixel noise -> two PnP solves -> P2A user parameters."""
    A2C = Pose.from_xyz_euler_deg([2.0, -3.0, 400.0, 1.0, -0.5, 20.0])
    P2A = Pose.from_xyz_euler_deg([10.0, -5.0, 100.0, 2.0, -1.5, 3.0])
    P2C = A2C @ P2A
    pts = _petals(6)
    qa, qp = A2C.apply(pts), P2C.apply(pts)
    xa0, xp0 = qa[:, :2] / qa[:, 2:3], qp[:, :2] / qp[:, 2:3]
    rows, stds = [], []
    for _ in range(800):
        sig = 0.1 / F_PX
        ra = solve_pnp(pts, xa0 + rng.normal(0, sig, xa0.shape), sigma_px=0.1, focal_px=F_PX)
        rp = solve_pnp(pts, xp0 + rng.normal(0, sig, xp0.shape), sigma_px=0.1, focal_px=F_PX)
        rel = relative_from_pnp(ra, rp)
        rows.append(rel.pose_P2A.xyz_euler_deg())
        stds.append(rel.std_user)
    ratio = np.std(rows, axis=0) / np.mean(stds, axis=0)
    assert np.all(np.abs(ratio - 1.0) < 0.15), ratio


@pytest.mark.parametrize("missing", ["A", "P"])
def test_no_covariance_without_both_inputs(missing):
    A2C = _pose(0, 0, 0, [0, 0, 400.0])
    P2C = _pose(0, 0, 0, [0, 0, 500.0])
    C = np.eye(6) * 1e-6
    rel = relative_pose(A2C, P2C, None if missing == "A" else C, None if missing == "P" else C)
    assert rel.cov_6x6 is None and rel.std_user is None and rel.ok
