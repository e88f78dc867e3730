"""Paper 000, 5.2: the rendezvous-and-docking simulation, reproduced on simulated raw data.

The 40 m x 30 m hall with the ten roof transmitters of Table 1 (heads looking
down from 9000 mm), the six receivers of Table 3 on the tracker.  In the
tracker's body frame Y is up (the receivers are "arranged horizontally"), so
the tracker's pose in the east-north-up GCS is ``R = R_path @ Rx(+90 deg)``
(body Y -> GCS Z, body X along the path).  The tracker's body origin runs at
1000 mm height along ``y = 16000 mm``, where every receiver sees at least two
roof transmitters over the whole 40 m (checked by the coverage model); the
target is static at ``(40000, 16000, 1000) mm``, its docking frame with the
tracker's attitude at docking, so the relative pose at contact is identity.

The tracker starts ``start_distance`` from the target at 0.2 m/s, slows to
0.1 m/s at 25 m and to 0.03 m/s at 10 m (constant-acceleration ramps of
20 mm/s^2), with a small sway and attitude wobble, and would stop 0.2 m out;
the docking command is issued at the first time node at which the MEASURED
distance is <= 0.45 m.  The tracker's pose relative to the target is measured
continuously on the real-time (causal) path; the smoothed motion mode and
the paper's ``none`` run on the same raw events for comparison.

Geometry: this straight 39.5 m line is the only one in the hall along which
every receiver sees >= 2 transmitters (a coverage scan over heights, headings
and offsets found no other), the paper's condition ("each receiver obtained
signals from more than two transmitters").  The choice depends on the
coverage model (range, cone, blind cone), not on the plane design.  With the
V-shaped heads (plane 2 trails plane 1 by 90 deg of head angle and leans the
other way) two transmitters locate a receiver on their own, so the two ends
of the line, where each receiver sees exactly two, are now about as well
determined as the middle (with the old same-leaning planes the height there
was weakly observed, about 1 mm sd on the causal path).  The report gives the
predicted standard deviation (``pred sd``) per phase next to the errors.

Measurement path: the docking command is taken from the causal (real-time,
latency 0) motion estimate, because the paper's tracker "adjusted itself in
real time" from the measurement; this too is independent of the plane design.
"""

from __future__ import annotations

import textwrap
import time
from dataclasses import dataclass

import numpy as np

from dockpose.configs import config_path
from dockpose.geometry.rotations import R_from_euler_zyx, euler_zyx_from_R
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.pipeline import MeasuredPoses, MeasureSettings, measure_poses
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.sync import node_times
from dockpose.wmps.trajectory import ApproachTrajectory, Trajectory

TARGET_XYZ_MM = np.array([40000.0, 16000.0, 1000.0])
APPROACH_DIRECTION = np.array([1.0, 0.0, 0.0])
DOCKING_DISTANCE_MM = 450.0
STOP_DISTANCE_MM = 200.0
#: body Y (up in the Table 3 frame) -> GCS Z
R_MOUNT = R_from_euler_zyx(np.pi / 2, 0.0, 0.0)


class MountedTrajectory(Trajectory):
    """A trajectory whose body frame is turned by a fixed mount: ``R = R_path @ R_mount``."""

    def __init__(self, base: Trajectory, R_mount):
        self.base = base
        self.R_mount = np.asarray(R_mount, dtype=float)
        self.time_range_s = base.time_range_s

    def pose_at(self, times_s):
        R, t = self.base.pose_at(times_s)
        return R @ self.R_mount, t

    def positions_gcs(self, times_s, x_bcs_mm):
        x = np.asarray(x_bcs_mm, dtype=float) @ self.R_mount.T
        return self.base.positions_gcs(times_s, x)


def approach_legs(start_distance_mm: float) -> list[tuple[float, float]]:
    """Legs (length mm, speed mm/s): 0.2 m/s beyond 25 m, 0.1 m/s to 10 m, then 0.03 m/s."""
    legs = []
    d = start_distance_mm
    for boundary, speed in ((25000.0, 200.0), (10000.0, 100.0), (STOP_DISTANCE_MM, 30.0)):
        if d > boundary:
            legs.append((d - boundary, speed))
            d = boundary
    return legs


