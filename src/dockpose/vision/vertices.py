"""Petal vertices from edge lines (paper 001, eq. 13-16) and the centre-line bias.

A side's centre line is the average of its two edge lines in ``(theta, rho)``
(eq. 13); a vertex is the intersection of two centre lines (eq. 15-16).  Lines
are ``u cos(theta) + v sin(theta) = rho`` (OpenCV's form; the paper's eq. 14
writes ``+ r = 0``, i.e. the opposite sign of ``r``, and its eq. 15-16 use ours).

Perspective: the average of the two *projected* edges is not the projection of
the bar's 3-D centre line when the bar is tilted to the line of sight.
:func:`centre_line_bias_px` predicts that offset of each vertex from a pose
estimate, so the measurement can subtract it and solve again (one iteration).

The line algebra is written once, as small compiled functions
(``_align_line``, ``centre_line_kernel``, ``intersect_kernel``) that the
numpy-facing functions here, the per-frame bias kernel and the vertex kernel of
:mod:`dockpose.vision.measure` call.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import NO_DISTORTION, project_point_kernel
from dockpose.vision.correspond import geometry_from_petals, line_through_kernel

_PARALLEL_DET = 1e-9
"""Lines whose ``|sin(theta_1 - theta_2)|`` is below this do not intersect (NaN)."""


@njit(cache=True, nogil=True)
def _align_line(theta, rho, ref_theta):
    """:func:`align_line` on floats."""
    if np.cos(theta - ref_theta) < 0:
        return (theta + np.pi if theta < ref_theta else theta - np.pi), -rho
    return theta, rho


@njit(cache=True, nogil=True)
def centre_line_kernel(ta, ra, tb, rb, ou, ov):
    """:func:`centre_line` on floats: edges ``(ta, ra)``, ``(tb, rb)``, origin ``(ou, ov)``."""
    tb, rb = _align_line(tb, rb, ta)
    ra = ra - (np.cos(ta) * ou + np.sin(ta) * ov)
    rb = rb - (np.cos(tb) * ou + np.sin(tb) * ov)
    tm, rm = 0.5 * (ta + tb), 0.5 * (ra + rb)
    return tm, rm + np.cos(tm) * ou + np.sin(tm) * ov


@njit(cache=True, nogil=True)
def intersect_kernel(t1, r1, t2, r2):
    """:func:`intersect` on floats -> ``(u, v)``; NaN when (nearly) parallel."""
    det = np.cos(t1) * np.sin(t2) - np.sin(t1) * np.cos(t2)
    if abs(det) < _PARALLEL_DET:
        return np.nan, np.nan
    u = (np.sin(t2) * r1 - np.sin(t1) * r2) / det
    v = (np.cos(t1) * r2 - np.cos(t2) * r1) / det
    return u, v


@njit(cache=True, nogil=True)
def _intersect_many_kernel(t1, r1, t2, r2, uv_out):
    """:func:`intersect_kernel` of every element of the (N,) arrays into ``uv_out`` (N, 2)."""
    for i in range(t1.shape[0]):
        uv_out[i, 0], uv_out[i, 1] = intersect_kernel(t1[i], r1[i], t2[i], r2[i])


def align_line(theta, rho, ref_theta):
    """Express ``(theta, rho)`` with the normal closest to ``ref_theta``'s (same line)."""
    return _align_line(float(theta), float(rho), float(ref_theta))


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
    return centre_line_kernel(
        float(edge_a[0]),
        float(edge_a[1]),
        float(edge_b[0]),
        float(edge_b[1]),
        float(origin_px[0]),
        float(origin_px[1]),
    )


def intersect(line_1, line_2) -> np.ndarray:
    """Intersection ``(u, v)`` of two lines ``(theta, rho)``, paper eq. 15-16.

    Returns NaNs when the lines are (nearly) parallel.
    """
    u, v = intersect_kernel(float(line_1[0]), float(line_1[1]), float(line_2[0]), float(line_2[1]))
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
    geom = geometry_from_petals([petal])
    return centre_line_bias_all_px(K, geom, M2C, np.reshape(np.asarray(origin_px), (1, 2)))


def intersect_many(t1, r1, t2, r2) -> np.ndarray:
    """Vectorised :func:`intersect`: arrays of shape (...) -> points (..., 2); NaN if parallel."""
    t1, r1, t2, r2 = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (t1, r1, t2, r2)))
    shape = t1.shape
    flat = [np.ascontiguousarray(a).reshape(-1) for a in (t1, r1, t2, r2)]
    out = np.empty((len(flat[0]), 2))
    _intersect_many_kernel(*flat, out)
    return out.reshape(shape + (2,))


