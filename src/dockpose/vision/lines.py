"""Edge lines inside one ROI (paper 001, section 4.1.2) and their sub-pixel refinement.

Paper steps, per ROI sub-image:

1. median filter (eq. 12), 3x3 or 5x5 (:func:`median_filtered`);
2. Canny edges with thresholds *relative to the ROI's contrast*
   (:func:`canny_thresholds`): with ``c = p98 - p2`` the grey-level spread of the
   (filtered) ROI, ``high = 1.0 c`` and ``low = 0.4 c`` in units of OpenCV's 3x3
   Sobel gradient (whose peak on a sharp step of height ``c`` is ``4 c``, and about
   ``2 c`` on a step blurred by 1 px), so the thresholds follow the illumination;
3. standard Hough transform in the ``(theta, rho)`` form: :func:`hough_lines`
   (``cv2.HoughLines``) or :func:`hough_lines_in_range` (the same transform,
   ``cv2.HoughLinesWithAccumulator``, over one angular range, with votes).

Beyond the paper, :func:`refine_edge_lines` moves each chosen Hough line to the
sub-pixel edge.  Along the line it samples the image (bilinear) on short profiles
across the line, finds on each profile the edge position by the step-integral
(moment) estimate ``s_e = s_end - integral((I - a) / (b - a)) ds`` -- exact for any
symmetric blur when the profile is centred on the edge, and linear in the noise --
and fits a straight line to those points by total least squares with 3-sigma
rejection.  A profile shorter than the edge's transition (a thin bar allows
little more than its half width) reads its plateaus ``a``, ``b`` inside the
transition; off centre by ``delta``, it then finds the edge at only
``(1 - alpha) delta``.  To first order in ``delta`` (for a symmetric blur),
``alpha = (d_a + d_b) (L / ds - 1/2) / (b - a)``, with ``d_a``, ``d_b`` the
differences of the two samples at each end, ``L`` the half length and ``ds``
the sample step: about 0.3 for a 1.7 px half length at 0.8 px blur, so a seed
0.25 px off would leave 0.08 px.  Each edge's mean ``alpha`` over its profiles
divides the points' shifts out (``truncation_correction``; left: within 3 % of
``delta``), which is what re-centring the profiles until they stop moving would
converge to, at no extra sampling.  A first, coarse pass re-centres the
profiles on the fitted line and measures each edge's spread (blur); the final
pass lengthens the profiles of blurred edges to ``3 sigma + 1`` px.  The Hough
grid (1 px, 0.5 deg) alone limits the edge to about +-0.5 px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic, overload


def median_filtered(roi: np.ndarray, ksize: int = 3) -> np.ndarray:
    """Median filter (paper eq. 12) of a ROI; ``ksize`` 3 or 5 (any dtype cv2 accepts)."""
    if ksize <= 1:
        return roi
    return cv2.medianBlur(np.ascontiguousarray(roi), ksize)


def to_uint8(roi: np.ndarray) -> np.ndarray:
    """A uint8 ROI for Canny: 8-bit input unchanged, 16-bit or float stretched to 0..255."""
    if roi.dtype == np.uint8:
        return roi
    lo, hi = np.percentile(roi[::2, ::2], [0.5, 99.5])
    scale = 255.0 / max(float(hi - lo), 1e-9)
    return np.clip((roi.astype(np.float32) - lo) * scale, 0, 255).astype(np.uint8)


def canny_thresholds(roi_u8: np.ndarray, low_ratio: float = 0.4, high_ratio: float = 1.0):
    """Canny hysteresis thresholds from the ROI's contrast.

    Parameters
    ----------
    roi_u8 : ndarray, uint8, shape (h, w)
        Filtered ROI.
    low_ratio, high_ratio : float
        Thresholds as multiples of the contrast ``c = p98 - p2`` (grey levels),
        compared with the 3x3 Sobel gradient magnitude (L2).

    Returns
    -------
    (low, high) : tuple of float
    """
    # percentiles from the 256-bin histogram (exact for uint8, and cheap)
    hist = cv2.calcHist([roi_u8], [0], None, [256], [0, 256]).ravel()
    cum = np.cumsum(hist)
    lo, hi = np.searchsorted(cum, [0.02 * cum[-1], 0.98 * cum[-1]])
    c = max(float(hi - lo), 4.0)
    return low_ratio * c, high_ratio * c


def canny_edges(roi_u8: np.ndarray, low_ratio: float = 0.4, high_ratio: float = 1.0):
    """Binary edge image (uint8 0/255) of a filtered ROI with contrast-relative thresholds."""
    low, high = canny_thresholds(roi_u8, low_ratio, high_ratio)
    return cv2.Canny(roi_u8, low, high, apertureSize=3, L2gradient=True)


def hough_lines(
    edges: np.ndarray,
    threshold: int,
    rho_res_px: float = 1.0,
    theta_res_rad: float = np.deg2rad(0.5),
    max_lines: int = 60,
) -> np.ndarray:
    """Standard Hough lines of a binary edge image, strongest first.

    Parameters
    ----------
    edges : ndarray, uint8
        Canny output of the ROI.
    threshold : int
        Minimum votes (edge pixels on the line).
    rho_res_px, theta_res_rad : float
        Accumulator resolution.
    max_lines : int
        Keep at most this many lines.

    Returns
    -------
    ndarray, shape (N, 2)
        ``(theta_rad, rho_px)`` in the ROI's pixel coordinates,
        ``u cos(theta) + v sin(theta) = rho``.
    """
    found = cv2.HoughLines(edges, rho_res_px, theta_res_rad, int(max(threshold, 2)))
    if found is None or len(found) == 0:
        return np.empty((0, 2))
    rt = found.reshape(-1, found.shape[-1])[:max_lines, :2]
    return np.stack([rt[:, 1], rt[:, 0]], axis=1).astype(float)


def hough_lines_in_range(
    edges: np.ndarray,
    theta_centre_rad: float,
    theta_tol_rad: float,
    threshold: int,
    rho_res_px: float = 1.0,
    theta_res_rad: float = np.deg2rad(0.5),
    max_lines: int = 30,
) -> np.ndarray:
    """Standard Hough lines whose angle lies within ``theta_centre +- theta_tol``.

    The accumulator spans only that angular range (split in two where it wraps
    through 0 / pi), so one petal side costs a small fraction of a full
    transform.  Lines come strongest first (by votes).

    Parameters
    ----------
    edges : ndarray, uint8
        Binary edge image.
    theta_centre_rad : float
        Predicted line angle, [0, pi).
    theta_tol_rad : float
        Half-width of the angular range (< pi / 2).
    threshold : int
        Minimum votes.
    rho_res_px, theta_res_rad : float
        Accumulator resolution.
    max_lines : int
        Keep at most this many lines.

    Returns
    -------
    ndarray, shape (N, 3)
        ``(theta_rad, rho_px, votes)`` in the image's coordinates, theta in [0, pi).
    """
    lo = theta_centre_rad - theta_tol_rad
    hi = theta_centre_rad + theta_tol_rad
    if lo < 0.0:
        ranges = [(0.0, hi), (np.pi + lo, np.pi)]
    elif hi > np.pi:
        ranges = [(lo, np.pi), (0.0, hi - np.pi)]
    else:
        ranges = [(lo, hi)]
    found = []
    for a, b in ranges:
        if b - a < theta_res_rad:
            continue
        res = cv2.HoughLinesWithAccumulator(
            edges, rho_res_px, theta_res_rad, int(max(threshold, 2)), min_theta=a, max_theta=b
        )
        if res is not None and len(res):
            found.append(res.reshape(-1, 3))
    if not found:
        return np.empty((0, 3))
    if len(found) == 1:
        rtv = found[0]
    else:
        rtv = np.concatenate(found, axis=0)
        rtv = rtv[np.argsort(-rtv[:, 2], kind="stable")]
    return rtv[:max_lines, [1, 0, 2]].astype(float)


@dataclass(frozen=True)
class EdgeFit:
    """Sub-pixel edge lines fitted in one ROI.

    Attributes
    ----------
    normal : ndarray, shape (E, 2)
        Unit normal of each line.
    offset_px : ndarray, shape (E,)
        ``normal . p = offset`` for the points p of the line (ROI pixel coordinates).
    rms_px : ndarray, shape (E,)
        RMS distance of the accepted edge points from the line.
    n_points : ndarray of int, shape (E,)
        Accepted edge points (0: the fit failed).
    points_px : ndarray, shape (E, K, 2)
        The edge points (ROI pixels; NaN where rejected).
    contrast : ndarray, shape (E,)
        Mean grey-level step across the edge along ``+normal`` (its sign is the
        edge's polarity).
    n_profiles : ndarray of int, shape (E,)
        Profiles sampled along each edge.
    point_contrast : ndarray, shape (E, K)
        Each accepted point's grey-level step along ``+normal`` (NaN where rejected).
    window : ndarray, shape (E, 3)
        The final pass's profile per edge: half length (px), samples per half
        ``S`` (the profile has ``2 S + 1``) and the truncation factor ``alpha``
        that was divided out (see the module docstring).
    ramp_shift_px : ndarray, shape (E,), or None
        RMS shift of each edge's points by :func:`correct_illumination_ramps`;
        for an edge whose petal's field failed the planarity test (points not
        moved), the shift that field would give: the size of the illumination
        bias the edge may carry either way (None: not corrected).
    """

    normal: np.ndarray
    offset_px: np.ndarray
    rms_px: np.ndarray
    n_points: np.ndarray
    points_px: np.ndarray
    contrast: np.ndarray
    n_profiles: np.ndarray
    point_contrast: np.ndarray
    window: np.ndarray
    ramp_shift_px: np.ndarray | None = None


MAX_TRUNCATION = 0.9
"""Largest window-truncation factor ``alpha`` corrected (a gain of 10 on the point's shift)."""


# Compiled kernels.  First-use compile time is kept down as in ``pnp.py``: no
# Python wrapper on the kernels only kernels call; loops instead of ``np.full``,
# ``.max()`` and array expressions; no literal arguments where a kernel is also
# called with variables.  The small helpers are ordinary calls, not
# ``inline="always"``: inlined, each call site compiled its own copy (measured
# 1.3 s more cold compile of track.py + lines.py, the per-frame time the same).


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _tls_from_moments_kernel(sw, sx, sy, sxx, sxy, syy):
    """Weighted TLS line from the weighted sums of a point set's coordinates.

    Parameters are ``sum w``, ``sum w x``, ``sum w y``, ``sum w x^2``,
    ``sum w x y``, ``sum w y^2`` of coordinates relative to a reference point near
    the points (so that the sums keep their precision).  The normal is
    perpendicular to the direction of largest spread about the weighted centroid.

    Returns
    -------
    (nx, ny, offset, ss)
        Unit normal, ``offset = n . centroid`` relative to the reference point, and
        the weighted sum of squared distances from the line (``n^T C n``, the
        scatter matrix's smaller eigenvalue).
    """
    w = sw if sw > 0.0 else 1.0
    mx = sx / w
    my = sy / w
    cxx = sxx - sx * mx
    cxy = sxy - sx * my
    cyy = syy - sy * my
    phi = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)  # direction of largest spread
    nx = -np.sin(phi)
    ny = np.cos(phi)
    ss = nx * nx * cxx + 2.0 * nx * ny * cxy + ny * ny * cyy
    return nx, ny, nx * mx + ny * my, max(ss, 0.0)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _moments_kernel(x, y, w, n, x0, y0):
    """The six weighted sums of :func:`_tls_from_moments_kernel` over ``k < n``.

    Coordinates ``(x[k] - x0, y[k] - y0)``; points with ``w[k] <= 0`` are ignored
    (their coordinates may be anything, NaN too).
    """
    sw = 0.0
    sx = 0.0
    sy = 0.0
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    for k in range(n):
        wk = w[k]
        if wk > 0.0:
            u = x[k] - x0
            v = y[k] - y0
            sw += wk
            sx += wk * u
            sy += wk * v
            sxx += wk * u * u
            sxy += wk * u * v
            syy += wk * v * v
    return sw, sx, sy, sxx, sxy, syy


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def tls_line_kernel(x, y, w):
    """Weighted TLS line of one point set: x, y, w (K,) -> (nx, ny, offset, mx, my).

    Points with ``w <= 0`` are ignored (their coordinates may be anything, NaN too);
    ``(mx, my)`` is the weighted centroid and ``offset = n . (mx, my)``.
    """
    # coordinates relative to the first used point
    x0 = 0.0
    y0 = 0.0
    for k in range(w.shape[0]):
        if w[k] > 0.0:
            x0 = x[k]
            y0 = y[k]
            break
    sw, sx, sy, sxx, sxy, syy = _moments_kernel(x, y, w, w.shape[0], x0, y0)
    nx, ny, off, _ = _tls_from_moments_kernel(sw, sx, sy, sxx, sxy, syy)
    sw = sw if sw > 0.0 else 1.0
    return nx, ny, off + nx * x0 + ny * y0, x0 + sx / sw, y0 + sy / sw


