"""Noise model of the petal vertices, and the chi-square test every reported pose passes.

Right or silent: a mechanism's pose is reported only when the residuals of its
vertices, whitened with their modelled covariance, pass a chi-square test at
99.9 %; the covariance reported is the one that test supports.  See
``docs/vision-uncertainty.md`` for the whole model; the pieces here:

Edge lines
    Each bar edge is a total-least-squares line through K edge points
    (:mod:`dockpose.vision.lines`).  With the points' scatter about the line
    ``s^2 = sum r_k^2 / (K - 2)`` (measured in *this* frame, so noise, blur and
    contrast of the image set it, not a constant), the along-line coordinates
    ``t_k`` of the points, their mean ``t_c`` and spread ``S = sum (t_k - t_c)^2``,
    the line ``u cos(theta) + v sin(theta) = rho`` has
    ``var(theta) = s^2 / S``, ``cov(theta, rho) = t_c s^2 / S`` and
    ``var(rho) = s^2 / K + t_c^2 s^2 / S`` (:func:`edge_line_cov_kernel`).
    Residuals correlated along the edge (a wiggle of a real edge, a slight bend
    left by a lens model, noise smoothed before sampling) carry less
    information than independent ones: ``s^2`` is inflated by the AR(1) factor
    ``(1 + rho_1) / (1 - rho_1)`` of the residuals' lag-1 correlation ``rho_1``
    (corrected for its small-sample bias for a fitted line and clipped to
    [-0.5, 0.9]: a clip at 0 made every edge's variance 13-19 % too large for
    20-40 independent points; now 5-11 %, the factor being convex in the
    estimate).
Centre lines and vertices
    A side's centre line is the average of its two edge lines (eq. 13), a vertex
    the intersection of two centre lines (eq. 15-16); both are propagated to
    first order (:func:`petal_vertex_cov_kernel`).  The vertices lie beyond the
    sampled ranges of the edges, so the lines' angle errors, extrapolated, are
    most of their error; and the two vertices of a petal share the centre line
    of side 2, so their errors are correlated: the result is a 4x4 covariance
    per petal.
The test
    :func:`chi2_test` takes the whitened squared residual of a fit with ``2N - 6``
    degrees of freedom (``N`` vertices) and its 99.9 % quantile;
    :func:`frame_test` also tests the frame's pooled statistic (both
    mechanisms), and :func:`variance_factor` combines them into the
    a-posteriori variance factor of the frame.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from dockpose.geometry.linalg_kernels import cholesky_kernel, scaled_inverse_spd_kernel
from dockpose.vision.pnp import gls_refine_kernel
from dockpose.vision.vertices import centre_line_kernel, intersect_kernel

__all__ = [
    "CHI2_LEVEL",
    "bar_width_residuals",
    "bar_width_residuals_kernel",
    "chi2_quantile",
    "chi2_test",
    "edge_line_cov_kernel",
    "edge_line_covariances",
    "frame_test",
    "info_matrix_kernel",
    "information_matrix",
    "mechanism_variance_factors",
    "mechanism_gls_kernel",
    "mechanism_gls_lines_kernel",
    "obs_cov_of_petal",
    "obs_covs_of_full_petals",
    "petal_obs_cov_kernel",
    "petal_vertex_cov_kernel",
    "petal_vertex_covariances",
    "pool_few_point_edges",
    "variance_factor",
    "vertex_cov_from_sigma",
    "vertex_cov_of_petal",
    "vertex_covs_of_full_petals",
    "widened_obs_covs",
]

AR1_INFLATION = True
"""Inflate each edge line's variance for the lag-1 correlation of its residuals (see the module)."""
AR1_MAX_RHO = 0.9
"""Largest lag-1 correlation used (a factor of 19 on the variance)."""
AR1_MIN_RHO = -0.5
"""Smallest lag-1 correlation used (a factor of 1/3).  Not 0: the estimate for
independent residuals scatters about 0 by ``1 / sqrt(K)``, and a clip at 0 kept
only its positive half, which made every edge's variance 13-19 % too large on
average for 20-40 independent points (5-11 % without the clip: the factor is
convex in the estimate)."""

CHI2_LEVEL = 0.999
"""Confidence level of the consistency test (a consistent pose fails it 0.1 % of the time)."""

FEW_POINTS_DOF = 4
"""Degrees of freedom (points less 2) up to which an edge's own scatter is not trusted alone.

An edge's ``s^2`` with ``nu`` degrees of freedom scatters as ``sigma^2 chi2_nu /
nu``, and the weight ``1 / s^2`` it gives is on average ``nu / (nu - 2)`` times
the true one: infinite for ``nu <= 2``, twice for ``nu = 4`` (a short tip bar
under blur has 3-6 points, and one with a scatter of 0.002 px took a petal's
weight).  Such an edge's scatter is floored by its petal's pooled one
(:func:`pool_few_point_edges`)."""


@njit(cache=True, nogil=True)
def edge_line_cov_kernel(pts, w, nx, ny, out):
    """Covariance of one TLS edge line from its points.

    Parameters
    ----------
    pts : ndarray, shape (K, 2)
        Edge points in order along the edge, ideal px (anything where ``w <= 0``).
    w : ndarray, shape (K,)
        > 0 for the accepted points.
    nx, ny : float
        Unit normal of the fitted line (``theta = atan2(ny, nx)``).
    out : ndarray, shape (3,)
        Filled with ``(var_theta rad^2, cov_theta_rho rad px, var_rho px^2)`` of the
        line ``u cos(theta) + v sin(theta) = rho``; NaN with fewer than 3 points.
    """
    n = 0
    su = sv = 0.0
    for k in range(w.shape[0]):
        if w[k] > 0.0:
            n += 1
            su += pts[k, 0]
            sv += pts[k, 1]
    if n < 3:
        out[0] = out[1] = out[2] = np.nan
        return
    mu, mv = su / n, sv / n
    # along-line coordinate t = d . p with d = (-ny, nx); residual r = n . (p - m)
    tc = -ny * mu + nx * mv
    S = 0.0
    rr = 0.0
    r1 = 0.0  # lag-1 products of consecutive points' residuals
    r_prev = 0.0
    have_prev = False
    for k in range(w.shape[0]):
        if w[k] > 0.0:
            du, dv = pts[k, 0] - mu, pts[k, 1] - mv
            t = -ny * du + nx * dv
            r = nx * du + ny * dv
            S += t * t
            rr += r * r
            if have_prev:
                r1 += r * r_prev
            r_prev, have_prev = r, True
        else:
            have_prev = False
    s2 = rr / (n - 2)
    # residuals correlated along the edge (a wiggle, a bend, smoothed noise) carry
    # less information than independent ones: the AR(1) variance inflation
    if rr > 0.0 and AR1_INFLATION:
        rho = r1 / rr
        # the estimate's bias for n residuals of a fitted line (an offset and a
        # slope removed; Kendall's (1 + 3 rho) / n is for an offset alone and
        # leaves -1/n for a line): unbiased within 0.01 from 30 points
        rho += (2.0 + 4.0 * rho) / n
        rho = min(max(rho, AR1_MIN_RHO), AR1_MAX_RHO)
        s2 *= (1.0 + rho) / (1.0 - rho)
    if not S > 0.0:
        out[0] = out[1] = out[2] = np.nan
        return
    out[0] = s2 / S
    out[1] = tc * s2 / S
    out[2] = s2 / n + tc * tc * s2 / S


