"""Motion models of the measured body (BCS -> GCS) for the wMPS simulator.

Every model is a :class:`Trajectory`: ``pose_at(times_s)`` gives the body pose
``x_gcs = R_body2gcs @ x_bcs + t_mm`` at any times, ``velocity_at(times_s)`` its
linear velocity (mm/s, GCS) and angular velocity (rad/s, GCS), and
``time_range_s`` the interval on which the model is defined.

Models:

- :class:`StaticTrajectory` -- one fixed pose.
- :class:`SeriesTrajectory` -- a :class:`~dockpose.geometry.series.PoseSeries`
  (e.g. a truth file), interpolated exactly as ``PoseSeries.interpolate`` does
  (cubic spline in position, ``RotationSpline`` in rotation), splines built once.
- :class:`CurvilinearTrajectory` -- an AGV driving a smooth planar curve through
  waypoints at constant speed, heading along the tangent (paper 000, 5.1:
  curvilinear path at 0.2 m/s).
- :class:`ApproachTrajectory` -- a straight approach in legs of constant speed
  joined by constant-acceleration ramps, with optional small sway and attitude
  wobble (paper 000, 5.2: 0.2 m/s from 40 m, 0.1 m/s from 25 m, 0.03 m/s from
  10 m, docking at 0.45 m: :data:`PAPER_DOCKING_LEGS`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from dockpose.geometry.rotations import R_from_euler_zyx
from dockpose.geometry.series import PoseSeries
from dockpose.geometry.transforms import Pose

#: Paper 000 section 5.2 approach: (leg length mm, speed mm/s) from 40 m out to
#: docking at 0.45 m: 15 m at 0.2 m/s, 15 m at 0.1 m/s, 9.55 m at 0.03 m/s.
PAPER_DOCKING_LEGS: tuple[tuple[float, float], ...] = (
    (15000.0, 200.0),
    (15000.0, 100.0),
    (9550.0, 30.0),
)


def _times(times_s) -> np.ndarray:
    return np.asarray(times_s, dtype=float).reshape(-1)


def _axis_matrices(axis: int, angles_rad) -> np.ndarray:
    """Rotations by ``angles_rad`` (shape (K,)) about GCS axis 0, 1 or 2; (K, 3, 3)."""
    rv = np.zeros((len(angles_rad), 3))
    rv[:, axis] = angles_rad
    return Rotation.from_rotvec(rv).as_matrix()


def _apply(M, x) -> np.ndarray:
    """``M @ x`` row by row: M (K, 3, 3) or (3, 3), x (K, 3)."""
    if M.ndim == 2:
        return x @ M.T
    return np.einsum("kij,kj->ki", M, x)


class Trajectory:
    """Base class: a body pose (BCS -> GCS) as a function of time.

    Subclasses implement ``_origin(t)`` (BCS origin in the GCS, (K, 3)) and
    ``_factors(t)``: rotations ``[A, B, ...]`` (each (3, 3) or (K, 3, 3)) with
    ``R_body2gcs = A @ B @ ...``, so that :meth:`positions_gcs` applies them to
    points one by one (stacked 3x3 matrix products are slow in NumPy).
    :meth:`velocity_at` defaults to a central difference of :meth:`pose_at`
    (step ``1e-4`` s).
    """

    def _origin(self, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _factors(self, t: np.ndarray) -> list[np.ndarray]:
        raise NotImplementedError

    #: interval (s) on which the model is defined; (-inf, inf) when unbounded
    time_range_s: tuple[float, float] = (-np.inf, np.inf)

    def pose_at(self, times_s) -> tuple[np.ndarray, np.ndarray]:
        """Body poses at ``times_s``.

        Parameters
        ----------
        times_s : array_like, shape (K,)

        Returns
        -------
        R_body2gcs : ndarray, shape (K, 3, 3)
        t_mm : ndarray, shape (K, 3)
            BCS origin in the GCS, mm.
        """
        t = _times(times_s)
        R = np.broadcast_to(np.eye(3), (len(t), 3, 3))
        for F in self._factors(t):
            R = R @ F
        return np.ascontiguousarray(R), self._origin(t)

    def velocity_at(self, times_s, step_s: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular velocity at ``times_s``.

        Parameters
        ----------
        times_s : array_like, shape (K,)
        step_s : float
            Central-difference step for models without an analytic derivative.

        Returns
        -------
        v_mm_s : ndarray, shape (K, 3)
            Velocity of the BCS origin, GCS, mm/s.
        omega_gcs_rad_s : ndarray, shape (K, 3)
            Angular velocity of the body, expressed in the GCS, rad/s.
        """
        t = _times(times_s)
        R_a, t_a = self.pose_at(t - step_s)
        R_b, t_b = self.pose_at(t + step_s)
        v = (t_b - t_a) / (2 * step_s)
        dR = np.einsum("kij,klj->kil", R_b, R_a)  # R_b @ R_a^T, a GCS-side increment
        omega = Rotation.from_matrix(dR).as_rotvec() / (2 * step_s)
        return v, omega

    def positions_gcs(self, times_s, x_bcs_mm) -> np.ndarray:
        """GCS positions of body points at given times.

        Parameters
        ----------
        times_s : array_like, shape (K,)
        x_bcs_mm : array_like, shape (K, 3) or (3,)
            One body point per time (or one point for all times), BCS, mm.

        Returns
        -------
        ndarray, shape (K, 3), mm
        """
        t = _times(times_s)
        x = np.broadcast_to(np.asarray(x_bcs_mm, dtype=float), (len(t), 3))
        for F in reversed(self._factors(t)):
            x = _apply(F, x)
        return x + self._origin(t)

    def pose_series(self, times_s) -> PoseSeries:
        """The model sampled at ``times_s`` (strictly increasing), as a PoseSeries."""
        t = _times(times_s)
        R, tr = self.pose_at(t)
        return PoseSeries(t, tr, R)

    def check_covers(self, t_start_s: float, t_end_s: float) -> None:
        """Raise ``ValueError`` if ``[t_start_s, t_end_s]`` is outside :attr:`time_range_s`."""
        lo, hi = self.time_range_s
        if t_start_s < lo - 1e-9 or t_end_s > hi + 1e-9:
            raise ValueError(
                f"the trajectory covers {lo:.6f}..{hi:.6f} s, "
                f"not the requested {t_start_s:.6f}..{t_end_s:.6f} s"
            )


