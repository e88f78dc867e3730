"""The one uncertainty model of wMPS: Fisher information and Cramér-Rao bounds.

Every head angle carries independent Gaussian noise ``sigma_theta``.  At the
head angle ``theta`` at which plane i of transmitter k passes a point ``x``
(GCS), ``f(theta, x) = n_l(theta) . x_l + d = 0`` with ``x_l = R_k^T (x -
p_k)``, so

    d theta / d x_gcs = - n_gcs(theta) / (d f / d theta),
    d f / d theta = n_lx(theta) y_l - n_ly(theta) x_l          (mm per rad),

and each hit adds ``g g^T / sigma_theta^2`` to the information of ``x``
(:func:`angle_gradients_gcs` gives ``g``).  This is the solver's weighting
(:mod:`dockpose.wmps.solve`): a point-to-plane distance with standard
deviation ``sigma_theta |d f / d theta|``, the rate floored at
``MIN_RATE_MM_PER_RAD``.

A body pose is perturbed on the left, ``x_g = exp([dphi]x) R b + t + dt``:
the tangent 6-vector is ``(dphi (rad, GCS axes), dt (mm))``, rotation first,
about the body origin (:mod:`dockpose.geometry.so3`).  A receiver ``m`` at
``x_m = R b_m + t`` adds ``h h^T / sigma_theta^2`` with ``h = [r_m x g, g]``,
``r_m = R b_m``.  Bounds in the user's ``[x, y, z (mm), rx, ry, rz (deg)]``
(Euler ``R = Rz Ry Rx``) come through
:func:`dockpose.geometry.so3.cov_user_from_tangent`.  Where the information
is singular (too few planes, degenerate geometry) the bound is ``inf`` (never
NaN).

Which planes count: the fan passes the point (the head angle exists), the
transmitter's :class:`~dockpose.wmps.transmitter.CoverageModel` reaches it
(``use_coverage=True``), and an optional ``visible`` mask allows it.

Everything is vectorised over points (one loop over transmitters), so the
layout's accuracy maps (:mod:`dockpose.wmps.layout`, ~10^5 points) use these
same functions.
"""

from __future__ import annotations

import numpy as np

from dockpose.geometry.so3 import cov_user_from_tangent
from dockpose.geometry.transforms import Pose
from dockpose.wmps.body import Body
from dockpose.wmps.network import Network
from dockpose.wmps.solve import MIN_RATE_MM_PER_RAD, RANK_TOL
from dockpose.wmps.transmitter import Transmitter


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