@njit(cache=True, nogil=True)
def _edge_line_covs_kernel(pts, normal, out):
    w = np.empty(pts.shape[1])
    for e in range(pts.shape[0]):
        for k in range(pts.shape[1]):  # NaN points are rejected ones
            w[k] = 1.0 if np.isfinite(pts[e, k, 0]) and np.isfinite(pts[e, k, 1]) else 0.0
        edge_line_cov_kernel(pts[e], w, normal[e, 0], normal[e, 1], out[e])


def edge_line_covariances(points_px, normal) -> np.ndarray:
    """Line covariances of several TLS edge fits (:func:`edge_line_cov_kernel`).

    Parameters
    ----------
    points_px : array_like, shape (E, K, 2)
        Edge points of each line, ideal px; NaN for rejected points.
    normal : array_like, shape (E, 2)
        Unit normals of the fitted lines.

    Returns
    -------
    ndarray, shape (E, 3)
        ``(var_theta, cov_theta_rho, var_rho)`` per line (rad, px); NaN rows for
        lines with fewer than 3 points.
    """
    pts = np.ascontiguousarray(points_px, dtype=float)
    E = pts.shape[0]
    out = np.empty((E, 3))
    _edge_line_covs_kernel(
        pts.reshape(E, -1, 2), np.ascontiguousarray(normal, dtype=float).reshape(E, 2), out
    )
    return out


@njit(cache=True, nogil=True)
def _few_point_floor_kernel(pts, normal, groups, max_dof, line_cov):
    """:func:`pool_few_point_edges` on its arrays (``line_cov`` scaled in place)."""
    E, K = pts.shape[0], pts.shape[1]
    n_groups = 0
    for e in range(E):
        n_groups = max(n_groups, groups[e] + 1)
    s2 = np.zeros(E)  # each edge's scatter as its covariance holds it (inflated)
    nu = np.zeros(E)
    g_ss = np.zeros(n_groups)
    g_nu = np.zeros(n_groups)
    for e in range(E):
        n = 0
        su = sv = 0.0
        for k in range(K):
            if np.isfinite(pts[e, k, 0]) and np.isfinite(pts[e, k, 1]):
                n += 1
                su += pts[e, k, 0]
                sv += pts[e, k, 1]
        if n < 3 or not (np.isfinite(line_cov[e, 0]) and line_cov[e, 0] > 0.0):
            continue
        mu, mv = su / n, sv / n
        S = 0.0  # spread along the line (var_theta = s^2 / S)
        for k in range(K):
            if np.isfinite(pts[e, k, 0]) and np.isfinite(pts[e, k, 1]):
                t = -normal[e, 1] * (pts[e, k, 0] - mu) + normal[e, 0] * (pts[e, k, 1] - mv)
                S += t * t
        s2[e] = line_cov[e, 0] * S
        nu[e] = n - 2.0
        g = groups[e]
        if g >= 0:
            g_ss[g] += s2[e] * nu[e]
            g_nu[g] += nu[e]
    for e in range(E):
        g = groups[e]
        if g < 0 or nu[e] <= 0.0 or nu[e] > max_dof or not s2[e] > 0.0:
            continue
        others = g_nu[g] - nu[e]
        if others <= 0.0:
            continue
        pooled = (g_ss[g] - s2[e] * nu[e]) / others  # the petal's other edges
        if pooled > s2[e]:
            f = pooled / s2[e]
            for c in range(line_cov.shape[1]):
                line_cov[e, c] *= f


def pool_few_point_edges(points_px, normal, groups, line_cov, max_dof: int = FEW_POINTS_DOF):
    """Floor the line covariance of each few-point edge by its petal's pooled scatter.

    An edge with ``n - 2 <= max_dof`` degrees of freedom (:data:`FEW_POINTS_DOF`)
    whose scatter ``s^2`` (as its covariance holds it, with its lag-1
    inflation) is below that of the petal's other edges (pooled, weighted by
    their degrees of freedom) has its covariance scaled up to it: the same
    blur, contrast and noise make all of a petal's edges, and the longer ones
    measure them better.  Every entry of an edge's covariance is proportional
    to its ``s^2`` (:func:`edge_line_cov_kernel`).  Edges with more points, or
    more scatter than their petal's, are left as they are.

    Parameters
    ----------
    points_px : array_like, shape (E, K, 2)
        The points the lines were fitted to, NaN where rejected.
    normal : array_like, shape (E, 2)
        The fitted lines' unit normals.
    groups : array_like of int, shape (E,)
        Each edge's petal (negative: not pooled).
    line_cov : ndarray, shape (E, C)
        The edges' line covariances (:func:`edge_line_covariances`), scaled in place.
    max_dof : int

    Returns
    -------
    ndarray
        ``line_cov``.
    """
    pts = np.ascontiguousarray(points_px, dtype=float)
    E = pts.shape[0]
    if E == 0:
        return line_cov
    _few_point_floor_kernel(
        pts.reshape(E, -1, 2),
        np.ascontiguousarray(normal, dtype=float).reshape(E, 2),
        np.ascontiguousarray(groups, dtype=np.int64).reshape(E),
        float(max_dof),
        line_cov,
    )
    return line_cov


