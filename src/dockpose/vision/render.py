"""Synthetic camera images of the guide petals (and of calibration chessboards).

Image model
-----------
The petals are flat bars lit by the active light source (the LED panels on the
inner wall of the active docking ring, paper 001 section 3.2) against a dark
background.  Per pixel, in units of the full scale (0..1)::

    irradiance = background + sum over petals of coverage * (bar level - below)

composited far-to-near ("painter's algorithm"): a nearer petal hides a farther
one.  The z-order is per petal: a petal is planar and its three bars tile it
without overlap (mitred joints), so ordering its bars one by one gives the same
result, and compositing them together leaves no seam at the joints.

- **Anti-aliasing, exact to first order.**  Each bar is a planar quadrilateral;
  its projection through the pinhole is a convex quadrilateral in *ideal*
  (undistorted) pixel coordinates.  For every pixel of the bar's bounding box
  (in the real, distorted image) the renderer takes the pixel centre's ideal
  coordinates (identity without distortion, else from a cached
  ``cv2.undistortPoints`` map), the signed distance to each of the four edge
  lines (scaled to real pixels with the local Jacobian of the distortion map)
  and the exact area of a unit pixel square cut by a straight edge at that
  distance and angle.  The four half-plane coverages are multiplied (exact
  away from the four corners).  Straight bars therefore become curves under
  lens distortion, with edges accurate to a few thousandths of a pixel.
- **Shading.**  Bar level = ``petal_level * (ambient + (1 - ambient) |n . l|)``
  with ``n`` the petal normal and ``l`` the direction from the bar centre to
  the light (the active ring centre), times a mild linear gradient of
  ``+- gradient / 2`` along each bar.
- **Optics.**  A Gaussian PSF of ``blur_sigma_px`` (OpenCV ``GaussianBlur``).
- **Sensor.**  Electrons = irradiance * ``full_well_e``; shot noise is Poisson:
  drawn exactly for pixels with fewer than 100 expected electrons and from its
  normal approximation (mean = variance = expected count) above, which is
  indistinguishable at those counts and much faster; plus Gaussian read noise
  of ``read_noise_e`` (the normal draws come from OpenCV's ``cv2.randn``,
  seeded from the numpy ``rng`` given, so frames are repeatable); then
  quantisation to 8 or 16 bits (full well = full scale).
- **Partial views.**  Whatever falls outside the image is cut; bars with a
  corner less than 1 mm in front of the camera are not drawn.

Pose chain (vision-data spec): ``A2C = A_home2C @ A2A_home``, ``P2C = A2C @ P2A``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np
from scipy.interpolate import RectBivariateSpline

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.mechanism import Mechanism

NEAR_MM = 1.0
MAP_STEP_PX = 16
EXACT_POISSON_BELOW_E = 100.0


@dataclass(frozen=True)
class RenderParams:
    """Rendering parameters (levels are fractions of the full scale, 0..1).

    Attributes
    ----------
    bits : int
        8 or 16: output ``uint8`` or ``uint16``.
    background : float
        Dark background level (0.03).
    petal_level : float
        Level of a bar facing the light head on (0.8).
    ambient : float
        Share of the bar level that does not depend on the light angle (0.6).
    gradient : float
        Total relative variation of the level along each bar (0.08, i.e. +-4 %).
    blur_sigma_px : float
        Gaussian PSF standard deviation, px (0.8); 0 for none.
    noise : bool
        Add shot and read noise (True).
    full_well_e : float
        Electrons at full scale, sets the shot noise (10000 e-: SNR about 85 on a bar).
    read_noise_e : float
        Read noise standard deviation, electrons (10).
    edge_samples : int
        Points per bar edge projected through the distortion model to find the
        bar's bounding box (32).
    """

    bits: int = 8
    background: float = 0.03
    petal_level: float = 0.8
    ambient: float = 0.6
    gradient: float = 0.08
    blur_sigma_px: float = 0.8
    noise: bool = True
    full_well_e: float = 10000.0
    read_noise_e: float = 10.0
    edge_samples: int = 32

    def __post_init__(self):
        if self.bits not in (8, 16):
            raise ValueError(f"bits must be 8 or 16, got {self.bits}")

    def noise_free(self) -> RenderParams:
        """The same parameters without shot and read noise."""
        return replace(self, noise=False)


# --------------------------------------------------------------------------- ideal-pixel map


@lru_cache(maxsize=4)
def _ideal_map_cached(width, height, K_bytes, dist_bytes):
    K = np.frombuffer(K_bytes, dtype=float).reshape(3, 3)
    dist = np.frombuffer(dist_bytes, dtype=float)
    # exact undistortion on a 16 px grid reaching 2 steps beyond the image, then a
    # bicubic spline of the (smooth, small) offset from identity: < 1e-6 px error
    # for moderate distortion, 5x faster than undistorting every pixel
    step = MAP_STEP_PX
    gu = np.arange(-2 * step, width + 3 * step, step, dtype=np.float64)
    gv = np.arange(-2 * step, height + 3 * step, step, dtype=np.float64)
    U, V = np.meshgrid(gu, gv)
    pts = np.stack([U.ravel(), V.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    q = cv2.undistortPoints(pts, K, dist, R=None, P=K, criteria=criteria)
    q = q.reshape(len(gv), len(gu), 2)
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    qx = RectBivariateSpline(gv, gu, q[..., 0] - U)(v, u) + u[None, :]
    qy = RectBivariateSpline(gv, gu, q[..., 1] - V)(v, u) + v[:, None]
    return qx, qy


def ideal_pixel_map(camera: Camera):
    """Ideal (undistorted pinhole) pixel coordinates of every real pixel centre.

    Returns
    -------
    qx, qy : ndarray, shape (height, width)
        ``K @ undistort(u, v)`` for pixel ``(u, v)``; computed once per camera
        (cached; about 1 s for 2048 x 2048).
    """
    return _ideal_map_cached(
        int(camera.width), int(camera.height), camera.K.tobytes(), camera.dist.tobytes()
    )


# --------------------------------------------------------------------------- coverage


def _halfplane_coverage(d, a, b):
    """Area of a unit pixel square on the inner side of a straight edge.

    ``d``: signed distance of the pixel centre from the edge (px, > 0 inside);
    ``a >= b >= 0``: absolute components of the unit edge normal.  The pixel's
    footprint along the normal is the sum of two uniform variables of widths
    ``a`` and ``b``; the coverage is its CDF at ``d``.
    """
    h = 0.5 * (a + b)
    k = 0.5 * (a - b)
    ab2 = np.maximum(2.0 * a * b, 1e-12)
    lo = (d + h) ** 2 / ab2
    mid = b / (2.0 * a) + (d + k) / a
    hi = 1.0 - (h - d) ** 2 / ab2
    out = np.where(d < -k, lo, np.where(d > k, hi, mid))
    out = np.where(d <= -h, 0.0, out)
    return np.where(d >= h, 1.0, out)


def _ideal_gradient(mx, my, yy, xx, n):
    """``J^T n`` at real pixels ``(yy, xx)``: the gradient of ``n . ideal(u, v)``.

    Central differences of the ideal-pixel map (one-sided at the image border).
    """
    h, w = mx.shape
    xp, xm = np.minimum(xx + 1, w - 1), np.maximum(xx - 1, 0)
    yp, ym = np.minimum(yy + 1, h - 1), np.maximum(yy - 1, 0)
    dx = np.maximum(xp - xm, 1)
    dy = np.maximum(yp - ym, 1)
    gx = (n[0] * (mx[yy, xp] - mx[yy, xm]) + n[1] * (my[yy, xp] - my[yy, xm])) / dx
    gy = (n[0] * (mx[yp, xx] - mx[ym, xx]) + n[1] * (my[yp, xx] - my[ym, xx])) / dy
    return gx, gy


def _quad_window(camera: Camera, quad_C, n_samples: int, pad: int):
    """Bounding box (x0, x1, y0, y1), end-exclusive, of a quad's image; None if invisible."""
    q = np.asarray(quad_C, dtype=float)
    s = np.linspace(0.0, 1.0, n_samples)
    pts = np.concatenate(
        [q[i][None] + s[:, None] * (q[(i + 1) % 4] - q[i])[None] for i in range(4)]
    )
    uv = camera.project(pts)
    if not np.all(np.isfinite(uv)):
        return None
    x0 = max(int(np.floor(uv[:, 0].min())) - pad, 0)
    x1 = min(int(np.ceil(uv[:, 0].max())) + pad + 1, camera.width)
    y0 = max(int(np.floor(uv[:, 1].min())) - pad, 0)
    y1 = min(int(np.ceil(uv[:, 1].max())) + pad + 1, camera.height)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, x1, y0, y1


