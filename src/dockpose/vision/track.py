"""Tracking of each petal bar near its line predicted from the commanded poses.

The default seeds of the sub-pixel edge fit (``MeasureParams(seed="track")``,
:mod:`dockpose.vision.measure`): instead of the paper's median filter, Canny and
Hough in every ROI, each side's bar is searched for on a few profiles across its
centre line as predicted from the commanded poses, within the commanded-pose
margin.

* :func:`track_bar_lines` -- per side: ``n_profiles`` profiles (1 px samples,
  exact bilinear interpolation, border replicated) across the predicted centre
  line over the middle 60 % of the side, each reaching the margin plus the bar's
  half width; on each the bar is the position ``c`` of the largest
  ``|g(c - w) - g(c + w)|`` (``g`` the smoothed derivative along the profile,
  ``w`` the predicted half width rounded to a whole px: a matched filter for a
  bar's two opposite edges), refined by a parabola through its neighbours; the
  sign is the bar's polarity.  A straight line is fitted to the centres of the
  profiles of the majority polarity (total least squares, 2 px rejection).  One
  compiled kernel does every profile of every side.
* :func:`tracked_petal_edges` -- a petal's two edge seeds per side from its three
  tracked centre lines (the predicted edges moved rigidly onto the tracked centre
  line, sampled ranges trimmed at the tip vertices), as :class:`PetalEdges`.
* :func:`track_petal_edges` -- both, for the petals of a frame.

Image coordinates are px with pixel (0, 0) the centre of the top-left pixel; a
line is ``(cos theta, sin theta) . p = offset``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dockpose.vision.correspond import DEFAULT_ANGLE_TOL_RAD
from dockpose.vision.lines import (
    median_kernel,
    prefetch_segment_kernel,
    sample_profile_kernel,
    tls_line_kernel,
)

#: Half length of an edge's profile across it, as a share of the bar's half
#: width (before the blur adapts it; at least 1.5 px, at most
#: ``MeasureParams.profile_half_px``).
PROFILE_HALF_OF_BAR = 0.6


@dataclass
class PetalEdges:
    """The seeds of one petal's side edges (phase 1 of a frame).

    Attributes
    ----------
    sides : list of int
        Sides (0, 1, 2) whose two edges were found, each giving two seeds in order.
    normal : ndarray, shape (2 * len(sides), 2)
        Seed line normals (full image px), ``normal . p = offset``.
    offset_px : ndarray, shape (2 * len(sides),)
    t_range_px : ndarray, shape (2 * len(sides), 2)
        Sampled range along each line (see :func:`~dockpose.vision.lines.refine_edge_lines`).
    half_window_px : ndarray, shape (2 * len(sides),)
    hough_sigma_px : float
        Seed position uncertainty (half a Hough cell), px.
    max_half_window_px : ndarray, shape (2 * len(sides),)
        Longest profile half-length for a blurred edge (half the bar width), px.
    tracked : bool
        Seeds from :func:`track_petal_edges` (accurate to a few tenths of a px:
        the adaptive sub-pixel passes apply to them only).
    """

    sides: list
    normal: np.ndarray
    offset_px: np.ndarray
    t_range_px: np.ndarray
    half_window_px: np.ndarray
    hough_sigma_px: float
    max_half_window_px: np.ndarray
    tracked: bool = False


# ---------------------------------------------------------------- kernels
#
# First-use compile time is kept down as in ``pnp.py``: no Python wrapper on the
# kernels only kernels call, loops instead of array assignments, array expressions
# and reductions (``.sum()``, ``np.median``, ``np.cos(array)``).


@njit(cache=True, nogil=True)
def _wrap_half_pi(a):
    """Angle difference wrapped into [-pi/2, pi/2) (lines are undirected)."""
    return a - math.pi * math.floor((a + 0.5 * math.pi) / math.pi)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _sign(x):
    """-1, 0 or 1 (as ``np.sign``)."""
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _prefetch_bar_profile(flat, w_img, h, centre_ends, half_width, nx, ny, margin, K, e, k):
    """Prefetch the pixels of profile ``k`` of side ``e`` (normal ``(nx, ny)``) of the tracker."""
    f = 0.2 + 0.6 * k / (K - 1)
    ox = centre_ends[e, 0, 0] + f * (centre_ends[e, 1, 0] - centre_ends[e, 0, 0])
    oy = centre_ends[e, 0, 1] + f * (centre_ends[e, 1, 1] - centre_ends[e, 0, 1])
    r = int(math.floor(margin[e] + 1.0)) + max(int(np.rint(half_width[e])), 1) + 2
    prefetch_segment_kernel(flat, w_img, h, ox - r * nx, oy - r * ny, ox + r * nx, oy + r * ny)


@njit(cache=True, nogil=True)
def _track_bars_kernel(
    img, centre_ends, half_width, theta, margin, n_profiles, min_support, tol, th_out, c_out, ok_out
):
    """Matched-filter bar centres on profiles across each side and their TLS line.

    ``centre_ends`` (E, 2, 2), ``half_width``/``theta``/``margin`` (E,): px, rad.
    Writes ``th_out``, ``c_out`` (the found line) and ``ok_out`` (E,).
    """
    E = centre_ends.shape[0]
    K = n_profiles
    # longest profile: candidates |s| <= L = floor(margin + 1), g needed at
    # c -+ w, and g(i) = p(i + 1) + p(i + 2) - p(i - 1) - p(i - 2)
    r_max = 0
    for e in range(E):
        w = max(int(np.rint(half_width[e])), 1)
        r_max = max(r_max, int(math.floor(margin[e] + 1.0)) + w + 2)
    g = np.zeros(2 * r_max + 1)
    s_grid = np.empty(2 * r_max + 1)
    for i in range(2 * r_max + 1):
        s_grid[i] = i - r_max
    h, w_img = img.shape
    flat = img.reshape(h * w_img)
    resp = np.zeros(2 * r_max + 1)
    prof = np.empty(2 * r_max + 1)
    r_best = np.empty(K)
    strength = np.empty(K)
    qx = np.empty(K)
    qy = np.empty(K)
    wts = np.empty(K)
    scratch = np.empty(K)  # the medians reorder it
    # a frame arrives cold (its lines in DRAM): each profile's pixels are asked
    # for while the one before it is sampled, not one miss at a time
    if E > 0:
        c0, s0 = math.cos(theta[0]), math.sin(theta[0])
        _prefetch_bar_profile(flat, w_img, h, centre_ends, half_width, c0, s0, margin, K, 0, 0)
    for e in range(E):
        nx, ny = math.cos(theta[e]), math.sin(theta[e])
        ax, ay = centre_ends[e, 0, 0], centre_ends[e, 0, 1]
        bx, by = centre_ends[e, 1, 0], centre_ends[e, 1, 1]
        w = max(int(np.rint(half_width[e])), 1)
        L = int(math.floor(margin[e] + 1.0))
        R = L + w + 2  # samples s = -R..R at index s + R
        for k in range(K):
            if k + 1 < K:
                _prefetch_bar_profile(
                    flat, w_img, h, centre_ends, half_width, nx, ny, margin, K, e, k + 1
                )
            elif e + 1 < E:
                c1, s1 = math.cos(theta[e + 1]), math.sin(theta[e + 1])
                _prefetch_bar_profile(
                    flat, w_img, h, centre_ends, half_width, c1, s1, margin, K, e + 1, 0
                )
            f = 0.2 + 0.6 * k / (K - 1)
            ox = ax + f * (bx - ax)
            oy = ay + f * (by - ay)
            # samples s = -R..R by the sub-pixel fit's bilinear sampler (exact
            # float bilinear, border replicated)
            # (into the first 2 R + 1 of one buffer: no allocation per profile)
            sample_profile_kernel(
                img, flat, ox, oy, nx, ny, s_grid[r_max - R : r_max + R + 1], prof
            )
            # smoothed derivative g[i] = p[i+1] + p[i+2] - p[i-1] - p[i-2]
            for i in range(2, 2 * R - 1):
                g[i] = prof[i + 1] + prof[i + 2] - prof[i - 1] - prof[i - 2]
            # response for a bar centred at s (> 0: bright bar), |s| <= L; 0 beyond
            best = -1.0
            jb = R - L
            for j in range(R - L, R + L + 1):
                resp[j] = g[j - w] - g[j + w]
                a = abs(resp[j])
                if a > best:
                    best = a
                    jb = j
            r0 = resp[jb]
            # sub-sample peak: parabola through |resp| at jb - 1, jb, jb + 1
            r_m = abs(resp[jb - 1]) if jb > R - L else 0.0
            r_p = abs(resp[jb + 1]) if jb < R + L else 0.0
            curv = r_m - 2.0 * abs(r0) + r_p
            frac = 0.5 * (r_m - r_p) / curv if curv < 0 else 0.0
            sp = (jb - R) + min(max(frac, -0.5), 0.5)
            r_best[k] = r0
            strength[k] = abs(r0)
            qx[k] = ox + sp * nx
            qy[k] = oy + sp * ny
        for k in range(K):
            scratch[k] = r_best[k]
        pol = _sign(median_kernel(scratch, K))
        for k in range(K):
            scratch[k] = strength[k]
        typical = median_kernel(scratch, K)
        for k in range(K):
            agree = _sign(r_best[k]) == pol and strength[k] > 0.3 * typical and typical > 0
            wts[k] = 1.0 if agree else 0.0
        fx, fy, fc, mx, my = tls_line_kernel(qx, qy, wts)
        for k in range(K):
            if abs((qx[k] - mx) * fx + (qy[k] - my) * fy) > 2.0:
                wts[k] = 0.0
        fx, fy, fc, mx, my = tls_line_kernel(qx, qy, wts)
        n_agree = 0.0
        for k in range(K):
            n_agree += wts[k]
        support = n_agree / K
        if fx * nx + fy * ny < 0:
            fx, fy, fc = -fx, -fy, -fc
        th = math.atan2(fy, fx)
        th_out[e] = th
        c_out[e] = fc
        # the fitted centre line must stay near the predicted angle
        dth = abs(_wrap_half_pi(th - theta[e]))
        ok_out[e] = support >= min_support and dth <= tol and pol != 0


@njit(cache=True, nogil=True)
def side_end_trims_kernel(centre_ends, theta, hw3, hwin3, slack, out):
    """How far each edge's sampled range must stop short of its side's ends, px.

    ``centre_ends`` (3, 2, 2) a petal's side centre lines (start, end), ``theta``
    (3,) their normal angles, ``hw3`` (3,) the bars' half widths, ``hwin3`` (3,)
    the profiles' half lengths, all in image px; fills ``out`` (3, 2, 2)
    ``[side, edge (- then + along the normal), end (start, end)]``.

    At a tip vertex, with ``beta`` the corner angle between the two sides, the
    inner edge of side ``a`` meets the neighbouring bar ``b`` at
    ``(hw_b + hw_a cos beta) / sin beta`` from the vertex, and for an acute corner
    its profiles reach into bar ``b`` for another ``hwin cot beta``; the outer
    edge runs on to the outer mitre corner (beyond the vertex), so it needs only
    the slack.  A base end is square: the profile half length plus the slack.
    """
    for k in range(3):
        for q in range(2):
            out[k, q, 0] = out[k, q, 1] = hwin3[k] + slack
    for v in range(2):  # vertex between side a (its end) and side b (its start)
        a, b = v, v + 1
        vx = 0.5 * (centre_ends[a, 1, 0] + centre_ends[b, 0, 0])
        vy = 0.5 * (centre_ends[a, 1, 1] + centre_ends[b, 0, 1])
        ax, ay = centre_ends[a, 0, 0] - vx, centre_ends[a, 0, 1] - vy
        bx, by = centre_ends[b, 1, 0] - vx, centre_ends[b, 1, 1] - vy
        la = math.hypot(ax, ay)
        lb = math.hypot(bx, by)
        if not (la > 0 and lb > 0):
            continue
        cos_b = (ax * bx + ay * by) / (la * lb)
        sin_b = max(abs(ax * by - ay * bx) / (la * lb), 0.2)
        for side, other, end, ox, oy in ((a, b, 1, bx, by), (b, a, 0, ax, ay)):
            t_in = (hw3[other] + hw3[side] * cos_b) / sin_b
            reach = hwin3[side] * cos_b / sin_b if cos_b > 0 else 0.0
            # the inner edge lies on the side of the centre line where the other side goes
            inner = 1 if math.cos(theta[side]) * ox + math.sin(theta[side]) * oy > 0 else 0
            out[side, inner, end] = max(t_in, 0.0) + reach + slack
            out[side, 1 - inner, end] = slack


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _edges_of_petal(
    th, cc, hw3, ptheta, edge_ends, centre_ends, margin, profile_half, normal, off, t_range,
    half_w, cap,
):  # fmt: skip
    """One petal's six edge seeds (into ``normal`` (6, 2) .. ``cap`` (6,)) from its centre lines."""
    cs = np.empty(3)
    sn = np.empty(3)
    for k in range(3):
        cs[k] = math.cos(th[k])
        sn[k] = math.sin(th[k])
    ends = edge_ends.copy()  # [side, edge, end, xy]
    # tip vertices: intersections of the centre lines of sides (0, 1) and (1, 2)
    for vtx in (1, 2):
        a, b = vtx - 1, vtx
        det = cs[a] * sn[b] - sn[a] * cs[b]
        if abs(det) >= 1e-9:
            vx = (sn[b] * cc[a] - sn[a] * cc[b]) / det
            vy = (cs[a] * cc[b] - cs[b] * cc[a]) / det
            for e in range(2):
                ends[a, e, 1, 0], ends[a, e, 1, 1] = vx, vy  # end of side a
                ends[b, e, 0, 0], ends[b, e, 0, 1] = vx, vy  # start of side b
    slack = 2.0 + 0.1 * margin
    hwin3 = np.empty(3)
    for k in range(3):
        hwin3[k] = min(max(PROFILE_HALF_OF_BAR * hw3[k], 1.5), profile_half)
    trims = np.empty((3, 2, 2))
    side_end_trims_kernel(centre_ends, ptheta, hw3, hwin3, slack, trims)
    px = np.empty((2, 2))
    py = np.empty((2, 2))
    enx = np.empty(2)
    eny = np.empty(2)
    h = np.empty(2)
    for k in range(3):
        c, s = cs[k], sn[k]
        # each edge seed: the predicted edge (not parallel to the centre line
        # under perspective) moved by the rigid image motion that takes the
        # predicted centre line onto the tracked one (rotation about the
        # predicted midpoint, then a shift along the tracked normal)
        mx = 0.5 * (centre_ends[k, 0, 0] + centre_ends[k, 1, 0])
        my = 0.5 * (centre_ends[k, 0, 1] + centre_ends[k, 1, 1])
        dth = _wrap_half_pi(th[k] - ptheta[k])
        cr, sr = math.cos(dth), math.sin(dth)
        shift = cc[k] - (c * mx + s * my)
        for e in range(2):
            for j in range(2):
                qx = edge_ends[k, e, j, 0] - mx
                qy = edge_ends[k, e, j, 1] - my
                px[e, j] = mx + shift * c + cr * qx - sr * qy
                py[e, j] = my + shift * s + sr * qx + cr * qy
            # normal of the moved edge, oriented like the centre line's
            ex, ey = px[e, 1] - px[e, 0], py[e, 1] - py[e, 0]
            en = math.hypot(ex, ey)
            if not en > 0:
                en = 1.0
            sg = -1.0 if (-ey / en) * c + (ex / en) * s < 0 else 1.0
            enx[e], eny[e] = -sg * ey / en, sg * ex / en
            h[e] = c * 0.5 * (px[e, 0] + px[e, 1]) + s * 0.5 * (py[e, 0] + py[e, 1])
        # edge order per side: the - edge (behind the centre line along its normal) first
        swap = h[1] < h[0] or (math.isnan(h[0]) and not math.isnan(h[1]))
        hwin = hwin3[k]
        for q in range(2):
            e = 1 - q if swap else q
            row = 2 * k + q
            trim0, trim1 = trims[k, q, 0], trims[k, q, 1]
            nx, ny = enx[e], eny[e]
            normal[row, 0], normal[row, 1] = nx, ny
            off[row] = nx * px[e, 0] + ny * py[e, 0]
            # extent along the seed: its own edge's ends (edge e), tip ends moved
            t0 = -ends[k, e, 0, 0] * ny + ends[k, e, 0, 1] * nx
            t1 = -ends[k, e, 1, 0] * ny + ends[k, e, 1, 1] * nx
            if t1 >= t0:
                t_range[row, 0], t_range[row, 1] = t0 + trim0, t1 - trim1
            else:
                t_range[row, 0], t_range[row, 1] = t1 + trim1, t0 - trim0
            half_w[row] = hwin
            cap[row] = max(hw3[k], 1.5)


