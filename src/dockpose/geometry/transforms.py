"""Rigid transforms with their frames in the names.

A pose ``X2Y`` maps coordinates of frame X into frame Y::

    x_Y = R_X2Y @ x_X + t_X2Y_mm

The :class:`Pose` dataclass holds one such transform; composition follows the
usual rule ``(B2C @ A2B) == A2C``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dockpose.geometry.rotations import (
    R_from_euler_zyx,
    R_from_quat_wxyz,
    euler_zyx_from_R,
    quat_wxyz_from_R,
    rotvec_from_R,
)


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``x_to = R @ x_from + t_mm``.

    Attributes
    ----------
    R : ndarray, shape (3, 3)
        Rotation (from-frame axes expressed in the to-frame).
    t_mm : ndarray, shape (3,)
        Origin of the from-frame in the to-frame, mm.
    """

    R: np.ndarray
    t_mm: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "R", np.asarray(self.R, dtype=float).reshape(3, 3))
        object.__setattr__(self, "t_mm", np.asarray(self.t_mm, dtype=float).reshape(3))

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_euler_deg(cls, t_mm, rxryrz_deg) -> Pose:
        """Pose from a translation (mm) and paper-convention Euler angles in degrees."""
        rx, ry, rz = np.deg2rad(np.asarray(rxryrz_deg, dtype=float))
        return cls(R_from_euler_zyx(rx, ry, rz), t_mm)

    @classmethod
    def from_xyz_euler_deg(cls, row) -> Pose:
        """Pose from ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]`` (the file columns)."""
        row = np.asarray(row, dtype=float)
        return cls.from_euler_deg(row[:3], row[3:6])

    @classmethod
    def from_quat_wxyz(cls, t_mm, quat_wxyz) -> Pose:
        return cls(R_from_quat_wxyz(quat_wxyz), t_mm)

    @classmethod
    def from_matrix4(cls, T) -> Pose:
        T = np.asarray(T, dtype=float)
        return cls(T[:3, :3], T[:3, 3])

    def matrix4(self) -> np.ndarray:
        """Homogeneous 4x4 matrix."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t_mm
        return T

    def euler_zyx_deg(self) -> np.ndarray:
        """``(rx, ry, rz)`` in degrees, ``R = Rz Ry Rx``."""
        return np.rad2deg(euler_zyx_from_R(self.R))

    def xyz_euler_deg(self) -> np.ndarray:
        """``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]``, the file columns."""
        return np.concatenate([self.t_mm, self.euler_zyx_deg()])

    def quat_wxyz(self) -> np.ndarray:
        return quat_wxyz_from_R(self.R)

    def inverse(self) -> Pose:
        """The reverse transform (``Y2X`` of an ``X2Y``)."""
        return Pose(self.R.T, -self.R.T @ self.t_mm)

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: ``B2C @ A2B -> A2C``."""
        return Pose(self.R @ other.R, self.R @ other.t_mm + self.t_mm)

    def apply(self, x_from_mm) -> np.ndarray:
        """Map points of the from-frame, shape (3,) or (N, 3), to the to-frame."""
        x = np.asarray(x_from_mm, dtype=float)
        return x @ self.R.T + self.t_mm


def pose_error(estimate: Pose, truth: Pose) -> tuple[float, float]:
    """Translation error (mm) and rotation angle error (rad) between two poses."""
    dt = float(np.linalg.norm(estimate.t_mm - truth.t_mm))
    # the rotation-vector norm stays accurate near zero, unlike arccos of the trace
    dR = estimate.R @ truth.R.T
    return dt, float(np.linalg.norm(rotvec_from_R(dR)))