def quad_coverage(camera: Camera, quad_C, window, gradient: float = 0.0):
    """Anti-aliased coverage of one planar quadrilateral in a pixel window.

    Parameters
    ----------
    camera : Camera
    quad_C : array_like, shape (4, 3)
        Corners in the camera frame, mm, in order around the quad; all in front
        of the camera.
    window : tuple (x0, x1, y0, y1)
        Pixel window (end-exclusive) to evaluate.
    gradient : float
        Relative level variation along the quad from side 3-0 to side 1-2.

    Returns
    -------
    coverage : ndarray, shape (y1 - y0, x1 - x0)
        Covered fraction of each pixel, 0..1.
    level : ndarray or None
        ``1 + gradient * (t - 0.5)`` with ``t`` in [0, 1] along the quad, or
        None when ``gradient == 0``.
    """
    x0, x1, y0, y1 = window
    q = np.asarray(quad_C, dtype=float)
    p = q[:, :2] / q[:, 2:3]
    p = p @ camera.K[:2, :2].T + camera.K[:2, 2]  # ideal pixel coordinates of the corners
    distorted = camera.has_distortion
    if distorted:
        mx, my = ideal_pixel_map(camera)
        qx = mx[y0:y1, x0:x1]
        qy = my[y0:y1, x0:x1]
    else:
        qx, qy = np.meshgrid(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float))
    centre = p.mean(axis=0)
    cov = np.ones(qx.shape)
    for i in range(4):
        e = p[(i + 1) % 4] - p[i]
        n = np.array([-e[1], e[0]]) / max(np.hypot(*e), 1e-12)
        if n @ (centre - p[i]) < 0:
            n = -n
        s = (qx - p[i, 0]) * n[0] + (qy - p[i, 1]) * n[1]  # signed distance, ideal px
        c = (s > 0).astype(float)
        if distorted:
            # real-pixel distance d = s / |J^T n| with J = d(ideal)/d(real); only the
            # band near the edge needs it (|J^T n| < 1.6 assumed: moderate distortion)
            iy, ix = np.nonzero(np.abs(s) < 1.2)
            if len(iy):
                gx, gy = _ideal_gradient(mx, my, iy + y0, ix + x0, n)
                g = np.maximum(np.hypot(gx, gy), 1e-12)
                d = s[iy, ix] / g
                ax, ay = np.abs(gx) / g, np.abs(gy) / g
                c[iy, ix] = _halfplane_coverage(d, np.maximum(ax, ay), np.minimum(ax, ay))
        else:
            band = np.abs(s) < 0.75
            if np.any(band):
                ax, ay = abs(n[0]), abs(n[1])
                c[band] = _halfplane_coverage(s[band], max(ax, ay), min(ax, ay))
        cov *= c
    level = None
    if gradient:
        m0 = 0.5 * (p[3] + p[0])
        m1 = 0.5 * (p[1] + p[2])
        ax_ = m1 - m0
        L2 = max(ax_ @ ax_, 1e-12)
        t = np.clip(((qx - m0[0]) * ax_[0] + (qy - m0[1]) * ax_[1]) / L2, 0.0, 1.0)
        level = 1.0 + gradient * (t - 0.5)
    return cov, level


