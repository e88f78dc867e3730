"""Accuracy of measured poses against a reference trajectory (paper 000, Table 2).

Pure functions, no file formats.  The truth (a :class:`PoseSeries`, e.g. the
laser tracker's or a simulator's) is interpolated to the measured time nodes
(only inside its time span; poses outside are counted as not evaluated).  The
error of each evaluated pose is ``estimate - truth``, per axis:

- position x, y, z in mm;
- orientation as the difference of the paper's Euler angles rx, ry, rz
  (``R = Rz(rz) @ Ry(ry) @ Rx(rx)``) in degrees, wrapped to [-180, 180).

The summary gives, per axis, the signed max, min and mean (Table 2), the RMSE
(eq. 5.1) and the standard deviation (population, ``ddof = 0``, so that
``rmse**2 = mean**2 + std**2``), and the total position RMSE
``sqrt(mse_x + mse_y + mse_z)`` (the RMS of the 3-D position error; the paper's
0.65 mm against per-axis 0.31/0.42/0.38 mm fits this).

A reference that measures one point only (a motion-capture marker, a laser
tracker on one reflector) is compared by :func:`point_errors`: the measured
pose carries the point from the body frame, ``p = R_body2gcs @ lever + t``,
with the lever arm from the BCS origin to the reference point either given or
estimated by least squares together with a fixed offset between the
reference's frame origin and the GCS (:class:`LeverArm`).  Orientation is then
not evaluated (NaN statistics).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from dockpose.geometry.rotations import R_from_euler_zyx, euler_zyx_from_R, rotvec_from_R
from dockpose.geometry.series import PoseSeries

AXES = ("rx", "ry", "rz", "x", "y", "z")
AXIS_LABELS = {
    "rx": "Orientation in X (deg)",
    "ry": "Orientation in Y (deg)",
    "rz": "Orientation in Z (deg)",
    "x": "Position in X (mm)",
    "y": "Position in Y (mm)",
    "z": "Position in Z (mm)",
}
TIME_TOL_S = 1e-9


@dataclass(frozen=True)
class PoseErrors:
    """Per-pose errors ``estimate - truth`` at the evaluated time nodes.

    Attributes
    ----------
    times_s : ndarray, shape (K,)
    index : ndarray of int, shape (K,)
        Row of each evaluated pose in the input arrays.
    d_xyz_mm : ndarray, shape (K, 3)
        Position error, mm.
    d_rxryrz_deg : ndarray, shape (K, 3)
        Euler-angle error, deg, wrapped to [-180, 180).
    n_poses : int
        Rows given.
    n_unsolved : int
        Rows not ok (no measured pose).
    n_outside : int
        Ok rows outside the truth's time span (not evaluated).
    d_angle_deg : ndarray, shape (K,)
        Angle of the rotation error ``R_est @ R_truth.T`` (geodesic, frame
        independent, >= 0), deg.
    """

    times_s: np.ndarray
    index: np.ndarray
    d_xyz_mm: np.ndarray
    d_rxryrz_deg: np.ndarray
    n_poses: int
    n_unsolved: int
    n_outside: int
    d_angle_deg: np.ndarray

    @property
    def n_evaluated(self) -> int:
        return len(self.times_s)


@dataclass(frozen=True)
class AxisStats:
    """Error statistics of one axis (unit: deg for rx/ry/rz, mm for x/y/z)."""

    axis: str
    unit: str
    max: float
    min: float
    mean: float
    rmse: float
    std: float


@dataclass(frozen=True)
class EvaluationSummary:
    """Table 2 of paper 000 plus RMSEs.

    Attributes
    ----------
    axes : tuple of AxisStats
        In the order rx, ry, rz, x, y, z (NaN statistics when nothing evaluated).
    position_rmse_mm : float
        ``sqrt(mse_x + mse_y + mse_z)``.
    orientation_rmse_deg : float
        ``sqrt(mse_rx + mse_ry + mse_rz)`` (same rule for the angles).
    n_poses, n_evaluated, n_unsolved, n_outside : int
    angle_rmse_deg, angle_max_deg : float
        RMS and max of the geodesic rotation error angle (not in the paper; it
        does not depend on the Euler convention or degenerate near ry = +-90 deg).
    """

    axes: tuple[AxisStats, ...]
    position_rmse_mm: float
    orientation_rmse_deg: float
    n_poses: int
    n_evaluated: int
    n_unsolved: int
    n_outside: int
    angle_rmse_deg: float = float("nan")
    angle_max_deg: float = float("nan")

    def axis(self, name: str) -> AxisStats:
        """The statistics of axis ``name`` (one of rx, ry, rz, x, y, z)."""
        for a in self.axes:
            if a.axis == name:
                return a
        raise KeyError(name)

    def to_dict(self) -> dict:
        """Plain dict (JSON-ready; NaN stays NaN)."""
        d = asdict(self)
        d["axes"] = {a.axis: {k: v for k, v in asdict(a).items() if k != "axis"} for a in self.axes}
        return d


def wrap_deg(angle_deg) -> np.ndarray:
    """Wrap angles (deg) to [-180, 180)."""
    a = np.asarray(angle_deg, dtype=float)
    return np.mod(a + 180.0, 360.0) - 180.0


def truth_at(times_s, ok, truth: PoseSeries) -> tuple[np.ndarray, PoseSeries | None, np.ndarray]:
    """The truth at the times of the measured poses that it spans: the pairs evaluated.

    Parameters
    ----------
    times_s : array_like, shape (N,)
        Time of each measured pose, s.
    ok : array_like of bool, shape (N,)
        Rows that hold a measured pose.
    truth : PoseSeries
        Reference poses.

    Returns
    -------
    index : ndarray of int, shape (K,)
        Rows paired with the truth: ``ok`` and inside the truth's time span
        (with a tolerance of :data:`TIME_TOL_S`).
    ref : PoseSeries or None
        The truth at each distinct paired time (clipped to the span); None if K = 0.
    inverse : ndarray of int, shape (K,)
        Position in ``ref`` of each paired row.
    """
    times = np.asarray(times_s, dtype=float).reshape(-1)
    ok = np.asarray(ok, dtype=bool).reshape(-1)
    lo, hi = truth.times_s[0], truth.times_s[-1]
    inside = (times >= lo - TIME_TOL_S) & (times <= hi + TIME_TOL_S)
    idx = np.flatnonzero(ok & inside)
    if not len(idx):
        return idx, None, np.zeros(0, dtype=int)
    # PoseSeries wants strictly increasing times: interpolate each distinct time once
    t_unique, inverse = np.unique(np.clip(times[idx], lo, hi), return_inverse=True)
    return idx, truth.interpolate(t_unique), inverse


def pose_errors(times_s, xyz_euler_deg, ok, truth: PoseSeries) -> PoseErrors:
    """Errors of measured poses against the truth interpolated at their times.

    Parameters
    ----------
    times_s : array_like, shape (N,)
        Time node of each measured pose, s (same clock as the truth).
    xyz_euler_deg : array_like, shape (N, 6)
        Measured ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]``; rows not ``ok``
        may be NaN.
    ok : array_like of bool, shape (N,)
        Rows that hold a measured pose.
    truth : PoseSeries
        Reference poses (same frames as the measurement), interpolated by
        :meth:`PoseSeries.interpolate` (cubic position, rotation spline).

    Returns
    -------
    PoseErrors
    """
    times = np.asarray(times_s, dtype=float).reshape(-1)
    rows = np.asarray(xyz_euler_deg, dtype=float).reshape(-1, 6)
    ok = np.asarray(ok, dtype=bool).reshape(-1)
    if not (len(times) == len(rows) == len(ok)):
        raise ValueError("times_s, xyz_euler_deg and ok differ in length")
    if np.any(ok & ~np.all(np.isfinite(rows), axis=1)):
        raise ValueError("a row marked ok has a non-finite pose")
    idx, ref, inverse = truth_at(times, ok, truth)
    lo, hi = truth.times_s[0], truth.times_s[-1]
    inside = (times >= lo - TIME_TOL_S) & (times <= hi + TIME_TOL_S)
    if ref is not None:
        d_xyz = rows[idx, :3] - ref.t_mm[inverse]
        ref_euler_deg = np.rad2deg(euler_zyx_from_R(ref.R)).reshape(-1, 3)[inverse]
        d_ang = wrap_deg(rows[idx, 3:] - ref_euler_deg)
        rx, ry, rz = np.deg2rad(rows[idx, 3:]).T
        R_est = R_from_euler_zyx(rx, ry, rz).reshape(-1, 3, 3)
        dR = R_est @ np.swapaxes(ref.R[inverse], 1, 2)
        d_geo = np.rad2deg(np.linalg.norm(rotvec_from_R(dR).reshape(-1, 3), axis=1))
    else:
        d_xyz = np.zeros((0, 3))
        d_ang = np.zeros((0, 3))
        d_geo = np.zeros(0)
    return PoseErrors(
        times_s=times[idx],
        index=idx,
        d_xyz_mm=d_xyz,
        d_rxryrz_deg=d_ang,
        n_poses=len(times),
        n_unsolved=int(np.sum(~ok)),
        n_outside=int(np.sum(ok & ~inside)),
        d_angle_deg=d_geo,
    )


@dataclass(frozen=True)
class LeverArm:
    """The body-to-reference-point geometry used by :func:`point_errors`.

    Attributes
    ----------
    lever_bcs_mm : ndarray, shape (3,)
        Reference point in the BCS, mm.
    offset_gcs_mm : ndarray, shape (3,)
        Fixed offset added to every predicted point (reference frame origin
        minus GCS origin, GCS axes), mm; zeros unless estimated.
    estimated : bool
        Whether lever and/or offset were fitted to the data.
    sd_lever_mm, sd_offset_mm : ndarray, shape (3,)
        Standard deviations of the fitted values from the residual scatter
        (NaN for given values).
    rms_mm : float
        RMS of the 3-D point residual after the fit, mm.
    """

    lever_bcs_mm: np.ndarray
    offset_gcs_mm: np.ndarray
    estimated: bool
    sd_lever_mm: np.ndarray
    sd_offset_mm: np.ndarray
    rms_mm: float


#: smallest singular value ratio of the lever/offset system that counts as identifiable
LEVER_RCOND = 1e-6


def _interpolate_points(ref_times_s, ref_xyz_mm, t):
    from scipy.interpolate import CubicSpline

    if len(ref_times_s) == 1:
        return np.tile(ref_xyz_mm[0], (len(t), 1))
    if len(ref_times_s) == 2:
        w = ((t - ref_times_s[0]) / (ref_times_s[1] - ref_times_s[0]))[:, None]
        return (1 - w) * ref_xyz_mm[0] + w * ref_xyz_mm[1]
    return CubicSpline(ref_times_s, ref_xyz_mm, axis=0)(t)


def point_errors(
    times_s,
    xyz_euler_deg,
    ok,
    ref_times_s,
    ref_xyz_mm,
    lever_bcs_mm=None,
    estimate_lever: bool = False,
    estimate_offset: bool = False,
) -> tuple[PoseErrors, LeverArm]:
    """Errors of measured poses against a position-only reference point.

    The predicted point of pose ``k`` is ``R_k @ lever + t_k + offset`` (GCS,
    mm); the reference track is interpolated to the pose times (cubic spline,
    only inside its time span).  With ``estimate_lever`` the lever and a fixed
    offset are the least-squares solution of ``R_k lever + offset = ref_k -
    t_k`` over all evaluated poses (identifiable when the attitude varies about
    at least two axes); with ``estimate_offset`` only the offset is fitted to
    the given lever.

    Parameters
    ----------
    times_s : array_like, shape (N,)
    xyz_euler_deg : array_like, shape (N, 6)
        Measured ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]`` (NaN where not ok).
    ok : array_like of bool, shape (N,)
    ref_times_s : array_like, shape (M,)
        Strictly increasing, same clock as the poses.
    ref_xyz_mm : array_like, shape (M, 3)
        Reference point, GCS (or its own frame, see ``offset``), mm.
    lever_bcs_mm : array_like, shape (3,), optional
        Reference point in the BCS; default the BCS origin (or the start of the
        estimate).
    estimate_lever, estimate_offset : bool

    Returns
    -------
    errors : PoseErrors
        ``d_xyz_mm`` = predicted point - reference; angle errors NaN.
    lever : LeverArm

    Raises
    ------
    ValueError
        Inconsistent shapes, or a lever that the poses cannot identify (the
        attitude hardly varies: give the lever instead).
    """
    times = np.asarray(times_s, dtype=float).reshape(-1)
    rows = np.asarray(xyz_euler_deg, dtype=float).reshape(-1, 6)
    ok = np.asarray(ok, dtype=bool).reshape(-1)
    rt = np.asarray(ref_times_s, dtype=float).reshape(-1)
    rp = np.asarray(ref_xyz_mm, dtype=float).reshape(-1, 3)
    if not (len(times) == len(rows) == len(ok)) or len(rt) != len(rp) or len(rt) == 0:
        raise ValueError("point_errors: inconsistent lengths")
    if np.any(ok & ~np.all(np.isfinite(rows), axis=1)):
        raise ValueError("a row marked ok has a non-finite pose")
    lever = np.zeros(3) if lever_bcs_mm is None else np.asarray(lever_bcs_mm, float).reshape(3)
    inside = (times >= rt[0] - TIME_TOL_S) & (times <= rt[-1] + TIME_TOL_S)
    idx = np.flatnonzero(ok & inside)
    nan3 = np.full(3, np.nan)
    ref = _interpolate_points(rt, rp, np.clip(times[idx], rt[0], rt[-1]))
    if len(idx):
        rx, ry, rz = np.deg2rad(rows[idx, 3:]).T
        R = R_from_euler_zyx(rx, ry, rz).reshape(-1, 3, 3)
    else:
        R = np.zeros((0, 3, 3))
    t = rows[idx, :3]
    offset = np.zeros(3)
    sd_l, sd_o = nan3, nan3
    if (estimate_lever or estimate_offset) and len(idx):
        b = (ref - t - (0.0 if estimate_lever else R @ lever)).reshape(-1)
        blocks = [R] if estimate_lever else []
        blocks.append(np.broadcast_to(np.eye(3), (len(idx), 3, 3)))
        A = np.concatenate(blocks, axis=2).reshape(-1, 3 * len(blocks))
        sv = np.linalg.svd(A, compute_uv=False)
        if len(A) <= A.shape[1] or sv[-1] < LEVER_RCOND * sv[0]:
            raise ValueError(
                "point_errors: the lever arm is not identifiable from these poses (the "
                "attitude hardly varies); give it instead"
            )
        x, *_ = np.linalg.lstsq(A, b, rcond=None)
        dof = len(b) - len(x)
        s2 = float(np.sum((A @ x - b) ** 2)) / dof if dof > 0 else np.nan
        sd = np.sqrt(np.diag(np.linalg.inv(A.T @ A)) * s2)
        if estimate_lever:
            lever, offset, sd_l, sd_o = x[:3], x[3:], sd[:3], sd[3:]
        else:
            offset, sd_o = x, sd
    d = R @ lever + t + offset - ref
    rms = float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) if len(idx) else float("nan")
    errors = PoseErrors(
        times_s=times[idx],
        index=idx,
        d_xyz_mm=d,
        d_rxryrz_deg=np.full((len(idx), 3), np.nan),
        n_poses=len(times),
        n_unsolved=int(np.sum(~ok)),
        n_outside=int(np.sum(ok & ~inside)),
        d_angle_deg=np.full(len(idx), np.nan),
    )
    arm = LeverArm(lever, offset, bool(estimate_lever or estimate_offset), sd_l, sd_o, rms)
    return errors, arm


def _stats(name: str, unit: str, e: np.ndarray) -> AxisStats:
    if len(e) == 0:
        nan = float("nan")
        return AxisStats(name, unit, nan, nan, nan, nan, nan)
    return AxisStats(
        axis=name,
        unit=unit,
        max=float(np.max(e)),
        min=float(np.min(e)),
        mean=float(np.mean(e)),
        rmse=float(np.sqrt(np.mean(e**2))),
        std=float(np.std(e)),
    )


def summarize(errors: PoseErrors) -> EvaluationSummary:
    """Table-2 statistics of a set of pose errors.

    Parameters
    ----------
    errors : PoseErrors

    Returns
    -------
    EvaluationSummary
    """
    axes = [_stats(a, "deg", errors.d_rxryrz_deg[:, k]) for k, a in enumerate(AXES[:3])]
    axes += [_stats(a, "mm", errors.d_xyz_mm[:, k]) for k, a in enumerate(AXES[3:])]
    if errors.n_evaluated:
        pos = float(np.sqrt(np.sum(np.mean(errors.d_xyz_mm**2, axis=0))))
        ang = float(np.sqrt(np.sum(np.mean(errors.d_rxryrz_deg**2, axis=0))))
        geo_rmse = float(np.sqrt(np.mean(errors.d_angle_deg**2)))
        geo_max = float(np.max(errors.d_angle_deg))  # NaN for a position-only reference
    else:
        pos = ang = geo_rmse = geo_max = float("nan")
    return EvaluationSummary(
        axes=tuple(axes),
        position_rmse_mm=pos,
        orientation_rmse_deg=ang,
        n_poses=errors.n_poses,
        n_evaluated=errors.n_evaluated,
        n_unsolved=errors.n_unsolved,
        n_outside=errors.n_outside,
        angle_rmse_deg=geo_rmse,
        angle_max_deg=geo_max,
    )


def evaluate_poses(times_s, xyz_euler_deg, ok, truth: PoseSeries):
    """:func:`pose_errors` then :func:`summarize`.

    Returns
    -------
    errors : PoseErrors
    summary : EvaluationSummary
    """
    errors = pose_errors(times_s, xyz_euler_deg, ok, truth)
    return errors, summarize(errors)


def format_summary(summary: EvaluationSummary, digits: int = 4) -> str:
    """The summary as a plain-text table (one row per axis, Table-2 layout).

    Parameters
    ----------
    summary : EvaluationSummary
    digits : int
        Decimals printed.

    Returns
    -------
    str
        Several lines, no trailing newline.
    """
    cols = ("Max", "Min", "Mean", "RMSE", "Std")
    label_w = max(len(v) for v in AXIS_LABELS.values())
    width = max(digits + 6, 9)
    lines = [" " * label_w + "".join(f"{c:>{width}}" for c in cols)]
    for a in summary.axes:
        vals = (a.max, a.min, a.mean, a.rmse, a.std)
        lines.append(
            f"{AXIS_LABELS[a.axis]:<{label_w}}" + "".join(f"{v:>{width}.{digits}f}" for v in vals)
        )
    lines.append(f"Total position RMSE (mm): {summary.position_rmse_mm:.{digits}f}")
    lines.append(f"Total orientation RMSE (deg): {summary.orientation_rmse_deg:.{digits}f}")
    lines.append(
        f"Rotation error angle (deg): RMSE {summary.angle_rmse_deg:.{digits}f}, "
        f"max {summary.angle_max_deg:.{digits}f}"
    )
    lines.append(
        f"Poses: {summary.n_poses}, evaluated: {summary.n_evaluated}, "
        f"unsolved: {summary.n_unsolved}, outside the truth's time span: {summary.n_outside}"
    )
    return "\n".join(lines)