@njit(cache=True, nogil=True)
def _fit_lines_tls_kernel(pts, w, normal_out, offset_out, resid_out):
    """:func:`tls_line_kernel` of every point set of ``pts`` (E, K, 2), ``w`` (E, K)."""
    # contiguous coordinates: tls_line_kernel compiles once (track.py's are too)
    x = np.empty(pts.shape[1])
    y = np.empty(pts.shape[1])
    for e in range(pts.shape[0]):
        for k in range(pts.shape[1]):
            x[k] = pts[e, k, 0]
            y[k] = pts[e, k, 1]
        nx, ny, off, mx, my = tls_line_kernel(x, y, w[e])
        normal_out[e, 0] = nx
        normal_out[e, 1] = ny
        offset_out[e] = off
        for k in range(pts.shape[1]):
            resid_out[e, k] = (pts[e, k, 0] - mx) * nx + (pts[e, k, 1] - my) * ny


def fit_lines_tls(pts: np.ndarray, w: np.ndarray):
    """Weighted total-least-squares lines of point sets.

    Parameters
    ----------
    pts : ndarray, shape (E, K, 2)
        Points of E lines, px (any value, NaN too, where the weight is 0).
    w : ndarray, shape (E, K)
        Weights, >= 0 (0: not used).

    Returns
    -------
    normal : ndarray, shape (E, 2)
        Unit normals (an arbitrary unit vector for a line without points).
    offset : ndarray, shape (E,)
        ``normal . p = offset``.
    resid : ndarray, shape (E, K)
        Signed point-to-line distances ``normal . p - offset``, px (also for the
        points of weight 0).
    """
    p = np.ascontiguousarray(pts, dtype=float)
    wt = np.ascontiguousarray(w, dtype=float)
    E, K = wt.shape
    normal = np.empty((E, 2))
    offset = np.empty(E)
    resid = np.empty((E, K))
    _fit_lines_tls_kernel(p.reshape(E, K, 2), wt, normal, offset, resid)
    return normal, offset, resid


@intrinsic
def _prefetch(typingctx, flat, index):
    """Hint the CPU to bring ``flat[index]``'s cache line in (``llvm.prefetch``; no result).

    A prefetch never faults and changes no value: it only lets the memory
    system fetch the lines the next profile will read while this one is
    computed (a frame arrives cold: its lines come from DRAM, one miss at a time
    when the loads themselves ask for them).
    """

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(
            context, builder, aryty, ary, [args[1]], wraparound=False, boundscheck=False
        )
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0i8")
        # read, high temporal locality (all cache levels), data cache
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(flat, index), codegen