# --------------------------------------------------------------------------- scenes


@dataclass
class Patch:
    """One flat-lit planar object: quads drawn together at one depth.

    Attributes
    ----------
    quads_C : ndarray, shape (M, 4, 3)
        Quad corners in the camera frame, mm.
    levels : ndarray, shape (M,)
        Level of each quad, fraction of full scale.
    depth_mm : float
        Sorting depth (larger is drawn first, i.e. hidden by nearer patches).
    gradient : float
        Relative variation along each quad.
    """

    quads_C: np.ndarray
    levels: np.ndarray
    depth_mm: float
    gradient: float = 0.0


def petal_patches(mechanism: Mechanism, X2C: Pose, light_C_mm, params: RenderParams):
    """The petals of one mechanism as :class:`Patch` es in the camera frame.

    Parameters
    ----------
    mechanism : Mechanism
    X2C : Pose
        The mechanism's frame in the camera frame.
    light_C_mm : array_like, shape (3,)
        Light position (the active ring centre) in the camera frame, mm.
    params : RenderParams
    """
    light = np.asarray(light_C_mm, dtype=float)
    out = []
    for petal in mechanism.petals:
        quads = X2C.apply(petal.bar_quads_mm().reshape(-1, 3)).reshape(3, 4, 3)
        n = X2C.R @ petal.normal
        levels = []
        for quad in quads:
            c = quad.mean(axis=0)
            ldir = light - c
            ldir = ldir / max(np.linalg.norm(ldir), 1e-12)
            shade = params.ambient + (1.0 - params.ambient) * abs(float(n @ ldir))
            levels.append(params.petal_level * shade)
        out.append(Patch(quads, np.array(levels), float(quads[:, :, 2].mean()), params.gradient))
    return out


