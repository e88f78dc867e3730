"""Pinhole camera with OpenCV distortion (vision-data spec, camera file).

Frame C is OpenCV's: x right, y down, z along the optical axis towards the
scene.  Pixel (0, 0) is the centre of the top-left pixel.  Distortion is
OpenCV's ``k1 k2 p1 p2 k3`` model, applied to normalised coordinates
``(x/z, y/z)`` before ``K``.

Projection runs in one compiled loop (:func:`project_points_px`): the vision
chain projects a few dozen points per mechanism and frame, where numpy's per-call
overhead, not the arithmetic, would dominate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from dockpose.geometry.transforms import Pose

PIXEL_PITCH_MM = 0.0055  # paper 001: Manta G-419B, 5.5 um cells
FOCAL_MM = 8.0  # paper 001: lens focal length

_IDENTITY_R = np.eye(3)
_ZERO_T_MM = np.zeros(3)
NO_DISTORTION = np.zeros(5)


@njit(cache=True, nogil=True)
def _pixel_from_normalized(x, y, K, dist):
    """OpenCV ``k1 k2 p1 p2 k3`` distortion then ``K`` of one normalised point -> (u, v) px."""
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 0] * xd + K[1, 1] * yd + K[1, 2]
    return u, v


@njit(cache=True, nogil=True)
def _pixels_from_normalized_kernel(xy, K, dist, uv_out):
    """:func:`_pixel_from_normalized` of every row of ``xy`` (N, 2) into ``uv_out`` (N, 2)."""
    for i in range(xy.shape[0]):
        uv_out[i, 0], uv_out[i, 1] = _pixel_from_normalized(xy[i, 0], xy[i, 1], K, dist)


@njit(cache=True, nogil=True)
def _undistort_kernel(uv, K, dist, out):
    """Normalised ``(x/z, y/z)`` of distorted pixels ``uv`` (N, 2) into ``out`` (N, 2).

    Newton's method on the OpenCV ``k1 k2 p1 p2 k3`` model from the distorted
    point (at most 20 steps, to 1e-14 in normalised units); NaN where it does not
    converge.  Inverse of :func:`_pixel_from_normalized` without ``K``.
    """
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    for i in range(uv.shape[0]):
        yd = (uv[i, 1] - cy) / fy
        xd = (uv[i, 0] - cx - s * yd) / fx
        x, y = xd, yd
        done = False
        for _ in range(20):
            r2 = x * x + y * y
            rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)  # d rad / d r2
            fxv = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fyv = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            a = rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
            b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
            c = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
            d = rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
            det = a * d - b * c
            if det == 0.0 or not np.isfinite(det):
                break
            dx = (d * fxv - b * fyv) / det
            dy = (a * fyv - c * fxv) / det
            x -= dx
            y -= dy
            if abs(dx) < 1e-14 and abs(dy) < 1e-14:
                done = True
                break
        if done:
            out[i, 0], out[i, 1] = x, y
        else:
            out[i, 0] = out[i, 1] = np.nan


@njit(cache=True, nogil=True)
def project_point_kernel(R, t_mm, K, dist, a, b, c, nan_behind):
    """Map one point by ``R x + t`` and project it -> ``(u, v, z)``, px and mm.

    ``u, v`` are NaN when ``z == 0`` (or NaN), and for ``z < 0`` with ``nan_behind``.
    """
    xc = R[0, 0] * a + R[0, 1] * b + R[0, 2] * c + t_mm[0]
    yc = R[1, 0] * a + R[1, 1] * b + R[1, 2] * c + t_mm[1]
    zc = R[2, 0] * a + R[2, 1] * b + R[2, 2] * c + t_mm[2]
    if zc > 0.0 or (zc < 0.0 and not nan_behind):
        u, v = _pixel_from_normalized(xc / zc, yc / zc, K, dist)
        return u, v, zc
    return np.nan, np.nan, zc


@njit(cache=True, nogil=True)
def project_kernel(x_mm, R, t_mm, K, dist, nan_behind, uv_out, z_out):
    """:func:`project_point_kernel` of every row of ``x_mm`` (N, 3).

    Into ``uv_out`` (N, 2) px and ``z_out`` (N,) mm.
    """
    for i in range(x_mm.shape[0]):
        u, v, z = project_point_kernel(
            R, t_mm, K, dist, x_mm[i, 0], x_mm[i, 1], x_mm[i, 2], nan_behind
        )
        uv_out[i, 0] = u
        uv_out[i, 1] = v
        z_out[i] = z


def project_points_px(
    x_X_mm, X2C: Pose | None, K, dist=None, nan_behind: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Project points of a frame X into the image, with their camera-frame depths.

    Parameters
    ----------
    x_X_mm : array_like, shape (N, 3) or (3,)
        Points in frame X, mm.
    X2C : Pose or None
        Pose of frame X in the camera frame C; None when the points are already
        in C.
    K : ndarray, shape (3, 3)
        Intrinsic matrix, px.
    dist : ndarray, shape (5,), optional
        OpenCV ``k1 k2 p1 p2 k3``; None for ideal (undistorted) pixels
        ``K @ (x/z, y/z, 1)``.
    nan_behind : bool
        NaN pixels for points behind the camera (``z < 0``); False projects them
        through the pinhole all the same (the formula's mirror image).

    Returns
    -------
    uv_px : ndarray, shape (N, 2)
        Pixel positions (pixel (0, 0) is the centre of the top-left pixel); NaN
        at ``z = 0`` and, with ``nan_behind``, for ``z < 0``.
    z_mm : ndarray, shape (N,)
        Depth of each point in frame C, mm.
    """
    x = np.ascontiguousarray(x_X_mm, dtype=float).reshape(-1, 3)
    R, t = (_IDENTITY_R, _ZERO_T_MM) if X2C is None else (X2C.R, X2C.t_mm)
    uv = np.empty((x.shape[0], 2))
    z = np.empty(x.shape[0])
    d = NO_DISTORTION if dist is None else np.ascontiguousarray(dist, dtype=float)
    R, t, K = np.ascontiguousarray(R), np.ascontiguousarray(t), np.ascontiguousarray(K)
    project_kernel(x, R, t, K, d, bool(nan_behind), uv, z)
    return uv, z


