"""Cramér-Rao bounds of wMPS pose and point estimates under head-angle noise.

The Fisher information is built from the plane constraints the geometry gives,
with the solver's own weighting (:mod:`dockpose.wmps.solve`): each plane that
passes a receiver contributes ``J^T J / sigma_d^2`` with
``sigma_d = sigma_theta * |d(dist)/d(theta)|`` evaluated at the true position
and ``J`` the derivative of the point-to-plane distance.  For a pose the
parameters are the left rotation increment about the receivers' centroid and
the translation; the bound is mapped to the user's
``[x, y, z (mm), rx, ry, rz (deg)]`` (Euler ``R = Rz Ry Rx``).  Where the
information is singular (too few planes, degenerate geometry) the bound is
``inf`` (never NaN).

Which receiver sees which transmitter: by default, where the lit half of a
plane passes the point (the head angle exists) *and* the transmitter's
:class:`~dockpose.wmps.transmitter.CoverageModel` reaches it
(``use_coverage=True``); an explicit ``visible`` mask (M, N) is combined with
the first condition.
"""

from __future__ import annotations

import numpy as np

from dockpose.geometry.so3 import cov_user_from_tangent
from dockpose.geometry.transforms import Pose
from dockpose.wmps.body import Body
from dockpose.wmps.network import Network
from dockpose.wmps.solve import MIN_RATE_MM_PER_RAD


def head_angles_of_points(network: Network, points_gcs_mm) -> np.ndarray:
    """Head angle at which each plane's fan passes each point.

    Parameters
    ----------
    network : Network
    points_gcs_mm : array_like, shape (P, 3)

    Returns
    -------
    theta_rad : ndarray, shape (P, N, 2); NaN where the fan never reaches the point.
    """
    x = np.asarray(points_gcs_mm, dtype=float).reshape(-1, 3)
    out = np.empty((len(x), len(network), 2))
    for k, tx in enumerate(network):
        xl = tx.lcs_from_gcs(x)
        for i in range(2):
            out[:, k, i] = tx.head_angle_of_point_lcs(i, xl)
    return out


def _plane_terms(network: Network, x_gcs, sigma_theta_rad, visible, use_coverage):
    """Unit normals (P, N, 2, 3) and weights 1/sigma_d^2 (P, N, 2; 0 where not seen)."""
    x = np.asarray(x_gcs, dtype=float).reshape(-1, 3)
    P, N = len(x), len(network)
    theta = head_angles_of_points(network, x)
    seen = ~np.isnan(theta)
    if use_coverage:
        for k, tx in enumerate(network):
            seen[:, k, :] &= tx.coverage.reaches_lcs(tx.lcs_from_gcs(x))[:, None]
    if visible is not None:
        seen &= np.asarray(visible, bool).reshape(P, N)[:, :, None]
    th = np.where(seen, theta, 0.0)
    normals = np.empty((P, N, 2, 3))
    wts = np.zeros((P, N, 2))
    for k, tx in enumerate(network):
        axis = tx.R_lcs2gcs[:, 2]
        for i in range(2):
            pl = tx.plane_gcs_at(i, th[:, k, i])  # (P, 4)
            n = pl[:, :3]
            rate = np.abs(np.einsum("pj,pj->p", np.cross(axis, n), x - tx.p_lcs_in_gcs_mm))
            sd = sigma_theta_rad * np.maximum(rate, MIN_RATE_MM_PER_RAD)
            normals[:, k, i] = n
            wts[:, k, i] = np.where(seen[:, k, i], 1.0 / sd**2, 0.0)
    return normals, wts


def _inv_or_inf(F, min_ratio=1e-12):
    """Inverse of stacked SPD matrices (..., d, d); inf where (nearly) singular."""
    d = np.sqrt(np.diagonal(F, axis1=-2, axis2=-1))
    ok_d = np.all(d > 0, axis=-1)
    dd = np.where(d > 0, d, 1.0)
    Fs = F / (dd[..., :, None] * dd[..., None, :])
    lam, V = np.linalg.eigh(Fs)
    ok = ok_d & (lam[..., 0] > min_ratio * lam[..., -1])
    lam_safe = np.where(lam > 0, lam, 1.0)
    inv = (V / lam_safe[..., None, :]) @ np.swapaxes(V, -1, -2)
    inv = inv / (dd[..., :, None] * dd[..., None, :])
    return np.where(ok[..., None, None], inv, np.inf)


def point_fisher(
    network: Network, points_gcs_mm, sigma_theta_rad: float, visible=None, use_coverage=True
) -> np.ndarray:
    """Fisher information of single receivers' GCS coordinates, shape (P, 3, 3), 1/mm^2.

    ``visible`` : array_like of bool, shape (P, N), optional.
    """
    n, w = _plane_terms(network, points_gcs_mm, sigma_theta_rad, visible, use_coverage)
    return np.einsum("pkia,pkib,pki->pab", n, n, w)


