"""Small SO(3) maps shared by both chains' solvers: Rodrigues' step and the Euler covariance map.

Both chains perturb a pose on the left, in its to-frame, and order the tangent
6-vector rotation first::

    xi = (dtheta_x, dtheta_y, dtheta_z [rad], dt_x, dt_y, dt_z [mm])
    R <- exp([dtheta]x) R,   t <- t + dt

Users see ``(x, y, z [mm], rx, ry, rz [deg])`` with the paper's Euler convention
``R = Rz(rz) Ry(ry) Rx(rx)``. :func:`cov_user_from_tangent` maps a covariance of
``xi`` into that order and unit.

:func:`rotate_by_rotvec_kernel` applies a rotation vector to a vector without
building the matrix, with :func:`rodrigues_coefficients_kernel`'s series for
small angles (one small rotation per constraint row in the motion fit).

The functions here are compiled (numba) because they sit inside real-time loops:
a scipy ``Rotation`` cannot be built in compiled code and costs more per call
than the rest of an LM iteration. Every rotation elsewhere goes through
:mod:`dockpose.geometry.rotations` (scipy). Both kernels are tested against
scipy and finite differences.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_DEG_PER_RAD = 180.0 / np.pi
# Taylor coefficients of sin(t)/t and (1 - cos(t))/t^2 in powers of t^2, to t^12
_SIN_SERIES = (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800, 1 / 6227020800)
_COS_SERIES = (0.5, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800, -1 / 479001600, 1 / 87178291200)


@njit(cache=True, nogil=True)
def matrix_from_rotvec_kernel(w):
    """Rotation matrix of a rotation vector (Rodrigues' closed form).

    Parameters
    ----------
    w : ndarray, shape (3,), float64
        Rotation vector, rad.

    Returns
    -------
    ndarray, shape (3, 3)
        Equal to ``Rotation.from_rotvec(w).as_matrix()`` to rounding.
    """
    x, y, z = w[0], w[1], w[2]
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:  # series: sin(th)/th and (1 - cos(th))/th^2 to O(th^4)
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        th = th2**0.5
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / th2
    E = np.empty((3, 3))
    E[0, 0], E[0, 1], E[0, 2] = 1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y
    E[1, 0], E[1, 1], E[1, 2] = b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x
    E[2, 0], E[2, 1], E[2, 2] = b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)
    return E


@njit(cache=True, nogil=True)
def rodrigues_coefficients_kernel(th2):
    """``(sin(th) / th, (1 - cos(th)) / th^2)`` for ``th2 = th^2``, rad^2.

    Below ``th = 0.5`` rad from their Taylor series (Horner form, the first
    omitted term below 1e-16 relative), so the small rotations of an inner loop
    cost no trigonometric call; above, from ``sin`` and ``cos``.
    """
    if th2 < 0.25:
        a = 0.0
        b = 0.0
        for k in range(6, -1, -1):  # Horner: sum_k (-th2)^k / (2k+1)!, / (2k+2)!
            a = a * th2 + _SIN_SERIES[k]
            b = b * th2 + _COS_SERIES[k]
        return a, b
    th = th2**0.5
    return np.sin(th) / th, (1.0 - np.cos(th)) / th2


@njit(cache=True, nogil=True)
def rotate_by_rotvec_kernel(a, b, wx, wy, wz, vx, vy, vz):
    """``Exp([w]x) v = v + a (w x v) + b (w x (w x v))`` on scalars (no array allocated).

    ``(a, b)`` from :func:`rodrigues_coefficients_kernel` of ``|w|^2``; pass
    ``-w`` (same ``a, b``) for the inverse rotation.  For inner loops that
    rotate vectors per row by the row's own small rotation (a motion model's
    ``Exp(omega dt)``).

    Returns
    -------
    (float, float, float)
        Equal to ``Rotation.from_rotvec(w).apply(v)`` to rounding.
    """
    cx = wy * vz - wz * vy
    cy = wz * vx - wx * vz
    cz = wx * vy - wy * vx
    ddx = wy * cz - wz * cy
    ddy = wz * cx - wx * cz
    ddz = wx * cy - wy * cx
    return vx + a * cx + b * ddx, vy + a * cy + b * ddy, vz + a * cz + b * ddz


@njit(cache=True, nogil=True)
def euler_jacobian_kernel(R):
    """``d(rx, ry, rz) / d(dtheta)`` at ``R`` for a left increment, rad per rad.

    With ``R = Rz(rz) Ry(ry) Rx(rx)`` the to-frame angular increment is
    ``dtheta = E (drx, dry, drz)``, ``E = [Rz Ry e_x, Rz e_y, e_z]``; its inverse is::

        drx = (cz dtheta_x + sz dtheta_y) / cy
        dry = -sz dtheta_x + cz dtheta_y
        drz = dtheta_z + sy drx

    with ``cos``/``sin`` of ``ry`` and ``rz`` read off the first column of ``R``,
    ``(cz cy, sz cy, -sy)`` (``cy >= 0`` as ``ry`` is in [-90, 90] deg).

    Parameters
    ----------
    R : ndarray, shape (3, 3), float64

    Returns
    -------
    ndarray, shape (3, 3)
        Every entry is inf at gimbal lock (``ry = +-90 deg``).
    """
    cy = (R[0, 0] * R[0, 0] + R[1, 0] * R[1, 0]) ** 0.5
    sy = -R[2, 0]
    W = np.zeros((3, 3))
    if cy < 1e-12:
        for i in range(3):
            for j in range(3):
                W[i, j] = np.inf
        return W
    cz, sz = R[0, 0] / cy, R[1, 0] / cy
    W[0, 0], W[0, 1] = cz / cy, sz / cy
    W[1, 0], W[1, 1] = -sz, cz
    W[2, 0], W[2, 1], W[2, 2] = sy * cz / cy, sy * sz / cy, 1.0
    return W


@njit(cache=True, nogil=True)
def cov_user_kernel(R, C):
    """Covariance and sds of ``(x, y, z mm, rx, ry, rz deg)`` from one tangent covariance.

    Parameters
    ----------
    R : ndarray, shape (3, 3), float64
        The pose's rotation.
    C : ndarray, shape (6, 6), float64
        Covariance of ``xi = (dtheta rad, dt mm)`` (module docstring).

    Returns
    -------
    cov_user : ndarray, shape (6, 6)
    std_user : ndarray, shape (6,)
        Square roots of the diagonal (negative rounding clipped to 0, NaN kept).
    """
    W = euler_jacobian_kernel(R)
    G = np.zeros((6, 6))  # G maps (dtheta, dt) to (x, y, z, rx, ry, rz)
    for i in range(3):
        G[i, 3 + i] = 1.0
        for j in range(3):
            G[3 + i, j] = W[i, j] * _DEG_PER_RAD
    cov_user = G @ C @ G.T
    std = np.empty(6)
    for i in range(6):
        v = cov_user[i, i]
        std[i] = 0.0 if v < 0.0 else v**0.5  # nan stays nan
    return cov_user, std


@njit(cache=True, nogil=True)
def _cov_user_batch_kernel(R, C, out):
    for k in range(R.shape[0]):
        cu, _ = cov_user_kernel(R[k], C[k])
        for i in range(6):
            for j in range(6):
                out[k, i, j] = cu[i, j]


@njit(cache=True, nogil=True)
def _euler_jacobian_batch_kernel(R, out):
    for k in range(R.shape[0]):
        W = euler_jacobian_kernel(R[k])
        for i in range(3):
            for j in range(3):
                out[k, i, j] = W[i, j]


@njit(cache=True, nogil=True)
def _passes_rotation_test_kernel(M, out):
    """Per matrix of a stack (N, 3, 3): determinant > 0 and every entry of ``M M^T``
    within ``1e-12 + 1e-5 * I`` of the identity's (scipy's ``isclose`` test of a
    rotation matrix); ``out`` (N,) bool.  NaN fails."""
    for k in range(M.shape[0]):
        ok = True
        for i in range(3):
            for j in range(3):
                g = M[k, i, 0] * M[k, j, 0] + M[k, i, 1] * M[k, j, 1] + M[k, i, 2] * M[k, j, 2]
                if i == j:
                    ok = ok and abs(g - 1.0) <= 1e-12 + 1e-5
                else:
                    ok = ok and abs(g) <= 1e-12
        det = (
            M[k, 0, 0] * (M[k, 1, 1] * M[k, 2, 2] - M[k, 1, 2] * M[k, 2, 1])
            - M[k, 0, 1] * (M[k, 1, 0] * M[k, 2, 2] - M[k, 1, 2] * M[k, 2, 0])
            + M[k, 0, 2] * (M[k, 1, 0] * M[k, 2, 1] - M[k, 1, 1] * M[k, 2, 0])
        )
        out[k] = ok and det > 0.0


def passes_rotation_test(M) -> np.ndarray:
    """Whether each matrix of a stack passes scipy's test of a rotation matrix
    (:func:`_passes_rotation_test_kernel`), in one compiled pass.

    Parameters
    ----------
    M : ndarray, shape (N, 3, 3)

    Returns
    -------
    ndarray, shape (N,), bool
    """
    M = np.ascontiguousarray(M, dtype=np.float64)
    out = np.empty(len(M), dtype=np.bool_)
    _passes_rotation_test_kernel(M, out)
    return out


def _stack(a, tail: tuple[int, ...]) -> tuple[np.ndarray, bool]:
    x = np.ascontiguousarray(a, dtype=np.float64)
    single = x.ndim == len(tail)
    return (x[None] if single else x.reshape((-1,) + tail)), single


def cov_user_from_tangent(cov_tangent, R) -> np.ndarray:
    """Map covariances of ``(dtheta rad, dt mm)`` to ``(x, y, z mm, rx, ry, rz deg)``.

    Parameters
    ----------
    cov_tangent : array_like, shape (6, 6) or (N, 6, 6)
        Left-perturbation covariances, rotation first (module docstring).
    R : array_like, shape (3, 3) or (N, 3, 3)
        The poses' rotations.

    Returns
    -------
    ndarray, shape (6, 6) or (N, 6, 6)
    """
    C, single = _stack(cov_tangent, (6, 6))
    Rs, _ = _stack(R, (3, 3))
    if len(Rs) != len(C):
        raise ValueError(f"cov_user_from_tangent: {len(C)} covariances but {len(Rs)} rotations")
    out = np.empty_like(C)
    _cov_user_batch_kernel(Rs, C, out)
    return out[0] if single else out


def euler_jacobian_from_R(R) -> np.ndarray:
    """``d(rx, ry, rz) / d(dtheta)`` for left increments, rad per rad (see the kernel).

    Parameters
    ----------
    R : array_like, shape (3, 3) or (N, 3, 3)

    Returns
    -------
    ndarray, shape (3, 3) or (N, 3, 3)
    """
    Rs, single = _stack(R, (3, 3))
    out = np.empty_like(Rs)
    _euler_jacobian_batch_kernel(Rs, out)
    return out[0] if single else out