def render_patches(
    camera: Camera, patches, background: float, blur_sigma_px: float, edge_samples: int = 32
):
    """Noise-free irradiance image of planar patches, float32 (height, width), full scale 1.

    Patches are composited far to near (:attr:`Patch.depth_mm`), then blurred.
    """
    img = np.full((camera.height, camera.width), background, dtype=np.float32)
    pad = 2
    for patch in sorted(patches, key=lambda p: -p.depth_mm):
        quads = np.asarray(patch.quads_C, dtype=float)
        if np.any(quads[:, :, 2] < NEAR_MM):
            continue
        wins = [_quad_window(camera, q, edge_samples, pad) for q in quads]
        wins_ok = [w for w in wins if w is not None]
        if not wins_ok:
            continue
        x0 = min(w[0] for w in wins_ok)
        x1 = max(w[1] for w in wins_ok)
        y0 = min(w[2] for w in wins_ok)
        y1 = max(w[3] for w in wins_ok)
        cov_sum = np.zeros((y1 - y0, x1 - x0))
        val_sum = np.zeros_like(cov_sum)
        for q, w, lev in zip(quads, wins, patch.levels, strict=True):
            if w is None:
                continue
            cov, level = quad_coverage(camera, q, w, patch.gradient)
            sl = (slice(w[2] - y0, w[3] - y0), slice(w[0] - x0, w[1] - x0))
            cov_sum[sl] += cov
            val_sum[sl] += cov * (lev if level is None else lev * level)
        alpha = np.minimum(cov_sum, 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            value = np.where(cov_sum > 0, val_sum / np.maximum(cov_sum, 1e-12), 0.0)
        region = img[y0:y1, x0:x1]
        img[y0:y1, x0:x1] = region * (1.0 - alpha) + alpha * value
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=blur_sigma_px, sigmaY=blur_sigma_px)
    return img


def sensor_image(irradiance, params: RenderParams, rng: np.random.Generator | None = None):
    """Apply shot noise, read noise and quantisation to an irradiance image (full scale 1).

    Returns
    -------
    ndarray, uint8 or uint16 (``params.bits``), same shape
    """
    x = np.asarray(irradiance, dtype=np.float32)
    top = 255.0 if params.bits == 8 else 65535.0
    if params.noise:
        if rng is None:
            raise ValueError("a numpy Generator is needed for noisy images")
        fw = np.float32(params.full_well_e)
        e = np.maximum(x, 0.0) * fw
        # shot (variance e) and read noise (variance r^2) in one normal draw; OpenCV's
        # generator (seeded from rng, so images are repeatable) is 4x faster than numpy's
        sd = cv2.sqrt(e + np.float32(params.read_noise_e**2))
        q = np.empty_like(e)
        cv2.setRNGSeed(int(rng.integers(1, 2**31 - 1)))
        cv2.randn(q, 0.0, 1.0)
        q *= sd
        q += e
        low = e < EXACT_POISSON_BELOW_E
        if np.any(low):
            q[low] = rng.poisson(e[low]).astype(np.float32) + np.float32(
                params.read_noise_e
            ) * rng.standard_normal(int(low.sum()), dtype=np.float32)
        q *= np.float32(top) / fw
    else:
        q = x * np.float32(top)
    np.maximum(q, 0.0, out=q)
    if params.bits == 8:
        return cv2.convertScaleAbs(q)  # rounds and saturates at 255
    np.minimum(q, top, out=q)
    np.rint(q, out=q)
    return q.astype(np.uint16)


def scene_poses(camera: Camera, A2A_home: Pose, P2A: Pose) -> tuple[Pose, Pose]:
    """``A2C = A_home2C @ A2A_home`` and ``P2C = A2C @ P2A``."""
    A2C = camera.A_home2C @ A2A_home
    return A2C, A2C @ P2A


