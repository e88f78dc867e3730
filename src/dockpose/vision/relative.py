"""Relative pose of the two docking mechanisms and its covariance (paper 001 eq. 21).

In the spec's naming, with ``A2C`` the active mechanism's pose in the camera
frame and ``P2C`` the passive mechanism's::

    P2A = inverse(A2C) @ P2C        # paper: CS_T_TS = CS_T_C . (TS_T_C)^-1

Covariance convention (the same as :mod:`dockpose.vision.pnp`): a 6x6
covariance of ``(dtheta rad[3], dt mm[3])`` with the LEFT perturbation
``R_true = exp([dtheta]_x) R_est``, ``t_true = t_est + dt`` in the pose's
*to*-frame: camera frame C for ``A2C``/``P2C``, active frame A for ``P2A``.

First-order propagation, with ``d = t_P2C - t_A2C`` and ``R_a = R_A2C``::

    dtheta_P2A = R_a^T (dtheta_P - dtheta_A)
    dt_P2A     = R_a^T (dt_P - dt_A) + R_a^T [d]_x dtheta_A

The two camera-frame estimates are independent when they come from disjoint
image points with independent pixel noise (the default); errors common to both
(the camera intrinsics, a shared vibration) can be given as ``cross_cov``.

The user's parameters are ``(x, y, z mm, rx, ry, rz deg)`` of ``P2A`` with
``R = Rz(rz) Ry(ry) Rx(rx)``.  A left perturbation relates to the angle
increments by ``dtheta = [Rz Ry e_x, Rz e_y, e_z] (drx, dry, drz)``; the
inverse of that matrix is written out (analytic, from the first column of ``R``:
no Euler angles or scipy ``Rotation`` needed for the covariance).  The
propagation is a compiled numba kernel: a dozen 6x6 products in numpy cost more
in call overhead than in arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from dockpose.geometry.so3 import cov_user_kernel
from dockpose.geometry.transforms import Pose

__all__ = [
    "RelativePose",
    "cov_user_from_cov_left",
    "relative_from_pnp",
    "relative_pose",
    "relative_pose_jacobians",
]

_DEG_PER_RAD = 180.0 / np.pi  # as np.rad2deg
_ZERO_6X6 = np.zeros((6, 6))


@dataclass(frozen=True)
class RelativePose:
    """The measured ``P2A`` with its uncertainty.

    Attributes
    ----------
    status : str
        ``"ok"``, or why it could not be formed (e.g. ``"active:degenerate"``).
    pose_P2A : Pose or None
    cov_6x6 : ndarray (6, 6) or None
        Left perturbation in frame A: ``(dtheta rad[3], dt mm[3])``.
    cov_user_6x6 : ndarray (6, 6) or None
        Covariance of ``(x, y, z mm, rx, ry, rz deg)``.
    std_user : ndarray (6,) or None
        Standard deviations of ``(x, y, z mm, rx, ry, rz deg)``.
    """

    status: str
    pose_P2A: Pose | None
    cov_6x6: np.ndarray | None
    cov_user_6x6: np.ndarray | None
    std_user: np.ndarray | None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@njit(cache=True, nogil=True)
def _relative_jacobians_kernel(R_A2C, t_A2C, t_P2C):
    """``J_A, J_P`` (6, 6) of :func:`relative_pose_jacobians` (see the module docstring)."""
    J_A = np.zeros((6, 6))
    J_P = np.zeros((6, 6))
    d0, d1, d2 = t_P2C[0] - t_A2C[0], t_P2C[1] - t_A2C[1], t_P2C[2] - t_A2C[2]
    for i in range(3):
        a0, a1, a2 = R_A2C[0, i], R_A2C[1, i], R_A2C[2, i]  # row i of R_a^T
        for j in range(3):
            J_A[i, j] = -R_A2C[j, i]
            J_A[3 + i, 3 + j] = -R_A2C[j, i]
            J_P[i, j] = R_A2C[j, i]
            J_P[3 + i, 3 + j] = R_A2C[j, i]
        # row i of R_a^T [d]_x, [d]_x = [[0, -d2, d1], [d2, 0, -d0], [-d1, d0, 0]]
        J_A[3 + i, 0] = a1 * d2 - a2 * d1
        J_A[3 + i, 1] = a2 * d0 - a0 * d2
        J_A[3 + i, 2] = a0 * d1 - a1 * d0
    return J_A, J_P


def relative_pose_jacobians(A2C: Pose, P2C: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the ``P2A`` left perturbation w.r.t. those of ``A2C`` and ``P2C``.

    Parameters
    ----------
    A2C, P2C : Pose
        Camera-frame poses of the active and passive mechanisms (mm).

    Returns
    -------
    J_A, J_P : ndarray, shape (6, 6)
        ``xi_P2A = J_A xi_A2C + J_P xi_P2C`` with ``xi = (dtheta rad, dt mm)``.
    """
    return _relative_jacobians_kernel(
        np.ascontiguousarray(A2C.R), np.ascontiguousarray(A2C.t_mm), np.ascontiguousarray(P2C.t_mm)
    )


