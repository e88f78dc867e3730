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
increments by ``dtheta = [Rz Ry e_x, Rz e_y, e_z] (drx, dry, drz)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dockpose.geometry.rotations import euler_zyx_from_R
from dockpose.geometry.transforms import Pose

__all__ = [
    "RelativePose",
    "cov_user_from_cov_left",
    "relative_from_pnp",
    "relative_pose",
    "relative_pose_jacobians",
]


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


def _skew(v) -> np.ndarray:
    x, y, z = (float(c) for c in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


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
    RaT = A2C.R.T
    d = P2C.t_mm - A2C.t_mm
    J_A = np.zeros((6, 6))
    J_A[:3, :3] = -RaT
    J_A[3:, :3] = RaT @ _skew(d)
    J_A[3:, 3:] = -RaT
    J_P = np.zeros((6, 6))
    J_P[:3, :3] = RaT
    J_P[3:, 3:] = RaT
    return J_A, J_P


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
    are infinite.
    """
    rx, ry, rz = euler_zyx_from_R(pose.R)
    cz, sz, cy, sy = np.cos(rz), np.sin(rz), np.cos(ry), np.sin(ry)
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    E = np.column_stack([Rz @ Ry[:, 0], Rz[:, 1], [0.0, 0.0, 1.0]])
    G = np.zeros((6, 6))
    G[:3, 3:] = np.eye(3)
    try:
        G[3:, :3] = np.rad2deg(np.linalg.inv(E))
    except np.linalg.LinAlgError:
        G[3:, :3] = np.inf
    C = np.asarray(cov_left_6x6, dtype=float)
    with np.errstate(invalid="ignore"):
        cov_user = G @ C @ G.T
    return cov_user, np.sqrt(np.clip(np.diag(cov_user), 0.0, None))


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
    J_A, J_P = relative_pose_jacobians(A2C, P2C)
    Ca = np.asarray(cov_A2C, dtype=float)
    Cp = np.asarray(cov_P2C, dtype=float)
    cov = J_A @ Ca @ J_A.T + J_P @ Cp @ J_P.T
    if cross_cov is not None:
        X = J_A @ np.asarray(cross_cov, dtype=float) @ J_P.T
        cov = cov + X + X.T
    cov = 0.5 * (cov + cov.T)
    cov_user, std_user = cov_user_from_cov_left(P2A, cov)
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