@njit(cache=True, nogil=True)
def centre_line_bias_kernel(
    edges_mm, vertices_mm, base_mm, R, t_mm, K, origins_px, dist, out, out_base
):
    """Bias of every petal: ``edges_mm`` (n, 3, 2, 2, 3), ``vertices_mm`` (2 n, 3) -> ``out``.

    Ideal projection (``dist`` all zero) of the edge ends and vertices by the pose
    ``(R, t_mm)``; per side the two edge lines, their centre line about the
    petal's origin (eq. 13), the intersections (eq. 15-16) minus the projected
    vertices.  ``out_base`` (2 n, 2): for sides 0 and 2, the projected base end
    ``base_mm`` (2 n, 3) minus its foot on the side's centre line (a vector
    along the line's normal).
    """
    tc = np.empty(3)
    rc = np.empty(3)
    for i in range(edges_mm.shape[0]):
        ou, ov = origins_px[i, 0], origins_px[i, 1]
        for k in range(3):
            th0 = rh0 = th1 = rh1 = 0.0
            for e in range(2):
                p, q = edges_mm[i, k, e, 0], edges_mm[i, k, e, 1]
                au, av, _ = project_point_kernel(R, t_mm, K, dist, p[0], p[1], p[2], False)
                bu, bv, _ = project_point_kernel(R, t_mm, K, dist, q[0], q[1], q[2], False)
                if e == 0:
                    th0, rh0 = line_through_kernel(au, av, bu, bv)
                else:
                    th1, rh1 = line_through_kernel(au, av, bu, bv)
            tc[k], rc[k] = centre_line_kernel(th0, rh0, th1, rh1, ou, ov)
        for j in range(2):
            u, v = intersect_kernel(tc[j], rc[j], tc[j + 1], rc[j + 1])
            x = vertices_mm[2 * i + j]
            tu, tv, _ = project_point_kernel(R, t_mm, K, dist, x[0], x[1], x[2], False)
            out[2 * i + j, 0] = u - tu
            out[2 * i + j, 1] = v - tv
            k = 2 * j  # sides 0 and 2
            x = base_mm[2 * i + j]
            bu, bv, _ = project_point_kernel(R, t_mm, K, dist, x[0], x[1], x[2], False)
            d = np.cos(tc[k]) * bu + np.sin(tc[k]) * bv - rc[k]
            out_base[2 * i + j, 0] = d * np.cos(tc[k])
            out_base[2 * i + j, 1] = d * np.sin(tc[k])


def centre_line_bias_all_px(K: np.ndarray, geom, M2C: Pose, origins_px=None) -> np.ndarray:
    """:func:`centre_line_bias_px` of every petal at once, (2 n, 2) ideal px.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Camera intrinsics, px.
    geom : dockpose.vision.correspond.MechanismGeometry
    M2C : Pose
        Estimated mechanism pose in the camera frame, mm.
    origins_px : ndarray, shape (n, 2), optional
        Averaging origin of :func:`centre_line` per petal, px (default (0, 0)).

    Returns
    -------
    ndarray, shape (2 n, 2)
        Rows as ``geom.vertices_mm``, ideal px.
    """
    return centre_line_biases_px(K, geom, M2C, origins_px)[0]


def base_ends_mm(geom) -> np.ndarray:
    """The base ends of sides 0 and 2 of every petal (``outline[0]``, ``outline[3]``), (2 n, 3).

    The geometry's own array (``MechanismGeometry.base_mm``, computed once): not
    to be written to.
    """
    return geom.base_mm


def centre_line_biases_px(K: np.ndarray, geom, M2C: Pose, origins_px=None):
    """Perspective bias of the vertices and of the side lines 0 and 2 at their base ends.

    As :func:`centre_line_bias_all_px`; also, for the centre lines of sides 0
    and 2 (the average of the projected edges), the projected base end
    (:func:`base_ends_mm`) minus its foot on that line: the offset of the
    projected 3D centre line from the measured one at the base, a vector along
    the line's normal (ideal px).

    Returns
    -------
    vertex_bias : ndarray, shape (2 n, 2)
    base_bias : ndarray, shape (2 n, 2)
    """
    n = geom.n_petals
    if origins_px is None:
        o = np.zeros((n, 2))
    else:
        o = np.ascontiguousarray(origins_px, dtype=float).reshape(n, 2)
    out = np.empty((2 * n, 2))
    out_base = np.empty((2 * n, 2))
    centre_line_bias_kernel(
        np.ascontiguousarray(geom.edges_mm, dtype=float).reshape(n, 3, 2, 2, 3),
        np.ascontiguousarray(geom.vertices_mm, dtype=float).reshape(2 * n, 3),
        base_ends_mm(geom).reshape(2 * n, 3),
        np.ascontiguousarray(M2C.R),
        np.ascontiguousarray(M2C.t_mm),
        np.ascontiguousarray(K, dtype=float),
        o,
        NO_DISTORTION,
        out,
        out_base,
    )
    return out, out_base
