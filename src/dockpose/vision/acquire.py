"""Acquisition of the passive mechanism from the nominal docking state (paper 001, sec. 4.1.1).

The frames file's ``p*`` is the nominal docking state; the true ``P2A`` may lie
anywhere within the initial docking conditions (:class:`DockingConditions`, by
default +-25 mm lateral, +-10 mm axial, +-5 deg per angle, as paper 001 Table 3).
Over that range the passive petals move by far more than the tracker's margin,
so a frame whose passive mechanism cannot be tracked from its prior is
*acquired*:

1. **Search regions sized for the range.**  Each passive petal is projected at
   the nominal pose and at the 64 corners of the docking conditions; its search
   region is the nominal bounding box grown by the largest displacement of its
   outline points over those corners (plus the active mechanism's error).
2. **Coarse matching.**  In each region, reduced by an integer factor (the bars
   stay at least ``min_bar_px`` wide) and blurred, a template of the petal's
   three bars drawn at the nominal pose is matched by normalised
   cross-correlation (``cv2.matchTemplate``); the active mechanism's bars, drawn
   from its measured (or commanded) pose and dilated, are blanked first, so
   that they cannot attract a passive template.  The best peaks of each petal are
   kept (its image translation; a petal with no clear peak, e.g. occluded, is
   left out).
3. **Pose hypotheses.**  Each petal's outline points, shifted by its peak, are
   2-D/3-D correspondences; ``cv2.solvePnP`` (with the lens distortion) from the
   nominal pose gives ``P2C``; petals whose points reproject badly are dropped
   and the pose solved again (at least two petals).  Other peak choices give
   further hypotheses.

The measurement (:func:`dockpose.vision.measure.measure_frame`) then tracks the
petals from each hypothesis in turn and keeps the first that passes its
consistency test: the image decides between hypotheses through the sub-pixel
fit and the PnP residuals, not the coarse score.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from dockpose.geometry.transforms import Pose
from dockpose.vision.correspond import mechanism_geometry

DEFAULT_LATERAL_MM = 25.0
DEFAULT_AXIAL_MM = 10.0
DEFAULT_ANGLE_DEG = 5.0


@dataclass(frozen=True)
class DockingConditions:
    """The initial docking conditions: how far the true ``P2A`` may be from ``p*``.

    Attributes
    ----------
    lateral_mm : float
        Half range of x and y, mm.
    axial_mm : float
        Half range of z, mm.
    angle_deg : float
        Half range of each Euler angle (rx, ry, rz), deg.
    """

    lateral_mm: float = DEFAULT_LATERAL_MM
    axial_mm: float = DEFAULT_AXIAL_MM
    angle_deg: float = DEFAULT_ANGLE_DEG

    def __post_init__(self):
        for name in ("lateral_mm", "axial_mm", "angle_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"DockingConditions.{name} must be finite and >= 0, got {v}")

    def corners(self, P2A_nominal: Pose) -> list[Pose]:
        """The 64 corner poses ``P2A_nominal @ offset`` of the range (Euler ``Rz Ry Rx``)."""
        a, z, g = self.lateral_mm, self.axial_mm, self.angle_deg
        out = []
        for sx, sy, sz, srx, sry, srz in itertools.product((-1.0, 1.0), repeat=6):
            d = Pose.from_euler_deg([sx * a, sy * a, sz * z], [srx * g, sry * g, srz * g])
            out.append(P2A_nominal @ d)
        return out

    def contains(self, P2A: Pose, P2A_nominal: Pose, slack: float = 1.0) -> bool:
        """Whether ``P2A`` lies within the range around ``P2A_nominal`` (scaled by ``slack``)."""
        # offset = inverse(nominal) @ P2A, from the matrices (called per frame)
        # (the scalar tests on Python floats: numpy's per-call overhead on 3-vectors
        # was most of this function's cost)
        R0 = P2A_nominal.R
        R = R0.T @ P2A.R
        t = R0.T @ (np.asarray(P2A.t_mm) - np.asarray(P2A_nominal.t_mm))
        lim_lat = slack * self.lateral_mm + 1e-9
        lim_ax = slack * self.axial_mm + 1e-9
        tx, ty, tz = t.tolist()
        if abs(tx) > lim_lat or abs(ty) > lim_lat or abs(tz) > lim_ax:
            return False
        lim_a = slack * self.angle_deg + 1e-9
        # each Euler angle is at most the rotation angle (plus a third-order term):
        # well inside, no Euler decomposition is needed
        tr = float(R[0, 0]) + float(R[1, 1]) + float(R[2, 2])
        angle = math.degrees(math.acos(min(max(0.5 * (tr - 1.0), -1.0), 1.0)))
        if angle <= 0.9 * lim_a:
            return True
        row = Pose(R, t).xyz_euler_deg()
        return bool(np.all(np.abs(row[3:]) <= lim_a))


@dataclass(frozen=True)
class AcquireParams:
    """Parameters of the acquisition search.

    Attributes
    ----------
    extra_margin_mm : float
        Added to each search region for the active mechanism's pose error, mm.
    min_bar_px : float
        Narrowest bar after the reduction, px.
    max_factor : int
        Largest reduction factor.
    blur_px : float
        Gaussian blur of region and template after the reduction, px.
    min_score : float
        Smallest normalised correlation of a petal's peak.
    peaks_per_petal : int
        Peaks kept per petal (alternative hypotheses).
    max_hypotheses : int
        Pose hypotheses returned.
    max_reproj_px : float
        Largest RMS reprojection of a petal's shifted outline kept in a pose
        hypothesis, full-image px (its coarse translation ignores the petal's
        own small rotation).
    refine_passes : int
        Matching passes after the first, each with the templates drawn at the
        last hypothesis (so their shapes follow its tilt) in regions of
        ``refine_margin_mm`` only.
    refine_margin_mm : float
        Search margin of those passes, mm.
    """

    extra_margin_mm: float = 4.0
    min_bar_px: float = 1.0
    max_factor: int = 6
    blur_px: float = 1.0
    min_score: float = 0.3
    peaks_per_petal: int = 2
    max_hypotheses: int = 4
    max_reproj_px: float = 25.0
    refine_passes: int = 2
    refine_margin_mm: float = 6.0


def _draw_bars(canvas, quads_px, origin, s, value=1.0):
    """Fill the bar quadrilaterals (M, 4, 2) full px into ``canvas`` (reduced by ``s``)."""
    for q in quads_px:
        if not np.isfinite(q).all():
            continue
        pts = np.round(((q - origin) / s) * 16).astype(np.int32)
        cv2.fillConvexPoly(canvas, pts, value, cv2.LINE_AA, 4)


_QUADS_CACHE: dict[int, tuple[object, np.ndarray]] = {}


def _bar_quads_mm(mechanism) -> np.ndarray:
    """``mechanism.bar_quads_mm()`` (3 n, 4, 3), cached per mechanism object."""
    hit = _QUADS_CACHE.get(id(mechanism))
    if hit is not None and hit[0] is mechanism:
        return hit[1]
    q = mechanism.bar_quads_mm()
    if len(_QUADS_CACHE) > 32:
        _QUADS_CACHE.clear()
    _QUADS_CACHE[id(mechanism)] = (mechanism, q)
    return q


def _bar_quads_px(camera, mechanism, M2C: Pose) -> np.ndarray:
    """Projected corners of every bar, (3 n, 4, 2) px (with distortion)."""
    q = _bar_quads_mm(mechanism)
    uv = camera.project_from(M2C, q.reshape(-1, 3))
    return uv.reshape(q.shape[0], 4, 2)


def _peaks(score, n, radius):
    """The ``n`` best local maxima of ``score``: list of ((x, y), value), suppressing ``radius``."""
    s = score.copy()
    out = []
    for _ in range(n):
        _, v, _, loc = cv2.minMaxLoc(s)
        if not np.isfinite(v):
            break
        out.append((loc, float(v)))
        x, y = loc
        s[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1] = -np.inf
    return out


def petal_offsets(
    image,
    camera,
    passive,
    P2C_nominal: Pose,
    P2C_corners,
    active=None,
    A2C: Pose | None = None,
    params: AcquireParams | None = None,
    margin_mm: float | None = None,
):
    """Coarse image translations of each passive petal (steps 1-2 of the module docstring).

    Parameters
    ----------
    image : ndarray, shape (H, W)
    camera : Camera
    passive : Mechanism
    P2C_nominal : Pose
        The passive mechanism's pose in the camera frame at the nominal ``P2A``.
    P2C_corners : list of Pose
        Its poses at the corners of the docking conditions.
    active : Mechanism, optional
        When given with ``A2C``, its bars are blanked before matching.
    A2C : Pose, optional
    params : AcquireParams, optional
    margin_mm : float, optional
        Search margin added to the corners' displacement (default
        ``params.extra_margin_mm``), mm.

    Returns
    -------
    list (per petal) of list of ((dx, dy) full px, score)
        Best peaks first; empty for a petal outside the image or without a peak
        of at least ``params.min_score``.
    """
    prm = params or AcquireParams()
    img = np.asarray(image)
    if img.dtype != np.float32:
        img = img.astype(np.float32)
    H, W = img.shape
    geom = mechanism_geometry(passive)
    n = geom.n_petals
    outline = geom.outline_mm.reshape(-1, 3)
    nom = camera.project_from(P2C_nominal, outline).reshape(n, 4, 2)
    disp = np.zeros(n)
    for P2C in P2C_corners:
        uv = camera.project_from(P2C, outline).reshape(n, 4, 2)
        d = np.linalg.norm(uv - nom, axis=2).max(axis=1)
        disp = np.maximum(disp, np.where(np.isfinite(d), d, np.inf))
    quads = _bar_quads_px(camera, passive, P2C_nominal).reshape(n, 3, 4, 2)
    depth = P2C_nominal.apply(geom.centre_mm)[:, 2]
    bar_px = geom.bar_width_mm * camera.focal_px / np.maximum(depth, 1e-6)
    active_quads = _bar_quads_px(camera, active, A2C) if active is not None else None
    out = []
    for i in range(n):
        q = quads[i].reshape(-1, 2)
        if not (np.isfinite(q).all() and np.isfinite(disp[i])):
            out.append([])
            continue
        # reduction: bars (foreshortened: their narrowest image width) at least min_bar_px
        widths = _bar_image_widths(quads[i])
        narrow = max(min(float(widths.min()), float(bar_px[i])), 1e-6)
        s = int(max(1, min(prm.max_factor, np.floor(narrow / prm.min_bar_px))))
        extra = prm.extra_margin_mm if margin_mm is None else margin_mm
        rng_px = disp[i] + extra * camera.focal_px / max(depth[i], 1e-6)
        pad = 3.0 * prm.blur_px * s
        lo = q.min(axis=0) - pad
        hi = q.max(axis=0) + pad
        r0 = np.floor(np.maximum(lo - rng_px, 0)).astype(int)
        r1 = np.ceil(np.minimum(hi + rng_px, [W - 1, H - 1])).astype(int) + 1
        if np.any(r1 - r0 < 4 * s):
            out.append([])
            continue
        sub = img[r0[1] : r1[1], r0[0] : r1[0]]
        hs, ws = sub.shape[0] // s, sub.shape[1] // s
        red = cv2.resize(sub[: hs * s, : ws * s], (ws, hs), interpolation=cv2.INTER_AREA)
        if active_quads is not None:
            mask = np.zeros_like(red)
            _draw_bars(mask, active_quads, r0.astype(float), s)
            k = 2 * int(np.ceil(1.0 + 2.0 * prm.blur_px)) + 1
            mask = cv2.dilate(mask, np.ones((k, k), np.uint8))
            red = np.where(mask > 0.01, np.float32(np.median(red)), red).astype(np.float32)
        # template: the petal's bars at the nominal pose, on the box lo..hi
        t0 = np.floor(lo).astype(int)
        tw = int(np.ceil((hi[0] - t0[0]) / s)) + 1
        th = int(np.ceil((hi[1] - t0[1]) / s)) + 1
        if th >= red.shape[0] or tw >= red.shape[1]:
            out.append([])
            continue
        tmpl = np.zeros((th, tw), np.float32)
        _draw_bars(tmpl, quads[i], t0.astype(float), s)
        if prm.blur_px > 0:
            red = cv2.GaussianBlur(red, (0, 0), prm.blur_px)
            tmpl = cv2.GaussianBlur(tmpl, (0, 0), prm.blur_px)
        score = cv2.matchTemplate(red, tmpl, cv2.TM_CCOEFF_NORMED)
        score[~np.isfinite(score)] = -np.inf
        radius = max(2, int(round(0.5 * min(th, tw))))
        peaks = []
        for (x, y), v in _peaks(score, prm.peaks_per_petal, radius):
            if v < prm.min_score:
                break
            # template top-left at reduced (x, y): full px r0 + s (x, y) vs nominal t0
            dx = r0[0] + s * x - t0[0]
            dy = r0[1] + s * y - t0[1]
            peaks.append(((float(dx), float(dy)), v))
        out.append(peaks)
    return out


def _bar_image_widths(quads) -> np.ndarray:
    """Image width of each bar quad (4, 2): the distance between its two long edges, px."""
    w = []
    for q in quads:
        d = q[1] - q[0]
        nrm = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9)
        w.append(abs(float(nrm @ (q[3] - q[0]))))
    return np.array(w)


def _solve_from_offsets(camera, passive, P2C_nominal, offsets, max_reproj_px):
    """``P2C`` from per-petal translations (list of (dx, dy) or None), or None."""
    geom = mechanism_geometry(passive)
    n = geom.n_petals
    pts3 = np.concatenate([geom.outline_mm, geom.centre_mm[:, None, :]], axis=1)  # (n, 5, 3)
    nom = camera.project_from(P2C_nominal, pts3.reshape(-1, 3)).reshape(n, 5, 2)
    use = [i for i in range(n) if offsets[i] is not None]
    rvec0, _ = cv2.Rodrigues(P2C_nominal.R)
    tvec0 = P2C_nominal.t_mm.reshape(3, 1).astype(float)
    for _ in range(3):
        if len(use) < 2:
            return None
        obj = pts3[use].reshape(-1, 3)
        img = (nom[use] + np.array([offsets[i] for i in use])[:, None, :]).reshape(-1, 2)
        ok, rvec, tvec = cv2.solvePnP(
            obj, img, camera.K, camera.dist, rvec0.copy(), tvec0.copy(), True,
            cv2.SOLVEPNP_ITERATIVE,
        )  # fmt: skip
        if not ok:
            return None
        R, _ = cv2.Rodrigues(rvec)
        P2C = Pose(R, tvec.ravel())
        proj = camera.project_from(P2C, obj).reshape(len(use), 5, 2)
        err = np.sqrt(np.mean(np.sum((proj - img.reshape(len(use), 5, 2)) ** 2, axis=2), axis=1))
        bad = [u for u, e in zip(use, err, strict=True) if not e <= max_reproj_px]
        if not bad:
            return P2C
        worst = use[int(np.nanargmax(np.where(np.isfinite(err), err, np.inf)))]
        use = [u for u in use if u != worst]
    return None


def passive_hypotheses(*args, **kwargs) -> list[Pose]:
    """The list of :func:`iter_passive_hypotheses` (same arguments)."""
    return list(iter_passive_hypotheses(*args, **kwargs))


def iter_passive_hypotheses(
    image,
    camera,
    passive,
    A2C: Pose,
    P2A_nominal: Pose,
    conditions: DockingConditions | None = None,
    active=None,
    params: AcquireParams | None = None,
):
    """Candidate ``P2A`` poses of the passive mechanism over the docking conditions.

    A generator: it yields them one at a time, best coarse score first, so that a
    caller can stop at the first that its test accepts
    (:func:`passive_hypotheses` for the list).

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The frame (any grey-level dtype).
    camera : Camera
    passive : Mechanism
    A2C : Pose
        The active mechanism in the camera frame (measured, or predicted from
        the commanded pose), mm.
    P2A_nominal : Pose
        The nominal docking state (the frames file's ``p*``), mm.
    conditions : DockingConditions, optional
        The range of the true ``P2A`` around ``P2A_nominal``.
    active : Mechanism, optional
        Its bars (at ``A2C``) are blanked before the search.
    params : AcquireParams, optional

    Yields
    ------
    Pose
        At most ``params.max_hypotheses`` poses ``P2A`` within the docking
        conditions (with 100 % slack); possibly none.
    """
    prm = params or AcquireParams()
    cond = conditions or DockingConditions()
    P2C_nom = A2C @ P2A_nominal
    corners = [A2C @ c for c in cond.corners(P2A_nominal)]
    peaks = petal_offsets(image, camera, passive, P2C_nom, corners, active, A2C, prm)
    n = len(peaks)
    # hypotheses: every petal's best peak; then without the weakest petal (its
    # appearance may have changed most over the range), one petal at a time
    # on its second peak, and without each other petal in turn
    best = [p[0][0] if p else None for p in peaks]
    score = [p[0][1] if p else -np.inf for p in peaks]
    choices = [best]
    by_score = sorted((v, i) for i, v in enumerate(score) if np.isfinite(v))
    if len(by_score) > 2:
        c = list(best)
        c[by_score[0][1]] = None
        choices.append(c)
    alts = sorted(
        ((p[1][1], i) for i, p in enumerate(peaks) if len(p) > 1), reverse=True
    )  # strongest second peaks first
    for _, i in alts:
        c = list(best)
        c[i] = peaks[i][1][0]
        choices.append(c)
    for _, i in by_score[1:] if len(by_score) > 2 else ():
        c = list(best)
        c[i] = None
        choices.append(c)
    out: list[Pose] = []
    A2C_inv = A2C.inverse()
    for offs in choices:
        if len(out) >= prm.max_hypotheses:
            break
        if sum(o is not None for o in offs) < min(2, n):
            continue
        P2C = _solve_from_offsets(camera, passive, P2C_nom, offs, prm.max_reproj_px)
        for _ in range(prm.refine_passes if P2C is not None else 0):
            # templates at the hypothesis (its tilt), small regions: finer shifts
            fine = petal_offsets(
                image, camera, passive, P2C, [], active, A2C, prm, prm.refine_margin_mm
            )
            offs_f = [p[0][0] if p else None for p in fine]
            P2C_f = _solve_from_offsets(camera, passive, P2C, offs_f, prm.max_reproj_px)
            if P2C_f is None:
                break
            P2C = P2C_f
        if P2C is None:
            continue
        P2A = A2C_inv @ P2C
        if not cond.contains(P2A, P2A_nominal, slack=2.0):
            continue
        if any(np.allclose(P2A.t_mm, h.t_mm, atol=0.5) for h in out):
            continue
        out.append(P2A)
        yield P2A