@njit(cache=True, nogil=True, inline="always")
def _prefetch_rows(flat, w, h, w_u, x, y):
    """Prefetch both rows of the bilinear neighbourhood of ``(x, y)`` (clamped as the sampler)."""
    xc = x if x > 0.0 else 0.0  # (NaN -> 0)
    xc = xc if xc < w - 1.0 else w - 1.0
    yc = y if y > 0.0 else 0.0
    yc = yc if yc < h - 2.0 else h - 2.0
    o = np.uint64(int(yc) * w + int(xc))
    _prefetch(flat, o)
    _prefetch(flat, o + w_u)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def prefetch_segment_kernel(flat, w, h, x0, y0, x1, y1):
    """Prefetch the pixels a bilinear sampler reads along the segment ``(x0, y0)-(x1, y1)``.

    ``flat`` is the C-contiguous (h, w) image raveled, h, w >= 2.  Both rows of
    the bilinear neighbourhood at points at most 2 rows apart and at most half a
    64-byte cache line apart along the rows: every cache line a profile on the
    segment reads (a segment along the rows crosses few lines: one point every
    2 px there asked for each line many times).  Positions are clamped as in
    :func:`sample_profile_kernel`; a segment with a NaN end is skipped.  No
    value is read or changed (a speed hint only).
    """
    span = max(abs(x1 - x0), abs(y1 - y0))
    if not span < 1e6:  # (NaN, or absurd)
        return
    px_per_half_line = 32.0 / flat.itemsize
    n = int(max(0.5 * abs(y1 - y0), abs(x1 - x0) / px_per_half_line)) + 1
    dx = (x1 - x0) / n
    dy = (y1 - y0) / n
    w_u = np.uint64(w)
    x, y = x0, y0
    for _ in range(n + 1):
        _prefetch_rows(flat, w, h, w_u, x, y)
        x += dx
        y += dy


_U8_LEVELS = np.arange(256, dtype=np.float64)
_U8_LEVELS.setflags(write=False)


def _grey_level(flat, o):
    """``float(flat[o])`` (compiled only: see the overload below)."""
    raise NotImplementedError("compiled only")


@overload(_grey_level, inline="always")
def _grey_level_overload(flat, o):
    # a uint8 pixel as float64 by a 2 KB table (a load, L1-resident) instead of
    # an integer-to-float conversion: the same value, a fifth less time per
    # bilinear sample; other dtypes convert
    if flat.dtype == types.uint8:
        return lambda flat, o: _U8_LEVELS[flat[o]]
    return lambda flat, o: np.float64(flat[o])


@njit(cache=True, nogil=True, inline="always")
def _bilinear(flat, w, w_u, xc, yc):
    """The bilinear sample at ``(xc, yc)``, both within ``[0, w - 1) x [0, h - 1)``."""
    one = np.uint64(1)
    ix = int(xc)  # = floor: xc >= 0
    iy = int(yc)
    fx = xc - ix
    fy = yc - iy
    o = np.uint64(iy * w + ix)
    v00 = _grey_level(flat, o)
    v01 = _grey_level(flat, o + one)
    v10 = _grey_level(flat, o + w_u)
    v11 = _grey_level(flat, o + w_u + one)
    top = v00 + fx * (v01 - v00)
    return top + fy * (v10 + fx * (v11 - v10) - top)


@njit(cache=True, nogil=True)
def sample_profile_kernel(image, flat, bx, by, nx, ny, s, out):
    """Bilinear samples of ``image`` at ``(bx, by) + s[i] (nx, ny)`` into ``out``; their sum.

    ``image`` (h, w), h, w >= 2; ``flat`` is the C-contiguous image raveled; ``s``
    (P,) is evenly spaced.  The border is replicated: positions are clamped to
    ``[0, w - 1 - 1e-9] x [0, h - 1 - 1e-9]`` (the same as OpenCV's
    ``BORDER_REPLICATE`` up to a weight of 1e-9 on the last row or column's
    neighbour), so that one branch-free loop serves every profile; NaN positions
    give the pixel (0, 0).  A profile whose ends lie a pixel inside the image
    (nearly all) skips the clamps, which would change none of its positions.
    """
    h, w = image.shape
    P = s.shape[0]
    x_lim = w - 1.0 - 1e-9
    y_lim = h - 1.0 - 1e-9
    x = bx + s[0] * nx
    y = by + s[0] * ny
    dx = (s[P - 1] - s[0]) / max(P - 1, 1) * nx
    dy = (s[P - 1] - s[0]) / max(P - 1, 1) * ny
    # unsigned offsets: no negative-index wraparound in the compiled loads
    w_u = np.uint64(w)
    tot = 0.0
    x_end = x + (P - 1) * dx  # (the accumulated positions stay within 1e-9 px of the line)
    y_end = y + (P - 1) * dy
    if (
        min(x, x_end) >= 1.0
        and max(x, x_end) <= w - 2.0
        and min(y, y_end) >= 1.0
        and max(y, y_end) <= h - 2.0
    ):  # (False for NaN)
        for i in range(P):
            v = _bilinear(flat, w, w_u, x, y)
            out[i] = v
            tot += v
            x += dx
            y += dy
        return tot
    for i in range(P):
        xc = x if x > 0.0 else 0.0  # (NaN -> 0)
        xc = xc if xc < x_lim else x_lim
        yc = y if y > 0.0 else 0.0
        yc = yc if yc < y_lim else y_lim
        v = _bilinear(flat, w, w_u, xc, yc)
        out[i] = v
        tot += v
        x += dx
        y += dy
    return tot


@njit(cache=True, nogil=True, inline="always")  # per profile: no call
def _edge_spread_kernel(prof, s, s_edge, contrast, deriv):
    """Blur (Gaussian sigma, px) of the edge at ``s_edge`` on one profile ``prof`` at ``s``.

    The second moment of the profile's derivative (along the step's polarity) about
    the edge, counting only the derivative above 20 % of its peak (against noise);
    for a Gaussian edge that moment is ``0.7216 sigma``.  ``deriv`` (>= P - 1) is
    scratch.
    """
    sgn = 1.0 if contrast > 0.0 else (-1.0 if contrast < 0.0 else 0.0)
    P = prof.shape[0]
    d_max = -np.inf
    for i in range(P - 1):
        d = (prof[i + 1] - prof[i]) * sgn
        deriv[i] = d
        if d > d_max:
            d_max = d
    floor = 0.2 * d_max
    mom = 0.0
    den = 0.0
    for i in range(P - 1):
        d = deriv[i] - floor
        if d > 0.0:
            off = 0.5 * (s[i] + s[i + 1]) - s_edge
            mom += d * off * off
            den += d
    return np.sqrt(mom / max(den, 1e-9)) / 0.7216


@njit(cache=True, nogil=True)
def median_kernel(a, n):
    """Median of ``a[:n]`` (n >= 1); reorders ``a[:n]`` (quickselect: no full sort)."""
    m = (n - 1) // 2
    lo = 0
    hi = n - 1
    while lo < hi:
        # median-of-three pivot, Hoare partition
        mid = (lo + hi) // 2
        p = max(min(a[lo], a[hi]), min(max(a[lo], a[hi]), a[mid]))
        i = lo
        j = hi
        while i <= j:
            while a[i] < p:
                i += 1
            while a[j] > p:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if m <= j:
            hi = j
        elif m >= i:
            lo = i
        else:
            break
    lower = a[m]
    if n % 2 == 1:
        return lower
    upper = a[m + 1]
    for k in range(m + 2, n):
        upper = min(upper, a[k])
    return 0.5 * (lower + upper)


PREFETCH_AHEAD = 3
"""Profiles of an edge the sub-pixel fit prefetches ahead of the one it samples."""


