"""Petal vertices from edge lines (paper 001, eq. 13-16) and the centre-line bias.

A side's centre line is the average of its two edge lines in ``(theta, rho)``
(eq. 13); a vertex is the intersection of two centre lines (eq. 15-16).  Lines
are ``u cos(theta) + v sin(theta) = rho`` (OpenCV's form; the paper's eq. 14
writes ``+ r = 0``, i.e. the opposite sign of ``r``, and its eq. 15-16 use ours).

Perspective: the average of the two *projected* edges is not the projection of
the bar's 3-D centre line when the bar is tilted to the line of sight.
:func:`centre_line_bias_px` predicts that offset of each vertex from a pose
estimate, so the measurement can subtract it and solve again (one iteration).
"""

from __future__ import annotations

import numpy as np

from dockpose.geometry.transforms import Pose
from dockpose.vision.correspond import (
    bar_edges_mm,
    ideal_px_from_camera_mm,
    line_through,
    lines_through,
)


def align_line(theta, rho, ref_theta):
    """Express ``(theta, rho)`` with the normal closest to ``ref_theta``'s (same line)."""
    if np.cos(theta - ref_theta) < 0:
        return theta + np.pi if theta < ref_theta else theta - np.pi, -rho
    return theta, rho


def centre_line(edge_a, edge_b, origin_px=(0.0, 0.0)) -> tuple[float, float]:
    """Centre line of a bar from its two edges, paper eq. 13.

    Parameters
    ----------
    edge_a, edge_b : (theta_rad, rho_px)
        The bar's two edge lines; their normals are first brought to the same
        orientation (``(theta + pi, -rho)`` is the same line).
    origin_px : (u, v)
        Origin of the polar form in which ``(theta, rho)`` are averaged.  The
        paper averages in the ROI sub-image; for two edges that are not exactly
        parallel the average line depends on the origin at second order, so keep
        it near the bar (e.g. the ROI centre).

    Returns
    -------
    (theta_rad, rho_px)
        In the input's coordinates (origin (0, 0)).
    """
    ou, ov = float(origin_px[0]), float(origin_px[1])
    ta, ra = float(edge_a[0]), float(edge_a[1])
    tb, rb = align_line(float(edge_b[0]), float(edge_b[1]), ta)
    ra -= np.cos(ta) * ou + np.sin(ta) * ov
    rb -= np.cos(tb) * ou + np.sin(tb) * ov
    tm, rm = 0.5 * (ta + tb), 0.5 * (ra + rb)
    return tm, rm + np.cos(tm) * ou + np.sin(tm) * ov


def intersect(line_1, line_2) -> np.ndarray:
    """Intersection ``(u, v)`` of two lines ``(theta, rho)``, paper eq. 15-16.

    Returns NaNs when the lines are (nearly) parallel.
    """
    t1, r1 = line_1
    t2, r2 = line_2
    det = np.cos(t1) * np.sin(t2) - np.sin(t1) * np.cos(t2)
    if abs(det) < 1e-9:
        return np.full(2, np.nan)
    u = (np.sin(t2) * r1 - np.sin(t1) * r2) / det
    v = (np.cos(t1) * r2 - np.cos(t2) * r1) / det
    return np.array([u, v])


def vertices_from_centre_lines(lines) -> np.ndarray:
    """The petal's two vertices from its three side centre lines.

    Parameters
    ----------
    lines : sequence of 3 (theta, rho) or None
        Centre lines of sides 0, 1, 2 (None: not found).

    Returns
    -------
    ndarray, shape (2, 2)
        Vertex ``outline[1]`` (side 0 x side 1) and ``outline[2]`` (side 1 x side 2);
        NaN where a needed side is missing.
    """
    out = np.full((2, 2), np.nan)
    if lines[1] is None:
        return out
    if lines[0] is not None:
        out[0] = intersect(lines[0], lines[1])
    if lines[2] is not None:
        out[1] = intersect(lines[1], lines[2])
    return out


