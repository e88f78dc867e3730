"""Seeded random cases of the vision family: designs, cameras, mountings, poses, image faults.

The family is the one the vision chain must handle (a lab's own mechanisms and
lenses, rough priors, real images); each draw is physically plausible and
fully in view.  A generator (``numpy.random.Generator``) goes in, frozen
dataclasses come out, so the same seed always gives the same cases.

Family (defaults of :class:`FamilyRanges`)
------------------------------------------
- **Mechanisms.**  3-6 petals per mechanism, each a symmetric trapezoidal
  frame standing on the ring (:func:`~dockpose.vision.mechanism.petal_outline_mm`):
  lean from -40 deg (flared) to +40 deg (inwards), ring radius 100-300 mm,
  height (length in the petal plane) 0.25-0.6 of the radius, tip width 0.2-0.6
  of the base width, bars 4-12 mm wide.  Azimuths: evenly spaced with a
  random phase and jitter, or random with a minimum spacing; the petals of one
  mechanism never share azimuth range.  The outline may be written in either
  direction (``outline[::-1]``), petals in random order.
- **Camera.**  Image sizes from :attr:`FamilyRanges.image_sizes`, horizontal
  field of view 50-80 deg, principal point up to 3 % of the size off centre,
  OpenCV distortion ``|k1| <= 0.1``, ``|k2| <= 0.02``, ``|p1|, |p2| <= 1e-3``
  (monotonic over the image), 8- or 16-bit images.
- **Mounting.**  ``A_home2C`` rotated by up to 3 deg per axis, offset up to
  5 mm laterally, at a distance of 1-1.25 times the least one that keeps every
  bar corner of both mechanisms in view with a margin over the whole docking
  range.
- **Scene.**  As in the paper's experiment (:mod:`dockpose.vision.grid`) the
  passive mechanism is fixed at ``P_fixed2A_home`` (on the axis, ring planes
  ``z_nominal_mm`` = 40-120 mm apart) and the active one moves:
  ``A2A_home = P_fixed2A_home @ inverse(P2A)``.  The true ``P2A`` is the
  nominal one times an offset within the initial docking conditions
  (+-25 mm lateral, +-10 mm axial, +-5 deg per angle); ``p*`` = nominal.  The
  commanded ``A2A_home`` is off by up to 2 mm / 0.5 deg per axis.
- **Validity.**  Over the docking range (the 64 corners of the conditions and
  the nominal pose) and again for each drawn frame: every bar corner in view
  with the margin, no two petals (of either mechanism) closer than
  ``min_gap_px`` in the image (so none touches or hides another: disjoint
  images imply disjoint petals in space), every petal seen at least
  ``min_view_deg`` from edge-on, every bar at least ``min_bar_px`` wide.
  Designs and frames that fail are redrawn.
- **Image faults** (:class:`Degradation`): blur, contrast, read noise,
  illumination gradient, a partly occluded bar, a fully occluded petal,
  clutter (cables, bolts) near the bars, a specular blob on a bar; each at the
  limit of the family by :func:`degradation`.

Frames: A (active mechanism, +z towards the passive one), P (passive), C
(camera, OpenCV); poses ``X2Y`` map X coordinates to Y; mm and rad inside.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.mechanism import Mechanism, Petal, petal_outline_mm

#: the degradation cases of issue 9 item 4, in table order
DEGRADATIONS = (
    "blur",
    "contrast",
    "read_noise",
    "gradient",
    "bar_occluded",
    "petal_occluded",
    "clutter",
    "specular",
)
#: every case of the family benchmark: clean, prior at the edges, each degradation
CASES = ("clean", "prior_edge") + DEGRADATIONS


@dataclass(frozen=True)
class FamilyRanges:
    """Bounds of the family (issue 9 item 1); lengths mm, angles deg, sizes px.

    Ranges are ``(low, high)``; a draw is uniform within them.
    """

    lean_deg: tuple = (-40.0, 40.0)
    r_base_mm: tuple = (100.0, 300.0)
    n_petals: tuple = (3, 6)
    bar_width_mm: tuple = (4.0, 12.0)
    length_frac: tuple = (0.25, 0.6)
    length_mm: tuple = (40.0, 160.0)
    tip_frac: tuple = (0.2, 0.6)
    base_width_mm: tuple = (40.0, 250.0)
    image_sizes: tuple = ((1024, 1024), (1280, 1024), (1600, 1200), (2048, 1536), (2048, 2048))
    hfov_deg: tuple = (50.0, 80.0)
    pp_offset_frac: float = 0.03
    k1_max: float = 0.1
    k2_max: float = 0.02
    p_max: float = 1e-3
    bits: tuple = (8, 16)
    mount_rot_deg: float = 3.0
    mount_offset_mm: float = 5.0
    distance_slack: tuple = (1.0, 1.25)
    z_nominal_mm: tuple = (40.0, 120.0)
    lateral_mm: float = 25.0
    axial_mm: float = 10.0
    angle_deg: float = 5.0
    cmd_error_mm: float = 2.0
    cmd_error_deg: float = 0.5
    margin_frac: float = 0.04
    min_gap_px: float = 8.0
    min_view_deg: float = 15.0
    min_bar_px: float = 3.0


@dataclass(frozen=True)
class Design:
    """One drawn lab setup.

    Attributes
    ----------
    active, passive : Mechanism
        In their own frames A and P (mm).
    camera : Camera
        Intrinsics, distortion and ``A_home2C``.
    P_fixed2A_home : Pose
        Where the fixed passive mechanism is, in the active home frame; also the
        nominal ``P2A`` (the frames file's ``p*``).
    bits : int
        8 or 16: bit depth of the images.
    levels : dict
        Grey levels (fractions of full scale): ``background``, ``active``,
        ``passive`` (bar level facing the light).
    params : dict
        The drawn design parameters (for reports), e.g. ``lean_deg_active``.
    """

    active: Mechanism
    passive: Mechanism
    camera: Camera
    P_fixed2A_home: Pose
    bits: int = 8
    levels: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class FrameCase:
    """One frame's truth and prior.

    Attributes
    ----------
    P2A_true : Pose
        True passive-in-active pose.
    A2A_home_true : Pose
        True active-mechanism platform pose (``P_fixed2A_home @ inverse(P2A_true)``).
    A2A_home_cmd : Pose
        Commanded platform pose (the frames file's ``a*``): the true one with an error.
    P2A_prior : Pose
        The frames file's ``p*``: the nominal docking state.
    """

    P2A_true: Pose
    A2A_home_true: Pose
    A2A_home_cmd: Pose
    P2A_prior: Pose


@dataclass(frozen=True)
class Clutter:
    """A clutter object near a bar, placed in the image by the renderer.

    Attributes
    ----------
    kind : str
        ``"cable"`` (a bright curved strip) or ``"bolt"`` (a bright disc).
    mechanism : str
        ``"active"`` or ``"passive"``: the mechanism of the anchor bar.
    petal, side : int
        Anchor bar: petal index, side 0..2.
    along : float
        Anchor position along the side's centre line, 0..1.
    gap_px : float
        Distance from the bar's outer edge to the clutter's near edge, px.
    size_px : float
        Cable thickness or bolt radius, px.
    angle_deg : float
        Cable direction relative to the bar (0: parallel).
    length_px : float
        Cable length, px.
    level : float
        Grey level, fraction of full scale.
    """

    kind: str
    mechanism: str
    petal: int
    side: int
    along: float
    gap_px: float
    size_px: float
    angle_deg: float = 0.0
    length_px: float = 0.0
    level: float = 0.5


@dataclass(frozen=True)
class Degradation:
    """Image model and faults of one case; levels are fractions of full scale.

    Attributes
    ----------
    name : str
        The case (one of :data:`CASES`).
    blur_sigma_px : float
        Gaussian optical blur.
    contrast : float
        Factor on every bar's level above the background.
    read_noise_dn : float
        Read noise sd in 8-bit counts (1 DN = 1/255 of full scale, in either bit depth).
    full_well_e : float
        Electrons at full scale (shot noise).
    gradient : float
        Relative illumination drop across the image along ``gradient_dir_rad``
        (0: uniform), and +- half of it along each petal.
    gradient_dir_rad : float
    occluded_bar : tuple or None
        ``(mechanism, petal, side, start, end)``: an occluder in front of that bar
        from ``start`` to ``end`` (fractions of its length).
    occluded_petal : tuple or None
        ``(mechanism, petal)``: an occluder hiding that petal entirely.
    clutter : tuple of Clutter
    specular : tuple or None
        ``(mechanism, petal, side, along, sigma_bar_widths, peak)``: a Gaussian
        highlight on that bar of sd ``sigma_bar_widths`` bar widths, adding
        ``peak`` (saturating).
    """

    name: str = "clean"
    blur_sigma_px: float = 0.7
    contrast: float = 1.0
    read_noise_dn: float = 2.0
    full_well_e: float = 20000.0
    gradient: float = 0.0
    gradient_dir_rad: float = 0.0
    occluded_bar: tuple | None = None
    occluded_petal: tuple | None = None
    clutter: tuple = ()
    specular: tuple | None = None


# --------------------------------------------------------------------------- helpers


def _u(rng, lo_hi) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _small_rotation(rng, max_deg: float) -> np.ndarray:
    return Rotation.from_euler("ZYX", rng.uniform(-max_deg, max_deg, 3), degrees=True).as_matrix()


def _pose_xyz_deg(xyz_mm, rxryrz_deg) -> Pose:
    rx, ry, rz = rxryrz_deg
    return Pose(Rotation.from_euler("ZYX", [rz, ry, rx], degrees=True).as_matrix(), xyz_mm)


def _azimuths(rng, n: int) -> np.ndarray:
    """Azimuths (rad) of ``n`` petals: even with jitter, or random with a minimum spacing."""
    if rng.random() < 0.5:
        step = 2 * np.pi / n
        return rng.uniform(0, 2 * np.pi) + step * np.arange(n) + rng.uniform(-0.08, 0.08, n) * step
    min_gap = 0.6 * 2 * np.pi / n
    while True:
        az = np.sort(rng.uniform(0, 2 * np.pi, n))
        gaps = np.diff(np.concatenate([az, az[:1] + 2 * np.pi]))
        if gaps.min() >= min_gap:
            return az


def _mechanism(rng, ranges: FamilyRanges, mid: str, direction: float) -> tuple[Mechanism, dict]:
    """One random mechanism in its own frame and its drawn parameters."""
    n = int(rng.integers(ranges.n_petals[0], ranges.n_petals[1] + 1))
    lean = _u(rng, ranges.lean_deg)
    r = _u(rng, ranges.r_base_mm)
    length = float(np.clip(r * _u(rng, ranges.length_frac), *ranges.length_mm))
    bar = _u(rng, ranges.bar_width_mm)
    az = _azimuths(rng, n)
    gaps = np.diff(np.concatenate([np.sort(az), np.sort(az)[:1] + 2 * np.pi]))
    # the base corners of neighbours keep at least a quarter of the spacing apart
    half_max = 0.5 * 0.75 * float(gaps.min())
    w_max = min(ranges.base_width_mm[1], 2 * r * np.sin(half_max) - bar)
    w_min = max(ranges.base_width_mm[0], 5 * bar)
    if w_max <= w_min:
        raise _Redraw
    base_w = float(rng.uniform(w_min, w_max))
    tip_w = max(base_w * _u(rng, ranges.tip_frac), 3 * bar)
    if tip_w >= base_w - 2 * bar:
        raise _Redraw
    petals = []
    order = rng.permutation(n)
    prefix = mid[0].upper()
    for k, i in enumerate(order):
        out = petal_outline_mm(float(az[i]), direction, r, base_w, tip_w, length, np.deg2rad(lean))
        if rng.random() < 0.5:
            out = out[::-1].copy()
        petals.append(Petal(f"{prefix}{k + 1}", out, bar))
    params = {
        "n_petals": n,
        "lean_deg": lean,
        "r_base_mm": r,
        "length_mm": length,
        "bar_width_mm": bar,
        "base_width_mm": base_w,
        "tip_width_mm": tip_w,
        "azimuths_deg": [float(np.rad2deg(a) % 360) for a in az[order]],
    }
    return Mechanism(mid, petals), params


class _Redraw(Exception):
    """A draw outside the valid family: draw again."""


def _camera_intrinsics(rng, ranges: FamilyRanges):
    w, h = ranges.image_sizes[int(rng.integers(len(ranges.image_sizes)))]
    hfov = np.deg2rad(_u(rng, ranges.hfov_deg))
    f = 0.5 * w / np.tan(0.5 * hfov)
    fx, fy = f, f * float(rng.uniform(0.998, 1.002))
    cx = 0.5 * (w - 1) + float(rng.uniform(-1, 1)) * ranges.pp_offset_frac * w
    cy = 0.5 * (h - 1) + float(rng.uniform(-1, 1)) * ranges.pp_offset_frac * h
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    k1 = float(rng.uniform(-ranges.k1_max, ranges.k1_max))
    k2 = float(rng.uniform(-ranges.k2_max, ranges.k2_max))
    p1, p2 = rng.uniform(-ranges.p_max, ranges.p_max, 2)
    dist = np.array([k1, k2, p1, p2, 0.0])
    # monotonic radial model over the image (normalised radius of the far corner)
    rmax = np.hypot(max(cx, w - cx), max(cy, h - cy)) / f * 1.1
    rr = np.linspace(0.0, rmax, 200)
    if np.any(np.diff(rr * (1 + k1 * rr**2 + k2 * rr**4)) <= 0):
        raise _Redraw
    return int(w), int(h), K, dist


def docking_corners(ranges: FamilyRanges) -> list[np.ndarray]:
    """Offsets ``[x, y, z mm, rx, ry, rz deg]`` at the 64 corners of the docking conditions."""
    a, z, b = ranges.lateral_mm, ranges.axial_mm, ranges.angle_deg
    return [np.array(s) * [a, a, z, b, b, b] for s in itertools.product((-1.0, 1.0), repeat=6)]


def _P2A_from_offset(P_fixed2A_home: Pose, offset) -> Pose:
    """True ``P2A`` = the nominal one moved by ``offset`` (x, y, z mm, rx, ry, rz deg)."""
    off = _pose_xyz_deg(offset[:3], offset[3:])
    return Pose(off.R @ P_fixed2A_home.R, P_fixed2A_home.t_mm + off.t_mm)


def _scene(camera: Camera, P_fixed2A_home: Pose, P2A: Pose) -> tuple[Pose, Pose]:
    """True ``A2C`` and ``P2C`` for a true ``P2A`` with the passive mechanism fixed."""
    A2A_home = P_fixed2A_home @ P2A.inverse()
    A2C = camera.A_home2C @ A2A_home
    return A2C, A2C @ P2A


@dataclass(frozen=True)
class _Geometry:
    """A mechanism's geometry, stacked for vectorised checks (mm).

    ``quads`` (n, 3, 4, 3) bar corners; ``rings`` (n, 3, 4 * RING_SAMPLES, 3) points
    along every bar's outline; ``centres``, ``normals`` (n, 3); ``bar_width_mm`` (n,).
    """

    quads: np.ndarray
    rings: np.ndarray
    centres: np.ndarray
    normals: np.ndarray
    bar_width_mm: np.ndarray

    @classmethod
    def of(cls, mech: Mechanism) -> _Geometry:
        q = np.array([p.bar_quads_mm() for p in mech.petals])
        t = np.linspace(0.0, 1.0, RING_SAMPLES, endpoint=False)[:, None]
        nxt = np.roll(q, -1, axis=2)
        rings = q[:, :, :, None, :] + t * (nxt - q)[:, :, :, None, :]
        return cls(
            q,
            rings.reshape(q.shape[0], 3, -1, 3),
            np.array([p.centre_mm for p in mech.petals]),
            np.array([p.normal for p in mech.petals]),
            np.array([p.bar_width_mm for p in mech.petals]),
        )


RING_SAMPLES = 6


def check_view(
    camera: Camera,
    active: Mechanism,
    passive: Mechanism,
    A2C: Pose,
    P2C: Pose,
    ranges: FamilyRanges,
    _geometry: tuple | None = None,
    overlap: bool = True,
) -> str | None:
    """Why a scene is outside the valid family, or None when it is valid.

    Checks every bar corner in view with the margin, every petal at least
    ``min_view_deg`` from edge-on and its bars ``min_bar_px`` wide, and (with
    ``overlap``) no two petals closer than ``min_gap_px`` in the image.
    """
    cam = camera
    geoms = _geometry or (_Geometry.of(active), _Geometry.of(passive))
    margin = ranges.margin_frac * min(cam.width, cam.height)
    for g, M2C in zip(geoms, (A2C, P2C), strict=True):
        corners = M2C.apply(g.quads.reshape(-1, 3))
        if np.any(corners[:, 2] <= 10.0):
            return "behind the camera"
        if not np.all(cam.in_image(cam.project(corners), margin)):
            return "out of view"
        centre = M2C.apply(g.centres)
        n = g.normals @ M2C.R.T
        dist = np.linalg.norm(centre, axis=1)
        sin_view = np.abs(np.sum(n * centre, axis=1)) / dist
        if np.any(sin_view < np.sin(np.radians(ranges.min_view_deg))):
            return "edge-on"
        # bar width in the image, worst along the line of sight
        if np.any(cam.focal_px * g.bar_width_mm * sin_view / centre[:, 2] < ranges.min_bar_px):
            return "bars too thin"
    if not overlap:
        return None
    scale = 0.25
    h, w = int(cam.height * scale) + 2, int(cam.width * scale) + 2
    k = max(1, int(round(ranges.min_gap_px * scale)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    count = np.zeros((h, w), np.uint8)
    for g, M2C in zip(geoms, (A2C, P2C), strict=True):
        uv = cam.project_from(M2C, g.rings.reshape(-1, 3)).reshape(g.rings.shape[:3] + (2,))
        fixed = np.round((uv + 0.5) * scale * 16).astype(np.int32)
        for bars in fixed:
            m = np.zeros((h, w), np.uint8)
            cv2.fillPoly(m, list(bars), 1, shift=4)
            count += cv2.dilate(m, kernel)
    if count.max() > 1:
        return "petals touch in the image"
    return None


def _min_distance_mm(cam: Camera, geoms, P2As, ranges) -> float:
    """Least mounting distance with every bar corner in view for every ``P2A`` (bisection).

    ``P2As[0]`` is the fixed passive pose ``P_fixed2A_home``.
    """
    margin = ranges.margin_frac * min(cam.width, cam.height)
    P_fixed = P2As[0]
    pts_a = geoms[0].quads.reshape(-1, 3)
    pts_p = geoms[1].quads.reshape(-1, 3)
    # bar corners in the home frame rotated into C: x_C = y + (tx, ty, d)
    ys = [P_fixed.apply(pts_p)]
    for P2A in P2As:
        ys.append((P_fixed @ P2A.inverse()).apply(pts_a))
    y = np.concatenate(ys) @ cam.A_home2C.R.T
    t_xy = cam.A_home2C.t_mm[:2]

    def fits(d):
        x = y + [t_xy[0], t_xy[1], d]
        if np.any(x[:, 2] <= 10.0):
            return False
        return bool(np.all(cam.in_image(cam.project(x), margin)))

    lo, hi = 50.0, 5000.0
    if not fits(hi):
        raise _Redraw
    for _ in range(16):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return hi


def draw_design(rng: np.random.Generator, ranges: FamilyRanges | None = None) -> Design:
    """Draw one valid design (mechanisms, camera, mounting, levels); redraws until valid.

    Parameters
    ----------
    rng : numpy.random.Generator
    ranges : FamilyRanges, optional

    Returns
    -------
    Design
    """
    ranges = ranges or FamilyRanges()
    corners = docking_corners(ranges)
    for _ in range(500):
        try:
            active, pa = _mechanism(rng, ranges, "active", +1.0)
            passive, pp = _mechanism(rng, ranges, "passive", -1.0)
            w, h, K, dist = _camera_intrinsics(rng, ranges)
        except _Redraw:
            continue
        z_nom = _u(rng, ranges.z_nominal_mm)
        P_fixed = Pose(np.eye(3), [0.0, 0.0, z_nom])
        geoms = (_Geometry.of(active), _Geometry.of(passive))
        P2As = [P_fixed] + [_P2A_from_offset(P_fixed, off) for off in corners]
        R_mount = _small_rotation(rng, ranges.mount_rot_deg)
        t_lat = rng.uniform(-ranges.mount_offset_mm, ranges.mount_offset_mm, 2)
        cam = Camera(w, h, K, dist, Pose(R_mount, [t_lat[0], t_lat[1], 400.0]))
        # probe the distance with a few corners, then check all of them
        try:
            d_min = _min_distance_mm(cam, geoms, P2As, ranges)
        except _Redraw:
            continue
        d = d_min * _u(rng, ranges.distance_slack)
        cam = replace(cam, A_home2C=Pose(R_mount, [t_lat[0], t_lat[1], d]))
        bad = None
        scenes = [_scene(cam, P_fixed, P2A) for P2A in P2As]
        for overlap in (False, True):  # the cheap checks of every pose first
            for A2C, P2C in scenes:
                bad = check_view(cam, active, passive, A2C, P2C, ranges, geoms, overlap)
                if bad:
                    break
            if bad:
                break
        if bad:
            continue
        background = float(rng.uniform(0.02, 0.12))
        levels = {
            "background": background,
            "active": float(rng.uniform(0.5, 0.9)),
            "passive": float(rng.uniform(0.5, 0.9)),
        }
        params = {
            "active": pa,
            "passive": pp,
            "z_nominal_mm": z_nom,
            "distance_mm": d,
            "image_size": (w, h),
            "focal_px": float(K[0, 0]),
            "dist": dist.tolist(),
        }
        bits = int(ranges.bits[int(rng.integers(len(ranges.bits)))])
        return Design(active, passive, cam, P_fixed, bits, levels, params)
    raise RuntimeError("no valid design in 500 draws: the family ranges are too tight")


def draw_frame(
    rng: np.random.Generator,
    design: Design,
    ranges: FamilyRanges | None = None,
    at_edge: bool = False,
) -> FrameCase:
    """Draw one valid frame of ``design``: true ``P2A``, commanded ``A2A_home``, prior.

    Parameters
    ----------
    rng : numpy.random.Generator
    design : Design
    ranges : FamilyRanges, optional
    at_edge : bool
        Put every component of the offset at the limit of the docking conditions
        (random signs) instead of uniform within them.

    Returns
    -------
    FrameCase
    """
    ranges = ranges or FamilyRanges()
    lim = np.array([ranges.lateral_mm] * 2 + [ranges.axial_mm] + [ranges.angle_deg] * 3)
    geoms = (_Geometry.of(design.active), _Geometry.of(design.passive))
    for _ in range(200):
        if at_edge:
            off = lim * rng.choice([-1.0, 1.0], 6)
        else:
            off = lim * rng.uniform(-1.0, 1.0, 6)
        P2A = _P2A_from_offset(design.P_fixed2A_home, off)
        A2C, P2C = _scene(design.camera, design.P_fixed2A_home, P2A)
        if check_view(design.camera, design.active, design.passive, A2C, P2C, ranges, geoms):
            continue
        A2A_home = design.P_fixed2A_home @ P2A.inverse()
        err = _pose_xyz_deg(
            rng.uniform(-ranges.cmd_error_mm, ranges.cmd_error_mm, 3),
            rng.uniform(-ranges.cmd_error_deg, ranges.cmd_error_deg, 3),
        )
        return FrameCase(P2A, A2A_home, A2A_home @ err, design.P_fixed2A_home)
    raise RuntimeError("no valid frame in 200 draws for this design")


def degradation(rng: np.random.Generator, name: str, design: Design) -> Degradation:
    """The image model of case ``name`` (:data:`CASES`) at the family's limit.

    ``clean`` and ``prior_edge``: blur 0.7 px, 2 DN read noise, shot noise of a
    20000 e- full well.  Each degradation changes that one aspect: blur sigma
    2 px; contrast 1/4; read noise 8 DN; an illumination gradient of 50 % across
    the image; a bar occluded over 15-35 % of its length; one petal hidden; two
    or three cables / bolts 2-12 px from the bars; a saturating specular blob on
    a bar.  Which bar or petal is drawn from ``rng``.
    """
    if name not in CASES:
        raise ValueError(f"unknown case {name!r}; cases are {', '.join(CASES)}")
    base = Degradation(name=name)
    mechs = {"active": design.active, "passive": design.passive}

    def pick():
        m = str(rng.choice(["active", "passive"]))
        return m, int(rng.integers(mechs[m].n_petals))

    if name in ("clean", "prior_edge"):
        return base
    if name == "blur":
        return replace(base, blur_sigma_px=2.0)
    if name == "contrast":
        return replace(base, contrast=0.25)
    if name == "read_noise":
        return replace(base, read_noise_dn=8.0)
    if name == "gradient":
        return replace(base, gradient=0.5, gradient_dir_rad=float(rng.uniform(0, 2 * np.pi)))
    if name == "bar_occluded":
        m, p = pick()
        start = float(rng.uniform(0.1, 0.55))
        end = start + float(rng.uniform(0.15, 0.35))
        return replace(base, occluded_bar=(m, p, int(rng.integers(3)), start, end))
    if name == "petal_occluded":
        return replace(base, occluded_petal=pick())
    if name == "clutter":
        items = []
        for _ in range(int(rng.integers(2, 4))):
            m, p = pick()
            kind = str(rng.choice(["cable", "bolt"]))
            items.append(
                Clutter(
                    kind=kind,
                    mechanism=m,
                    petal=p,
                    side=int(rng.integers(3)),
                    along=float(rng.uniform(0.2, 0.8)),
                    gap_px=float(rng.uniform(2.0, 12.0)),
                    size_px=float(rng.uniform(2.0, 5.0) if kind == "cable" else rng.uniform(3, 7)),
                    angle_deg=float(rng.uniform(-25.0, 25.0)),
                    length_px=float(rng.uniform(40.0, 150.0)),
                    level=float(rng.uniform(0.3, 0.9)),
                )
            )
        return replace(base, clutter=tuple(items))
    # specular
    m, p = pick()
    return replace(
        base,
        specular=(
            m,
            p,
            int(rng.integers(3)),
            float(rng.uniform(0.2, 0.8)),
            float(rng.uniform(0.5, 1.5)),
            float(rng.uniform(0.5, 1.0)),
        ),
    )