@njit(cache=True, nogil=True, inline="always")
def _prefetch_profile(flat, w, h, ax, ay, nx, ny, length, j, s, P):
    """Prefetch the profile at ``j`` px along an edge of ``length`` px about ``(ax, ay)``."""
    if j > length:
        return
    t = -0.5 * length + j
    bx = ax - t * ny
    by = ay + t * nx
    # the ends and the middle only: the profiles 2 px apart along the edge share
    # most of their lines, and the rows between these points were asked for by
    # the profiles before
    w_u = np.uint64(w)
    _prefetch_rows(flat, w, h, w_u, bx + s[0] * nx, by + s[0] * ny)
    _prefetch_rows(flat, w, h, w_u, bx, by)
    _prefetch_rows(flat, w, h, w_u, bx + s[P - 1] * nx, by + s[P - 1] * ny)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _refine_batch_kernel(
    image,
    idx,
    passes,
    want_growth,
    n0,
    c0,
    t_range,
    hw0,
    cap0,
    step_px,
    profile_step_px,
    reject_sigma,
    coarse_factor,
    correct,
    normal,
    offset,
    rms,
    n_points,
    points,
    contrast,
    n_profiles,
    point_contrast,
    window,
    grow,
):
    """``passes`` refinement passes of the edges ``idx`` from their seeds, into the outputs.

    Each edge's profile has ``2 S_b + 1`` samples exactly ``profile_step`` apart,
    ``S_b`` its half window in whole steps (rounded); the batch's arrays hold
    ``2 S + 1``, ``S = ceil(max hw / profile_step)``.  Writes row ``idx[b]`` of
    every output; ``grow`` (with ``want_growth``): the edge's profile would grow
    for blur after the last pass.
    """
    B = idx.shape[0]
    h, w_img = image.shape
    flat = image.reshape(h * w_img)
    K_out = points.shape[1]
    n = np.empty((B, 2))
    c = np.empty(B)
    hw = np.empty(B)
    cap = np.empty(B)
    length = np.empty(B)
    anchor = np.empty((B, 2))
    for b in range(B):
        e = idx[b]
        n[b, 0] = n0[e, 0]
        n[b, 1] = n0[e, 1]
        c[b] = c0[e]
        hw[b] = hw0[e]
        cap[b] = max(cap0[e], hw0[e])
        length[b] = max(t_range[e, 1] - t_range[e, 0], 0.0)
        # sample around a fixed anchor (the middle of the range) rather than from
        # the foot point: when a pass rotates the line, a foot point far from the
        # edge (large offset) would slide the sampled segment along the edge
        t_mid = 0.5 * (t_range[e, 0] + t_range[e, 1])
        anchor[b, 0] = c[b] * n[b, 0] - t_mid * n[b, 1]
        anchor[b, 1] = c[b] * n[b, 1] + t_mid * n[b, 0]
    for ip in range(passes):
        final = ip == passes - 1
        hw_max = hw[0]
        len_max = length[0]
        for b in range(1, B):
            hw_max = max(hw_max, hw[b])
            len_max = max(len_max, length[b])
        S = max(int(np.ceil(hw_max / profile_step_px)), 1)
        P = 2 * S + 1
        # re-centring passes use every coarse_factor-th profile only
        spacing = step_px if final else step_px * coarse_factor
        K = max(int(np.ceil(len_max / spacing)) + 1, 2)
        prof = np.empty(P)
        deriv = np.empty(P)
        s = np.empty(P)
        con = np.empty(K)
        s_e = np.empty(K)
        spread = np.empty(K)
        px = np.empty(K)
        py = np.empty(K)
        wts = np.empty(K)
        good = np.empty(K, dtype=np.bool_)
        absc = np.empty(K)
        trunc = np.empty(K)
        foot_x = np.empty(K)
        foot_y = np.empty(K)
        for b in range(B):
            nx = n[b, 0]
            ny = n[b, 1]
            hw_b = hw[b]
            # the edge's spread (blur) is measured in a re-centring pass, or (in a
            # full-density pass) from every coarse_factor-th profile only
            measure_blur = (not final or want_growth) and cap[b] > hw_b
            # each edge's profile spans its own half window, rounded to whole
            # profile steps: the samples keep the step exactly (a divisor of the
            # pixel pitch), so along an edge near a pixel axis every pixel
            # centre's kink of the bilinear profile sits at the same offset from
            # the samples, and their trapezoid sum is the profile's exact
            # integral; spacings scaled to the window (hw / S) made the estimate
            # depend on the edge's sub-pixel phase by up to 0.05 px on sharp
            # edges (a bias the whole edge shares)
            S_b = min(max(int(np.floor(hw_b / profile_step_px + 0.5)), 1), S)
            P_b = 2 * S_b + 1
            for i in range(P_b):
                s[i] = (i - S_b) * profile_step_px
            ds = profile_step_px
            s_end = s[P_b - 1]
            s_b = s[:P_b]
            prof_b = prof[:P_b]
            dist = anchor[b, 0] * nx + anchor[b, 1] * ny - c[b]  # onto the line
            ax = anchor[b, 0] - dist * nx
            ay = anchor[b, 1] - dist * ny
            anchor[b, 0] = ax
            anchor[b, 1] = ay
            # profiles within the range (an int64, not the literal 0: median_kernel
            # would compile a specialisation for a literal first count)
            nv = np.int64(0)
            k_coarse = 0
            # the first profiles' pixels on their way in (then each profile asks
            # for the one PREFETCH_AHEAD further while it is sampled)
            for k in range(min(PREFETCH_AHEAD, K)):
                _prefetch_profile(flat, w_img, h, ax, ay, nx, ny, length[b], k * spacing, s, P_b)
            for k in range(K):
                j = k * spacing
                if j > length[b]:
                    break
                t = -0.5 * length[b] + j
                bx = ax - t * ny
                by = ay + t * nx
                if k + PREFETCH_AHEAD < K:
                    ja = (k + PREFETCH_AHEAD) * spacing
                    _prefetch_profile(flat, w_img, h, ax, ay, nx, ny, length[b], ja, s, P_b)
                tot = sample_profile_kernel(image, flat, bx, by, nx, ny, s_b, prof_b)
                # a profile is a straight segment: inside when both its ends are
                xa = bx + s[0] * nx
                xb = bx + s_end * nx
                ya = by + s[0] * ny
                yb = by + s_end * ny
                inside = (
                    min(xa, xb) >= 0.0
                    and max(xa, xb) <= w_img - 1
                    and min(ya, yb) >= 0.0
                    and max(ya, yb) <= h - 1
                )
                # plateaus from two end samples each; the trapezoid integral of
                # (I - a) / (b - a) over the profile gives the edge position
                a = 0.5 * (prof[0] + prof[1])
                cn = 0.5 * (prof[P_b - 2] + prof[P_b - 1]) - a
                tot = tot - 0.5 * (prof[0] + prof[P_b - 1]) - (P_b - 1) * a
                inv = 1.0 / cn if abs(cn) > 1e-9 else 1.0
                se = s_end - ds * tot * inv
                s_e[k] = se
                con[k] = cn
                absc[k] = abs(cn)
                good[k] = inside and abs(se) < s_end  # and the contrast test below
                # the window's truncation: plateaus read inside the transition
                # pull the estimate towards the window's centre by the factor
                # 1 - alpha (see the module docstring)
                trunc[k] = (prof[1] - prof[0] + prof[P_b - 1] - prof[P_b - 2]) * (S_b - 0.5) * inv
                foot_x[k] = bx
                foot_y[k] = by
                px[k] = bx + se * nx
                py[k] = by + se * ny
                # (a counter, not k % coarse_factor: integer division is slow)
                if measure_blur and (not final or k_coarse == 0):
                    spread[k] = _edge_spread_kernel(prof_b, s_b, se, cn, deriv)
                else:
                    spread[k] = -1.0  # not measured
                k_coarse = k_coarse + 1 if k_coarse + 1 < coarse_factor else 0
                nv += 1
            # drop the profiles of low contrast (below a quarter of the median);
            # TLS fit of the others (coordinates relative to the anchor)
            typical = median_kernel(absc, nv)
            n_good = 0
            alpha = 0.0
            for k in range(nv):
                good[k] = good[k] and abs(con[k]) > 0.25 * typical
                wts[k] = 1.0 if good[k] else 0.0
                if good[k]:
                    alpha += trunc[k]
                    n_good += 1
            # the edge's mean truncation factor (one profile's is noisy), and each
            # point moved to where the untruncated estimate would put it
            alpha = min(max(alpha / max(n_good, 1), 0.0), MAX_TRUNCATION) if correct else 0.0
            gain = 1.0 / (1.0 - alpha)
            for k in range(nv):
                px[k] = foot_x[k] + s_e[k] * gain * nx
                py[k] = foot_y[k] + s_e[k] * gain * ny
            sw, sx, sy, sxx, sxy, syy = _moments_kernel(px, py, wts, nv, ax, ay)
            fnx, fny, off, ss = _tls_from_moments_kernel(sw, sx, sy, sxx, sxy, syy)
            # one rejection round at reject_sigma x RMS (at least 0.05 px), refit
            lim = reject_sigma * max(np.sqrt(ss / max(sw, 1.0)), 0.05)
            for k in range(nv):
                near = abs(fnx * (px[k] - ax) + fny * (py[k] - ay) - off) <= lim
                wts[k] = 1.0 if good[k] and near else 0.0
            sw, sx, sy, sxx, sxy, syy = _moments_kernel(px, py, wts, nv, ax, ay)
            fnx, fny, off, ss = _tls_from_moments_kernel(sw, sx, sy, sxx, sxy, syy)
            fc = off + fnx * ax + fny * ay
            cnt = sw
            ok = cnt >= 3.0
            grown = False
            if measure_blur:
                # a blurred edge needs a longer profile (3 sigma + 1 px) so that its
                # plateaus are reached, and a sampled range trimmed by the longer
                # profile and 2 sigma more at both ends (corners, bar ends); the
                # spread is averaged over the accepted points' profiles
                sum_w = 0.0
                sum_ws = 0.0
                for k in range(nv):
                    if wts[k] > 0.0 and spread[k] >= 0.0:
                        sum_ws += spread[k]
                        sum_w += 1.0
                sig = sum_ws / max(sum_w, 1.0)
                # only a clear excess over the window grows it: noise inflates the
                # spread estimate a little (about 1.0 px at PSF 0.8 px without
                # noise, 1.4 px at read noise 800 e-)
                want = 3.0 * sig + 1.0
                new_hw = min(max(want, hw_b), cap[b]) if want > hw_b + 2.0 else hw_b
                if new_hw > hw_b:
                    grown = True
                    shrink = min(new_hw - hw_b + 2.0 * sig, 0.25 * length[b])
                    length[b] = length[b] - 2.0 * shrink
                    hw[b] = new_hw
            # keep the normals' orientation of the input
            if fnx * nx + fny * ny < 0.0:
                fnx = -fnx
                fny = -fny
                fc = -fc
            if ok:
                n[b, 0] = fnx
                n[b, 1] = fny
                c[b] = fc
            if final:
                e = idx[b]
                normal[e, 0] = n[b, 0]
                normal[e, 1] = n[b, 1]
                offset[e] = c[b]
                rms[e] = np.sqrt(ss / max(cnt, 1.0)) if ok else np.inf
                n_points[e] = int(cnt) if ok else 0
                sc = 0.0
                for k in range(K_out):
                    if k < nv and wts[k] > 0.0:
                        points[e, k, 0] = px[k]
                        points[e, k, 1] = py[k]
                        point_contrast[e, k] = con[k]
                        sc += con[k]
                    else:
                        points[e, k, 0] = np.nan
                        points[e, k, 1] = np.nan
                        point_contrast[e, k] = np.nan
                contrast[e] = sc / cnt if cnt > 0.0 else np.nan
                n_profiles[e] = nv
                window[e, 0] = s_end
                window[e, 1] = S_b
                window[e, 2] = alpha
                grow[e] = grown