class StaticTrajectory(Trajectory):
    """A body that does not move.

    Parameters
    ----------
    pose : Pose
        BCS -> GCS.
    """

    def __init__(self, pose: Pose):
        self.pose = pose

    def _origin(self, t):
        return np.tile(self.pose.t_mm, (len(t), 1))

    def _factors(self, t):
        return [self.pose.R]

    def velocity_at(self, times_s, step_s: float = 1e-4):
        n = len(_times(times_s))
        return np.zeros((n, 3)), np.zeros((n, 3))


class SeriesTrajectory(Trajectory):
    """A pose series interpolated smoothly (same rule as ``PoseSeries.interpolate``).

    Position: cubic spline (linear for 2 poses); rotation:
    :class:`scipy.spatial.transform.RotationSpline` (slerp for 2 poses); a single
    pose is constant.  Outside the series the pose is held at the end value
    (``time_range_s`` tells the caller where the data are).

    Parameters
    ----------
    series : PoseSeries
        BCS -> GCS.
    """

    def __init__(self, series: PoseSeries):
        self.series = series
        n = len(series)
        if n == 0:
            raise ValueError("SeriesTrajectory: empty pose series")
        self.time_range_s = (float(series.times_s[0]), float(series.times_s[-1]))
        if n == 1:
            self.time_range_s = (-np.inf, np.inf)
        self._rots = Rotation.from_matrix(series.R)
        if n >= 3:
            self._pos = CubicSpline(series.times_s, series.t_mm, axis=0)
            self._rot = RotationSpline(series.times_s, self._rots)
            self._knot_R = self._rot.rotations.as_matrix()

    def _clip(self, t):
        return np.clip(t, self.series.times_s[0], self.series.times_s[-1])

    def _origin(self, t):
        s = self.series
        if len(s) == 1:
            return np.tile(s.t_mm[0], (len(t), 1))
        tc = self._clip(t)
        if len(s) == 2:
            w = ((tc - s.times_s[0]) / (s.times_s[1] - s.times_s[0]))[:, None]
            return (1 - w) * s.t_mm[0] + w * s.t_mm[1]
        return self._pos(tc)

    def _factors(self, t):
        s = self.series
        if len(s) == 1:
            return [s.R[0]]
        tc = self._clip(t)
        if len(s) == 2:
            w = ((tc - s.times_s[0]) / (s.times_s[1] - s.times_s[0]))[:, None]
            rel = (self._rots[0].inv() * self._rots[1]).as_rotvec()
            return [s.R[0], Rotation.from_rotvec(w * rel).as_matrix().reshape(-1, 3, 3)]
        # RotationSpline(tc) is rotations[i] * from_rotvec(interpolator(tc)); kept as
        # two factors, because scipy's Rotation product is slow on large stacks
        knots = self._rot.times
        i = np.clip(np.searchsorted(knots, tc, side="right") - 1, 0, len(knots) - 2)
        R_rel = Rotation.from_rotvec(self._rot.interpolator(tc)).as_matrix()
        return [self._knot_R[i], R_rel.reshape(-1, 3, 3)]


