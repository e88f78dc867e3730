"""Pinhole camera with OpenCV distortion (vision-data spec, camera file).

Frame C is OpenCV's: x right, y down, z along the optical axis towards the
scene.  Pixel (0, 0) is the centre of the top-left pixel.  Distortion is
OpenCV's ``k1 k2 p1 p2 k3`` model, applied to normalised coordinates
``(x/z, y/z)`` before ``K``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from dockpose.geometry.transforms import Pose

PIXEL_PITCH_MM = 0.0055  # paper 001: Manta G-419B, 5.5 um cells
FOCAL_MM = 8.0  # paper 001: lens focal length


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
        return bool(np.any(self.dist != 0.0))

    @property
    def focal_px(self) -> float:
        """Mean focal length, px."""
        return 0.5 * (self.K[0, 0] + self.K[1, 1])

    def pixels_from_normalized(self, xy_n) -> np.ndarray:
        """Apply distortion and ``K`` to normalised coordinates; (N, 2) -> (N, 2) px."""
        xy = np.asarray(xy_n, dtype=float).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        K = self.K
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        return np.stack([u, v], axis=1)

    def normalized_from_pixels(self, uv_px) -> np.ndarray:
        """Remove ``K`` and distortion; (N, 2) px -> (N, 2) normalised ``(x/z, y/z)``."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 1, 2)
        if not self.has_distortion:
            Kinv = np.linalg.inv(self.K)
            h = np.concatenate([uv.reshape(-1, 2), np.ones((uv.shape[0], 1))], axis=1) @ Kinv.T
            return h[:, :2] / h[:, 2:3]
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        out = cv2.undistortPoints(uv, self.K, self.dist, R=None, P=None, criteria=criteria)
        return out.reshape(-1, 2)

    def project(self, x_C_mm) -> np.ndarray:
        """Project camera-frame points (N, 3) mm to pixels (N, 2).

        Points at or behind the camera (z <= 0) give NaN.
        """
        x = np.asarray(x_C_mm, dtype=float).reshape(-1, 3)
        z = x[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = x[:, :2] / z[:, None]
        xy[z <= 0] = np.nan
        return self.pixels_from_normalized(xy)

    def project_from(self, X2C: Pose, x_X_mm) -> np.ndarray:
        """Project points of frame X (N, 3) mm, given the pose ``X2C``, to pixels (N, 2)."""
        return self.project(X2C.apply(x_X_mm))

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
