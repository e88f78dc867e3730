"""Planes ``a x + b y + c z + d = 0`` stored as 4-vectors ``(a, b, c, d)``.

A point ``x`` (mm) lies on the plane when ``n . x + d = 0`` with ``n = (a, b, c)``;
with ``|n| = 1`` the signed point-to-plane distance is ``n . x + d`` (mm).
"""

from __future__ import annotations

import numpy as np


def plane_rotated_about_z(plane, theta_rad) -> np.ndarray:
    """Coefficients of a plane after turning it by ``theta`` about +Z (paper eq. 2.2).

    ``(a, b, c, d) -> (a cos - b sin, a sin + b cos, c, d)``

    Parameters
    ----------
    plane : array_like, shape (4,) or (..., 4)
    theta_rad : float or array_like, broadcastable to ``plane[..., 0]``

    Returns
    -------
    ndarray, shape broadcast(plane, theta) + (4,)
    """
    p = np.asarray(plane, dtype=float)
    th = np.asarray(theta_rad, dtype=float)
    c, s = np.cos(th), np.sin(th)
    a, b = p[..., 0], p[..., 1]
    out = np.empty(np.broadcast_shapes(p.shape, th.shape + (4,)))
    out[..., 0] = a * c - b * s
    out[..., 1] = a * s + b * c
    out[..., 2] = p[..., 2]
    out[..., 3] = p[..., 3]
    return out


def plane_in_b_from_plane_in_a(plane_a, R_a2b, t_a2b_mm) -> np.ndarray:
    """Express a plane of frame A in frame B, where ``x_b = R_a2b x_a + t_a2b``.

    ``n_b = R_a2b n_a`` and ``d_b = d_a - n_b . t_a2b`` (paper eq. 3.3).

    Parameters
    ----------
    plane_a : array_like, shape (..., 4)
    R_a2b : array_like, shape (3, 3)
    t_a2b_mm : array_like, shape (3,)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    p = np.asarray(plane_a, dtype=float)
    n_b = p[..., :3] @ np.asarray(R_a2b, dtype=float).T
    d_b = p[..., 3] - n_b @ np.asarray(t_a2b_mm, dtype=float)
    return np.concatenate([n_b, d_b[..., None]], axis=-1)