class CurvilinearTrajectory(Trajectory):
    """An AGV driving a smooth planar curve at constant speed.

    The curve is a cubic spline through ``waypoints_xy_mm`` (periodic when
    ``closed``) in the GCS plane ``z = z_mm``, re-parametrised by arc length so
    that the BCS origin moves at ``speed_mm_s``.  The body's x axis points along
    the direction of travel (``R = Rz(heading + yaw_offset) @ Ry(tilt_y) @
    Rx(tilt_x)``).  An open curve ends at its last waypoint and the body stays
    there; a closed one is driven round repeatedly.

    Parameters
    ----------
    waypoints_xy_mm : array_like, shape (W, 2)
        At least 3 points (4 for a closed curve; do not repeat the first point).
    speed_mm_s : float
    z_mm : float
        Height of the BCS origin, mm.
    closed : bool
    t0_s : float
        Time at which the body is at the first waypoint.
    yaw_offset_rad, tilt_x_rad, tilt_y_rad : float
        Constant attitude offsets.
    """

    def __init__(
        self,
        waypoints_xy_mm,
        speed_mm_s: float = 200.0,
        z_mm: float = 0.0,
        closed: bool = True,
        t0_s: float = 0.0,
        yaw_offset_rad: float = 0.0,
        tilt_x_rad: float = 0.0,
        tilt_y_rad: float = 0.0,
    ):
        pts = np.asarray(waypoints_xy_mm, dtype=float).reshape(-1, 2)
        if len(pts) < (4 if closed else 3):
            raise ValueError("CurvilinearTrajectory: too few waypoints")
        if speed_mm_s <= 0:
            raise ValueError("CurvilinearTrajectory: speed must be positive")
        if closed:
            pts = np.vstack([pts, pts[:1]])
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        self._curve = CubicSpline(u, pts, axis=0, bc_type="periodic" if closed else "not-a-knot")
        # arc length s(u) on a fine grid, inverted to u(s) by a monotone spline
        uu = np.linspace(0.0, u[-1], 200 * len(pts) + 1)
        speed_u = np.linalg.norm(self._curve(uu, 1), axis=1)
        ss = np.concatenate([[0.0], np.cumsum(0.5 * (speed_u[1:] + speed_u[:-1]) * np.diff(uu))])
        self._u_of_s = CubicSpline(ss, uu)
        self.length_mm = float(ss[-1])
        self.speed_mm_s = float(speed_mm_s)
        self.z_mm = float(z_mm)
        self.closed = closed
        self.t0_s = float(t0_s)
        self._R_offset = R_from_euler_zyx(tilt_x_rad, tilt_y_rad, yaw_offset_rad)
        self._yaw_offset = yaw_offset_rad
        self.time_range_s = (self.t0_s, np.inf)

    def _arc(self, t):
        s = self.speed_mm_s * (t - self.t0_s)
        if self.closed:
            return np.mod(s, self.length_mm)
        return np.clip(s, 0.0, self.length_mm)

    def _origin(self, t):
        xy = self._curve(self._u_of_s(self._arc(t)))
        return np.column_stack([xy, np.full(len(t), self.z_mm)])

    def _factors(self, t):
        d = self._curve(self._u_of_s(self._arc(t)), 1)
        heading = np.arctan2(d[:, 1], d[:, 0])
        # R = Rz(heading) @ [Rz(yaw_offset) Ry(tilt_y) Rx(tilt_x)]
        return [_axis_matrices(2, heading), self._R_offset]