@njit(cache=True, nogil=True)
def _refine_edges_kernel(
    image,
    n0,
    c0,
    t_range,
    hw0,
    cap0,
    redo_shift,
    passes,
    step_px,
    profile_step_px,
    reject_sigma,
    coarse_factor,
    correct,
):
    """Every pass of :func:`refine_edge_lines` (the adaptive ones too).

    Returns ``(normal, offset, rms, n_points, points, contrast, n_profiles,
    point_contrast, window)``, the fields of :class:`EdgeFit`.
    """
    E = n0.shape[0]
    length_max = 0.0
    for e in range(E):
        length_max = max(length_max, t_range[e, 1] - t_range[e, 0])
    K_out = max(int(np.ceil(length_max / step_px)) + 1, 2)
    normal = np.zeros((E, 2))
    offset = np.zeros(E)
    rms = np.empty(E)
    n_points = np.zeros(E, dtype=np.int64)
    points = np.empty((E, K_out, 2))
    contrast = np.empty(E)
    n_profiles = np.zeros(E, dtype=np.int64)
    point_contrast = np.empty((E, K_out))
    window = np.zeros((E, 3))
    for e in range(E):  # (loops: np.full compiles a helper each)
        rms[e] = np.inf
        contrast[e] = np.nan
        for k in range(K_out):
            points[e, k, 0] = np.nan
            points[e, k, 1] = np.nan
            point_contrast[e, k] = np.nan
    out = (normal, offset, rms, n_points, points, contrast, n_profiles, point_contrast, window)
    grow = np.zeros(E, dtype=np.bool_)
    seeds = (
        n0, c0, t_range, hw0, cap0, step_px, profile_step_px, reject_sigma, coarse_factor, correct
    )  # fmt: skip
    n_first = 0
    for e in range(E):
        if redo_shift[e] >= 0.0:
            n_first += 1
    redo = np.empty(E, dtype=np.int64)
    n_redo = 0
    # the batch kernel's pass count and growth flag as variables, not constants
    # (a literal argument would compile a specialisation of its own)
    growth = np.empty(2, dtype=np.bool_)
    growth[0] = True
    growth[1] = False
    if passes >= 2 and n_first > 0:
        first = np.empty(n_first, dtype=np.int64)
        i = 0
        for e in range(E):
            if redo_shift[e] >= 0.0:
                first[i] = e
                i += 1
        _refine_batch_kernel(image, first, min(passes, 1), growth[0], *seeds, *out, grow)
        for e in range(E):
            again = not (redo_shift[e] >= 0.0)  # a negative threshold: all passes
            if not again:
                # the fitted line's distance from the seed's range ends
                moved = 0.0
                for t in (t_range[e, 0], t_range[e, 1]):
                    ex = c0[e] * n0[e, 0] - t * n0[e, 1]
                    ey = c0[e] * n0[e, 1] + t * n0[e, 0]
                    moved = max(moved, abs(ex * normal[e, 0] + ey * normal[e, 1] - offset[e]))
                again = n_points[e] == 0 or grow[e] or not (moved <= redo_shift[e])
            if again:
                redo[n_redo] = e
                n_redo += 1
    else:
        for e in range(E):
            redo[e] = e
        n_redo = E
    if n_redo > 0:
        _refine_batch_kernel(image, redo[:n_redo], max(passes, 1), growth[1], *seeds, *out, grow)
    return out