@njit(cache=True, nogil=True)
def petal_obs_cov_kernel(normal, offset, line_cov, side_ok, ou, ov, base_px, out):
    """Covariance of a petal's two vertices and two side lines from its six edge lines.

    The observations are the two vertices (eq. 13, 15-16) and, for the side
    lines 0 and 2, the signed distance ``d = n . B - rho`` of the side's centre
    line from a point ``B`` near the side's base end (``base_px``): with the
    vertices alone the direction of those sides is lost, and on a petal whose
    tip bar is short it is the best measured quantity of the petal.

    Parameters
    ----------
    normal : ndarray, shape (6, 2)
        Unit normals of the edges; rows ``2 k, 2 k + 1`` are side k's two edges.
    offset : ndarray, shape (6,)
        ``normal . p = offset``, ideal px.
    line_cov : ndarray, shape (6, 3)
        Each edge's ``(var_theta, cov_theta_rho, var_rho)`` (:func:`edge_line_cov_kernel`).
    side_ok : ndarray of bool, shape (3,)
        Sides whose centre line exists.
    ou, ov : float
        Origin about which the centre lines are averaged (eq. 13), px.
    base_px : ndarray, shape (2, 2)
        The points ``B`` of sides 0 and 2 (e.g. the predicted images of
        ``outline[0]`` and ``outline[3]``), px.
    out : ndarray, shape (6, 6)
        Covariance of ``(u0, v0, u1, v1, d0, d2)``: vertex ``outline[1]`` (sides
        0 x 1), then ``outline[2]`` (sides 1 x 2), px^2, then the distances of
        sides 0 and 2, px.  Rows and columns of an observation that cannot be
        formed are NaN.
    """
    th = np.empty(3)
    rh = np.empty(3)
    C = np.zeros((3, 2, 2))  # per side, covariance of (theta, rho) of its centre line
    for k in range(3):
        if not side_ok[k]:
            th[k] = rh[k] = np.nan
            continue
        a, b = 2 * k, 2 * k + 1
        ta = np.arctan2(normal[a, 1], normal[a, 0])
        tb = np.arctan2(normal[b, 1], normal[b, 0])
        th[k], rh[k] = centre_line_kernel(ta, offset[a], tb, offset[b], ou, ov)
        # edge b expressed with the normal closest to edge a's (the flip of eq. 13)
        sb = -1.0 if np.cos(tb - ta) < 0.0 else 1.0
        # d(theta_m, rho_m) / d(theta_e, rho_e) for e = a, b; t_x(o) = d_x . o
        ta_o = -np.sin(ta) * ou + np.cos(ta) * ov
        tb_o = sb * (-np.sin(tb) * ou + np.cos(tb) * ov)
        tm_o = -np.sin(th[k]) * ou + np.cos(th[k]) * ov
        for i in range(2):
            # (theta, rho) of the edge as averaged: (theta (+ pi), s rho)
            e, s, te = (a, 1.0, ta_o) if i == 0 else (b, sb, tb_o)
            vt, ctr, vr = line_cov[e, 0], s * line_cov[e, 1], line_cov[e, 2]
            j00, j10, j11 = 0.5, 0.5 * (tm_o - te), 0.5  # J = [[j00, 0], [j10, j11]]
            C[k, 0, 0] += j00 * j00 * vt
            C[k, 0, 1] += j00 * (j10 * vt + j11 * ctr)
            C[k, 1, 1] += j10 * j10 * vt + 2.0 * j10 * j11 * ctr + j11 * j11 * vr
        C[k, 1, 0] = C[k, 0, 1]
    # G (6, 6): d(u0, v0, u1, v1, d0, d2) / d(theta_0, rho_0, .., theta_2, rho_2)
    G = np.zeros((6, 6))
    good = np.zeros(4, dtype=np.bool_)
    for j in range(2):
        k1, k2 = j, j + 1
        if not (side_ok[k1] and side_ok[k2]):
            continue
        u, v = intersect_kernel(th[k1], rh[k1], th[k2], rh[k2])
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        good[j] = True
        c1, s1, c2, s2 = np.cos(th[k1]), np.sin(th[k1]), np.cos(th[k2]), np.sin(th[k2])
        det = c1 * s2 - s1 * c2
        t1 = -s1 * u + c1 * v
        t2 = -s2 * u + c2 * v
        # n_i . dv = drho_i - t_i dtheta_i;  N^-1 = [[s2, -s1], [-c2, c1]] / det
        G[2 * j, 2 * k1] = -s2 * t1 / det
        G[2 * j, 2 * k1 + 1] = s2 / det
        G[2 * j, 2 * k2] = s1 * t2 / det
        G[2 * j, 2 * k2 + 1] = -s1 / det
        G[2 * j + 1, 2 * k1] = c2 * t1 / det
        G[2 * j + 1, 2 * k1 + 1] = -c2 / det
        G[2 * j + 1, 2 * k2] = -c1 * t2 / det
        G[2 * j + 1, 2 * k2 + 1] = c1 / det
    # d = n(theta) . B - rho: dd/dtheta = t(B) (along-line coordinate), dd/drho = -1
    for j, k in ((0, 0), (1, 2)):
        if side_ok[k] and np.isfinite(base_px[j, 0]) and np.isfinite(base_px[j, 1]):
            good[2 + j] = True
            G[4 + j, 2 * k] = -np.sin(th[k]) * base_px[j, 0] + np.cos(th[k]) * base_px[j, 1]
            G[4 + j, 2 * k + 1] = -1.0
    slot = np.array([0, 0, 1, 1, 2, 3])
    for r in range(6):
        for c in range(6):
            if not (good[slot[r]] and good[slot[c]]):
                out[r, c] = np.nan
                continue
            acc = 0.0
            for k in range(3):
                if not side_ok[k]:
                    continue
                for p in range(2):
                    for q in range(2):
                        acc += G[r, 2 * k + p] * C[k, p, q] * G[c, 2 * k + q]
            out[r, c] = acc


@njit(cache=True, nogil=True)
def petal_vertex_cov_kernel(normal, offset, line_cov, side_ok, ou, ov, out):
    """The vertices' 4x4 block of :func:`petal_obs_cov_kernel` (no side-line distances)."""
    base = np.full((2, 2), np.nan)
    full = np.empty((6, 6))
    petal_obs_cov_kernel(normal, offset, line_cov, side_ok, ou, ov, base, full)
    for r in range(4):
        for c in range(4):
            out[r, c] = full[r, c]


@njit(cache=True, nogil=True)
def _petal_vertex_covs_kernel(normal, offset, line_cov, side_ok, origins, out):
    for m in range(origins.shape[0]):
        petal_vertex_cov_kernel(
            normal[6 * m : 6 * m + 6],
            offset[6 * m : 6 * m + 6],
            line_cov[6 * m : 6 * m + 6],
            side_ok[m],
            origins[m, 0],
            origins[m, 1],
            out[m],
        )


def petal_vertex_covariances(normal, offset, line_cov, side_ok, origins_px) -> np.ndarray:
    """4x4 vertex covariances of M petals (:func:`petal_vertex_cov_kernel`).

    Parameters
    ----------
    normal : array_like, shape (6 M, 2)
    offset : array_like, shape (6 M,)
    line_cov : array_like, shape (6 M, 3)
    side_ok : array_like of bool, shape (M, 3)
    origins_px : array_like, shape (M, 2)

    Returns
    -------
    ndarray, shape (M, 4, 4)
        px^2; NaN rows/columns for vertices that cannot be formed.
    """
    o = np.ascontiguousarray(origins_px, dtype=float).reshape(-1, 2)
    M = o.shape[0]
    out = np.empty((M, 4, 4))
    _petal_vertex_covs_kernel(
        np.ascontiguousarray(normal, dtype=float).reshape(6 * M, 2),
        np.ascontiguousarray(offset, dtype=float).reshape(6 * M),
        np.ascontiguousarray(line_cov, dtype=float).reshape(6 * M, 3),
        np.ascontiguousarray(side_ok, dtype=np.bool_).reshape(M, 3),
        o,
        out,
    )
    return out