class ApproachTrajectory(Trajectory):
    """A straight approach in legs of constant speed (paper 000, 5.2).

    The BCS origin starts at ``start_mm`` at ``t0_s`` and moves along
    ``direction`` (GCS, normalised).  Leg ``i`` has length ``legs[i][0]`` mm and
    cruise speed ``legs[i][1]`` mm/s; the body enters the first leg already at
    its speed, and each speed change is a constant-acceleration ramp
    (``accel_mm_s2``) at the start of the next leg.  With ``stop_at_end`` the
    last leg ends with a ramp to rest; the body then stays at the end.

    Attitude: ``R = Rz(heading) @ R_from_euler_zyx(wobble(t)) @ R_mount``, where
    ``heading`` makes the (mounted) body x axis point along the horizontal part of
    ``direction`` (plus ``yaw_offset_rad``), ``R_mount`` is a constant rotation of
    the BCS (e.g. ``R_from_euler_zyx(pi/2, 0, 0)`` for a body frame whose y
    axis is vertical, like paper 000's Table 3 tracker frame) and the wobble is
    ``wobble_amp_rad[j] * sin(2 pi t / wobble_period_s[j])`` about x, y, z.
    A lateral sway ``sway_mm * sin(2 pi t / sway_period_s)`` is added along the
    horizontal normal of ``direction``.

    Parameters
    ----------
    start_mm : array_like, shape (3,)
    direction : array_like, shape (3,)
    legs : sequence of (length_mm, speed_mm_s)
    accel_mm_s2 : float
    stop_at_end : bool
    t0_s : float
    yaw_offset_rad : float
    R_mount : array_like, shape (3, 3), optional
    wobble_amp_rad : array_like, shape (3,)
    wobble_period_s : array_like, shape (3,)
    sway_mm, sway_period_s : float
    """

    def __init__(
        self,
        start_mm,
        direction,
        legs: Sequence[tuple[float, float]] = PAPER_DOCKING_LEGS,
        accel_mm_s2: float = 50.0,
        stop_at_end: bool = True,
        t0_s: float = 0.0,
        yaw_offset_rad: float = 0.0,
        R_mount=None,
        wobble_amp_rad=(0.0, 0.0, 0.0),
        wobble_period_s=(37.0, 53.0, 71.0),
        sway_mm: float = 0.0,
        sway_period_s: float = 60.0,
    ):
        self.start_mm = np.asarray(start_mm, dtype=float).reshape(3)
        d = np.asarray(direction, dtype=float).reshape(3)
        self.direction = d / np.linalg.norm(d)
        if accel_mm_s2 <= 0:
            raise ValueError("ApproachTrajectory: accel_mm_s2 must be positive")
        legs = [(float(L), float(v)) for L, v in legs]
        if not legs or any(L <= 0 or v <= 0 for L, v in legs):
            raise ValueError("ApproachTrajectory: legs need positive lengths and speeds")
        # phases: (t_begin, s_begin, v_begin, accel)
        phases = []
        t, s, v = float(t0_s), 0.0, legs[0][1]
        for i, (L, v_leg) in enumerate(legs):
            s_leg_end = s + L
            if i > 0 and v_leg != v:
                a = np.sign(v_leg - v) * accel_mm_s2
                dt = (v_leg - v) / a
                phases.append((t, s, v, a))
                s += v * dt + 0.5 * a * dt * dt
                t += dt
                v = v_leg
            v_end = 0.0 if (stop_at_end and i == len(legs) - 1) else v
            stop_dist = (v * v - v_end * v_end) / (2 * accel_mm_s2)
            cruise = s_leg_end - stop_dist - s
            if cruise < -1e-9:
                raise ValueError(f"ApproachTrajectory: leg {i + 1} is too short for its ramps")
            phases.append((t, s, v, 0.0))
            t += max(cruise, 0.0) / v
            s += max(cruise, 0.0)
            if v_end != v:
                dt = (v - v_end) / accel_mm_s2
                phases.append((t, s, v, -accel_mm_s2))
                s = s_leg_end
                t += dt
                v = v_end
        phases.append((t, s, v, 0.0))  # rest (or cruise on) after the last leg
        self._phases = np.array(phases)
        self.t0_s = float(t0_s)
        self.t_end_s = float(t)
        self.length_mm = float(s)
        self.time_range_s = (self.t0_s, np.inf)
        horiz = self.direction[:2]
        self._heading = float(np.arctan2(horiz[1], horiz[0])) + yaw_offset_rad
        self._R_mount = np.eye(3) if R_mount is None else np.asarray(R_mount, float).reshape(3, 3)
        self._R_heading = R_from_euler_zyx(0.0, 0.0, self._heading) @ self._R_mount
        nh = np.array([-horiz[1], horiz[0], 0.0])
        self._sway_dir = nh / (np.linalg.norm(nh) or 1.0)
        self.wobble_amp_rad = np.asarray(wobble_amp_rad, dtype=float).reshape(3)
        self.wobble_period_s = np.asarray(wobble_period_s, dtype=float).reshape(3)
        self.sway_mm = float(sway_mm)
        self.sway_period_s = float(sway_period_s)

    def distance_at(self, times_s) -> tuple[np.ndarray, np.ndarray]:
        """Distance travelled (mm) and speed (mm/s) along the approach, shape (K,) each."""
        t = np.maximum(_times(times_s), self.t0_s)
        ph = self._phases
        i = np.clip(np.searchsorted(ph[:, 0], t, side="right") - 1, 0, len(ph) - 1)
        dt = t - ph[i, 0]
        s = ph[i, 1] + ph[i, 2] * dt + 0.5 * ph[i, 3] * dt * dt
        v = ph[i, 2] + ph[i, 3] * dt
        return s, v

    def _origin(self, t):
        s, _ = self.distance_at(t)
        pos = self.start_mm + s[:, None] * self.direction
        if self.sway_mm:
            sway = self.sway_mm * np.sin(2 * np.pi * t / self.sway_period_s)
            pos = pos + sway[:, None] * self._sway_dir
        return pos

    def _factors(self, t):
        if not np.any(self.wobble_amp_rad):
            return [self._R_heading]
        w = self.wobble_amp_rad[None, :] * np.sin(
            2 * np.pi * t[:, None] / self.wobble_period_s[None, :]
        )
        # Rz(heading + wz) @ Ry(wy) @ Rx(wx) @ R_mount, per-axis matrices from scipy
        return [
            _axis_matrices(2, self._heading + w[:, 2]),
            _axis_matrices(1, w[:, 1]),
            _axis_matrices(0, w[:, 0]),
            self._R_mount,
        ]