def refine_edge_lines(
    image: np.ndarray,
    normal,
    offset_px,
    t_range_px,
    half_window_px,
    step_px: float = 1.0,
    profile_step_px: float = 0.5,
    passes: int = 2,
    reject_sigma: float = 3.0,
    coarse_factor: int = 3,
    max_half_window_px=None,
    redo_shift_px: float | None = None,
    truncation_correction: bool = True,
) -> EdgeFit:
    """Refine edge lines of one ROI to sub-pixel accuracy from 1-D edge profiles.

    Every edge and pass runs in one compiled loop (the numpy form spent its time
    in per-call overhead of a few dozen edges' small arrays).

    Parameters
    ----------
    image : ndarray, uint8, uint16, float32 or float64, shape (h, w), h, w >= 2
        The grey levels (unfiltered: the filter would shift nothing but costs
        resolution); a ROI or the whole frame, in whose pixel coordinates the
        lines are given.  Sampled by exact bilinear interpolation, the border
        replicated.  Other dtypes are converted to float32.
    normal : array_like, shape (E, 2)
        Initial unit normals (from Hough).
    offset_px : array_like, shape (E,)
        Initial offsets, ``normal . p = offset`` in ROI pixels.
    t_range_px : array_like, shape (E, 2)
        Range of the line parameter ``t`` (position along the direction
        ``(-n_y, n_x)`` from the foot point ``offset * normal``) to sample.
    half_window_px : array_like, shape (E,)
        Half-length of each profile across the line, px (keep it inside the bar
        and away from other edges).
    step_px : float
        Spacing of the profiles along the line.
    profile_step_px : float
        Sample spacing along each profile, exactly (each profile's half length
        is ``half_window_px`` rounded to whole steps).  A divisor of the pixel
        pitch (0.5, 0.25) keeps the estimate free of the edge's sub-pixel phase
        along a pixel axis.
    passes : int
        Passes; all but the last re-centre the profiles on a fit from every
        ``coarse_factor``-th profile.
    reject_sigma : float
        Points farther than this many RMS from the line are rejected.
    coarse_factor : int
        Profile thinning of the re-centring passes.
    max_half_window_px : array_like, shape (E,), optional
        When larger than ``half_window_px``: after the first pass each edge's
        spread (blur) is measured and its profile lengthened to ``3 sigma + 1``
        px, up to this cap, with the sampled range shortened accordingly.
    redo_shift_px : float or array_like, shape (E,), optional
        Adaptive passes (with ``passes >= 2``): one full-density pass from the
        given lines first; only the edges whose fitted line moved by more than
        this at either end of its range, whose profile should grow for blur, or
        whose fit failed are refined again with all ``passes`` from the given
        lines (the others keep the one-pass fit: their seed was already good).
        A negative (or NaN) threshold: that edge gets all passes at once.
    truncation_correction : bool
        Undo the pull of each edge point towards its profile's centre that a
        profile too short for the edge's blur causes (its plateaus are read
        inside the transition; see the module docstring).  False: the plain
        step-integral estimate.

    Returns
    -------
    EdgeFit
        ``points_px`` has ``K = max(ceil(max range length / step_px) + 1, 2)``
        slots per edge (NaN beyond the edge's profiles).
    """
    n0 = np.ascontiguousarray(normal, dtype=float).reshape(-1, 2)
    c0 = np.ascontiguousarray(offset_px, dtype=float).reshape(-1)
    tr = np.ascontiguousarray(t_range_px, dtype=float).reshape(-1, 2)
    E = len(c0)
    hw = _per_edge(half_window_px, E)
    cap = hw if max_half_window_px is None else _per_edge(max_half_window_px, E)
    adaptive = redo_shift_px is not None and passes >= 2
    thr = _per_edge(redo_shift_px, E) if adaptive else np.full(E, -1.0)
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        image = image.astype(np.float32)
    if image.ndim != 2 or min(image.shape) < 2:
        raise ValueError(f"need a 2-D image of at least 2 x 2 pixels, got {image.shape}")
    fields = _refine_edges_kernel(
        np.ascontiguousarray(image),
        n0,
        c0,
        tr,
        hw,
        cap,
        thr,
        int(passes),
        float(step_px),
        float(profile_step_px),
        float(reject_sigma),
        int(coarse_factor),
        bool(truncation_correction),
    )
    return EdgeFit(*fields)


@njit(cache=True, nogil=True)
def window_response_kernel(L, S, sigma, ramp):
    """The step-integral estimate on a model edge profile, and its truncation factor.

    The profile is the kernel's: ``2 S + 1`` samples over ``[-L, L]``, plateaus
    from two end samples each.  The model edge sits at 0, a unit step blurred by
    a Gaussian of ``sigma`` px whose bright side rises by ``ramp`` (relative to
    the step, per px): ``Phi(s / sigma) + ramp (s Phi(s / sigma) + sigma^2
    phi_sigma(s))``, the blurred image of ``(1 + ramp s) H(s)``.

    Returns
    -------
    (estimate px, alpha)
        The estimate before the truncation gain, and ``alpha`` as the kernel
        measures it.
    """
    P = 2 * S + 1
    ds = L / S
    inv_r2 = 1.0 / math.sqrt(2.0)
    tot = 0.0
    first = second = last = before_last = 0.0
    for i in range(P):
        x = (i - S) * ds
        z = x / sigma
        cdf = 0.5 * (1.0 + math.erf(z * inv_r2))
        pdf = math.exp(-0.5 * z * z) / (sigma * math.sqrt(2.0 * math.pi))
        v = cdf + ramp * (x * cdf + sigma * sigma * pdf)
        tot += v
        if i == 0:
            first = v
        elif i == 1:
            second = v
        if i == P - 2:
            before_last = v
        elif i == P - 1:
            last = v
    a = 0.5 * (first + second)
    cn = 0.5 * (before_last + last) - a
    tot = tot - 0.5 * (first + last) - (P - 1) * a
    return L - ds * tot / cn, (second - first + last - before_last) * (S - 0.5) / cn


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _window_alpha_kernel(L, S, sigma):
    """``window_response_kernel(L, S, sigma, 0.0)[1]`` from the four samples it depends on.

    Without a ramp the truncation factor needs only the two end samples at each
    end of the profile; the same arithmetic on them gives the same value to the
    last bit (the ramp term adds an exact zero), at a fraction of the cost, in
    the bisection of :func:`ramp_gain_kernel`; the profile's symmetry halves
    the ``erf`` calls again.
    """
    ds = L / S
    inv_r2 = 1.0 / math.sqrt(2.0)
    # the samples at -x and +x (x = S ds, (S - 1) ds): erf is odd to the last
    # bit and so is each rounding of its argument, so two calls give all four
    e_end = math.erf((S * ds / sigma) * inv_r2)
    e_next = math.erf(((S - 1) * ds / sigma) * inv_r2)
    first = 0.5 * (1.0 - e_end)
    second = 0.5 * (1.0 - e_next)
    before_last = 0.5 * (1.0 + e_next)
    last = 0.5 * (1.0 + e_end)
    a = 0.5 * (first + second)
    cn = 0.5 * (before_last + last) - a
    return (second - first + last - before_last) * (S - 0.5) / cn


RAMP_NONPLANAR_MAX = 0.5
"""A group's light field is refused only if it fails the planarity test *and*
the part of the edges' along-slopes the plane misses (beyond their noise) is
more than this fraction of the slopes the plane predicts.  At high signal the
test refuses fields that are planar to a few per cent (a fall-off across the
image times a ramp along each petal), whose edges would then keep the whole
shift, shared by the petals; the allowance for an applied correction
(``shift^2 / 3``, an error up to its size) covers a field wrong by less than
about ``1 / sqrt(3)`` of it."""

RAMP_BISECTION_STEPS = 24
"""Bisection steps of the blur in :func:`ramp_gain_kernel` (the blur to ``4 L / 2^24``)."""