def vertex_cov_from_sigma(sigma_px) -> np.ndarray:
    """Per-petal 4x4 covariances from independent per-vertex sigmas (no correlation).

    Parameters
    ----------
    sigma_px : array_like, shape (2 M,)
        Standard deviation of each coordinate of each vertex, px (NaN: missing).

    Returns
    -------
    ndarray, shape (M, 4, 4)
    """
    s = np.asarray(sigma_px, dtype=float).reshape(-1, 2)
    out = np.zeros((len(s), 4, 4))
    var = np.repeat(s**2, 2, axis=1)  # (M, 4): u0 v0 u1 v1
    idx = np.arange(4)
    out[:, idx, idx] = var
    bad = ~np.isfinite(var)
    out[bad[:, :, None] | bad[:, None, :]] = np.nan
    return out


@lru_cache(maxsize=256)
def chi2_quantile(dof: int, level: float = CHI2_LEVEL) -> float:
    """Quantile of the chi-square distribution (cached; scipy imported on first use)."""
    from scipy.stats import chi2

    return float(chi2.ppf(level, dof))


def chi2_test(chi2: float, dof: int, level: float = CHI2_LEVEL) -> bool:
    """Whether a whitened squared residual ``chi2`` with ``dof`` degrees of freedom passes.

    A fit with no redundancy (``dof <= 0``) cannot be tested and does not pass.
    """
    if dof <= 0 or not math.isfinite(chi2):
        return False
    return chi2 <= chi2_quantile(int(dof), level)


def frame_test(chi2s, dofs, level: float = CHI2_LEVEL) -> bool:
    """The frame's test: every fit passes :func:`chi2_test`, and so does their pooled sum.

    With 2N - 6 = 6 degrees of freedom a single mechanism's test has little
    power against noise a few times the model's (chi-square 6 times 16 stays
    below the 99.9 % quantile 3.5 % of the time); pooled over the frame's two
    mechanisms (12 degrees of freedom) it passes 0.1 % of the time.  A
    consistent frame fails one of the three tests at most 0.3 % of the time.
    """
    if not all(chi2_test(c, d, level) for c, d in zip(chi2s, dofs, strict=True)):
        return False
    return chi2_test(float(sum(chi2s)), int(sum(dofs)), level)


def variance_factor(chi2s, dofs, floor: float = 1.0) -> float:
    """The a-posteriori variance factor of a frame, never below ``floor``.

    ``max(floor, sum chi2 / sum dof)`` over the frame's fits (e.g. both
    mechanisms): with 2N - 6 = 6 degrees of freedom per mechanism one fit's
    factor scatters by a factor of about 3 (chi-square 6 / 6 between 0.2 and
    2.4 in 95 % of frames), pooling the two halves that.  Scaling the model
    covariance by it keeps a frame whose noise exceeds the model honest; the
    floor keeps a frame that happens to fit well from claiming more than the
    model.
    """
    dof = float(sum(dofs))
    if dof <= 0:
        return float("nan")
    return max(floor, float(sum(chi2s)) / dof)


def mechanism_variance_factors(chi2s, dofs, floor: float = 1.0) -> tuple[float, ...]:
    """Each fit's a-posteriori variance factor: ``max(floor, pooled, chi2_m / dof_m)``.

    The pooled factor (:func:`variance_factor`) scatters less, but it lets one
    mechanism's excess hide behind the other's good fit: the two are at
    different distances, with different bar widths in px, and blur, low
    contrast or noise can take one beyond the model and not the other (a
    passive mechanism at chi2/dof 1.8 beside an active one at 0.5 pooled to
    1.05, and its pose was reported 6.5 sd off).  With the side lines each
    mechanism has 12 or more degrees of freedom, so its own factor scatters by
    about +-40 % (95 %), and it only ever raises the pooled one.
    """
    pooled = variance_factor(chi2s, dofs, floor)
    out = []
    for c, d in zip(chi2s, dofs, strict=True):
        own = float(c) / float(d) if d > 0 else float("nan")
        out.append(max(pooled, own) if math.isfinite(own) else pooled)
    return tuple(out)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _ideal_px_kernel(X, R, t, K):
    """Pinhole image (no distortion) of one point ``X`` (mm, object frame) at ``R, t``."""
    x = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + t[0]
    y = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + t[1]
    z = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + t[2]
    return K[0, 0] * x / z + K[0, 1] * y / z + K[0, 2], K[1, 1] * y / z + K[1, 2]