class CircularTrajectory(Trajectory):
    """A body driving round a horizontal circle at constant speed (high-dynamics cases).

    The BCS origin moves counterclockwise (seen from +Z) on the circle of
    ``radius_mm`` about ``centre_xy_mm`` in the plane ``z = z_mm`` at
    ``speed_mm_s``; the body's x axis points along the direction of travel, so
    the yaw rate is ``speed / radius`` (3 m/s on 2.5 m: 1.2 rad/s = 69 deg/s).
    ``R = Rz(heading) @ Rz(yaw_offset) Ry(tilt_y) Rx(tilt_x)``.

    Parameters
    ----------
    centre_xy_mm : array_like, shape (2,)
    radius_mm : float
    speed_mm_s : float
    z_mm : float
    t0_s : float
        Time at which the body is at polar angle ``phase0_rad`` about the centre.
    phase0_rad : float
    yaw_offset_rad, tilt_x_rad, tilt_y_rad : float
    """

    def __init__(
        self,
        centre_xy_mm=(4000.0, 4000.0),
        radius_mm: float = 2500.0,
        speed_mm_s: float = 1000.0,
        z_mm: float = 0.0,
        t0_s: float = 0.0,
        phase0_rad: float = 0.0,
        yaw_offset_rad: float = 0.0,
        tilt_x_rad: float = 0.0,
        tilt_y_rad: float = 0.0,
    ):
        if radius_mm <= 0 or speed_mm_s < 0:
            raise ValueError("CircularTrajectory: radius must be > 0 and speed >= 0")
        self.centre_xy_mm = np.asarray(centre_xy_mm, dtype=float).reshape(2)
        self.radius_mm = float(radius_mm)
        self.speed_mm_s = float(speed_mm_s)
        self.z_mm = float(z_mm)
        self.t0_s = float(t0_s)
        self.phase0_rad = float(phase0_rad)
        self._R_offset = R_from_euler_zyx(tilt_x_rad, tilt_y_rad, yaw_offset_rad)

    @property
    def yaw_rate_rad_s(self) -> float:
        """Heading rate ``speed / radius``, rad/s."""
        return self.speed_mm_s / self.radius_mm

    def _phase(self, t):
        return self.phase0_rad + self.yaw_rate_rad_s * (t - self.t0_s)

    def _origin(self, t):
        ph = self._phase(t)
        c = self.centre_xy_mm
        r = self.radius_mm
        return np.column_stack(
            [c[0] + r * np.cos(ph), c[1] + r * np.sin(ph), np.full(len(t), self.z_mm)]
        )

    def _factors(self, t):
        return [_axis_matrices(2, self._phase(t) + 0.5 * np.pi), self._R_offset]