_ALPHA_MARGIN = 1e-12
"""How far a truncation factor must lie from the target to decide a bisection step unseen.

The computed factor (:func:`_window_alpha_kernel`) is within about 1e-14 of the
model's, which rises monotonically with the blur."""


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _alpha_bracket_kernel(L, S, alpha, lo, hi):
    """A narrow interval ``(a, b)`` of blurs around the one whose truncation factor is ``alpha``.

    Regula falsi (Illinois) on ``_window_alpha_kernel(L, S, .) - alpha`` over
    ``[lo, hi]`` (the factor at ``lo`` is below ``alpha``) until the root is known to
    ``1e-9`` of the range, then ``(a, b)`` that far either side of it.  Returned
    only when certified: the factor at
    ``a`` lies below ``alpha`` and the one at ``b`` above it, both by more than
    :data:`_ALPHA_MARGIN`, so that every blur at or below ``a`` has a factor below
    ``alpha`` and every blur at or above ``b`` one that is not (monotonic model,
    computed to about 1e-14); ``b`` is infinite when even ``hi``'s factor is
    below.  Otherwise ``(-inf, inf)``: nothing is certified.
    """
    none = (-np.inf, np.inf)
    a, b = lo, hi
    fa = _window_alpha_kernel(L, S, a) - alpha
    fb = _window_alpha_kernel(L, S, b) - alpha
    if not (fa < -_ALPHA_MARGIN):
        return none
    if fb < -_ALPHA_MARGIN:
        return hi, np.inf  # (every blur of the range is below)
    if not (fb > _ALPHA_MARGIN):
        return none
    width = 1e-9 * (hi - lo)
    side = 0
    for _ in range(60):
        if b - a <= width:
            break
        c = b - fb * (b - a) / (fb - fa)
        if not (a < c < b):
            c = 0.5 * (a + b)
        fc = _window_alpha_kernel(L, S, c) - alpha
        if fc < 0.0:
            a, fa = c, fc
            if side == -1:
                fb *= 0.5  # (Illinois: the stale end's value halved)
            side = -1
        elif fc > 0.0:
            b, fb = c, fc
            if side == 1:
                fa *= 0.5
            side = 1
        else:
            a = b = c
            break
    # a bracket of +-width about the root (regula falsi leaves one end at it)
    c = 0.5 * (a + b)
    a, b = max(c - width, lo), min(c + width, hi)
    if _window_alpha_kernel(L, S, a) - alpha < -_ALPHA_MARGIN and (
        _window_alpha_kernel(L, S, b) - alpha > _ALPHA_MARGIN
    ):
        return a, b
    return none


@njit(cache=True, nogil=True)
def ramp_gain_kernel(L, S, alpha):
    """Shift of the corrected edge estimate per unit relative ramp of the step, px^2.

    The blur is the one whose model profile (:func:`window_response_kernel`)
    has the truncation factor ``alpha`` measured on the edge (bisection; a
    profile long enough to show no truncation takes the sharpest blur, where
    the shift hardly depends on it).  The bisection's steps are decided without
    evaluating the model where a certified bracket of the root
    (:func:`_alpha_bracket_kernel`, a dozen evaluations instead of 24) puts the
    mid point clearly on one side: the same blur to the last bit.
    """
    lo, hi = 0.05, 0.05 + 4.0 * L
    if _window_alpha_kernel(L, S, lo) < alpha:
        r_lo, r_hi = _alpha_bracket_kernel(L, S, alpha, lo, hi)
        for _ in range(RAMP_BISECTION_STEPS):  # (the blur to 4 L / 2^24)
            mid = 0.5 * (lo + hi)
            if mid <= r_lo:
                below = True
            elif mid >= r_hi:
                below = False
            else:
                below = _window_alpha_kernel(L, S, mid) < alpha
            if below:
                lo = mid
            else:
                hi = mid
    eps = 1e-3
    e1, _ = window_response_kernel(L, S, lo, eps)
    return e1 / eps / (1.0 - min(max(alpha, 0.0), MAX_TRUNCATION))


@njit(cache=True, nogil=True)
def _along_t(points, mean_x, normal, e, k):
    """Point ``k`` of edge ``e``: its coordinate along the edge from the edge's mean point, px."""
    return (points[e, k, 0] - mean_x[e, 0]) * -normal[e, 1] + (
        points[e, k, 1] - mean_x[e, 1]
    ) * normal[e, 0]


@njit(cache=True, nogil=True)
def _along_edge(points, mean_x, normal, e, k):
    """Point ``k`` of edge ``e`` from the edge's mean point, projected on the edge's direction.

    An edge's points carry the field's slope along it; their scatter across it
    (noise, a failed profile) says nothing of the field across it, and kept in
    the regression it would make one straight edge (or two parallel ones) look
    like two directions.
    """
    t = _along_t(points, mean_x, normal, e, k)
    return -t * normal[e, 1], t * normal[e, 0]


@njit(cache=True, nogil=True)
def _ramp_residual(pcon, mean_x, grad, points, normal, e, k, g):
    """Point ``k`` of edge ``e``: its step height less the planar field ``g`` predicts there."""
    du, dv = _along_edge(points, mean_x, normal, e, k)
    return abs(pcon[e, k]) - mean_x[e, 2] - grad[g, 0] * du - grad[g, 1] * dv


