"""The compiled SO(3) maps of both chains' solvers against scipy and finite differences."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dockpose.geometry.rotations import euler_zyx_from_R
from dockpose.geometry.so3 import (
    cov_user_from_tangent,
    cov_user_kernel,
    euler_jacobian_from_R,
    matrix_from_rotvec_kernel,
)


@pytest.fixture
def rng():
    return np.random.default_rng(20261217)


def test_rodrigues_matches_scipy(rng):
    for scale in (0.0, 1e-9, 1e-6, 1e-3, 0.3, 3.0):
        for _ in range(20):
            v = rng.normal(0.0, 1.0, 3) * scale
            np.testing.assert_allclose(
                matrix_from_rotvec_kernel(v),
                Rotation.from_rotvec(v).as_matrix(),
                atol=1e-15,
                rtol=0,
            )


def _numeric_euler_jacobian(R, h=1e-6):
    cols = []
    for e in np.eye(3):
        a = euler_zyx_from_R(Rotation.from_rotvec(h * e).as_matrix() @ R)
        b = euler_zyx_from_R(Rotation.from_rotvec(-h * e).as_matrix() @ R)
        cols.append(np.mod(a - b + np.pi, 2 * np.pi) - np.pi)
    return np.column_stack(cols) / (2 * h)


def test_euler_jacobian_matches_finite_differences(rng):
    Rs = Rotation.random(8, random_state=int(rng.integers(1 << 30))).as_matrix()
    J = euler_jacobian_from_R(Rs)
    assert J.shape == (8, 3, 3)
    for k in range(8):
        np.testing.assert_allclose(J[k], _numeric_euler_jacobian(Rs[k]), atol=1e-6)
        np.testing.assert_array_equal(euler_jacobian_from_R(Rs[k]), J[k])


def test_euler_jacobian_is_infinite_at_gimbal_lock():
    R = Rotation.from_euler("ZYX", [0.3, np.pi / 2, 0.1]).as_matrix()
    assert np.isinf(euler_jacobian_from_R(R)).all()


def test_cov_user_propagates_samples(rng):
    """Monte Carlo: tangent samples pushed through the Euler angles have the mapped covariance."""
    R0 = Rotation.from_euler("ZYX", [0.4, -0.3, 0.2]).as_matrix()
    A = rng.normal(size=(6, 6)) * np.array([1e-4] * 3 + [0.5] * 3)[:, None]
    C = A @ A.T
    xi = rng.multivariate_normal(np.zeros(6), C, size=20000)
    e0 = euler_zyx_from_R(R0)
    eul = np.array([euler_zyx_from_R(Rotation.from_rotvec(x[:3]).as_matrix() @ R0) for x in xi])
    user = np.column_stack([xi[:, 3:], np.rad2deg(eul - e0)])
    expected, std = cov_user_kernel(R0, C)
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    # sampling error of a covariance entry is ~ sqrt(C_ii C_jj / n) = 0.007 of the scale
    assert (np.abs(np.cov(user.T) - expected) <= 0.04 * scale).all()
    np.testing.assert_allclose(std, np.sqrt(np.diag(expected)))
    # the batch form equals the kernel, one or many
    np.testing.assert_array_equal(cov_user_from_tangent(C, R0), expected)
    batch = cov_user_from_tangent(np.stack([C, 2 * C]), np.stack([R0, R0]))
    np.testing.assert_allclose(batch[1], 2 * expected)


def test_cov_user_rejects_mismatched_batches():
    with pytest.raises(ValueError, match="2 covariances but 1 rotations"):
        cov_user_from_tangent(np.zeros((2, 6, 6)), np.zeros((1, 3, 3)))


def test_rotate_by_rotvec_kernel_matches_scipy(rng):
    from dockpose.geometry.so3 import rodrigues_coefficients_kernel, rotate_by_rotvec_kernel

    for scale in (1e-9, 1e-3, 0.2, 0.49, 0.51, 2.0, 3.1):
        for _ in range(20):
            w = rng.normal(size=3)
            w *= scale / np.linalg.norm(w)
            v = rng.normal(size=3) * 1000.0
            a, b = rodrigues_coefficients_kernel(float(w @ w))
            got = np.array(rotate_by_rotvec_kernel(a, b, *w, *v))
            np.testing.assert_allclose(
                got, Rotation.from_rotvec(w).apply(v), rtol=1e-14, atol=1e-12
            )
            back = np.array(rotate_by_rotvec_kernel(a, b, *(-w), *got))
            np.testing.assert_allclose(back, v, rtol=1e-14, atol=1e-12)


def test_rotation_test_kernel_is_scipys_test(rng):
    """passes_rotation_test decides as numpy's form of scipy's test (det > 0 and
    M M^T within isclose(atol=1e-12) of I) on rotations, noisy ones near and beyond the
    tolerance, reflections, scaled and non-finite matrices."""
    from scipy.spatial.transform import Rotation

    from dockpose.geometry.so3 import passes_rotation_test

    R = Rotation.random(400, rng=rng).as_matrix()
    noise = np.repeat([0.0, 1e-15, 1e-13, 3e-13, 1e-12, 1e-11, 1e-6, 1e-3], 50)
    M = R + rng.normal(size=R.shape) * noise[:, None, None]
    M[::37] *= -1.0  # reflections
    M[5::41] *= 1.0 + 4e-6  # the diagonal's 1e-5 tolerance
    M[7] = np.nan
    M[11, 1, 2] = np.inf
    gram = M @ np.swapaxes(M, -1, -2)
    eye = np.eye(3)
    close = (np.abs(gram - eye) <= 1e-12 + 1e-5 * eye).reshape(len(M), 9).all(axis=1)
    with np.errstate(invalid="ignore"):  # the non-finite ones
        expected = (np.linalg.det(M) > 0.0) & close
    got = passes_rotation_test(M)
    np.testing.assert_array_equal(got, expected)
    assert 0 < got.sum() < len(M)