@njit(cache=True, nogil=True)
def _tracked_edges_kernel(
    th, cc, hw3, ptheta, edge_ends, centre_ends, margin, profile_half, sel, normal, off,
    t_range, half_w, cap,
):  # fmt: skip
    """:func:`_edges_of_petal` for the petals ``m`` with ``sel[m]`` (inputs (M, 3, ...))."""
    for m in range(th.shape[0]):
        if sel[m]:
            _edges_of_petal(
                th[m], cc[m], hw3[m], ptheta[m], edge_ends[m], centre_ends[m], margin[m],
                profile_half, normal[m], off[m], t_range[m], half_w[m], cap[m],
            )  # fmt: skip


@njit(cache=True, nogil=True)
def _track_petals_kernel(
    img, centre_ends, edge_ends, hw3, ptheta, margin, n_profiles, min_support, tol,
    profile_half, th, cc, ok, normal, off, t_range, half_w, cap,
):  # fmt: skip
    """:func:`_track_bars_kernel` on every side, then the seeds of the petals with all three."""
    M = th.shape[0]
    marg3 = np.empty(3 * M)
    for m in range(M):
        for k in range(3):
            marg3[3 * m + k] = margin[m]
    _track_bars_kernel(
        img, centre_ends.reshape(3 * M, 2, 2), hw3.reshape(3 * M), ptheta.reshape(3 * M),
        marg3, n_profiles, min_support, tol, th.reshape(3 * M), cc.reshape(3 * M),
        ok.reshape(3 * M),
    )  # fmt: skip
    sel = np.empty(M, dtype=np.bool_)
    for m in range(M):
        sel[m] = ok[m, 0] and ok[m, 1] and ok[m, 2]
    _tracked_edges_kernel(
        th, cc, hw3, ptheta, edge_ends, centre_ends, margin, profile_half, sel, normal, off,
        t_range, half_w, cap,
    )  # fmt: skip
    return sel