def angle_gradients_gcs(
    tx: Transmitter, x_gcs_mm, use_coverage: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Gradient of each plane's hit head angle with respect to the point.

    Parameters
    ----------
    tx : Transmitter
    x_gcs_mm : array_like, shape (P, 3)
        Points in the GCS, mm.
    use_coverage : bool
        Also require the coverage model to reach the point.

    Returns
    -------
    grad_rad_per_mm : ndarray, shape (2, P, 3)
        ``d theta_i / d x_gcs`` for plane 1 and plane 2, rad/mm; zero where the
        plane does not hit.
    hit : ndarray of bool, shape (2, P)
        Whether plane i hits the point.
    """
    x_g = np.asarray(x_gcs_mm, dtype=float).reshape(-1, 3)
    x_l = tx.lcs_from_gcs(x_g)
    reach = tx.coverage.reaches_lcs(x_l) if use_coverage else np.ones(len(x_g), dtype=bool)
    grads = np.zeros((2, len(x_g), 3))
    hits = np.zeros((2, len(x_g)), dtype=bool)
    for i in (0, 1):
        th = tx.head_angle_of_point_lcs(i, x_l)
        ok = reach & np.isfinite(th)
        th = np.where(ok, th, 0.0)
        n_l = tx.plane_lcs_at(i, th)[:, :3]
        lever = n_l[:, 0] * x_l[:, 1] - n_l[:, 1] * x_l[:, 0]
        lever = np.where(lever < 0, -1.0, 1.0) * np.maximum(np.abs(lever), MIN_RATE_MM_PER_RAD)
        n_g = n_l @ tx.R_lcs2gcs.T
        grads[i] = np.where(ok[:, None], -n_g / lever[:, None], 0.0)
        hits[i] = ok
    return grads, hits


def _sigmas(network: Network, angle_sigma_rad) -> np.ndarray:
    """One head-angle sigma per transmitter, (N,), from a scalar or an (N,) array."""
    return np.broadcast_to(np.asarray(angle_sigma_rad, dtype=float), (len(network),))


def _gradients(network: Network, x, visible, use_coverage):
    """``g`` (P, N, 2, 3) and ``hit`` (P, N, 2) for every point, transmitter and plane."""
    P, N = len(x), len(network)
    g = np.zeros((P, N, 2, 3))
    hit = np.zeros((P, N, 2), dtype=bool)
    for k, tx in enumerate(network):
        gk, hk = angle_gradients_gcs(tx, x, use_coverage)
        g[:, k] = gk.transpose(1, 0, 2)
        hit[:, k] = hk.T
    if visible is not None:
        vis = np.broadcast_to(np.asarray(visible, bool), (P, N))
        hit &= vis[:, :, None]
        g = np.where(hit[..., None], g, 0.0)
    return g, hit


def point_information(
    network: Network, points_gcs_mm, angle_sigma_rad, visible=None, use_coverage: bool = True
) -> np.ndarray:
    """Fisher information of single receivers' GCS coordinates, shape (P, 3, 3), 1/mm^2.

    Parameters
    ----------
    network : Network
    points_gcs_mm : array_like, shape (P, 3)
    angle_sigma_rad : float or array_like, shape (N,)
        Head-angle noise, rad (per transmitter when an array).
    visible : array_like of bool, shape (N,) or (P, N), optional
    use_coverage : bool
    """
    x = np.asarray(points_gcs_mm, dtype=float).reshape(-1, 3)
    g, _ = _gradients(network, x, visible, use_coverage)
    w = 1.0 / _sigmas(network, angle_sigma_rad) ** 2
    return np.einsum("pkia,pkib,k->pab", g, g, w)


def pose_information(
    network: Network,
    body: Body,
    R_body2gcs,
    t_mm,
    angle_sigma_rad,
    visible=None,
    use_coverage: bool = True,
    chunk: int = 4000,
) -> tuple[np.ndarray, np.ndarray]:
    """Fisher information of body poses, tangent ``(dphi, dt)`` about the body origin.

    Parameters
    ----------
    network, body
    R_body2gcs : array_like, shape (3, 3) or (P, 3, 3)
    t_mm : array_like, shape (3,) or (P, 3)
        Body origin in the GCS, mm.
    angle_sigma_rad : float or array_like, shape (N,)
    visible : array_like of bool, shape (M, N) or (P, M, N), optional
        Which receiver sees which transmitter (combined with the fan test).
    use_coverage : bool
    chunk : int
        Poses processed at once (memory bound).

    Returns
    -------
    info : ndarray, shape (P, 6, 6)
        In ``(dphi_x, dphi_y, dphi_z (rad), dt_x, dt_y, dt_z (mm))``.
    n_tx_per_receiver : ndarray of int, shape (P, M)
        Transmitters whose both planes reach each receiver.
    """
    t = np.asarray(t_mm, dtype=float).reshape(-1, 3)
    R = np.asarray(R_body2gcs, dtype=float).reshape(-1, 3, 3)
    P = max(len(t), len(R))
    t = np.broadcast_to(t, (P, 3))
    R = np.broadcast_to(R, (P, 3, 3))
    M, N = len(body), len(network)
    vis = None if visible is None else np.broadcast_to(np.asarray(visible, bool), (P, M, N))
    w = 1.0 / _sigmas(network, angle_sigma_rad) ** 2
    info = np.zeros((P, 6, 6))
    counts = np.zeros((P, M), dtype=int)
    for s in range(0, P, chunk):
        sl = slice(s, min(s + chunk, P))
        r = np.einsum("pij,mj->pmi", R[sl], body.positions_bcs_mm)  # (p, M, 3) lever arms
        x = (r + t[sl, None, :]).reshape(-1, 3)
        v = None if vis is None else vis[sl].reshape(-1, N)
        g, hit = _gradients(network, x, v, use_coverage)
        g = g.reshape(len(r), M, N, 2, 3)
        counts[sl] = (hit[..., 0] & hit[..., 1]).reshape(len(r), M, N).sum(axis=2)
        h = np.concatenate([np.cross(r[:, :, None, None, :], g), g], axis=-1)  # (p,M,N,2,6)
        info[sl] = np.einsum("pmkia,pmkib,k->pab", h, h, w)
    return info, counts


def covariance_from_information(info, rel_tol: float = RANK_TOL) -> tuple[np.ndarray, np.ndarray]:
    """Invert stacked information matrices; ``inf`` where (nearly) singular.

    Parameters
    ----------
    info : ndarray, shape (..., p, p)
    rel_tol : float
        Singular: the smallest eigenvalue of the diagonally scaled matrix is
        below ``rel_tol`` times the largest, or a diagonal entry is zero (the
        quantity is not determined there).  The solver's rank rule.

    Returns
    -------
    cov : ndarray, shape (..., p, p)
        Every entry ``inf`` where singular.
    ok : ndarray of bool, shape (...)
    """
    F = np.asarray(info, dtype=float)
    d = np.sqrt(np.clip(np.diagonal(F, axis1=-2, axis2=-1), 0.0, None))
    ok_d = np.all(d > 0, axis=-1)
    dd = np.where(d > 0, d, 1.0)
    Fs = F / (dd[..., :, None] * dd[..., None, :])
    lam, V = np.linalg.eigh(Fs)
    ok = ok_d & (lam[..., 0] > rel_tol * np.maximum(lam[..., -1], 1e-300))
    lam_safe = np.where(lam > 0, lam, 1.0)
    inv = (V / lam_safe[..., None, :]) @ np.swapaxes(V, -1, -2)
    inv = inv / (dd[..., :, None] * dd[..., None, :])
    return np.where(ok[..., None, None], inv, np.inf), ok


def rss_sigma(cov, block: slice = slice(0, 3)) -> np.ndarray:
    """Root-sum-square 1-sigma of a block of a covariance stack (..., p, p): sqrt(trace)."""
    c = np.asarray(cov)[..., block, block]
    return np.sqrt(np.einsum("...ii->...", c))


#: Blocks of the pose tangent 6-vector ``(dphi, dt)``.
ROTATION_BLOCK = slice(0, 3)
POSITION_BLOCK = slice(3, 6)


def point_crb(
    network: Network, points_gcs_mm, angle_sigma_rad: float, visible=None, use_coverage=True
) -> np.ndarray:
    """Cramér-Rao bound of a single receiver's GCS position (vectorised over points).

    Parameters
    ----------
    network : Network
    points_gcs_mm : array_like, shape (3,) or (P, 3)
    angle_sigma_rad : float or array_like, shape (N,)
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
    C, _ = covariance_from_information(
        point_information(network, xx, angle_sigma_rad, vis, use_coverage)
    )
    return C[0] if single else C


def pose_crb_grid(
    network: Network,
    body: Body,
    R_body2gcs,
    t_mm,
    angle_sigma_rad: float,
    visible=None,
    use_coverage: bool = True,
) -> np.ndarray:
    """Cramér-Rao bound of the body pose at many poses at once, user parameters.

    Parameters as :func:`pose_information`.

    Returns
    -------
    ndarray, shape (P, 6, 6)
        Covariance bound of ``[x, y, z (mm), rx, ry, rz (deg)]``; ``inf`` where
        the pose is unobservable.
    """
    F, _ = pose_information(network, body, R_body2gcs, t_mm, angle_sigma_rad, visible, use_coverage)
    C, ok = covariance_from_information(F)
    R = np.broadcast_to(np.asarray(R_body2gcs, dtype=float).reshape(-1, 3, 3), (len(F), 3, 3))
    Cu = cov_user_from_tangent(np.where(ok[:, None, None], C, 0.0), np.ascontiguousarray(R))
    return np.where(ok[:, None, None], Cu, np.inf)


def pose_crb(
    network: Network,
    body: Body,
    pose: Pose,
    angle_sigma_rad: float,
    visible=None,
    use_coverage: bool = True,
) -> np.ndarray:
    """Cramér-Rao bound of one body pose (BCS -> GCS), user parameters.

    Parameters
    ----------
    network, body
    pose : Pose
    angle_sigma_rad : float or array_like, shape (N,)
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
    return pose_crb_grid(network, body, pose.R, pose.t_mm, angle_sigma_rad, visible, use_coverage)[
        0
    ]
