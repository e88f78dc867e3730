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
rejection.  A first, coarse pass re-centres the profiles on the fitted line and
measures each edge's spread (blur); the final pass lengthens the profiles of
blurred edges to ``3 sigma + 1`` px.  The Hough grid (1 px, 0.5 deg) alone
limits the edge to about +-0.5 px.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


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
    """

    normal: np.ndarray
    offset_px: np.ndarray
    rms_px: np.ndarray
    n_points: np.ndarray
    points_px: np.ndarray
    contrast: np.ndarray
    n_profiles: np.ndarray


def fit_lines_tls(pts: np.ndarray, w: np.ndarray):
    """Weighted total-least-squares lines of point sets.

    Parameters
    ----------
    pts : ndarray, shape (E, K, 2)
        Points of E lines, px (any value where the weight is 0).
    w : ndarray, shape (E, K)
        Weights (0: not used).

    Returns
    -------
    normal : ndarray, shape (E, 2)
    offset : ndarray, shape (E,)
        ``normal . p = offset``.
    resid : ndarray, shape (E, K)
        Signed point-to-line distances (meaningless where ``w == 0``).
    """
    sw = w.sum(axis=1)
    sw_safe = np.where(sw > 0, sw, 1.0)
    x = np.where(w > 0, pts[..., 0], 0.0)
    y = np.where(w > 0, pts[..., 1], 0.0)
    mx = (w * x).sum(axis=1) / sw_safe
    my = (w * y).sum(axis=1) / sw_safe
    dx = x - mx[:, None]
    dy = y - my[:, None]
    wdx = w * dx
    sxx = (wdx * dx).sum(axis=1)
    sxy = (wdx * dy).sum(axis=1)
    syy = (w * dy * dy).sum(axis=1)
    phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of largest spread
    nx, ny = -np.sin(phi), np.cos(phi)
    normal = np.stack([nx, ny], axis=1)
    offset = nx * mx + ny * my
    resid = dx * nx[:, None] + dy * ny[:, None]  # = n . p - offset
    return normal, offset, resid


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
) -> EdgeFit:
    """Refine edge lines of one ROI to sub-pixel accuracy from 1-D edge profiles.

    Parameters
    ----------
    image : ndarray, uint8, uint16 or float32, shape (h, w)
        The grey levels (unfiltered: the filter would shift nothing but costs
        resolution); a ROI or the whole frame, in whose pixel coordinates the
        lines are given.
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
        Sample spacing along each profile.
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

    Returns
    -------
    EdgeFit
    """
    kw = dict(
        step_px=step_px,
        profile_step_px=profile_step_px,
        reject_sigma=reject_sigma,
        coarse_factor=coarse_factor,
        max_half_window_px=max_half_window_px,
    )
    if redo_shift_px is None or passes < 2:
        return _refine_passes(image, normal, offset_px, t_range_px, half_window_px, passes, **kw)
    n0 = np.array(normal, dtype=float).reshape(-1, 2)
    c0 = np.array(offset_px, dtype=float).reshape(-1)
    tr = np.asarray(t_range_px, dtype=float).reshape(-1, 2)
    hw = np.asarray(half_window_px, dtype=float).reshape(-1)
    thr = np.broadcast_to(np.asarray(redo_shift_px, dtype=float), c0.shape)
    # a negative threshold: all passes at once (no first pass for those edges)
    first = np.flatnonzero(thr >= 0)
    if len(first) == 0:
        return _refine_passes(image, n0, c0, tr, hw, passes, **kw)
    kw1 = dict(kw)
    if max_half_window_px is not None:
        kw1["max_half_window_px"] = np.asarray(max_half_window_px, float).reshape(-1)[first]
    f1, grow = _refine_passes(
        image, n0[first], c0[first], tr[first], hw[first], 1, want_growth=True, **kw1
    )
    d0 = np.stack([-n0[first, 1], n0[first, 0]], axis=1)
    ends = c0[first, None, None] * n0[first, None, :] + tr[first, :, None] * d0[:, None, :]
    moved = np.abs((ends * f1.normal[:, None, :]).sum(axis=2) - f1.offset_px[:, None])
    again = (f1.n_points == 0) | grow | ~(moved.max(axis=1) <= thr[first])
    redo = np.union1d(np.flatnonzero(thr < 0), first[again])
    fit = f1
    if len(first) < len(c0):  # the first-pass results in place, others filled below
        E = len(c0)
        pts = np.full((E,) + f1.points_px.shape[1:], np.nan)
        pts[first] = f1.points_px
        cols = [np.zeros((E, 2)), np.zeros(E), np.full(E, np.inf), np.zeros(E, int)]
        cols += [np.full(E, np.nan), np.zeros(E, int)]
        for a, b in zip(
            cols,
            [f1.normal, f1.offset_px, f1.rms_px, f1.n_points, f1.contrast, f1.n_profiles],
            strict=True,
        ):
            a[first] = b
        fit = EdgeFit(cols[0], cols[1], cols[2], cols[3], pts, cols[4], cols[5])
    if len(redo) == 0:
        return fit
    if max_half_window_px is not None:
        kw["max_half_window_px"] = np.asarray(max_half_window_px, float).reshape(-1)[redo]
    sub = _refine_passes(image, n0[redo], c0[redo], tr[redo], hw[redo], passes, **kw)
    K = max(fit.points_px.shape[1], sub.points_px.shape[1])
    pts = np.full((len(n0), K, 2), np.nan)
    pts[:, : fit.points_px.shape[1]] = fit.points_px
    pts[redo] = np.nan
    pts[redo, : sub.points_px.shape[1]] = sub.points_px
    out = [fit.normal, fit.offset_px, fit.rms_px, fit.n_points, fit.contrast, fit.n_profiles]
    out = [a.copy() for a in out]
    for a, b in zip(
        out,
        [sub.normal, sub.offset_px, sub.rms_px, sub.n_points, sub.contrast, sub.n_profiles],
        strict=True,
    ):
        a[redo] = b
    return EdgeFit(out[0], out[1], out[2], out[3], pts, out[4], out[5])


def _refine_passes(
    image,
    normal,
    offset_px,
    t_range_px,
    half_window_px,
    passes,
    step_px,
    profile_step_px,
    reject_sigma,
    coarse_factor,
    max_half_window_px,
    want_growth=False,
):
    """The passes of :func:`refine_edge_lines`; with ``want_growth`` (one pass) also
    returns which edges' profiles would grow for blur, ``(EdgeFit, grow (E,) bool)``."""
    n = np.array(normal, dtype=float).reshape(-1, 2)
    c = np.array(offset_px, dtype=float).reshape(-1)
    tr = np.asarray(t_range_px, dtype=float).reshape(-1, 2)
    hw = np.asarray(half_window_px, dtype=float).reshape(-1)
    E = len(n)
    h, w_img = image.shape
    lengths = np.maximum(tr[:, 1] - tr[:, 0], 0.0)
    # sample around a fixed anchor (the middle of the range) rather than from the
    # foot point: when a pass rotates the line, a foot point far from the edge
    # (large offset) would slide the sampled segment along the edge
    d0 = np.stack([-n[:, 1], n[:, 0]], axis=1)
    anchor = c[:, None] * n + (0.5 * (tr[:, 0] + tr[:, 1]))[:, None] * d0  # (E, 2)
    cap = hw if max_half_window_px is None else np.asarray(max_half_window_px, float).reshape(-1)
    cap = np.maximum(cap, hw)
    rms = np.full(E, np.inf)
    npts = np.zeros(E, dtype=int)
    med_contrast = np.full(E, np.nan)
    n_passes = max(passes, 1)
    for ip in range(n_passes):
        final = ip == n_passes - 1
        S = int(np.ceil(hw.max() / profile_step_px)) if E else 1
        s_unit = np.arange(-S, S + 1) * profile_step_px  # (P,)
        # each edge's profile spans its own half window: scale the unit offsets
        s = (s_unit[None, :] * (hw / (S * profile_step_px))[:, None]).astype(np.float32)
        ds = (s[:, 1] - s[:, 0]).astype(float)  # (E,)
        # re-centring passes use every coarse_factor-th profile only
        spacing = step_px if final else step_px * coarse_factor
        K = int(max(np.ceil(lengths.max() / spacing) + 1, 2)) if E else 2
        j = np.arange(K) * spacing
        t = -0.5 * lengths[:, None] + j[None, :]  # (E, K), about the anchor
        valid_t = j[None, :] <= lengths[:, None]
        d = np.stack([-n[:, 1], n[:, 0]], axis=1)
        anchor = anchor - ((anchor * n).sum(axis=1) - c)[:, None] * n  # onto the line
        base = anchor[:, None, :] + t[..., None] * d[:, None, :]  # (E, K, 2)
        # only the profiles within each edge's range are sampled (the edges'
        # ranges differ: a padded (E, K, P) block would sample a third more)
        vidx = np.flatnonzero(valid_t.ravel())
        eidx = vidx // K
        b32 = base.reshape(-1, 2)[vidx].astype(np.float32)  # (V, 2)
        n32 = n.astype(np.float32)[eidx]  # (V, 2)
        sv = s[eidx]  # (V, P)
        mapx = b32[:, 0, None] + sv * n32[:, 0, None]  # (V, P)
        mapy = b32[:, 1, None] + sv * n32[:, 1, None]
        prof = cv2.remap(
            image, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        ).astype(np.float32)
        # a profile is a straight segment: inside when both its ends are
        x_a, x_b, y_a, y_b = mapx[:, 0], mapx[:, -1], mapy[:, 0], mapy[:, -1]
        inside = np.zeros(E * K, dtype=bool)
        inside[vidx] = (
            (np.minimum(x_a, x_b) >= 0)
            & (np.maximum(x_a, x_b) <= w_img - 1)
            & (np.minimum(y_a, y_b) >= 0)
            & (np.maximum(y_a, y_b) <= h - 1)
        )
        inside = inside.reshape(E, K)
        P = prof.shape[1]
        a_v = 0.5 * (prof[:, 0] + prof[:, 1])  # plateaus: two end samples each
        con_v = 0.5 * (prof[:, -2] + prof[:, -1]) - a_v
        # trapezoid integral of (I - a) / (b - a) over the profile
        tot_v = prof.sum(axis=1) - 0.5 * (prof[:, 0] + prof[:, -1]) - (P - 1) * a_v
        contrast = np.zeros(E * K)
        contrast[vidx] = con_v
        contrast = contrast.reshape(E, K)
        total = np.zeros(E * K)
        total[vidx] = tot_v
        inv = 1.0 / np.where(np.abs(contrast) > 1e-9, contrast, 1.0)
        integral = ds[:, None] * total.reshape(E, K) * inv
        s_e = s[:, -1].astype(float)[:, None] - integral  # (E, K)
        # median |contrast| of each edge's sampled profiles
        absc = np.where(valid_t, np.abs(contrast), np.inf)
        absc.sort(axis=1)
        nv = np.maximum(valid_t.sum(axis=1), 1)
        rows = np.arange(E)
        typical = (0.5 * (absc[rows, (nv - 1) // 2] + absc[rows, nv // 2]))[:, None]
        good = valid_t & inside & (np.abs(contrast) > 0.25 * typical) & (np.abs(s_e) < hw[:, None])
        p = base + s_e[..., None] * n[:, None, :]
        wts = good.astype(float)
        n_new, c_new, resid = fit_lines_tls(p, wts)
        for _rej in range(1):
            cnt = wts.sum(axis=1)
            r = np.sqrt((wts * resid**2).sum(axis=1) / np.maximum(cnt, 1.0))
            keep = good & (np.abs(resid) <= reject_sigma * np.maximum(r, 0.05)[:, None])
            wts = keep.astype(float)
            n_new, c_new, resid = fit_lines_tls(p, wts)
        cnt = wts.sum(axis=1)
        ok = cnt >= 3
        grow_edges = np.zeros(E, dtype=bool)
        if (not final or want_growth) and cap.max() > hw.min():
            # edge spread (second moment of the profile's derivative about the
            # edge): a blurred edge needs a longer profile (3 sigma + 1 px) so
            # that its plateaus are reached, and a sampled range trimmed by the
            # longer profile and 2 sigma more at both ends (corners, bar ends)
            # (only the derivative above 20 % of its peak counts, against noise;
            # for a Gaussian edge that moment is 0.7216 sigma)
            # (in a full-density pass from every coarse_factor-th profile only)
            sub = np.flatnonzero((vidx % K) % coarse_factor == 0) if final else slice(None)
            vs = vidx[sub]
            deriv = np.diff(prof[sub], axis=1) * np.sign(con_v[sub])[:, None]  # (V', P - 1)
            deriv = np.clip(deriv - 0.2 * deriv.max(axis=1, keepdims=True), 0.0, None)
            s_mid = 0.5 * (s[:, 1:] + s[:, :-1])  # (E, P - 1)
            mom = (deriv * (s_mid[eidx[sub]] - s_e.ravel()[vs, None]) ** 2).sum(axis=1)
            spread = np.zeros(E * K)
            spread[vs] = np.sqrt(mom / np.maximum(deriv.sum(axis=1), 1e-9)) / 0.7216
            w_s = np.zeros(E * K)
            w_s[vs] = wts.ravel()[vs]
            w_s = w_s.reshape(E, K)
            sig = (w_s * spread.reshape(E, K)).sum(axis=1) / np.maximum(w_s.sum(axis=1), 1.0)
            # only a clear excess over the window grows it: noise inflates the
            # spread estimate a little (about 1.0 px at PSF 0.8 px without
            # noise, 1.4 px at read noise 800 e-)
            want = 3.0 * sig + 1.0
            new_hw = np.where(want > hw + 2.0, np.clip(want, hw, cap), hw)
            grow_edges = new_hw > hw
            grow = new_hw - hw + 2.0 * np.where(new_hw > hw, sig, 0.0)
            shrink = np.minimum(grow, 0.25 * lengths)
            lengths = lengths - 2.0 * shrink
            hw = new_hw
        # keep the normals' orientation of the input
        flip = (n_new * n).sum(axis=1) < 0
        n_new[flip] *= -1.0
        c_new[flip] *= -1.0
        n = np.where(ok[:, None], n_new, n)
        c = np.where(ok, c_new, c)
    rms = np.where(ok, np.sqrt((wts * resid**2).sum(axis=1) / np.maximum(cnt, 1.0)), np.inf)
    npts = np.where(ok, cnt.astype(int), 0)
    pts = np.where((wts > 0)[..., None], p, np.nan)
    med_contrast = np.where(cnt > 0, (wts * contrast).sum(axis=1) / np.maximum(cnt, 1.0), np.nan)
    fit = EdgeFit(n, c, rms, npts, pts, med_contrast, valid_t.sum(axis=1))
    return (fit, grow_edges) if want_growth else fit