@njit(cache=True, nogil=True)
def _ramp_correction_kernel(
    points, pcon, normal, window, groups, n_groups, out, shift, normal_out, offset_out, rms_out
):
    """:func:`correct_illumination_ramps` on the kernel's arrays.

    Fills ``out`` (E, K, 2) with the moved points, ``shift`` (E,) with their RMS
    shift (for a group whose field fails the planarity test, the shift it would
    give; its points are not moved), and ``normal_out``, ``offset_out``,
    ``rms_out`` with the TLS lines refitted to them (oriented as ``normal``;
    edges without points keep theirs).
    """
    E, K = pcon.shape
    grad = np.zeros((n_groups, 2))
    mean_x = np.zeros((E, 3))  # per edge: mean u, mean v, mean |c|
    keep = np.empty((E, K), dtype=np.bool_)
    for e in range(E):
        for k in range(K):
            keep[e, k] = np.isfinite(pcon[e, k]) and np.isfinite(points[e, k, 0])
    for rnd in range(2):
        # per edge means, then the pooled within-edge regression per group
        for e in range(E):
            n = 0
            su = sv = sc = 0.0
            for k in range(K):
                if keep[e, k]:
                    n += 1
                    su += points[e, k, 0]
                    sv += points[e, k, 1]
                    sc += abs(pcon[e, k])
            mean_x[e, 0] = su / max(n, 1)
            mean_x[e, 1] = sv / max(n, 1)
            mean_x[e, 2] = sc / max(n, 1)
        A = np.zeros((n_groups, 5))  # suu, suv, svv, suc, svc
        for e in range(E):
            g = groups[e]
            if g < 0:
                continue
            for k in range(K):
                if keep[e, k]:
                    du, dv = _along_edge(points, mean_x, normal, e, k)
                    dc = abs(pcon[e, k]) - mean_x[e, 2]
                    A[g, 0] += du * du
                    A[g, 1] += du * dv
                    A[g, 2] += dv * dv
                    A[g, 3] += du * dc
                    A[g, 4] += dv * dc
        for g in range(n_groups):
            det = A[g, 0] * A[g, 2] - A[g, 1] * A[g, 1]
            tr = A[g, 0] + A[g, 2]
            # two directions of edges are needed: a well-conditioned spread (of the
            # points along their edges: parallel edges alone give a singular one)
            if tr > 0.0 and det > 0.01 * tr * tr:
                grad[g, 0] = (A[g, 2] * A[g, 3] - A[g, 1] * A[g, 4]) / det
                grad[g, 1] = (A[g, 0] * A[g, 4] - A[g, 1] * A[g, 3]) / det
            else:
                grad[g, 0] = grad[g, 1] = 0.0
        if rnd == 0:
            # one rejection round at 3 RMS per group (a specular blob, clutter in a profile)
            ss = np.zeros(n_groups)
            cnt = np.zeros(n_groups, dtype=np.int64)
            for e in range(E):
                g = groups[e]
                if g < 0 or g >= n_groups:
                    continue
                for k in range(K):
                    if keep[e, k]:
                        r = _ramp_residual(pcon, mean_x, grad, points, normal, e, k, g)
                        ss[g] += r * r
                        cnt[g] += 1
            for e in range(E):
                g = groups[e]
                if g < 0 or g >= n_groups:
                    continue
                lim = 3.0 * math.sqrt(ss[g] / max(cnt[g], 1))
                for k in range(K):
                    if keep[e, k]:
                        r = _ramp_residual(pcon, mean_x, grad, points, normal, e, k, g)
                        keep[e, k] = abs(r) <= lim
    # the planar field must explain each edge's own slope along it (a field that
    # is not one, e.g. a level ramp per bar, would shift the edges wrongly): the
    # edges' slopes against the plane's, a chi-square test at 99.9 %
    chi2 = np.zeros(n_groups)
    dof = np.zeros(n_groups)
    miss2 = np.zeros(n_groups)  # per group: sum (slope - pred)^2 - var, sum pred^2
    pred2 = np.zeros(n_groups)
    for e in range(E):
        g = groups[e]
        if g < 0:
            continue
        dx, dy = -normal[e, 1], normal[e, 0]
        n = 0
        stt = stc = 0.0
        for k in range(K):
            if keep[e, k]:
                t = _along_t(points, mean_x, normal, e, k)
                stt += t * t
                stc += t * (abs(pcon[e, k]) - mean_x[e, 2])
                n += 1
        if n < 5 or not stt > 0.0:
            continue
        slope_e = stc / stt
        ss = 0.0
        for k in range(K):
            if keep[e, k]:
                t = _along_t(points, mean_x, normal, e, k)
                r = abs(pcon[e, k]) - mean_x[e, 2] - slope_e * t
                ss += r * r
        var_slope = ss / (n - 2) / stt
        pred = grad[g, 0] * dx + grad[g, 1] * dy
        if var_slope > 0.0:
            chi2[g] += (slope_e - pred) ** 2 / var_slope
            dof[g] += 1.0
            miss2[g] += (slope_e - pred) ** 2 - var_slope
            pred2[g] += pred * pred
    # a refused field is not applied, but the edges still carry a bias of about
    # the shift it would give (the light varies across them, just not as a
    # plane): that shift is returned as the edge's possible bias all the same
    applied = np.ones(n_groups, dtype=np.bool_)
    for g in range(n_groups):
        f = dof[g] - 2.0
        if f >= 1.0:
            # 99.9 % quantile (Wilson-Hilferty)
            c = 2.0 / (9.0 * f)
            q = f * (1.0 - c + 3.09 * math.sqrt(c)) ** 3
            # significant and large: a field the plane is not (RAMP_NONPLANAR_MAX; NaN: refused)
            big = not (max(miss2[g], 0.0) <= RAMP_NONPLANAR_MAX**2 * pred2[g])
            if chi2[g] > q and big:
                applied[g] = False
    for e in range(E):
        g = groups[e]
        beta = 0.0
        slope = 0.0
        if g >= 0 and window[e, 1] >= 1.0 and window[e, 0] > 0.0:
            slope = grad[g, 0] * normal[e, 0] + grad[g, 1] * normal[e, 1]
            # (beta <= (L^2 + (4 L)^2) / 2: skip the gain where no shift can reach 1e-5 px)
            L = window[e, 0]
            if abs(slope) * 8.5 * L * L > 1e-5 * max(mean_x[e, 2], 1e-12):
                beta = ramp_gain_kernel(L, int(window[e, 1]), window[e, 2])
        ss = 0.0
        n_pts = 0
        for k in range(K):
            out[e, k, 0] = points[e, k, 0]
            out[e, k, 1] = points[e, k, 1]
            if not (np.isfinite(points[e, k, 0]) and np.isfinite(points[e, k, 1])):
                continue
            n_pts += 1
            if g < 0:
                continue
            du, dv = _along_edge(points, mean_x, normal, e, k)
            c = mean_x[e, 2] + grad[g, 0] * du + grad[g, 1] * dv
            if c > 0.0:
                d = beta * slope / c
                if applied[g]:
                    out[e, k, 0] -= d * normal[e, 0]
                    out[e, k, 1] -= d * normal[e, 1]
                ss += d * d
        shift[e] = math.sqrt(ss / max(n_pts, 1))
    # the lines refitted to the moved points
    w = np.zeros((E, K))
    for e in range(E):
        for k in range(K):
            if np.isfinite(out[e, k, 0]) and np.isfinite(out[e, k, 1]):
                w[e, k] = 1.0
    pts = out.copy()
    for e in range(E):
        for k in range(K):
            if w[e, k] == 0.0:
                pts[e, k, 0] = pts[e, k, 1] = 0.0
    resid = np.empty((E, K))
    _fit_lines_tls_kernel(pts, w, normal_out, offset_out, resid)
    for e in range(E):
        n = 0
        ss = 0.0
        for k in range(K):
            if w[e, k] > 0.0:
                n += 1
                ss += resid[e, k] * resid[e, k]
        if n == 0:
            normal_out[e, 0], normal_out[e, 1] = normal[e, 0], normal[e, 1]
            offset_out[e] = np.nan
            rms_out[e] = np.inf
            continue
        if normal_out[e, 0] * normal[e, 0] + normal_out[e, 1] * normal[e, 1] < 0.0:
            normal_out[e, 0], normal_out[e, 1] = -normal_out[e, 0], -normal_out[e, 1]
            offset_out[e] = -offset_out[e]
        rms_out[e] = math.sqrt(ss / n)


def correct_illumination_ramps(fit: EdgeFit, groups) -> EdgeFit:
    """Edge points and lines freed of the shift a smooth illumination field causes.

    Where the step's height (bright minus dark level) changes across an edge,
    the step-integral estimate moves towards the side where it grows: by
    ``beta (grad c . n) / c``, with ``c`` the step and ``beta`` about
    ``(L^2 + sigma^2) / 2`` for a profile of half length ``L`` reaching its
    plateaus (:func:`ramp_gain_kernel` computes it for the edge's own profile
    and blur).  Across the edge the field cannot be seen from the edge itself;
    along it, it can: the edges of one group (a petal: sides in different
    directions) share a planar field whose gradient is fitted to every
    accepted point's step, each edge with its own level (different dark
    backgrounds on either side of a bar), with one 3-sigma rejection round.
    The plane must explain each edge's own slope along it (chi-square test of
    the edges' slopes at 99.9 %); a group whose field is not planar (say a
    level ramp of its own on each bar) is left uncorrected, unless what the
    plane misses of the slopes is small beside them (``RAMP_NONPLANAR_MAX``).
    A common ramp of both levels does not move the estimate; only the step's
    does.

    Parameters
    ----------
    fit : EdgeFit
        From :func:`refine_edge_lines`.
    groups : array_like of int, shape (E,)
        The edge's group (e.g. its petal); negative: not corrected.

    Returns
    -------
    EdgeFit
        Points moved and lines refitted (TLS on the moved points), and
        ``ramp_shift_px`` the RMS shift per edge; the other fields as in ``fit``.
        The shift is a model's correction: where the field is not the model
        (non-planar light the test does not catch under noise) it is an error
        up to its own size: :func:`dockpose.vision.measure.refine_frame_edges`
        adds ``shift^2 / 3`` to each line's offset variance.  A group whose
        field fails the test keeps its points, and its ``ramp_shift_px`` is the
        shift the fitted field would give: the light does vary across its
        edges (uncorrected, they carry a bias of about that size), so the same
        variance is added there too.
    """
    g = np.ascontiguousarray(groups, dtype=np.int64).reshape(-1)
    E = len(g)
    if E == 0:
        return fit
    out = np.empty_like(fit.points_px)
    shift, offset, rms = np.empty(E), np.empty(E), np.empty(E)
    normal = np.empty((E, 2))
    _ramp_correction_kernel(
        fit.points_px,
        fit.point_contrast,
        fit.normal,
        fit.window,
        g,
        int(g.max()) + 1 if (g >= 0).any() else 0,
        out,
        shift,
        normal,
        offset,
        rms,
    )
    ok = fit.n_points > 0
    rms = np.where(ok, rms, np.inf)
    return replace(
        fit,
        normal=np.where(ok[:, None], normal, fit.normal),
        offset_px=np.where(ok, offset, fit.offset_px),
        rms_px=rms,
        points_px=out,
        ramp_shift_px=shift,
    )


def _per_edge(value, E: int) -> np.ndarray:
    """A scalar or (E,) array_like as a contiguous float (E,) array."""
    a = np.asarray(value, dtype=float)
    return np.full(E, float(a)) if a.ndim == 0 else np.ascontiguousarray(a.reshape(E))