@njit(cache=True, nogil=True)
def bar_width_residuals_kernel(normal, offset, line_cov, edges_mm, R, t, K, found, r_out, var_out):
    """Each bar's measured width minus its width at a pose, and the variance of that residual.

    For side ``k`` of petal ``m`` (edges ``6 m + 2 k`` and ``6 m + 2 k + 1``):
    at the point ``p`` of the first edge line at the centroid of its points
    (``t_c = cov(theta, rho) / var(theta)``, :func:`edge_line_cov_kernel`), the
    distance to the second line along the first's normal, against the same
    distance between the images of the bar's two 3-D edges (``edges_mm``,
    straight lines in ideal px).  Its variance is the two lines' offset
    variances at ``p`` (the first's is ``s^2 / K`` there).  Only the sides the
    found vertices use are tested (side 0 with vertex ``2 m``, side 2 with
    ``2 m + 1``, side 1 with either); one without both lines, or whose lines
    cross at more than 60 deg, gets NaN too.

    Parameters
    ----------
    normal, offset, line_cov : ndarray, shapes (6 M, 2), (6 M,), (6 M, 3)
        The measured edge lines (ideal px) in side order, NaN where not fitted.
    edges_mm : ndarray, shape (M, 3, 2, 2, 3)
        The bars' edges, ``[petal, side, edge, end, xyz]`` (``MechanismGeometry.edges_mm``).
    R, t : ndarray, shapes (3, 3), (3,)
        Object to camera, mm.
    K : ndarray, shape (3, 3)
    found : ndarray of bool, shape (2 M,)
        The vertices used.
    r_out, var_out : ndarray, shape (M, 3)
        Filled with the residual (px) and its variance (px^2).

    Returns
    -------
    (n_tested, largest r^2 / var) : (int, float)
    """
    M = edges_mm.shape[0]
    n_tested = 0
    z2_max = 0.0
    for m in range(M):
        for k in range(3):
            r_out[m, k] = np.nan
            var_out[m, k] = np.nan
            f0, f1 = found[2 * m], found[2 * m + 1]
            if not ((k == 0 and f0) or (k == 1 and (f0 or f1)) or (k == 2 and f1)):
                continue
            a = 6 * m + 2 * k
            b = a + 1
            good = True
            for e in (a, b):
                for c in range(3):
                    if not np.isfinite(line_cov[e, c]):
                        good = False
                if not (np.isfinite(offset[e]) and np.isfinite(normal[e, 0])):
                    good = False
            if not good or not line_cov[a, 0] > 0.0:
                continue
            nax, nay = normal[a, 0], normal[a, 1]
            tc = line_cov[a, 1] / line_cov[a, 0]
            px = offset[a] * nax - tc * nay
            py = offset[a] * nay + tc * nax
            nbx, nby = normal[b, 0], normal[b, 1]
            den = nbx * nax + nby * nay
            if abs(den) < 0.5:
                continue
            s_b = (offset[b] - (nbx * px + nby * py)) / den
            va = line_cov[a, 2] - 2.0 * tc * line_cov[a, 1] + tc * tc * line_cov[a, 0]
            tb = -nby * px + nbx * py
            vb = line_cov[b, 2] - 2.0 * tb * line_cov[b, 1] + tb * tb * line_cov[b, 0]
            s_pred = np.empty(2)
            for e in range(2):
                u0, v0 = _ideal_px_kernel(edges_mm[m, k, e, 0], R, t, K)
                u1, v1 = _ideal_px_kernel(edges_mm[m, k, e, 1], R, t, K)
                length = math.hypot(u1 - u0, v1 - v0)
                qx, qy = -(v1 - v0) / length, (u1 - u0) / length
                d = qx * nax + qy * nay
                if not abs(d) >= 0.5:
                    good = False
                    break
                s_pred[e] = (qx * u0 + qy * v0 - (qx * px + qy * py)) / d
            if not good:
                continue
            r = abs(s_b) - abs(s_pred[1] - s_pred[0])
            v = va + vb / (den * den)
            if not (v > 0.0 and np.isfinite(r)):
                continue
            r_out[m, k] = r
            var_out[m, k] = v
            n_tested += 1
            z2_max = max(z2_max, r * r / v)
    return n_tested, z2_max


def bar_width_residuals(normal, offset, line_cov, edges_mm, M2C, K, found=None):
    """:func:`bar_width_residuals_kernel` of M petals at the pose ``M2C``.

    Parameters
    ----------
    normal, offset, line_cov : array_like, shapes (M, 6, 2), (M, 6), (M, 6, 3)
        Each petal's six edge lines in side order (ideal px; NaN where not fitted).
    edges_mm : array_like, shape (M, 3, 2, 2, 3)
    M2C : Pose
    K : array_like, shape (3, 3)
    found : array_like of bool, shape (2 M,), optional
        The vertices used (default all): the sides they use are tested.

    Returns
    -------
    r, var : ndarray, shape (M, 3)
        Width residuals (px) and their variances (px^2); NaN where not tested.
    n_tested : int
    z2_max : float
        The largest ``r^2 / var`` (0 when none is tested).
    """
    e = np.ascontiguousarray(edges_mm, dtype=float)
    M = e.shape[0]
    f = np.ones(2 * M, dtype=np.bool_) if found is None else np.ascontiguousarray(found, bool)
    r, var = np.empty((M, 3)), np.empty((M, 3))
    n, z2_max = bar_width_residuals_kernel(
        np.ascontiguousarray(normal, dtype=float).reshape(6 * M, 2),
        np.ascontiguousarray(offset, dtype=float).reshape(6 * M),
        np.ascontiguousarray(line_cov, dtype=float).reshape(6 * M, 3),
        e.reshape(M, 3, 2, 2, 3),
        np.ascontiguousarray(M2C.R, dtype=float),
        np.ascontiguousarray(M2C.t_mm, dtype=float),
        np.ascontiguousarray(K, dtype=float),
        f.reshape(2 * M),
        r,
        var,
    )
    return r, var, int(n), float(z2_max)


@njit(cache=True, nogil=True)
def _widened_obs_covs_kernel(normal, offset, extra, origins, base, cov6):
    """Add to ``cov6`` (in place) what ``extra`` (M, 3) px^2 on each side's centre-line
    offset gives the petal's observations (:func:`petal_obs_cov_kernel`, linear in it)."""
    M = origins.shape[0]
    dl = np.zeros((6, 3))
    side_ok = np.empty(3, dtype=np.bool_)
    inc = np.empty((6, 6))
    for m in range(M):
        any_extra = False
        for k in range(3):
            # each edge of the side an offset variance 2 x: the centre line's is x
            # (the centre line is the two edges' mean)
            dl[2 * k, 2] = dl[2 * k + 1, 2] = 2.0 * extra[m, k] if extra[m, k] > 0.0 else 0.0
            any_extra = any_extra or extra[m, k] > 0.0
            side_ok[k] = (
                np.isfinite(offset[6 * m + 2 * k])
                and np.isfinite(offset[6 * m + 2 * k + 1])
                and np.isfinite(normal[6 * m + 2 * k, 0])
                and np.isfinite(normal[6 * m + 2 * k + 1, 0])
            )
        if not any_extra:
            continue
        petal_obs_cov_kernel(
            normal[6 * m : 6 * m + 6],
            offset[6 * m : 6 * m + 6],
            dl,
            side_ok,
            origins[m, 0],
            origins[m, 1],
            base[m],
            inc,
        )
        for r in range(6):
            for c in range(6):
                if np.isfinite(inc[r, c]):
                    cov6[m, r, c] += inc[r, c]


def widened_obs_covs(normal, offset, extra_var_px2, origins_px, base_px, cov6) -> np.ndarray:
    """Each petal's observation covariance with more variance on some centre lines' offsets.

    Parameters
    ----------
    normal, offset : array_like, shapes (M, 6, 2), (M, 6)
        The petals' edge lines in side order (ideal px; NaN where not fitted).
    extra_var_px2 : array_like, shape (M, 3)
        Variance added to each side's centre-line offset, px^2 (0: none).
    origins_px : array_like, shape (M, 2)
        The centre lines' averaging origins (as the covariances were formed).
    base_px : array_like, shape (2 M, 2)
        The base-end points of sides 0 and 2 (:func:`petal_obs_cov_kernel`).
    cov6 : ndarray, shape (M, 6, 6)

    Returns
    -------
    ndarray, shape (M, 6, 6)
        A copy of ``cov6`` with the increments (NaN entries stay NaN).
    """
    out = np.array(cov6, dtype=float, copy=True)
    M = out.shape[0]
    _widened_obs_covs_kernel(
        np.ascontiguousarray(normal, dtype=float).reshape(6 * M, 2),
        np.ascontiguousarray(offset, dtype=float).reshape(6 * M),
        np.ascontiguousarray(extra_var_px2, dtype=float).reshape(M, 3),
        np.ascontiguousarray(origins_px, dtype=float).reshape(M, 2),
        np.ascontiguousarray(base_px, dtype=float).reshape(M, 2, 2),
        out,
    )
    return out


