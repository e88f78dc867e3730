"""A stranger's petal renderer and case writer, independent of dockpose's own.

The vision chain must be tested on images it did not make.  This module knows
only the vision-data spec (docs/formats.md): it draws each bar as the flat
strip of its petal plane, ``bar_width / 2`` either side of the centre-line
outline, projects it with OpenCV's own ``cv2.projectPoints`` (so the lens is
OpenCV's model, not ours), and writes the files with its own minimal writers
(``yaml.safe_dump``, the ``csv`` module, ``cv2.imwrite``).  It shares no code
with ``dockpose.vision.render`` or ``dockpose.io``; it reads the designs as
plain data (outlines, bar widths, ``K``, ``dist``, poses as ``R, t``).

Image model
-----------
- **Geometry.**  Each petal is one polygon in its plane: the outer and inner
  offset lines of its three sides, mitred at the tip vertices and cut along
  the base line (the line through the two base corners), so the side bars end
  obliquely on the ring.  Its edges are sampled about every ``sample_px`` px in
  the image and projected through the distortion, so straight bars become the
  curves a real lens gives.
- **Fill.**  Each pixel gets the exact area of the polygon inside it, by
  accumulating every edge's signed trapezoid areas cell by cell (Green's
  theorem, as font rasterisers do; :func:`fill_coverage`), so an edge sits
  where the geometry puts it whatever its angle or sub-pixel offset.  (A
  supersampled ``cv2.fillPoly`` was tried first: it quantises an edge near a
  pixel axis to a step of the superpixel, 0.06 px at 8x, a bias the chain's
  consistency test sees.)
- **Scene.**  Background level, clutter behind the petals, petals far to near
  (level per mechanism times ``0.75 + 0.25 |n . l|`` towards the light on the
  active ring, contrast factor, optional ramp along each petal), a specular
  highlight on one bar, occluders in front, an illumination gradient across
  the image; Gaussian optical blur; shot noise of the full well and Gaussian
  read noise (:func:`sensor`); quantisation to 8 or 16 bits.

Frames: C is the camera (OpenCV), A and P the mechanisms; ``A2C = A_home2C @
A2A_home``, ``P2C = A2C @ P2A`` (spec).  Levels are fractions of full scale.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from numba import njit
from scipy.spatial.transform import Rotation

FRAMES_HEADER = [
    "frame",
    "time_s",
    "image",
    "ax_mm",
    "ay_mm",
    "az_mm",
    "arx_deg",
    "ary_deg",
    "arz_deg",
    "px_mm",
    "py_mm",
    "pz_mm",
    "prx_deg",
    "pry_deg",
    "prz_deg",
]
POSE_HEADER = ["x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"]


@dataclass(frozen=True)
class StrangerParams:
    """Rendering resolution.

    Attributes
    ----------
    sample_px : float
        Spacing of the projected boundary samples along each polygon edge, px
        (the curve of a distorted straight edge deviates from its chords by
        well under 0.001 px at 3 px).
    """

    sample_px: float = 3.0


# --------------------------------------------------------------------------- geometry


def _RT(pose) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(pose.R, dtype=float), np.asarray(pose.t_mm, dtype=float)


def _compose(a, b) -> tuple[np.ndarray, np.ndarray]:
    """``a @ b`` for ``(R, t)`` pairs."""
    return a[0] @ b[0], a[0] @ b[1] + a[1]


def _meet(p1, d1, p2, d2) -> np.ndarray:
    """Intersection of two coplanar 3-D lines (least squares of ``p1 + s d1 = p2 + t d2``)."""
    A = np.stack([d1, -d2], axis=1)
    st = np.linalg.lstsq(A, p2 - p1, rcond=None)[0]
    return 0.5 * (p1 + st[0] * d1 + p2 + st[1] * d2)


def petal_region_mm(outline_mm, bar_width_mm) -> np.ndarray:
    """The petal's bar region as one simple polygon in its plane, shape (8, 3), mm.

    Order: side-0 outer edge at the base line, outer mitre at vertex 1, outer
    mitre at vertex 2, side-2 outer edge at the base line, then the inner
    edges back.  Outer is away from the outline's centroid.
    """
    o = np.asarray(outline_mm, dtype=float)
    c = o.mean(axis=0)
    n = np.cross(o[1] - o[0], o[3] - o[0])
    n /= np.linalg.norm(n)
    h = 0.5 * float(bar_width_mm)
    d, m = [], []
    for k in range(3):
        dk = o[k + 1] - o[k]
        dk /= np.linalg.norm(dk)
        mk = np.cross(n, dk)
        if mk @ (0.5 * (o[k] + o[k + 1]) - c) < 0:
            mk = -mk
        d.append(dk)
        m.append(mk)
    base_d = (o[3] - o[0]) / np.linalg.norm(o[3] - o[0])
    pts = {}
    for sgn, tag in ((1.0, "out"), (-1.0, "in")):
        line = [(o[k] + sgn * h * m[k], d[k]) for k in range(3)]
        pts[tag] = [
            _meet(*line[0], o[0], base_d),
            _meet(*line[0], *line[1]),
            _meet(*line[1], *line[2]),
            _meet(*line[2], o[0], base_d),
        ]
    return np.array(pts["out"] + pts["in"][::-1])


def _project(pts_C, K, dist) -> np.ndarray:
    """OpenCV projection of camera-frame points (N, 3) -> (N, 2) px."""
    uv, _ = cv2.projectPoints(
        np.ascontiguousarray(pts_C, dtype=np.float64).reshape(-1, 1, 3),
        np.zeros(3),
        np.zeros(3),
        np.asarray(K, dtype=np.float64),
        np.asarray(dist, dtype=np.float64),
    )
    return uv.reshape(-1, 2)


def _dense_image_polygon(poly3_C, K, dist, sample_px) -> np.ndarray:
    """Project a closed 3-D polygon (camera frame) with its edges sampled densely, (M, 2) px."""
    corners_px = _project(poly3_C, K, dist)
    out = []
    n = len(poly3_C)
    for i in range(n):
        j = (i + 1) % n
        length = np.linalg.norm(corners_px[j] - corners_px[i])
        k = max(2, int(np.ceil(length / sample_px)))
        t = np.linspace(0.0, 1.0, k, endpoint=False)[:, None]
        out.append(poly3_C[i] + t * (poly3_C[j] - poly3_C[i]))
    return _project(np.concatenate(out), K, dist)


@njit(cache=True, nogil=True)
def _coverage_kernel(ring, val, carry):
    """Accumulate the exact area coverage of one closed polygon into ``val`` / ``carry``.

    ``ring`` (M, 2): vertices in window cell coordinates (cell ``(r, c)`` spans
    ``[c, c + 1] x [r, r + 1]``).  Each edge is cut into pieces at the cell
    rows and columns; a piece of signed height ``dy`` in cell ``c`` adds
    ``dy * (1 - mean x within the cell)`` to ``val[r, c]`` (the trapezoid to its
    right inside the cell) and ``dy`` to ``carry[r, c + 1]`` (every cell further
    right).  The coverage is ``val + cumsum(carry)`` along each row, exact for
    straight edges (Green's theorem), independent of any sampling grid.
    """
    h = val.shape[0]
    w = val.shape[1]
    m = ring.shape[0]
    for k in range(m):
        x0 = ring[k, 0]
        y0 = ring[k, 1]
        x1 = ring[(k + 1) % m, 0]
        y1 = ring[(k + 1) % m, 1]
        if y0 == y1:
            continue
        sgn = 1.0 if y1 > y0 else -1.0
        ylo = min(y0, y1)
        yhi = max(y0, y1)
        dxdy = (x1 - x0) / (y1 - y0)
        r0 = max(int(np.floor(ylo)), 0)
        r1 = min(int(np.ceil(yhi)), h)
        for r in range(r0, r1):
            ya = max(ylo, float(r))
            yb = min(yhi, float(r + 1))
            if yb <= ya:
                continue
            xa = x0 + (ya - y0) * dxdy
            xb = x0 + (yb - y0) * dxdy
            dy = sgn * (yb - ya)
            xl = min(xa, xb)
            xr = max(xa, xb)
            c0 = int(np.floor(xl))
            c1 = int(np.floor(xr))
            span = xr - xl
            for c in range(c0, c1 + 1):
                if span > 0.0:
                    p = max(xl, float(c))
                    q = min(xr, float(c + 1))
                    if q <= p:
                        continue
                    d = dy * (q - p) / span
                    xm = 0.5 * (p + q) - c
                else:  # a vertical piece
                    d = dy
                    xm = xl - c
                if c >= w:
                    break
                if c < 0:
                    carry[r, 0] += d
                    continue
                val[r, c] += d * (1.0 - xm)
                if c + 1 < w:
                    carry[r, c + 1] += d


def fill_coverage(polys_px, shape, pad: int = 2):
    """Exact area coverage (0..1) of polygons, in their bounding window.

    Parameters
    ----------
    polys_px : list of ndarray (M, 2)
        Simple polygons (either orientation, not overlapping each other) in
        image px; pixel (0, 0) is the centre of the top-left pixel, so pixel
        ``(r, c)`` spans ``[c - 0.5, c + 0.5] x [r - 0.5, r + 0.5]``.
    shape : (height, width)
        Image size.

    Returns
    -------
    (y0, x0, coverage) or None
        Window origin and float32 coverage; None if the polygons miss the image.
    """
    allp = np.concatenate(polys_px)
    h, w = shape
    x0 = max(0, int(np.floor(allp[:, 0].min())) - pad)
    y0 = max(0, int(np.floor(allp[:, 1].min())) - pad)
    x1 = min(w, int(np.ceil(allp[:, 0].max())) + pad + 1)
    y1 = min(h, int(np.ceil(allp[:, 1].max())) + pad + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    cov = np.zeros((y1 - y0, x1 - x0))
    for p in polys_px:
        val = np.zeros_like(cov)
        carry = np.zeros_like(cov)
        ring = np.ascontiguousarray(np.asarray(p, dtype=np.float64) + (0.5 - x0, 0.5 - y0))
        _coverage_kernel(ring, val, carry)
        cov += np.abs(val + np.cumsum(carry, axis=1))
    return y0, x0, np.clip(cov, 0.0, 1.0).astype(np.float32)


# --------------------------------------------------------------------------- scene


@dataclass
class _PetalView:
    mech: str
    index: int
    poly_px: np.ndarray
    depth_mm: float
    level: float
    side_px: list  # per side: (centre start, centre end, outward unit normal, bar width px)
    base_px: np.ndarray
    tip_px: np.ndarray
    outline_C: np.ndarray
    normal_C: np.ndarray
    bar_width_mm: float


def _petal_views(design, frame, deg, params: StrangerParams) -> list[_PetalView]:
    cam = design.camera
    K, dist = np.asarray(cam.K), np.asarray(cam.dist)
    A2C = _compose(_RT(cam.A_home2C), _RT(frame.A2A_home_true))
    P2C = _compose(A2C, _RT(frame.P2A_true))
    light_C = A2C[1]
    bg = design.levels["background"]
    views = []
    for mech_id, mech, M2C in (("active", design.active, A2C), ("passive", design.passive, P2C)):
        for i, petal in enumerate(mech.petals):
            o = np.asarray(petal.outline_mm, dtype=float)
            region = petal_region_mm(o, petal.bar_width_mm)
            reg_C = region @ M2C[0].T + M2C[1]
            o_C = o @ M2C[0].T + M2C[1]
            poly = _dense_image_polygon(reg_C, K, dist, params.sample_px)
            c = o_C.mean(axis=0)
            n = np.cross(o_C[1] - o_C[0], o_C[3] - o_C[0])
            n /= np.linalg.norm(n)
            to_light = (light_C - c) / np.linalg.norm(light_C - c)
            lvl = design.levels[mech_id] * (0.75 + 0.25 * abs(n @ to_light))
            lvl = bg + deg.contrast * (lvl - bg)
            sides = []
            for k in range(3):
                a, b = o_C[k], o_C[k + 1]
                dk = (b - a) / np.linalg.norm(b - a)
                mk = np.cross(n, dk)
                if mk @ (0.5 * (a + b) - c) < 0:
                    mk = -mk
                mid = 0.5 * (a + b)
                half = 0.5 * petal.bar_width_mm
                ends = _project(np.stack([a, b, mid + half * mk, mid - half * mk, mid]), K, dist)
                out_dir = ends[2] - ends[4]
                w_px = float(np.linalg.norm(ends[2] - ends[3]))
                sides.append((ends[0], ends[1], out_dir / np.linalg.norm(out_dir), w_px))
            bt = _project(np.stack([0.5 * (o_C[0] + o_C[3]), 0.5 * (o_C[1] + o_C[2])]), K, dist)
            views.append(
                _PetalView(
                    mech_id, i, poly, float(c[2]), float(lvl), sides, bt[0], bt[1], o_C, n,
                    float(petal.bar_width_mm),
                )
            )  # fmt: skip
    return views


def _paint(img, polys, level):
    """Composite ``level`` (scalar or callable of (yy, xx)) over ``img`` inside the polygons."""
    got = fill_coverage(polys, img.shape)
    if got is None:
        return None
    y0, x0, cov = got
    win = img[y0 : y0 + cov.shape[0], x0 : x0 + cov.shape[1]]
    if callable(level):
        yy, xx = np.mgrid[y0 : y0 + cov.shape[0], x0 : x0 + cov.shape[1]]
        lv = level(yy.astype(np.float32), xx.astype(np.float32))
    else:
        lv = level
    win *= 1.0 - cov
    win += cov * lv
    return y0, x0, cov


def _strip(path_px, half_w) -> np.ndarray:
    """A thick polyline as one polygon (both offset sides), (2M, 2) px."""
    p = np.asarray(path_px, dtype=float)
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return np.concatenate([p + half_w * nrm, (p - half_w * nrm)[::-1]])


def _circle(c, r, n=48) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)], axis=1)


def _side_point(view: _PetalView, side: int, along: float):
    a, b, out, w = view.side_px[side]
    return a + along * (b - a), (b - a) / np.linalg.norm(b - a), out, w


def render_image(design, frame, deg, rng: np.random.Generator, params=None) -> np.ndarray:
    """Render one frame of ``design`` with the image model and faults of ``deg``.

    Parameters
    ----------
    design : dockpose.vision.family.Design
    frame : dockpose.vision.family.FrameCase
        Uses the true ``A2A_home`` and ``P2A``.
    deg : dockpose.vision.family.Degradation
    rng : numpy.random.Generator
        Noise and occluder levels.
    params : StrangerParams, optional

    Returns
    -------
    ndarray, uint8 or uint16, shape (height, width)
    """
    params = params or StrangerParams()
    cam = design.camera
    h, w = int(cam.height), int(cam.width)
    bg = design.levels["background"]
    img = np.full((h, w), bg, np.float32)
    views = _petal_views(design, frame, deg, params)
    by_key = {(v.mech, v.index): v for v in views}

    # clutter behind the petals (cables and bolts on the structure)
    for cl in deg.clutter:
        v = by_key[(cl.mechanism, cl.petal)]
        p, t, out, wb = _side_point(v, cl.side, cl.along)
        edge = p + 0.5 * wb * out
        if cl.kind == "bolt":
            poly = _circle(edge + (cl.gap_px + cl.size_px) * out, cl.size_px)
        else:
            s = np.linspace(-0.5, 0.5, 40)[:, None] * cl.length_px
            bend = abs(np.tan(np.radians(cl.angle_deg))) * 0.5 * cl.length_px
            off = cl.gap_px + 0.5 * cl.size_px + bend * (2 * s / cl.length_px) ** 2
            poly = _strip(edge + s * t + off * out, 0.5 * cl.size_px)
        _paint(img, [poly], cl.level)

    for v in sorted(views, key=lambda v: -v.depth_mm):
        if deg.gradient > 0:
            axis = v.tip_px - v.base_px
            L2 = float(axis @ axis)
            g, base, lvl = deg.gradient, v.base_px, v.level

            def level(yy, xx, g=g, base=base, axis=axis, L2=L2, lvl=lvl):
                s = ((xx - base[0]) * axis[0] + (yy - base[1]) * axis[1]) / L2
                # a linear field (light falling off along the petal), not clipped
                # at the outline: an illumination has no kink at a bar's centre line
                return lvl * (1.0 + 0.5 * g * (2.0 * s - 1.0))

            got = _paint(img, [v.poly_px], level)
        else:
            got = _paint(img, [v.poly_px], v.level)
        if deg.specular is not None and deg.specular[:2] == (v.mech, v.index) and got:
            _, _, side, along, sig_w, peak = deg.specular
            p, _, _, wb = _side_point(v, side, along)
            y0, x0, cov = got
            yy, xx = np.mgrid[y0 : y0 + cov.shape[0], x0 : x0 + cov.shape[1]]
            s2 = (sig_w * wb) ** 2
            blob = peak * np.exp(-((xx - p[0]) ** 2 + (yy - p[1]) ** 2) / (2 * s2))
            img[y0 : y0 + cov.shape[0], x0 : x0 + cov.shape[1]] += (cov * blob).astype(np.float32)

    # occluders in front, a little darker or brighter than the background
    occ_level = bg * float(rng.uniform(0.6, 1.4))
    if deg.occluded_petal is not None:
        v = by_key[tuple(deg.occluded_petal)]
        hull = cv2.convexHull(v.poly_px.astype(np.float32)).reshape(-1, 2).astype(float)
        c = hull.mean(axis=0)
        r = hull - c
        grow = 1.0 + 4.0 / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1.0)
        _paint(img, [c + r * grow], occ_level)
    if deg.occluded_bar is not None:
        m, i, side, start, end = deg.occluded_bar
        v = by_key[(m, i)]
        o = v.outline_C
        a, b = o[side], o[side + 1]
        dk = (b - a) / np.linalg.norm(b - a)
        mk = np.cross(v.normal_C, dk)
        reach = 1.5 * v.bar_width_mm
        p0, p1 = a + start * (b - a), a + end * (b - a)
        quad = np.stack([p0 + reach * mk, p1 + reach * mk, p1 - reach * mk, p0 - reach * mk])
        poly = _dense_image_polygon(quad, cam.K, cam.dist, params.sample_px)
        _paint(img, [poly], occ_level)

    if deg.gradient > 0:
        d = np.array([np.cos(deg.gradient_dir_rad), np.sin(deg.gradient_dir_rad)])
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        s = xx * d[0] + yy * d[1]
        s = (s - s.min()) / max(float(s.max() - s.min()), 1.0)
        img *= (1.0 - deg.gradient * s).astype(np.float32)
    if deg.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), deg.blur_sigma_px)
    return sensor(img, deg, design.bits, rng)


def sensor(irradiance, deg, bits: int, rng: np.random.Generator) -> np.ndarray:
    """Shot and read noise, then quantisation to ``bits`` (full well = full scale).

    Shot noise is Poisson: drawn exactly where fewer than 50 electrons are
    expected, elsewhere from its normal approximation, summed with the normal
    read noise into one draw of variance ``electrons + read^2``.
    """
    fw = float(deg.full_well_e)
    lam = np.clip(irradiance, 0.0, None).astype(np.float32) * np.float32(fw)
    read_e = np.float32(deg.read_noise_dn / 255.0 * fw)
    e = lam + np.sqrt(lam + read_e**2) * rng.standard_normal(lam.shape, dtype=np.float32)
    low = lam < 50.0
    if low.any():
        e[low] = rng.poisson(lam[low]) + read_e * rng.standard_normal(int(low.sum()))
    top = (1 << int(bits)) - 1
    dn = np.clip(np.rint(e * np.float32(top / fw)), 0, top)
    return dn.astype(np.uint8 if bits == 8 else np.uint16)


# --------------------------------------------------------------------------- files


def _euler_row(R, t) -> list[float]:
    rz, ry, rx = Rotation.from_matrix(R).as_euler("ZYX", degrees=True)
    return [float(x) for x in t] + [float(rx), float(ry), float(rz)]


def _rows(m) -> list:
    return [[float(x) for x in r] for r in np.asarray(m, dtype=float)]


def write_camera_yaml(path, camera) -> None:
    """The spec's camera file from plain data."""
    R, t = _RT(camera.A_home2C)
    data = {
        "width": int(camera.width),
        "height": int(camera.height),
        "K": _rows(camera.K),
        "dist": [float(x) for x in camera.dist],
        "A_home2C": {"rotation": _rows(R), "translation": [float(x) for x in t]},
    }
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False))


