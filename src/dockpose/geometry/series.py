"""Time series of poses (a trajectory) and their smooth interpolation.

A :class:`PoseSeries` holds ``N`` time-stamped poses of one frame in another
(e.g. BCS -> GCS).  :meth:`PoseSeries.interpolate` evaluates it at other times:
position by a cubic spline, rotation by :class:`scipy.spatial.transform.RotationSpline`
(C2-continuous angular rate), both exact at the knots.  The truth files of both
specs and the simulator's path input are pose series.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from dockpose.geometry.rotations import R_from_euler_zyx, euler_zyx_from_R
from dockpose.geometry.transforms import Pose


@dataclass(frozen=True)
class PoseSeries:
    """Time-stamped poses ``x_to = R[i] @ x_from + t_mm[i]``.

    Attributes
    ----------
    times_s : ndarray, shape (N,), strictly increasing
    t_mm : ndarray, shape (N, 3)
    R : ndarray, shape (N, 3, 3)
    """

    times_s: np.ndarray
    t_mm: np.ndarray
    R: np.ndarray

    def __post_init__(self):
        times = np.asarray(self.times_s, dtype=float).reshape(-1)
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "t_mm", np.asarray(self.t_mm, dtype=float).reshape(-1, 3))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=float).reshape(-1, 3, 3))
        if not (len(times) == len(self.t_mm) == len(self.R)):
            raise ValueError("PoseSeries: times_s, t_mm and R differ in length")
        if len(times) > 1 and np.any(np.diff(times) <= 0):
            raise ValueError("PoseSeries: times_s must be strictly increasing")

    @classmethod
    def from_xyz_euler_deg(cls, times_s, xyz_euler_deg) -> PoseSeries:
        """From rows ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]`` (shape (N, 6))."""
        rows = np.asarray(xyz_euler_deg, dtype=float).reshape(-1, 6)
        rx, ry, rz = np.deg2rad(rows[:, 3:6]).T
        return cls(times_s, rows[:, :3], R_from_euler_zyx(rx, ry, rz).reshape(-1, 3, 3))

    @classmethod
    def static(cls, pose: Pose, times_s=(0.0,)) -> PoseSeries:
        times = np.asarray(times_s, dtype=float).reshape(-1)
        n = len(times)
        return cls(times, np.tile(pose.t_mm, (n, 1)), np.tile(pose.R, (n, 1, 1)))

    def __len__(self) -> int:
        return len(self.times_s)

    def xyz_euler_deg(self) -> np.ndarray:
        """Rows ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]``, shape (N, 6)."""
        return np.concatenate([self.t_mm, np.rad2deg(euler_zyx_from_R(self.R)).reshape(-1, 3)], 1)

    def pose(self, i: int) -> Pose:
        return Pose(self.R[i], self.t_mm[i])

    def interpolate(self, times_s, extrapolate: bool = False) -> PoseSeries:
        """The series evaluated at ``times_s`` (shape (K,)).

        Parameters
        ----------
        times_s : array_like, shape (K,)
        extrapolate : bool
            If False (default), times outside ``[times_s[0], times_s[-1]]`` raise
            ``ValueError``; a single-pose series is constant in time.

        Returns
        -------
        PoseSeries with ``K`` poses.
        """
        t = np.asarray(times_s, dtype=float).reshape(-1)
        if len(self) == 1:
            return PoseSeries(
                t, np.tile(self.t_mm[0], (len(t), 1)), np.tile(self.R[0], (len(t), 1, 1))
            )
        lo, hi = self.times_s[0], self.times_s[-1]
        if not extrapolate and len(t) and (t.min() < lo - 1e-12 or t.max() > hi + 1e-12):
            raise ValueError(
                f"times {t.min():.6f}..{t.max():.6f} s outside the series {lo:.6f}..{hi:.6f} s"
            )
        tc = np.clip(t, lo, hi)
        if len(self) == 2:
            w = ((tc - lo) / (hi - lo))[:, None]
            pos = (1 - w) * self.t_mm[0] + w * self.t_mm[1]
            rots = Rotation.from_matrix(self.R)
            rel = (rots[0].inv() * rots[1]).as_rotvec()
            R = (rots[0] * Rotation.from_rotvec(w * rel)).as_matrix()
            return PoseSeries(t, pos, R)
        pos = CubicSpline(self.times_s, self.t_mm, axis=0)(tc)
        R = RotationSpline(self.times_s, Rotation.from_matrix(self.R))(tc).as_matrix()
        return PoseSeries(t, pos, R.reshape(-1, 3, 3))