def docking_trajectory(start_distance_mm: float = 39500.0) -> tuple[Trajectory, Pose]:
    """The tracker's trajectory (BCS -> GCS) and the target's docking frame (-> GCS)."""
    start = TARGET_XYZ_MM - start_distance_mm * APPROACH_DIRECTION
    base = ApproachTrajectory(
        start,
        APPROACH_DIRECTION,
        legs=approach_legs(start_distance_mm),
        accel_mm_s2=20.0,
        stop_at_end=True,
        wobble_amp_rad=np.deg2rad([0.1, 0.1, 0.3]),
        wobble_period_s=(37.0, 53.0, 71.0),
        sway_mm=40.0,
        sway_period_s=90.0,
    )
    traj = MountedTrajectory(base, R_MOUNT)
    target = Pose(R_MOUNT, TARGET_XYZ_MM)  # Rz(0) @ mount: the docked attitude
    return traj, target


@dataclass
class DockingResult:
    """What the docking experiment measured (relative pose = target^-1 o tracker)."""

    times_s: np.ndarray
    series: dict  # label -> MeasuredPoses
    rel_true_xyz_mm: np.ndarray  # (K, 3)
    rel_true_deg: np.ndarray  # (K, 3)
    rel_meas_xyz_mm: dict  # label -> (K, 3)
    rel_meas_deg: dict  # label -> (K, 3)
    true_xy_mm: np.ndarray
    target: Pose
    coverage: np.ndarray  # (B, M) transmitters seen per receiver per 1 s bin
    coverage_bins_s: np.ndarray
    dock_index: int | None
    primary: str
    start_distance_mm: float
    seconds: float
    sim_seconds: float
    n_events: int


def _relative(series: MeasuredPoses, target: Pose):
    Rt, tt = target.R, target.t_mm
    xyz = (series.t_mm - tt) @ Rt  # R_t^T (t - t_t)
    deg = np.full((len(series.times_s), 3), np.nan)
    ok = series.ok
    if ok.any():
        Rrel = np.einsum("ji,kjl->kil", Rt, series.R_body2gcs[ok])
        deg[ok] = np.rad2deg(euler_zyx_from_R(Rrel)).reshape(-1, 3)
    return xyz, deg


def docking_work(causal: bool = True) -> int:
    """Units of work of :func:`run_docking` (the simulation, then each mode), for progress."""
    return 1 + (3 if causal else 2)