@dataclass(frozen=True)
class Camera:
    """Intrinsics, distortion and the nominal mounting of the active mechanism.

    Attributes
    ----------
    width, height : int
        Image size, px.
    K : ndarray, shape (3, 3)
        Intrinsic matrix, px.
    dist : ndarray, shape (5,)
        OpenCV ``k1 k2 p1 p2 k3``.
    A_home2C : Pose
        Nominal pose of the active mechanism at its home position in the camera
        frame (mm).
    """

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    A_home2C: Pose = field(default_factory=lambda: Pose(np.eye(3), [0.0, 0.0, 400.0]))

    def __post_init__(self):
        object.__setattr__(self, "K", np.asarray(self.K, dtype=float).reshape(3, 3))
        d = np.zeros(5)
        given = np.asarray(self.dist, dtype=float).reshape(-1)
        d[: min(5, len(given))] = given[:5]
        object.__setattr__(self, "dist", d)
        # asked per mechanism and frame: decided once (a frozen camera)
        object.__setattr__(self, "_has_distortion", bool(np.any(d != 0.0)))

    @classmethod
    def paper_default(cls) -> Camera:
        """Paper 001's camera: 2048 x 2048 px, 5.5 um pixels, f = 8 mm, no distortion.

        ``f = 8 / 0.0055 = 1454.545 px``: a 70.3 deg field of view across the sensor.
        """
        f_px = FOCAL_MM / PIXEL_PITCH_MM
        K = np.array([[f_px, 0.0, 1023.5], [0.0, f_px, 1023.5], [0.0, 0.0, 1.0]])
        return cls(2048, 2048, K)

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return self._has_distortion

    @property
    def focal_px(self) -> float:
        """Mean focal length, px."""
        return 0.5 * (self.K[0, 0] + self.K[1, 1])

    def pixels_from_normalized(self, xy_n) -> np.ndarray:
        """Apply distortion and ``K`` to normalised coordinates; (N, 2) -> (N, 2) px."""
        xy = np.ascontiguousarray(xy_n, dtype=float).reshape(-1, 2)
        uv = np.empty_like(xy)
        _pixels_from_normalized_kernel(xy, self.K, self.dist, uv)
        return uv

    def normalized_from_pixels(self, uv_px) -> np.ndarray:
        """Remove ``K`` and distortion; (N, 2) px -> (N, 2) normalised ``(x/z, y/z)``."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 1, 2)
        if not self.has_distortion:
            Kinv = np.linalg.inv(self.K)
            h = np.concatenate([uv.reshape(-1, 2), np.ones((uv.shape[0], 1))], axis=1) @ Kinv.T
            return h[:, :2] / h[:, 2:3]
        # (a compiled Newton inversion, exact to 1e-14: cv2.undistortPoints'
        # fixed-point loop stops short by up to 1.5e-4 (0.2 px) in the corners of
        # a |k1| = 0.1 lens, and cost most of a distorted frame's edge fit)
        out = np.empty((uv.shape[0], 2))
        _undistort_kernel(np.ascontiguousarray(uv.reshape(-1, 2)), self.K, self.dist, out)
        return out

    def project(self, x_C_mm) -> np.ndarray:
        """Project camera-frame points (N, 3) mm to pixels (N, 2).

        Points at or behind the camera (z <= 0) give NaN.
        """
        return project_points_px(x_C_mm, None, self.K, self.dist)[0]

    def project_from(self, X2C: Pose, x_X_mm) -> np.ndarray:
        """Project points of frame X (N, 3) mm, given the pose ``X2C``, to pixels (N, 2).

        Same as ``project(X2C.apply(x_X_mm))``, in one pass.
        """
        return project_points_px(x_X_mm, X2C, self.K, self.dist)[0]

    def in_image(self, uv_px, margin_px: float = 0.0) -> np.ndarray:
        """Whether pixel positions (N, 2) lie inside the image, ``margin_px`` from the border."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        return (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= -0.5 + margin_px)
            & (uv[:, 0] <= self.width - 0.5 - margin_px)
            & (uv[:, 1] >= -0.5 + margin_px)
            & (uv[:, 1] <= self.height - 0.5 - margin_px)
        )