class ManoeuvreTrajectory(Trajectory):
    """A planar manoeuvre: cruise with a sinusoidal speed change and a smooth turn.

    Speed ``v(t) = v0 + A sin(2 pi (t - t0) / P)`` with ``A = accel_mm_s2 P / (2 pi)``
    (so the longitudinal acceleration swings between -+``accel_mm_s2``);
    heading ``psi(t) = psi0 + turn_rad * s((t - t_turn) / T_turn)`` with the
    smooth step ``s(u) = u - sin(2 pi u) / (2 pi)`` on [0, 1] (yaw rate rises
    from 0 to ``2 turn / T_turn`` and back).  The body's x axis points along
    the heading; the BCS origin is the integral of ``v (cos psi, sin psi)``
    (0.5 ms grid, trapezoidal rule, then a cubic spline: the model *is* this
    spline, exact for the simulator and the truth alike).

    Parameters
    ----------
    start_xy_mm : array_like, shape (2,)
    heading0_rad : float
    speed_mm_s, accel_mm_s2, accel_period_s : float
    turn_rad, turn_start_s, turn_duration_s : float
        Turn angle (counterclockwise positive), its start (relative to ``t0_s``)
        and duration, s.
    duration_s : float
        Length of the model, s (``time_range_s = (t0, t0 + duration)``).
    z_mm, t0_s : float
    tilt_x_rad, tilt_y_rad : float
    """

    def __init__(
        self,
        start_xy_mm=(1000.0, 1500.0),
        heading0_rad: float = 0.0,
        speed_mm_s: float = 3000.0,
        accel_mm_s2: float = 2000.0,
        accel_period_s: float = 1.2,
        turn_rad: float = 0.5 * np.pi,
        turn_start_s: float = 0.3,
        turn_duration_s: float = 2.0,
        duration_s: float = 2.6,
        z_mm: float = 0.0,
        t0_s: float = 0.0,
        tilt_x_rad: float = 0.0,
        tilt_y_rad: float = 0.0,
    ):
        if duration_s <= 0 or turn_duration_s <= 0 or accel_period_s <= 0:
            raise ValueError("ManoeuvreTrajectory: durations and period must be positive")
        self.t0_s = float(t0_s)
        self.time_range_s = (self.t0_s, self.t0_s + float(duration_s))
        self.speed_mm_s = float(speed_mm_s)
        self.speed_amp_mm_s = float(accel_mm_s2) * accel_period_s / (2 * np.pi)
        if self.speed_amp_mm_s >= self.speed_mm_s:
            raise ValueError("ManoeuvreTrajectory: the speed swing would stop the body")
        self.accel_period_s = float(accel_period_s)
        self.heading0_rad = float(heading0_rad)
        self.turn_rad = float(turn_rad)
        self.turn_start_s = float(turn_start_s)
        self.turn_duration_s = float(turn_duration_s)
        self.z_mm = float(z_mm)
        self._R_offset = R_from_euler_zyx(tilt_x_rad, tilt_y_rad, 0.0)
        n = int(np.ceil(duration_s / 5e-4)) + 1
        tt = np.linspace(0.0, float(duration_s), n)
        v = self.speed_at(tt + self.t0_s)
        psi = self.heading_at(tt + self.t0_s)
        vx, vy = v * np.cos(psi), v * np.sin(psi)
        dt = np.diff(tt)
        x = np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * dt)])
        y = np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * dt)])
        xy = np.column_stack([x, y]) + np.asarray(start_xy_mm, dtype=float).reshape(2)
        self._xy = CubicSpline(tt, xy, axis=0)

    def speed_at(self, times_s) -> np.ndarray:
        """Speed along the path, mm/s, shape (K,)."""
        t = _times(times_s) - self.t0_s
        return self.speed_mm_s + self.speed_amp_mm_s * np.sin(2 * np.pi * t / self.accel_period_s)

    def heading_at(self, times_s) -> np.ndarray:
        """Heading of the body x axis about GCS +Z, rad, shape (K,)."""
        t = _times(times_s) - self.t0_s
        u = np.clip((t - self.turn_start_s) / self.turn_duration_s, 0.0, 1.0)
        return self.heading0_rad + self.turn_rad * (u - np.sin(2 * np.pi * u) / (2 * np.pi))

    def _origin(self, t):
        lo, hi = self.time_range_s
        xy = self._xy(np.clip(t, lo, hi) - self.t0_s)
        return np.column_stack([xy, np.full(len(t), self.z_mm)])

    def _factors(self, t):
        lo, hi = self.time_range_s
        return [_axis_matrices(2, self.heading_at(np.clip(t, lo, hi))), self._R_offset]