def run_docking(
    seed: int = 1,
    start_distance_mm: float = 39500.0,
    causal: bool = True,
    rate_hz: float = 20.0,
    progress=None,
) -> DockingResult:
    """Simulate the approach, measure it, find the docking command.

    Parameters
    ----------
    seed : int
    start_distance_mm : float
        Initial tracker-target distance (paper: about 40 m; the platform fits 39.5 m).
    causal : bool
        Measure on the real-time path (latency 0) -- default -- or smoothing.
    rate_hz : float
        Node rate (paper: 20 Hz).
    progress : callable, optional
        ``progress(1)`` after the simulation and after each measured mode
        (:func:`docking_work` units in all).
    """
    t_begin = time.perf_counter()
    step = progress or (lambda n: None)
    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/table3_body.yaml"))
    traj, target = docking_trajectory(start_distance_mm)
    t_end = traj.base.t_end_s + 2.0
    rng = np.random.default_rng(seed)
    sim = simulate_events(net, body, traj, 0.0, t_end, rng=rng)
    hits = hits_from_events(sim.events, net)
    sim_secs = time.perf_counter() - t_begin
    step(1)
    nodes = node_times(1.0, t_end - 0.5, rate_hz)  # 1 s of events before the first node
    primary = "motion-causal" if causal else "motion"
    settings = {primary: MeasureSettings.default(causal=causal)}
    if causal:
        settings["motion"] = MeasureSettings.default(causal=False)  # smoothed, for comparison
    settings["none"] = MeasureSettings(mode="none", noise_scale="run")  # see accuracy.mode_settings
    series = {}
    for lab, st in settings.items():
        series[lab] = measure_poses(hits, net, body, nodes, st)
        step(1)
    R_true, t_true = traj.pose_at(nodes)
    true_xyz = (t_true - target.t_mm) @ target.R
    true_deg = np.rad2deg(euler_zyx_from_R(np.einsum("ji,kjl->kil", target.R, R_true)))
    meas_xyz, meas_deg = {}, {}
    for lab, s in series.items():
        meas_xyz[lab], meas_deg[lab] = _relative(s, target)
    dist = np.linalg.norm(meas_xyz[primary], axis=1)
    below = np.flatnonzero(series[primary].ok & (dist <= DOCKING_DISTANCE_MM))
    dock = int(below[0]) if len(below) else None
    # coverage: distinct transmitters seen by each receiver in every 1 s bin
    bins = np.arange(0.0, t_end + 1.0, 1.0)
    b = np.clip(np.searchsorted(bins, hits.times_s, side="right") - 1, 0, len(bins) - 1)
    M = len(body)
    cov = np.zeros((len(bins), M), dtype=int)
    seen = np.zeros((len(bins), M, len(net)), dtype=bool)
    seen[b, hits.receiver_index, hits.transmitter_index] = True
    cov = seen.sum(axis=2)
    return DockingResult(
        times_s=nodes,
        series=series,
        rel_true_xyz_mm=true_xyz,
        rel_true_deg=true_deg,
        rel_meas_xyz_mm=meas_xyz,
        rel_meas_deg=meas_deg,
        true_xy_mm=t_true[:, :2],
        target=target,
        coverage=cov[:-1],
        coverage_bins_s=bins[:-1],
        dock_index=dock,
        primary=primary,
        start_distance_mm=start_distance_mm,
        seconds=time.perf_counter() - t_begin,
        sim_seconds=sim_secs,
        n_events=len(sim.events),
    )


PHASES = (("> 25 m (0.2 m/s)", 25000.0, np.inf), ("10-25 m (0.1 m/s)", 10000.0, 25000.0))
PHASES += (("< 10 m (0.03 m/s)", 0.0, 10000.0),)