def vertex_covs_of_full_petals(normals, offsets, line_covs, vertices_px, origins_px) -> np.ndarray:
    """:func:`petal_vertex_covariances` of petals with all three sides seeded.

    Parameters
    ----------
    normals, offsets, line_covs : sequences of M arrays, shapes (6, 2), (6,), (6, 3)
        Per petal its six refined edges (rows ``2 k, 2 k + 1``: side k).
    vertices_px : ndarray, shape (M, 2, 2)
        The vertices found from them (NaN where not): a side is used when a
        vertex it bounds was found.
    origins_px : ndarray, shape (M, 2)

    Returns
    -------
    ndarray, shape (M, 4, 4)
    """
    M = len(normals)
    base = np.full((M, 2, 2), np.nan)
    return obs_covs_of_full_petals(normals, offsets, line_covs, vertices_px, origins_px, base)[
        :, :4, :4
    ]


def obs_covs_of_full_petals(
    normals, offsets, line_covs, vertices_px, origins_px, base_px
) -> np.ndarray:
    """:func:`petal_obs_cov_kernel` of petals with all three sides seeded.

    As :func:`vertex_covs_of_full_petals`, with ``base_px`` (M, 2, 2) the points
    of sides 0 and 2 whose distances from the side lines are observed (NaN:
    not); a side's distance needs the vertex it bounds.

    Returns
    -------
    ndarray, shape (M, 6, 6)
        ``(u0, v0, u1, v1, d0, d2)`` per petal, px^2.
    """
    M = len(normals)
    out = np.empty((M, 6, 6))
    if M == 0:
        return out
    _full_petal_covs_kernel(
        np.concatenate(normals),
        np.concatenate(offsets),
        np.concatenate(line_covs),
        np.ascontiguousarray(vertices_px, dtype=float),
        np.ascontiguousarray(origins_px, dtype=float),
        np.ascontiguousarray(base_px, dtype=float).reshape(M, 2, 2),
        out,
    )
    return out


@njit(cache=True, nogil=True)
def _full_petal_covs_kernel(normal, offset, line_cov, verts, origins, base, out):
    """:func:`obs_covs_of_full_petals` on stacked arrays (the sides used from the vertices)."""
    side_ok = np.empty(3, dtype=np.bool_)
    for m in range(origins.shape[0]):
        f0 = np.isfinite(verts[m, 0, 0]) and np.isfinite(verts[m, 0, 1])
        f1 = np.isfinite(verts[m, 1, 0]) and np.isfinite(verts[m, 1, 1])
        side_ok[0], side_ok[1], side_ok[2] = f0, f0 or f1, f1
        petal_obs_cov_kernel(
            normal[6 * m : 6 * m + 6],
            offset[6 * m : 6 * m + 6],
            line_cov[6 * m : 6 * m + 6],
            side_ok,
            origins[m, 0],
            origins[m, 1],
            base[m],
            out[m],
        )


def vertex_cov_of_petal(sides, normal, offset, line_cov, centre_lines, origin_px) -> np.ndarray:
    """:func:`petal_vertex_cov_kernel` for a petal with some sides seeded.

    Parameters
    ----------
    sides : list of int
        The seeded sides; edges ``2 j, 2 j + 1`` of the arrays are side ``sides[j]``'s.
    normal, offset, line_cov : ndarray, shapes (E, 2), (E,), (E, 3)
    centre_lines : sequence of 3 (theta, rho) or None
        The sides' centre lines (None where a side failed its checks).
    origin_px : (u, v)

    Returns
    -------
    ndarray, shape (4, 4)
    """
    base = np.full((2, 2), np.nan)
    return obs_cov_of_petal(sides, normal, offset, line_cov, centre_lines, origin_px, base)[:4, :4]


def obs_cov_of_petal(sides, normal, offset, line_cov, centre_lines, origin_px, base_px):
    """:func:`petal_obs_cov_kernel` for a petal with some sides seeded, (6, 6).

    As :func:`vertex_cov_of_petal`, with ``base_px`` (2, 2) the points of sides
    0 and 2 whose distances from the side lines are observed (NaN: not).
    """
    n6 = np.zeros((6, 2))
    n6[:, 0] = 1.0
    o6, c6 = np.zeros(6), np.zeros((6, 3))
    for j, k in enumerate(sides):
        n6[2 * k : 2 * k + 2] = normal[2 * j : 2 * j + 2]
        o6[2 * k : 2 * k + 2] = offset[2 * j : 2 * j + 2]
        c6[2 * k : 2 * k + 2] = line_cov[2 * j : 2 * j + 2]
    ok = np.array([line is not None for line in centre_lines], dtype=np.bool_)
    out = np.empty((6, 6))
    b = np.ascontiguousarray(base_px, dtype=float).reshape(2, 2)
    petal_obs_cov_kernel(n6, o6, c6, ok, float(origin_px[0]), float(origin_px[1]), b, out)
    return out


@njit(cache=True, nogil=True)
def info_matrix_kernel(cov4, found, A, floor_var_px, scale, out):
    """Information matrix of the found vertices in normalised image coordinates.

    Parameters
    ----------
    cov4 : ndarray, shape (M, 4, 4)
        Per petal the covariance of ``(u0, v0, u1, v1)``, ideal px^2.
    found : ndarray of bool, shape (2 M,)
        The vertices used, rows as the mechanism's vertices.
    A : ndarray, shape (2, 2)
        ``d xy / d uv`` (``K^-1``'s upper left block).
    floor_var_px : float
        Added to every coordinate variance, px^2 (a floor of the model).
    scale : float
        Multiplies ``cov4`` (before the floor).
    out : ndarray, shape (2 N, 2 N)
        ``N = found.sum()``: the inverse of the normalised covariance of
        ``(x, y)`` of the found vertices in order, block-diagonal by petal.

    Returns
    -------
    bool
        False when a block is not positive definite (or not finite).
    """
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = 0.0
    row = 0
    B = np.zeros((4, 4))
    L = np.zeros((4, 4))
    idx = np.empty(2, dtype=np.int64)
    for m in range(cov4.shape[0]):
        nv = 0
        for j in range(2):
            if found[2 * m + j]:
                idx[nv] = j
                nv += 1
        if nv == 0:
            continue
        d = 2 * nv
        # the found vertices' block in px, then mapped by A on each vertex
        for a in range(nv):
            for b in range(nv):
                for p in range(2):
                    for q in range(2):
                        acc = 0.0
                        for r in range(2):
                            for s in range(2):
                                c = scale * cov4[m, 2 * idx[a] + r, 2 * idx[b] + s]
                                if a == b and r == s:
                                    c += floor_var_px
                                acc += A[p, r] * c * A[q, s]
                        B[2 * a + p, 2 * b + q] = acc
        Bd = B[:d, :d].copy()
        for i in range(d):
            for j in range(d):
                if not np.isfinite(Bd[i, j]):
                    return False
        Ld = L[:d, :d]
        if not cholesky_kernel(Bd, Ld):
            return False
        Wd = scaled_inverse_spd_kernel(Bd, 1.0)
        for i in range(d):
            for j in range(d):
                out[row + i, row + j] = Wd[i, j]
        row += d
    return True