def cov_user_from_cov_left(pose: Pose, cov_left_6x6) -> tuple[np.ndarray, np.ndarray]:
    """Covariance of ``(x, y, z mm, rx, ry, rz deg)`` from a left-perturbation covariance.

    Parameters
    ----------
    pose : Pose
        The pose (``R = Rz(rz) Ry(ry) Rx(rx)``).
    cov_left_6x6 : array_like, shape (6, 6)
        Covariance of ``(dtheta rad[3], dt mm[3])``, left perturbation in the
        pose's to-frame.

    Returns
    -------
    cov_user : ndarray, shape (6, 6)
        Order ``x, y, z`` (mm), ``rx, ry, rz`` (deg).
    std_user : ndarray, shape (6,)

    Notes
    -----
    The Euler map is singular at ``ry = +-90 deg``; there the angle variances
    are infinite (or not a number).  The Jacobian is analytic (the angles
    themselves are not needed, only ``cos``/``sin`` of ``ry`` and ``rz``).
    """
    C = np.ascontiguousarray(cov_left_6x6, dtype=float)
    return cov_user_kernel(np.ascontiguousarray(pose.R), C)


@njit(cache=True, nogil=True)
def _relative_cov_kernel(R_A2C, t_A2C, t_P2C, R_P2A, C_A, C_P, X, has_cross):
    """``cov_P2A, cov_user, std_user`` of :func:`relative_pose` (cross term if ``has_cross``)."""
    J_A, J_P = _relative_jacobians_kernel(R_A2C, t_A2C, t_P2C)
    cov = J_A @ C_A @ J_A.T + J_P @ C_P @ J_P.T
    if has_cross:
        Y = J_A @ X @ J_P.T
        cov = cov + Y + Y.T
    cov = 0.5 * (cov + cov.T)
    cov_user, std = cov_user_kernel(R_P2A, cov)
    return cov, cov_user, std


def relative_pose(
    A2C: Pose,
    P2C: Pose,
    cov_A2C=None,
    cov_P2C=None,
    cross_cov=None,
) -> RelativePose:
    """``P2A = inverse(A2C) @ P2C`` with first-order covariance (paper 001 eq. 21).

    Parameters
    ----------
    A2C, P2C : Pose
        Active and passive mechanism poses in the camera frame C (mm).
    cov_A2C, cov_P2C : array_like (6, 6), optional
        Their covariances, left perturbation in C, ``(dtheta rad, dt mm)``.
        When either is None the result carries no covariance.
    cross_cov : array_like (6, 6), optional
        ``E[xi_A2C xi_P2C^T]``; zero (independent estimates) when not given.

    Returns
    -------
    RelativePose
        ``status="ok"``; covariance in frame A and of the user's parameters.
    """
    P2A = A2C.inverse() @ P2C
    if cov_A2C is None or cov_P2C is None:
        return RelativePose("ok", P2A, None, None, None)
    has_cross = cross_cov is not None
    cov, cov_user, std_user = _relative_cov_kernel(
        np.ascontiguousarray(A2C.R),
        np.ascontiguousarray(A2C.t_mm),
        np.ascontiguousarray(P2C.t_mm),
        np.ascontiguousarray(P2A.R),
        np.ascontiguousarray(cov_A2C, dtype=float),
        np.ascontiguousarray(cov_P2C, dtype=float),
        np.ascontiguousarray(cross_cov, dtype=float) if has_cross else _ZERO_6X6,
        has_cross,
    )
    return RelativePose("ok", P2A, cov, cov_user, std_user)


def relative_from_pnp(result_A, result_P) -> RelativePose:
    """``P2A`` from the two :class:`dockpose.vision.pnp.PnPResult` of one frame.

    Parameters
    ----------
    result_A, result_P : PnPResult
        PnP of the active mechanism (object frame A) and of the passive one (P).

    Returns
    -------
    RelativePose
        ``status`` is ``"ok"`` only when both solves are ``"ok"``; otherwise
        ``"active:<status>"`` and/or ``"passive:<status>"`` joined by ``","``,
        and no pose.
    """
    bad = []
    if result_A.status != "ok":
        bad.append(f"active:{result_A.status}")
    if result_P.status != "ok":
        bad.append(f"passive:{result_P.status}")
    if bad:
        return RelativePose(",".join(bad), None, None, None, None)
    return relative_pose(
        result_A.pose_obj2C, result_P.pose_obj2C, result_A.cov_6x6, result_P.cov_6x6
    )