def format_docking(r: DockingResult, width: int | None = 100) -> str:
    """Plain-text report: coverage, RMSE by phase, largest jump, docking command.

    Lines longer than ``width`` columns are wrapped (None: never).
    """
    L = []
    K = len(r.times_s)
    L.append(
        f"Paper 000 5.2 docking simulation: start {r.start_distance_mm / 1000:.1f} m from the "
        f"target, {K} nodes at 20 Hz over {r.times_s[-1]:.0f} s, {r.n_events} raw events "
        f"(simulated in {r.sim_seconds:.1f} s)"
    )
    L.append("")
    M = r.coverage.shape[1]
    L.append("Coverage: transmitters seen per receiver per 1 s (min / mean / max over the run)")
    moving = r.coverage_bins_s <= r.times_s[-1]
    for m in range(M):
        c = r.coverage[moving, m]
        L.append(f"  R{m + 1}: {c.min():d} / {c.mean():.2f} / {c.max():d}")
    true_dist = np.linalg.norm(r.rel_true_xyz_mm, axis=1)
    L.append("")
    L.append("RMSE of the relative pose (tracker in the target's docking frame; its y is up)")
    for lab, s in r.series.items():
        ok = s.ok
        lat = s.latency_s
        lat_txt = f"look-ahead bound {lat:.3f} s" if np.isfinite(lat) else "no look-ahead bound"
        L.append("")
        L.append(
            f"[{lab}] ({lat_txt}; largest look-ahead used {s.max_lookahead_s:.4f} s); "
            f"unsolved nodes: {int(np.sum(~ok))} of {K}; hits removed by the filter: "
            f"{s.hit_filter.n_removed}; constraints rejected: {int(s.n_rejected.sum())}"
        )
        d_xyz = r.rel_meas_xyz_mm[lab] - r.rel_true_xyz_mm
        d_deg = r.rel_meas_deg[lab] - r.rel_true_deg
        L.append(
            f"  {'phase':<18}{'n':>6}{'x mm':>9}{'y mm':>9}{'z mm':>9}{'total':>9}"
            f"{'rx deg':>9}{'ry deg':>9}{'rz deg':>9}{'pred sd mm':>11}"
        )
        for name, lo, hi in PHASES:
            sel = ok & (true_dist >= lo) & (true_dist < hi)
            if not sel.any():
                continue
            rm = np.sqrt(np.mean(d_xyz[sel] ** 2, axis=0))
            ra = np.sqrt(np.mean(d_deg[sel] ** 2, axis=0))
            sd_pos = s.std_xyz_mm_euler_rad()[sel, :3]
            L.append(
                f"  {name:<18}{int(sel.sum()):>6}"
                + "".join(f"{v:>9.4f}" for v in rm)
                + f"{np.sqrt(np.sum(rm**2)):>9.4f}"
                + "".join(f"{v:>9.5f}" for v in ra)
                + f"{np.sqrt(np.mean(np.sum(sd_pos**2, axis=1))):>11.4f}"
            )
        both = ok[1:] & ok[:-1]
        jump_meas = np.linalg.norm(np.diff(r.rel_meas_xyz_mm[lab], axis=0), axis=1)
        jump_true = np.linalg.norm(np.diff(r.rel_true_xyz_mm, axis=0), axis=1)
        excess = np.linalg.norm(np.diff(d_xyz, axis=0), axis=1)
        if both.any():
            k = int(np.argmax(np.where(both, excess, -1)))
            L.append(
                f"  largest epoch-to-epoch jump: {np.max(jump_meas[both]):.3f} mm measured "
                f"(true motion {np.max(jump_true[both]):.3f} mm); largest change of the error "
                f"between epochs {excess[k]:.4f} mm at t = {r.times_s[k + 1]:.2f} s"
            )
    L.append("")
    if r.dock_index is None:
        L.append("docking command: never issued (measured distance stayed > 0.45 m)")
    else:
        k = r.dock_index
        d_meas = float(np.linalg.norm(r.rel_meas_xyz_mm[r.primary][k]))
        L.append(
            f"docking command at t = {r.times_s[k]:.2f} s: measured distance {d_meas:.2f} mm, "
            f"true distance {true_dist[k]:.2f} mm ({r.primary})"
        )
    L.append(f"compute time {r.seconds:.1f} s")
    if width is None:
        return "\n".join(L)
    out = []
    for line in L:  # prose lines wrapped; the table rows are made to fit 100 columns
        lead = " " * (len(line) - len(line.lstrip()))
        out += textwrap.wrap(line, width, subsequent_indent=lead + "    ") or [line]
    return "\n".join(out)


def save_docking_outputs(r: DockingResult, out_dir) -> list:
    """Write the report, the relative poses (CSV), fig. 12 and the coverage plot."""
    from pathlib import Path

    from dockpose.plots.wmps_figures import coverage_figure, fig12_docking

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    p = out / "docking_report.txt"
    p.write_text(format_docking(r) + "\n")
    paths.append(p)
    s = r.series[r.primary]
    xy_meas = s.t_mm[:, :2]
    dock_xy = xy_meas[r.dock_index] if r.dock_index is not None else None
    paths.append(
        fig12_docking(
            out / "fig12_docking.png",
            r.times_s,
            r.rel_meas_deg[r.primary],
            xy_meas,
            r.true_xy_mm,
            r.target.t_mm[:2],
            dock_xy,
        )
    )
    M = r.coverage.shape[1]
    paths.append(
        coverage_figure(
            out / "coverage.png", r.coverage_bins_s, r.coverage, [f"R{m + 1}" for m in range(M)]
        )
    )
    p = out / "relative_poses.csv"
    rows = np.column_stack(
        [r.times_s, r.rel_meas_xyz_mm[r.primary], r.rel_meas_deg[r.primary], s.ok.astype(int)]
    )
    header = "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,ok"
    np.savetxt(p, rows, delimiter=",", header=header, comments="", fmt="%.6f")
    paths.append(p)
    return paths
