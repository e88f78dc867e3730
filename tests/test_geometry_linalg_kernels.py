"""The dense linear algebra kernels of the vision solvers against numpy and scipy."""

from __future__ import annotations

import numpy as np
from numba import njit

from dockpose.geometry import linalg_kernels as lk
from dockpose.geometry.linalg_kernels import (
    null_vector_kernel,
    pinv_solve_kernel,
    poly_roots_kernel,
)

# the kernels only other kernels call have no Python wrapper: call them from a kernel


@njit
def cholesky_kernel(A, L):
    return lk.cholesky_kernel(A, L)


@njit
def cholesky_solve_kernel(L, b, x):
    lk.cholesky_solve_kernel(L, b, x)


@njit
def scaled_inverse_spd_kernel(H, var):
    return lk.scaled_inverse_spd_kernel(H, var)


@njit
def inv_sym3_kernel(a, b, c, d, e, f):
    return lk.inv_sym3_kernel(a, b, c, d, e, f)


@njit
def stable_order_kernel(v):
    return lk.stable_order_kernel(v)


def test_polynomial_roots_kernel_matches_numpy(rng):
    """The companion-matrix QR of the closed form finds the roots numpy's LAPACK finds."""
    for _ in range(300):
        deg = int(rng.integers(1, 8))
        roots = rng.normal(0.0, 2.0, deg) + 1j * rng.normal(0.0, 2.0, deg) * (rng.random(deg) < 0.5)
        coeffs = np.real(np.poly(np.r_[roots, np.conj(roots[np.iscomplex(roots)])]))
        coeffs = np.r_[np.zeros(int(rng.integers(0, 2))), coeffs * rng.uniform(0.1, 10.0)]
        wr, wi, ok = poly_roots_kernel(coeffs)
        assert ok
        got = np.sort_complex(wr + 1j * wi)
        want = np.sort_complex(np.roots(coeffs))
        assert len(got) == len(want)
        np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)
        # real roots come out exactly real, complex ones in conjugate pairs
        assert np.allclose(np.sort(wi), np.sort(-wi), rtol=0, atol=0)


def test_null_vector_kernel_matches_svd(rng):
    for _ in range(200):
        A = rng.normal(size=(12, 6))
        A[:, 5] = A[:, :5] @ rng.normal(size=5) + 10.0 ** rng.uniform(-14, 0) * rng.normal(size=12)
        v = null_vector_kernel(A)
        want = np.linalg.svd(A)[2][5]
        assert min(np.abs(v - want).max(), np.abs(v + want).max()) < 1e-12


def test_pinv_solve_kernel_matches_numpy_on_a_singular_matrix(rng):
    """The refinement's fallback for a step matrix that is not positive definite."""
    for rank in (3, 5, 6):
        B = rng.normal(size=(6, rank))
        H = B @ B.T
        b = rng.normal(size=6)
        x = np.empty(6)
        pinv_solve_kernel(H, b, x)
        np.testing.assert_allclose(x, np.linalg.pinv(H, rcond=1e-12) @ b, rtol=1e-9, atol=1e-9)


def test_cholesky_factor_solve_and_inverse_match_numpy(rng):
    for m in (2, 4, 6, 9):
        B = rng.normal(size=(m, m))
        A = B @ B.T + 0.1 * np.eye(m)
        L = np.zeros((m, m))
        assert cholesky_kernel(A, L)
        np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=1e-12, atol=1e-12)
        b = rng.normal(size=m)
        x = np.empty(m)
        cholesky_solve_kernel(L, b, x)
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(
            scaled_inverse_spd_kernel(A, 2.5), 2.5 * np.linalg.inv(A), rtol=1e-10, atol=1e-10
        )
    # not positive definite: refused, and the inverse is all inf
    A = np.diag([1.0, -1.0, 2.0])
    assert not cholesky_kernel(A, np.zeros((3, 3)))
    assert np.isinf(scaled_inverse_spd_kernel(A, 1.0)).all()


def test_inverse_of_a_symmetric_3x3_matches_numpy(rng):
    for _ in range(50):
        B = rng.normal(size=(3, 3))
        A = B @ B.T + 0.01 * np.eye(3)
        got = inv_sym3_kernel(A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2])
        np.testing.assert_allclose(got.reshape(3, 3), np.linalg.inv(A), rtol=1e-9, atol=1e-9)


def test_stable_order_is_a_stable_argsort(rng):
    for n in (0, 1, 5, 30):
        v = rng.integers(0, 4, n).astype(float)  # many ties
        np.testing.assert_array_equal(stable_order_kernel(v), np.argsort(v, kind="stable"))
