"""The rotating-head transmitter of a wMPS network (paper 000, eq. 2.1-2.4).

A transmitter has two calibrated laser planes fixed in its rotating head.  At
head angle 0 plane i is ``a x + b y + c z + d = 0`` in the transmitter's LCS,
with ``(a, b, c)`` of unit length; the head turns counter-clockwise about +Z of
the LCS, so at head angle ``theta`` the plane is the one of
:func:`dockpose.geometry.plane_rotated_about_z`.  The LCS is placed in the GCS by
``x_g = R_lcs2gcs @ x_l + p_lcs_in_gcs_mm`` (wmps-data spec).

Each laser plane is a *fan*: only the half of the plane on the side of the fan
direction ``e_i = normalize(z x n_i)`` (at head angle 0, in the LCS) carries
light.  With the paper's LCS definition (the X axis lies in plane 1) this puts
plane 1's fan towards +X at head angle 0.  The simulator uses the fan to decide
which of the two head angles at which an infinite plane passes a point is the
real hit; solvers never need it.

Coverage (which points a transmitter reaches) is a :class:`CoverageModel`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from dockpose.choices import member_of
from dockpose.geometry.planes import plane_in_b_from_plane_in_a, plane_rotated_about_z

TWO_PI = 2.0 * np.pi


class MountKind(StrEnum):
    """How a transmitter is mounted, which sets its coverage model."""

    ROOF = "roof"  #: hung from the roof, looking down a cone about its axis
    FLOOR = "floor"  #: on a tripod, axis near vertical, 360 deg about it


def mount_kind(value) -> MountKind:
    """``value`` (a :class:`MountKind` or its string) as a member; ValueError naming the choices."""
    return member_of(MountKind, value, "mount kind")


@dataclass(frozen=True)
class CoverageModel:
    """Where a transmitter's light reaches, in its LCS.

    ``kind = "floor"``: 360 deg about the axis, elevation (angle above the LCS
    XY plane) within ``[elev_min_rad, elev_max_rad]`` (paper: -22.5 to +22.5 deg).

    ``kind = "roof"``: a cone about the rotation axis, on the side the head
    looks along (``axis_sign`` * +Z of the LCS; the paper's roof transmitter is
    mounted so that this points down): off-axis angle within
    ``[blind_half_angle_rad, cone_half_angle_rad]`` (paper: 53 deg cone with a
    15 deg blind cone at its centre), range ``[range_min_mm, range_max_mm]``
    (paper: 5-25 m).

    Every limit is configurable; ``range_*`` also applies to floor transmitters.
    """

    kind: MountKind = MountKind.ROOF
    elev_min_rad: float = np.deg2rad(-22.5)
    elev_max_rad: float = np.deg2rad(22.5)
    cone_half_angle_rad: float = np.deg2rad(53.0)
    blind_half_angle_rad: float = np.deg2rad(15.0)
    axis_sign: float = 1.0
    range_min_mm: float = 0.0
    range_max_mm: float = np.inf

    def __post_init__(self):
        object.__setattr__(self, "kind", mount_kind(self.kind))

    @classmethod
    def default_for(cls, kind: MountKind | str | None) -> CoverageModel:
        """The paper's model for a roof or floor mount (None -> floor, unlimited range)."""
        if kind is not None and mount_kind(kind) is MountKind.ROOF:
            return cls(kind=MountKind.ROOF, range_min_mm=5000.0, range_max_mm=25000.0)
        return cls(kind=MountKind.FLOOR)

    def reaches_lcs(self, x_lcs_mm) -> np.ndarray:
        """Whether points (shape (..., 3), LCS, mm) lie in the covered volume.

        Returns
        -------
        ndarray of bool, shape (...)
        """
        x = np.asarray(x_lcs_mm, dtype=float)
        r = np.linalg.norm(x, axis=-1)
        ok = (r >= self.range_min_mm) & (r <= self.range_max_mm) & (r > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            if self.kind is MountKind.ROOF:
                cos_off = self.axis_sign * x[..., 2] / r
                off = np.arccos(np.clip(cos_off, -1.0, 1.0))
                ok &= (off >= self.blind_half_angle_rad) & (off <= self.cone_half_angle_rad)
            else:
                elev = np.arcsin(np.clip(x[..., 2] / r, -1.0, 1.0))
                ok &= (elev >= self.elev_min_rad) & (elev <= self.elev_max_rad)
        return ok


@dataclass(frozen=True)
class Transmitter:
    """One calibrated transmitter.

    Attributes
    ----------
    id : str
    speed_rev_s : float
        Nominal head speed, revolutions per second (paper: 25-50).
    planes_lcs : ndarray, shape (2, 4)
        Plane 1 and plane 2 at head angle 0 in the LCS, unit normals.
    R_lcs2gcs : ndarray, shape (3, 3)
    p_lcs_in_gcs_mm : ndarray, shape (3,)
        LCS origin in the GCS, mm.
    kind : MountKind or None
        Roof or floor mount (its string is accepted), for coverage simulation only.
    coverage : CoverageModel
    angle_sigma_rad : float or None
        1-sigma head-angle noise of one plane hit, rad (the network file's
        optional ``angle_sigma_arcsec``); None: the device class default
        (:data:`dockpose.wmps.noise.DEFAULT_ANGLE_SIGMA_RAD`).
    sync_jitter_s : float or None
        1-sigma time jitter of one recorded sync event, s (the network file's
        optional ``sync_jitter_ns``); None: the default
        (:data:`dockpose.wmps.noise.DEFAULT_SYNC_JITTER_S`).
    """

    id: str
    speed_rev_s: float
    planes_lcs: np.ndarray
    R_lcs2gcs: np.ndarray
    p_lcs_in_gcs_mm: np.ndarray
    kind: MountKind | None = None
    coverage: CoverageModel = field(default=None)  # type: ignore[assignment]
    angle_sigma_rad: float | None = None
    sync_jitter_s: float | None = None

    def __post_init__(self):
        planes = np.asarray(self.planes_lcs, dtype=float).reshape(2, 4).copy()
        norms = np.linalg.norm(planes[:, :3], axis=1)
        planes /= norms[:, None]
        object.__setattr__(self, "planes_lcs", planes)
        object.__setattr__(self, "R_lcs2gcs", np.asarray(self.R_lcs2gcs, float).reshape(3, 3))
        object.__setattr__(
            self, "p_lcs_in_gcs_mm", np.asarray(self.p_lcs_in_gcs_mm, float).reshape(3)
        )
        if self.kind is not None:
            object.__setattr__(self, "kind", mount_kind(self.kind))
        if self.coverage is None:
            object.__setattr__(self, "coverage", CoverageModel.default_for(self.kind))

    @property
    def omega_rad_s(self) -> float:
        """Nominal angular speed, rad/s."""
        return TWO_PI * self.speed_rev_s

    @property
    def period_s(self) -> float:
        """Nominal revolution period, s."""
        return 1.0 / self.speed_rev_s

    def lcs_from_gcs(self, x_gcs_mm) -> np.ndarray:
        """Map GCS points (..., 3) into this transmitter's LCS."""
        x = np.asarray(x_gcs_mm, dtype=float)
        return (x - self.p_lcs_in_gcs_mm) @ self.R_lcs2gcs

    def gcs_from_lcs(self, x_lcs_mm) -> np.ndarray:
        """Map LCS points (..., 3) into the GCS."""
        return np.asarray(x_lcs_mm, dtype=float) @ self.R_lcs2gcs.T + self.p_lcs_in_gcs_mm

    def plane_lcs_at(self, plane_index: int, theta_rad) -> np.ndarray:
        """Plane ``plane_index`` (0 or 1) at head angle ``theta``, LCS; shape (..., 4)."""
        return plane_rotated_about_z(self.planes_lcs[plane_index], theta_rad)

    def plane_gcs_at(self, plane_index: int, theta_rad) -> np.ndarray:
        """Plane ``plane_index`` (0 or 1) at head angle ``theta``, GCS; shape (..., 4).

        The normal stays unit length, so ``plane . [x_g, 1]`` is a distance in mm.
        """
        return plane_in_b_from_plane_in_a(
            self.plane_lcs_at(plane_index, theta_rad), self.R_lcs2gcs, self.p_lcs_in_gcs_mm
        )

    def fan_direction_lcs(self, plane_index: int) -> np.ndarray:
        """Unit horizontal direction of plane ``plane_index``'s fan at head angle 0 (LCS)."""
        n = self.planes_lcs[plane_index, :3]
        e = np.array([-n[1], n[0], 0.0])  # z x n
        norm = np.linalg.norm(e)
        if norm < 1e-12:
            raise ValueError(f"transmitter {self.id}: plane {plane_index + 1} is horizontal")
        return e / norm

    def head_angle_of_point_lcs(self, plane_index: int, x_lcs_mm) -> np.ndarray:
        """Head angle in [0, 2 pi) at which the *fan* of a plane passes a fixed point.

        Solves ``A cos(theta) + B sin(theta) + C = 0`` for the plane of
        eq. 2.2 through the point and keeps the root whose point lies on the lit
        half of the plane.  NaN where the plane never reaches the point.

        Parameters
        ----------
        plane_index : int
            0 for plane 1, 1 for plane 2.
        x_lcs_mm : array_like, shape (..., 3)

        Returns
        -------
        theta_rad : ndarray, shape (...)
        """
        a, b, c, d = self.planes_lcs[plane_index]
        x = np.asarray(x_lcs_mm, dtype=float)
        X, Y, Z = x[..., 0], x[..., 1], x[..., 2]
        A = a * X + b * Y
        B = a * Y - b * X
        C = c * Z + d
        rho = np.hypot(A, B)
        with np.errstate(invalid="ignore", divide="ignore"):
            phi = np.arctan2(B, A)
            delta = np.arccos(-C / rho)  # NaN if |C| > rho
        e = self.fan_direction_lcs(plane_index)
        best = np.full(np.shape(A), np.nan)
        for sign in (1.0, -1.0):
            th = np.mod(phi + sign * delta, TWO_PI)
            # the point in head coordinates: rotate back by -theta
            ch, sh = np.cos(th), np.sin(th)
            xh = ch * X + sh * Y
            yh = -sh * X + ch * Y
            lit = (xh * e[0] + yh * e[1]) > 0
            best = np.where(np.isnan(best) & lit, th, best)
        return best