# ---------------------------------------------------------------- numpy-facing


def _kernel_image(image: np.ndarray) -> np.ndarray:
    """The frame as a C-contiguous uint8, uint16 or float32 array (one kernel per dtype)."""
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    return np.ascontiguousarray(img)


def track_bar_lines(
    image: np.ndarray,
    centre_ends_px,
    half_width_px,
    theta_rad,
    margin_px,
    n_profiles: int = 16,
    min_support: float = 0.6,
    angle_tol_rad: float = DEFAULT_ANGLE_TOL_RAD,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre lines of bars found near their predicted centre lines (see the module docstring).

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The frame (uint8, uint16 or float; other dtypes are converted to float32).
    centre_ends_px : array_like, shape (E, 2, 2)
        Start and end point of each predicted centre line, image px.
    half_width_px : array_like, shape (E,)
        Predicted half width of each bar, px.
    theta_rad : array_like, shape (E,)
        Predicted normal angle of each centre line, rad.
    margin_px : array_like, shape (E,)
        Largest offset of the bar from its predicted line to search, px.
    n_profiles : int
        Profiles per bar (at least 4), evenly over the middle 60 % of the line.
    min_support : float
        Smallest share of the profiles that must agree on the bar (majority
        polarity, at least 0.3 of the typical response, within 2 px of the line).
    angle_tol_rad : float
        Largest angle between the found and the predicted line, rad.

    Returns
    -------
    theta_rad : ndarray, shape (E,)
        Found centre line ``(cos, sin)(theta) . p = offset``, normal on the side of
        the predicted normal.
    offset_px : ndarray, shape (E,)
    ok : ndarray of bool, shape (E,)
        The bar was found (support and angle); the line is meaningless otherwise.
    """
    ends = np.ascontiguousarray(centre_ends_px, dtype=float).reshape(-1, 2, 2)
    E = len(ends)
    th_fit, c_fit, ok = np.empty(E), np.empty(E), np.zeros(E, dtype=bool)
    _track_bars_kernel(
        _kernel_image(image),
        ends,
        np.ascontiguousarray(half_width_px, dtype=float).reshape(E),
        np.ascontiguousarray(theta_rad, dtype=float).reshape(E),
        np.ascontiguousarray(margin_px, dtype=float).reshape(E),
        max(int(n_profiles), 4),
        float(min_support),
        float(angle_tol_rad),
        th_fit,
        c_fit,
        ok,
    )
    return th_fit, c_fit, ok


def _seed_arrays(M: int):
    """Empty seed arrays of M petals: normal, offset, t_range, half window, cap (M, 6, ...)."""
    return (
        np.empty((M, 6, 2)),
        np.empty((M, 6)),
        np.empty((M, 6, 2)),
        np.empty((M, 6)),
        np.empty((M, 6)),
    )


def _petal_edges(seeds, m: int) -> PetalEdges:
    normal, off, t_range, hw6, cap6 = seeds
    return PetalEdges([0, 1, 2], normal[m], off[m], t_range[m], hw6[m], 1.0, cap6[m], True)


def _pred_arrays(preds):
    """Stacked centre ends (M, 3, 2, 2), edge ends (M, 3, 2, 2, 2), half widths, angles (M, 3)."""
    return (
        np.array([p.centre_ends_px for p in preds], dtype=float),
        np.array([p.edge_ends_px for p in preds], dtype=float),
        np.array([p.half_width_px for p in preds], dtype=float),
        np.array([p.theta_rad for p in preds], dtype=float),
    )


def track_petal_edges(
    image: np.ndarray, camera, rois, preds, params, margin_px=None
) -> list[PetalEdges | None]:
    """Seed lines of several petals from their sides predicted by the commanded poses.

    For every side of every petal, :func:`track_bar_lines` with
    ``params.track_profiles`` profiles and the commanded-pose margin; the sides'
    two edge seeds are then the predicted edges moved onto the found centre line
    (:func:`tracked_petal_edges`).  One kernel call for the whole frame.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The frame (uint8, uint16 or float).
    camera : Camera
    rois : sequence of PetalROI
    preds : sequence of PredictedPetal
        Sides predicted in the real image px (as for the Hough path).
    params : MeasureParams
        ``track_profiles``, ``track_min_support``, ``angle_tol_rad``,
        ``margin_mm``, ``profile_half_px``.
    margin_px : sequence of float, optional
        Commanded-pose margin in the image per petal, px (default from
        ``params.margin_mm`` and each ROI's depth).

    Returns
    -------
    list of (PetalEdges or None)
        Per petal: its seeds when all three sides were found with at least
        ``params.track_min_support`` of their profiles agreeing; otherwise None
        (the caller falls back to the Hough path).
    """
    M = len(preds)
    if M == 0:
        return []
    if margin_px is None:
        scale = params.margin_mm * camera.focal_px
        margin_px = [scale / max(r.depth_mm, 1e-6) for r in rois]
    centre, edge, hw3, ptheta = _pred_arrays(preds)
    th, cc, ok = np.empty((M, 3)), np.empty((M, 3)), np.zeros((M, 3), dtype=bool)
    seeds = _seed_arrays(M)
    sel = _track_petals_kernel(
        _kernel_image(image),
        centre,
        edge,
        hw3,
        ptheta,
        np.array(margin_px, dtype=float),
        max(int(params.track_profiles), 4),
        float(params.track_min_support),
        float(params.angle_tol_rad),
        float(params.profile_half_px),
        th,
        cc,
        ok,
        *seeds,
    )
    return [_petal_edges(seeds, m) if sel[m] else None for m in range(M)]


def tracked_petal_edges(theta_rad, offset_px, preds, margin_px, params) -> list[PetalEdges]:
    """Edge seeds of petals whose three bars were tracked, batched (one kernel).

    Each side's two seeds are its predicted edges (not parallel to the centre line
    under perspective) moved by the rigid image motion that takes the predicted
    centre line onto the tracked one; the sampled ranges are the predicted edges'
    extents with the tip ends at the intersections of the tracked centre lines,
    trimmed as :func:`~dockpose.vision.measure.petal_edges_from_lines` does (the
    neighbouring bar at a tip vertex, the profile half-length, and a slack for the
    commanded-pose error).

    Parameters
    ----------
    theta_rad, offset_px : array_like, shape (M, 3)
        Tracked centre line of each side, ``(cos, sin)(theta) . p = offset``, px.
    preds : sequence of PredictedPetal, length M
    margin_px : array_like, shape (M,)
        Commanded-pose margin in the image, px.
    params : MeasureParams
        ``profile_half_px``.

    Returns
    -------
    list of PetalEdges
        ``sides == [0, 1, 2]``, ``tracked`` True, seed sigma 1 px.
    """
    th = np.ascontiguousarray(theta_rad, dtype=float).reshape(-1, 3)
    M = len(th)
    centre, edge, hw3, ptheta = _pred_arrays(preds)
    seeds = _seed_arrays(M)
    _tracked_edges_kernel(
        th,
        np.ascontiguousarray(offset_px, dtype=float).reshape(M, 3),
        hw3.reshape(M, 3),
        ptheta.reshape(M, 3),
        edge.reshape(M, 3, 2, 2, 2),
        centre.reshape(M, 3, 2, 2),
        np.ascontiguousarray(margin_px, dtype=float).reshape(M),
        float(params.profile_half_px),
        np.ones(M, dtype=bool),
        *seeds,
    )
    return [_petal_edges(seeds, m) for m in range(M)]