def point_crb(
    network: Network, points_gcs_mm, sigma_theta_rad: float, visible=None, use_coverage=True
) -> np.ndarray:
    """Cramér-Rao bound of a single receiver's GCS position (vectorised over points).

    Parameters
    ----------
    network : Network
    points_gcs_mm : array_like, shape (3,) or (P, 3)
    sigma_theta_rad : float
        Head-angle standard deviation, rad.
    visible : array_like of bool, shape (N,) or (P, N), optional
        Which transmitters each point sees (combined with the fan test).
    use_coverage : bool
        Also require the transmitters' coverage models to reach the point.

    Returns
    -------
    ndarray, shape (3, 3) or (P, 3, 3), mm^2; ``inf`` where unobservable
    (fewer than three independent planes, e.g. a single transmitter).
    """
    x = np.asarray(points_gcs_mm, dtype=float)
    single = x.ndim == 1
    xx = x.reshape(-1, 3)
    vis = None if visible is None else np.asarray(visible, bool).reshape(len(xx), len(network))
    F = point_fisher(network, xx, sigma_theta_rad, vis, use_coverage)
    C = _inv_or_inf(F)
    return C[0] if single else C


def pose_fisher_grid(
    network: Network,
    body: Body,
    R_body2gcs,
    t_mm,
    sigma_theta_rad: float,
    visible=None,
    use_coverage: bool = True,
) -> np.ndarray:
    """Fisher information of the pose in ``(dphi about the centroid, t)``, shape (P, 6, 6).

    Parameters
    ----------
    network, body
    R_body2gcs : array_like, shape (3, 3) or (P, 3, 3)
    t_mm : array_like, shape (3,) or (P, 3)
    sigma_theta_rad : float
    visible : array_like of bool, shape (M, N) or (P, M, N), optional
    use_coverage : bool
    """
    t = np.asarray(t_mm, dtype=float).reshape(-1, 3)
    R = np.asarray(R_body2gcs, dtype=float).reshape(-1, 3, 3)
    P = max(len(t), len(R))
    t = np.broadcast_to(t, (P, 3))
    R = np.broadcast_to(R, (P, 3, 3))
    xb = body.positions_bcs_mm
    M, N = len(body), len(network)
    c_b = xb.mean(axis=0)
    y = np.einsum("pij,mj->pmi", R, xb - c_b)  # lever arms about the centroid, (P, M, 3)
    xg = np.einsum("pij,mj->pmi", R, xb) + t[:, None, :]
    vis = None
    if visible is not None:
        vis = np.broadcast_to(np.asarray(visible, bool), (P, M, N)).reshape(P * M, N)
    n, w = _plane_terms(network, xg.reshape(-1, 3), sigma_theta_rad, vis, use_coverage)
    n = n.reshape(P, M, N, 2, 3)
    w = w.reshape(P, M, N, 2)
    J = np.concatenate([np.cross(y[:, :, None, None, :], n), n], axis=-1)  # (P, M, N, 2, 6)
    return np.einsum("pmkia,pmkib,pmki->pab", J, J, w)


def pose_crb_grid(
    network: Network,
    body: Body,
    R_body2gcs,
    t_mm,
    sigma_theta_rad: float,
    visible=None,
    use_coverage: bool = True,
) -> np.ndarray:
    """Cramér-Rao bound of the body pose at many poses at once, user parameters.

    Parameters as :func:`pose_fisher_grid`.

    Returns
    -------
    ndarray, shape (P, 6, 6)
        Covariance bound of ``[x, y, z (mm), rx, ry, rz (deg)]``; ``inf`` where
        the pose is unobservable.
    """
    F = pose_fisher_grid(network, body, R_body2gcs, t_mm, sigma_theta_rad, visible, use_coverage)
    C = _inv_or_inf(F)
    t = np.asarray(t_mm, dtype=float).reshape(-1, 3)
    R = np.broadcast_to(np.asarray(R_body2gcs, dtype=float).reshape(-1, 3, 3), (len(F), 3, 3))
    # (dphi, dt') -> (dphi, dt): the centroid parametrisation's lever
    c = np.einsum("pij,j->pi", R, body.positions_bcs_mm.mean(axis=0))
    Mx = np.zeros((len(F), 6, 6))
    Mx[:, np.arange(6), np.arange(6)] = 1.0
    Mx[:, 3, 1], Mx[:, 3, 2] = -c[:, 2], c[:, 1]
    Mx[:, 4, 0], Mx[:, 4, 2] = c[:, 2], -c[:, 0]
    Mx[:, 5, 0], Mx[:, 5, 1] = -c[:, 1], c[:, 0]
    finite = np.all(np.isfinite(C), axis=(1, 2))
    Ct = np.where(
        finite[:, None, None],
        Mx @ np.where(finite[:, None, None], C, 0.0) @ np.swapaxes(Mx, 1, 2),
        np.inf,
    )
    del t
    Cu = cov_user_from_tangent(np.where(finite[:, None, None], Ct, 0.0), np.array(R))
    return np.where(finite[:, None, None], Cu, np.inf)


def pose_crb(
    network: Network,
    body: Body,
    pose: Pose,
    sigma_theta_rad: float,
    visible=None,
    use_coverage: bool = True,
) -> np.ndarray:
    """Cramér-Rao bound of one body pose (BCS -> GCS), user parameters.

    Parameters
    ----------
    network, body
    pose : Pose
    sigma_theta_rad : float
        Head-angle standard deviation, rad.
    visible : array_like of bool, shape (M, N), optional
        Which receiver sees which transmitter (combined with the fan test).
    use_coverage : bool
        Also require the coverage models to reach the receivers.

    Returns
    -------
    ndarray, shape (6, 6)
        Bound on the covariance of ``[x, y, z (mm), rx, ry, rz (deg)]``; ``inf``
        if unobservable.
    """
    return pose_crb_grid(network, body, pose.R, pose.t_mm, sigma_theta_rad, visible, use_coverage)[
        0
    ]