def information_matrix(cov4, found, K, floor_var_px=0.0, scale=1.0) -> np.ndarray | None:
    """:func:`info_matrix_kernel` for a camera matrix ``K``; None if a block is not SPD.

    Parameters
    ----------
    cov4 : ndarray, shape (M, 4, 4)
        Per petal vertex covariances, ideal px^2.
    found : ndarray of bool, shape (2 M,)
    K : ndarray, shape (3, 3)
        ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``.
    floor_var_px, scale : float

    Returns
    -------
    ndarray, shape (2 N, 2 N) or None
    """
    (fx, skew, _), (_, fy, _) = K[0], K[1]
    A = np.array([[1.0 / fx, -skew / (fx * fy)], [0.0, 1.0 / fy]])
    f = np.ascontiguousarray(found, dtype=np.bool_)
    n = int(f.sum())
    out = np.empty((2 * n, 2 * n))
    ok = info_matrix_kernel(
        np.ascontiguousarray(cov4, dtype=float), f, A, float(floor_var_px), float(scale), out
    )
    return out if ok else None


@njit(cache=True, nogil=True)
def mechanism_gls_kernel(
    P_all, uv, found, cov4, sigma_px, floor_var_px, scale, K, R0, t0, max_iter, info
):
    """GLS pose of one mechanism from its found vertices, in one compiled call.

    Parameters
    ----------
    P_all : ndarray, shape (2 M, 3)
        The mechanism's vertices, mm (rows as ``Mechanism.vertices_mm()``).
    uv : ndarray, shape (2 M, 2)
        Measured (bias-corrected) vertices, ideal px; anything where not found.
    found : ndarray of bool, shape (2 M,)
    cov4 : ndarray, shape (M, 4, 4)
        Per petal vertex covariance, px^2; a petal whose found vertices' block
        is not finite uses ``sigma_px^2`` per coordinate instead.
    sigma_px, floor_var_px, scale : float
        Fallback sigma (px), variance floor (px^2) and scale of ``cov4``.
    K : ndarray, shape (3, 3)
    R0, t0 : ndarray, shapes (3, 3), (3,)
        Start pose (mm).
    max_iter : int
    info : ndarray, shape (2 N, 2 N)
        Work array (``N = found.sum()``), filled with the information matrix.

    Returns
    -------
    status : int
        0 converged, 1 not converged, 2 degenerate (or a covariance block not
        positive definite).
    R, t, chi2, cov_6x6, iterations, rms_px
    """
    n = 0
    for i in range(found.shape[0]):
        if found[i]:
            n += 1
    M = cov4.shape[0]
    C = np.empty((M, 4, 4))
    s2 = sigma_px * sigma_px
    for m in range(M):
        good = True
        for a in range(2):
            if found[2 * m + a]:
                for b in range(2):
                    if found[2 * m + b]:
                        for p in range(2):
                            for q in range(2):
                                if not np.isfinite(cov4[m, 2 * a + p, 2 * b + q]):
                                    good = False
        for i in range(4):
            for j in range(4):
                if good:
                    C[m, i, j] = scale * cov4[m, i, j]
                else:
                    C[m, i, j] = s2 if i == j else 0.0
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    A = np.zeros((2, 2))
    A[0, 0], A[0, 1], A[1, 1] = 1.0 / fx, -skew / (fx * fy), 1.0 / fy
    P = np.empty((n, 3))
    xy = np.empty((n, 2))
    k = 0
    for i in range(found.shape[0]):
        if found[i]:
            for c in range(3):
                P[k, c] = P_all[i, c]
            y = (uv[i, 1] - cy) / fy
            xy[k, 0], xy[k, 1] = (uv[i, 0] - cx - skew * y) / fx, y
            k += 1
    if not info_matrix_kernel(C, found, A, floor_var_px, 1.0, info):
        return 2, R0, t0, np.inf, np.zeros((6, 6)), 0, np.nan
    status, R, t, chi2, cov, it = gls_refine_kernel(R0, t0, P, xy, info, max_iter)
    every = np.ones(n, dtype=np.bool_)
    return status, R, t, chi2, cov, it, reprojection_rms_kernel(R, t, P, xy, K, every)


@njit(cache=True, nogil=True)
def reprojection_rms_kernel(R, t, P, xy, K, use):
    """RMS reprojection error (px) of the points ``use`` (N,) of ``P`` (N, 3) at ``(R, t)``.

    ``xy`` (N, 2) are their measured normalised coordinates; the error is mapped
    to pixels by ``K`` (focal lengths and skew).
    """
    fx, skew, fy = K[0, 0], K[0, 1], K[1, 1]
    ss = 0.0
    n = 0
    for k in range(P.shape[0]):
        if not use[k]:
            continue
        q0 = R[0, 0] * P[k, 0] + R[0, 1] * P[k, 1] + R[0, 2] * P[k, 2] + t[0]
        q1 = R[1, 0] * P[k, 0] + R[1, 1] * P[k, 1] + R[1, 2] * P[k, 2] + t[1]
        q2 = R[2, 0] * P[k, 0] + R[2, 1] * P[k, 1] + R[2, 2] * P[k, 2] + t[2]
        px, py = q0 / q2, q1 / q2
        du = fx * (px - xy[k, 0]) + skew * (py - xy[k, 1])
        dv = fy * (py - xy[k, 1])
        ss += du * du + dv * dv
        n += 1
    return (ss / max(n, 1)) ** 0.5