def centre_line_bias_px(K: np.ndarray, petal, M2C: Pose, origin_px=(0.0, 0.0)) -> np.ndarray:
    """Perspective bias of the edge-average vertices, (2, 2) ideal px.

    For the petal at pose ``M2C``, the vertices obtained by averaging the two
    projected edges of each side (eq. 13, 15-16) minus the true projections of
    ``outline[1]`` and ``outline[2]``.  Subtract it from measured vertices.
    ``origin_px`` is the averaging origin of :func:`centre_line`.
    """
    outline = np.asarray(petal.outline_mm, dtype=float).reshape(4, 3)
    edges = bar_edges_mm(outline, float(petal.bar_width_mm))
    e_px = ideal_px_from_camera_mm(K, M2C.apply(edges.reshape(-1, 3))).reshape(3, 2, 2, 2)
    lines = []
    for k in range(3):
        la = line_through(e_px[k, 0, 0], e_px[k, 0, 1])
        lb = line_through(e_px[k, 1, 0], e_px[k, 1, 1])
        lines.append(centre_line(la, lb, origin_px))
    v_avg = vertices_from_centre_lines(lines)
    v_true = ideal_px_from_camera_mm(K, M2C.apply(outline[1:3]))
    return v_avg - v_true


def intersect_many(t1, r1, t2, r2) -> np.ndarray:
    """Vectorised :func:`intersect`: arrays of shape (...) -> points (..., 2); NaN if parallel."""
    det = np.cos(t1) * np.sin(t2) - np.sin(t1) * np.cos(t2)
    bad = np.abs(det) < 1e-9
    det = np.where(bad, 1.0, det)
    u = (np.sin(t2) * r1 - np.sin(t1) * r2) / det
    v = (np.cos(t1) * r2 - np.cos(t2) * r1) / det
    out = np.stack([u, v], axis=-1)
    out[bad] = np.nan
    return out


def centre_line_bias_all_px(K: np.ndarray, geom, M2C: Pose, origins_px=None) -> np.ndarray:
    """:func:`centre_line_bias_px` of every petal at once, (2 n, 2) ideal px.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
    geom : dockpose.vision.correspond.MechanismGeometry
    M2C : Pose
        Estimated mechanism pose in the camera frame.
    origins_px : ndarray, shape (n, 2), optional
        Averaging origin of :func:`centre_line` per petal (default (0, 0)).

    Returns
    -------
    ndarray, shape (2 n, 2)
        Rows as ``geom.vertices_mm``.
    """
    n = geom.n_petals
    e_px = ideal_px_from_camera_mm(K, M2C.apply(geom.edges_mm.reshape(-1, 3)))
    e_px = e_px.reshape(n, 3, 2, 2, 2)
    th, rh = lines_through(e_px[..., 0, :], e_px[..., 1, :])  # (n, 3, 2)
    ta, ra, tb, rb = th[..., 0], rh[..., 0], th[..., 1], rh[..., 1]
    flip = np.cos(tb - ta) < 0
    tb = np.where(flip, np.where(tb < ta, tb + np.pi, tb - np.pi), tb)
    rb = np.where(flip, -rb, rb)
    o = np.zeros((n, 1, 2)) if origins_px is None else np.asarray(origins_px).reshape(n, 1, 2)
    ra = ra - (np.cos(ta) * o[..., 0] + np.sin(ta) * o[..., 1])
    rb = rb - (np.cos(tb) * o[..., 0] + np.sin(tb) * o[..., 1])
    tc, rc = 0.5 * (ta + tb), 0.5 * (ra + rb)  # (n, 3)
    rc = rc + np.cos(tc) * o[..., 0] + np.sin(tc) * o[..., 1]
    v1 = intersect_many(tc[:, 0], rc[:, 0], tc[:, 1], rc[:, 1])
    v2 = intersect_many(tc[:, 1], rc[:, 1], tc[:, 2], rc[:, 2])
    v_avg = np.stack([v1, v2], axis=1).reshape(-1, 2)
    v_true = ideal_px_from_camera_mm(K, M2C.apply(geom.vertices_mm))
    return v_avg - v_true