def write_mechanism_yaml(path, mechanism) -> None:
    """The spec's mechanism file from plain data."""
    data = {
        "id": str(mechanism.id),
        "petals": [
            {"id": str(p.id), "outline": _rows(p.outline_mm), "bar_width_mm": float(p.bar_width_mm)}
            for p in mechanism.petals
        ],
    }
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False))


def write_case(folder, design, frames, degradations, rng, params=None, dt_s: float = 1.0):
    """Render and write one case folder as a stranger's tool would.

    Writes ``camera.yaml``, ``active.yaml``, ``passive.yaml``, ``frames.csv``
    (``a*`` = the commanded ``A2A_home``, ``p*`` = the prior), ``truth.csv``
    (true ``P2A``, then true ``A2C`` and ``P2C`` columns) and
    ``images/frame_NNNN.png``.

    Parameters
    ----------
    folder : path-like
    design : dockpose.vision.family.Design
    frames : sequence of FrameCase
    degradations : sequence of Degradation
        One per frame.
    rng : numpy.random.Generator
    params : StrangerParams, optional
    dt_s : float
        Time between frames, s.

    Returns
    -------
    dict of str -> Path
        ``camera``, ``active``, ``passive``, ``frames``, ``truth``.
    """
    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    paths = {
        "camera": folder / "camera.yaml",
        "active": folder / "active.yaml",
        "passive": folder / "passive.yaml",
        "frames": folder / "frames.csv",
        "truth": folder / "truth.csv",
    }
    write_camera_yaml(paths["camera"], design.camera)
    write_mechanism_yaml(paths["active"], design.active)
    write_mechanism_yaml(paths["passive"], design.passive)
    frame_rows, truth_rows = [], []
    for k, (fr, deg) in enumerate(zip(frames, degradations, strict=True)):
        name = f"images/frame_{k:04d}.png"
        img = render_image(design, fr, deg, rng, params)
        if not cv2.imwrite(str(folder / name), img):
            raise OSError(f"could not write {folder / name}")
        t = round(k * dt_s, 6)
        a = _euler_row(*_RT(fr.A2A_home_cmd))
        p = _euler_row(*_RT(fr.P2A_prior))
        frame_rows.append([k, t, name, *a, *p])
        A2C = _compose(_RT(design.camera.A_home2C), _RT(fr.A2A_home_true))
        P2C = _compose(A2C, _RT(fr.P2A_true))
        truth_rows.append([k, t, *_euler_row(*_RT(fr.P2A_true)), *_euler_row(*A2C)])
        truth_rows[-1] += _euler_row(*P2C)
    with open(paths["frames"], "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(FRAMES_HEADER)
        wr.writerows([[repr(x) if isinstance(x, float) else x for x in r] for r in frame_rows])
    with open(paths["truth"], "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(
            ["frame", "time_s"]
            + POSE_HEADER
            + ["a2c_" + c for c in POSE_HEADER]
            + ["p2c_" + c for c in POSE_HEADER]
        )
        wr.writerows([[repr(x) if isinstance(x, float) else x for x in r] for r in truth_rows])
    return paths