def render_irradiance(
    camera: Camera,
    active: Mechanism,
    passive: Mechanism,
    A2A_home: Pose,
    P2A: Pose,
    params: RenderParams | None = None,
) -> np.ndarray:
    """Noise-free, blurred image of both mechanisms, float32 (height, width), full scale 1."""
    params = params or RenderParams()
    A2C, P2C = scene_poses(camera, A2A_home, P2A)
    light = A2C.t_mm
    patches = petal_patches(active, A2C, light, params) + petal_patches(passive, P2C, light, params)
    return render_patches(
        camera, patches, params.background, params.blur_sigma_px, params.edge_samples
    )


def render_frame(
    camera: Camera,
    active: Mechanism,
    passive: Mechanism,
    A2A_home: Pose,
    P2A: Pose,
    params: RenderParams | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Render one camera image of the two mechanisms' guide petals.

    Parameters
    ----------
    camera : Camera
        Intrinsics, distortion and ``A_home2C``.
    active, passive : Mechanism
        Petal geometry in frames A and P (mm).
    A2A_home : Pose
        Pose of the active mechanism relative to its home position (mm).
    P2A : Pose
        Pose of the passive mechanism in the active mechanism's frame (mm).
    params : RenderParams, optional
        Defaults to :class:`RenderParams` ().
    rng : numpy.random.Generator, optional
        Needed when ``params.noise``.

    Returns
    -------
    image : ndarray, shape (height, width), uint8 or uint16
    """
    params = params or RenderParams()
    irr = render_irradiance(camera, active, passive, A2A_home, P2A, params)
    return sensor_image(irr, params, rng)


# --------------------------------------------------------------------------- chessboards


def chessboard_quads_mm(pattern: tuple[int, int], square_mm: float, border_squares: float = 1.0):
    """Squares of a chessboard with ``pattern = (cols, rows)`` inner corners, board frame (mm).

    The board lies in its plane z = 0; inner corner ``(i, j)`` is at
    ``(i * square_mm, j * square_mm, 0)`` (OpenCV's object-point order, ``i``
    fastest).  Returns the white board (with ``border_squares`` of margin) as
    one quad, shape (4, 3), and the black squares, shape (M, 4, 3).
    """
    cols, rows = pattern
    s = float(square_mm)
    nx, ny = cols + 1, rows + 1  # squares
    blacks = []
    for jy in range(ny):
        for ix in range(nx):
            if (ix + jy) % 2 == 0:
                x0, y0 = (ix - 1) * s, (jy - 1) * s
                blacks.append([[x0, y0, 0], [x0 + s, y0, 0], [x0 + s, y0 + s, 0], [x0, y0 + s, 0]])
    b = border_squares * s
    lo_x, lo_y, hi_x, hi_y = -s - b, -s - b, (nx - 1) * s + b, (ny - 1) * s + b
    board = np.array([[lo_x, lo_y, 0], [hi_x, lo_y, 0], [hi_x, hi_y, 0], [lo_x, hi_y, 0]], float)
    return board, np.array(blacks, dtype=float)


def chessboard_corners_mm(pattern: tuple[int, int], square_mm: float) -> np.ndarray:
    """Inner corners of the board, shape (cols * rows, 3), mm, OpenCV order."""
    cols, rows = pattern
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square_mm, j.ravel() * square_mm, np.zeros(i.size)], axis=1)


def render_chessboard(
    camera: Camera,
    board2C: Pose,
    pattern: tuple[int, int],
    square_mm: float,
    params: RenderParams | None = None,
    rng: np.random.Generator | None = None,
    white: float = 0.85,
    black: float = 0.08,
) -> np.ndarray:
    """Image of a flat chessboard (white border, black squares) at pose ``board2C``.

    Returns
    -------
    image : ndarray, shape (height, width), uint8 or uint16
    """
    params = params or RenderParams()
    board, blacks = chessboard_quads_mm(pattern, square_mm)
    board_C = board2C.apply(board)
    blacks_C = board2C.apply(blacks.reshape(-1, 3)).reshape(-1, 4, 3)
    depth = float(board_C[:, 2].mean())
    patches = [
        Patch(board_C[None], np.array([white]), depth + 1.0),
        Patch(blacks_C, np.full(len(blacks_C), black), depth),
    ]
    irr = render_patches(
        camera, patches, params.background, params.blur_sigma_px, params.edge_samples
    )
    return sensor_image(irr, params, rng)