@njit(cache=True, nogil=True)
def mechanism_gls_lines_kernel(
    P_all, B_all, uv, foot, base_n, found, base_use, cov6, sigma_px, floor_var_px, scale, K, R0,
    t0, max_iter,
):  # fmt: skip
    """GLS pose of one mechanism from its vertices and its side lines, in one compiled call.

    The observations of each petal are its found vertices and, for sides 0 and
    2, the distance of the side's centre line from the image of its base end
    (:func:`petal_obs_cov_kernel`).  A distance enters the fit as a point
    (``B_all``, the base end in 3D) measured at ``foot``, a point of the side
    line, whose residual counts only along the line's normal ``base_n``: its
    information is ``n n^T / var(d)``, coupled to the petal's vertices by the
    6x6 covariance.

    Parameters
    ----------
    P_all, B_all : ndarray, shape (2 M, 3)
        Vertices (``outline[1]``, ``outline[2]``) and base ends (``outline[0]``,
        ``outline[3]``) of each petal, mm.
    uv, foot : ndarray, shape (2 M, 2)
        Measured (bias-corrected) vertices and side-line points, ideal px.
    base_n : ndarray, shape (2 M, 2)
        Unit normals of the side lines 0 and 2, ideal px.
    found, base_use : ndarray of bool, shape (2 M,)
        The vertices and the side distances used.
    cov6 : ndarray, shape (M, 6, 6)
        ``(u0, v0, u1, v1, d0, d2)`` per petal, px^2; a petal whose used block
        is not finite uses ``sigma_px^2`` per vertex coordinate and no distance.
    sigma_px, floor_var_px, scale : float
        Fallback sigma (px), variance floor (px^2, on every observation) and
        scale of ``cov6``.
    K : ndarray, shape (3, 3)
    R0, t0 : ndarray, shapes (3, 3), (3,)
    max_iter : int

    Returns
    -------
    status : int
        0 converged, 1 not converged, 2 degenerate (a block not positive definite).
    R, t, chi2, cov_6x6, iterations, rms_px (of the vertices), n_obs : int
    """
    M = cov6.shape[0]
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    n_pts = 0
    for i in range(2 * M):
        if found[i]:
            n_pts += 1
        if found[i] and base_use[i]:
            n_pts += 1
    P = np.empty((n_pts, 3))
    xy = np.empty((n_pts, 2))
    info = np.zeros((2 * n_pts, 2 * n_pts))
    is_vertex = np.zeros(n_pts, dtype=np.bool_)
    obs = np.empty(6, dtype=np.int64)  # observation indices into the petal's 6
    pt_of = np.empty(6, dtype=np.int64)  # local point of each observation
    nrm = np.zeros((4, 2))
    row = 0
    n_obs = 0
    for m in range(M):
        # the petal's points: v0, v1, then B0, B1 (as used)
        n_loc = 0
        use_b = np.zeros(2, dtype=np.bool_)
        for j in range(2):
            if found[2 * m + j]:
                n_loc += 1
        for j in range(2):
            use_b[j] = found[2 * m + j] and base_use[2 * m + j]
        good = True
        for a in range(6):
            for b in range(6):
                ia = (a < 4 and found[2 * m + a // 2]) or (a >= 4 and use_b[a - 4])
                ib = (b < 4 and found[2 * m + b // 2]) or (b >= 4 and use_b[b - 4])
                if ia and ib and not np.isfinite(cov6[m, a, b]):
                    good = False
        if not good:
            use_b[0] = use_b[1] = False
        nv = 0
        no = 0
        for j in range(2):
            if found[2 * m + j]:
                k = row + nv
                for c in range(3):
                    P[k, c] = P_all[2 * m + j, c]
                y = (uv[2 * m + j, 1] - cy) / fy
                xy[k, 0], xy[k, 1] = (uv[2 * m + j, 0] - cx - skew * y) / fx, y
                is_vertex[k] = True
                obs[no], pt_of[no] = 2 * j, nv
                obs[no + 1], pt_of[no + 1] = 2 * j + 1, nv
                no += 2
                nv += 1
        npt = nv
        for j in range(2):
            if use_b[j]:
                k = row + npt
                for c in range(3):
                    P[k, c] = B_all[2 * m + j, c]
                y = (foot[2 * m + j, 1] - cy) / fy
                xy[k, 0], xy[k, 1] = (foot[2 * m + j, 0] - cx - skew * y) / fx, y
                nrm[npt, 0], nrm[npt, 1] = base_n[2 * m + j, 0], base_n[2 * m + j, 1]
                obs[no], pt_of[no] = 4 + j, npt
                no += 1
                npt += 1
        if npt == 0:
            continue
        # covariance of the observations, px^2 (floored), and its inverse
        C = np.empty((no, no))
        for a in range(no):
            for b in range(no):
                if good:
                    C[a, b] = scale * cov6[m, obs[a], obs[b]]
                else:
                    C[a, b] = sigma_px * sigma_px if a == b else 0.0
            C[a, a] += floor_var_px
        L = np.zeros((no, no))
        if not cholesky_kernel(C, L):
            return 2, R0, t0, np.inf, np.zeros((6, 6)), 0, np.nan, 0
        Wo = scaled_inverse_spd_kernel(C, 1.0)
        # T (no, 2 npt): px residuals of the points -> observations; then the
        # normalised coordinates: r_px = Ai r_norm with Ai = [[fx, skew], [0, fy]]
        T = np.zeros((no, 2 * npt))
        for a in range(no):
            q = pt_of[a]
            if obs[a] < 4:
                T[a, 2 * q + obs[a] % 2] = 1.0
            else:
                # the point's residual (prediction - line) along the normal is
                # minus the error of the measured distance (line - the truth)
                T[a, 2 * q] = -nrm[q, 0]
                T[a, 2 * q + 1] = -nrm[q, 1]
        Ai = np.zeros((2 * npt, 2 * npt))
        for q in range(npt):
            Ai[2 * q, 2 * q], Ai[2 * q, 2 * q + 1], Ai[2 * q + 1, 2 * q + 1] = fx, skew, fy
        # info of the normalised coordinates: (T Ai)^T Wo (T Ai)
        TA = np.zeros((no, 2 * npt))
        for a in range(no):
            for b in range(2 * npt):
                acc = 0.0
                for c in range(2 * npt):
                    acc += T[a, c] * Ai[c, b]
                TA[a, b] = acc
        WTA = np.zeros((no, 2 * npt))
        for a in range(no):
            for b in range(2 * npt):
                acc = 0.0
                for c in range(no):
                    acc += Wo[a, c] * TA[c, b]
                WTA[a, b] = acc
        for a in range(2 * npt):
            for b in range(2 * npt):
                acc = 0.0
                for c in range(no):
                    acc += TA[c, a] * WTA[c, b]
                info[2 * row + a, 2 * row + b] = acc
        row += npt
        n_obs += no
    status, R, t, chi2, cov, it = gls_refine_kernel(R0, t0, P, xy, info, max_iter)
    return status, R, t, chi2, cov, it, reprojection_rms_kernel(R, t, P, xy, K, is_vertex), n_obs
