"""Paper 000, 5.1: the accuracy-testing experiment, reproduced on simulated raw data.

An 8 m x 8 m field with four floor transmitters
(``configs/wmps/accuracy_8x8_network.yaml``), six receivers on an AGV
(``configs/wmps/agv_accuracy_body.yaml``) driving a smooth closed curve at
0.2 m/s, measured at 20 Hz.  A laser-tracker stand-in
(:class:`dockpose.wmps.reference.ReferenceInstrument`) measures the same
motion with its own errors and time stamps, and every sync mode is evaluated
both against the true pose and against that instrument, as the paper did with
its T-mac.  The raw events go through the spec's angle rule
(:func:`dockpose.wmps.angles.hits_from_events`); the solver never sees the
simulator's internals.

A speed sweep (0.05-2 m/s) measures dynamic error against speed for each
mode, on four short segments spread along the path, next to the same modes on
a static AGV parked at the same places (the "static value").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from dockpose.configs import config_path
from dockpose.evaluate import AXES, AXIS_LABELS, EvaluationSummary, PoseErrors, evaluate_poses
from dockpose.geometry.series import PoseSeries
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.body import Body
from dockpose.wmps.network import Network
from dockpose.wmps.noise import NoiseModel
from dockpose.wmps.pipeline import MeasuredPoses, MeasureSettings, measure_poses
from dockpose.wmps.reference import ReferenceInstrument
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.sync import node_times
from dockpose.wmps.trajectory import CurvilinearTrajectory, StaticTrajectory

#: Paper 000 Table 2 (errors against the T-mac): (max, min, mean) per axis.
PAPER_TABLE2 = {
    "without": {
        "rx": (0.129, 0.0179, 0.0751),
        "ry": (0.1304, -0.0883, 0.0157),
        "rz": (0.1013, -0.1033, -0.0005),
        "x": (0.989, -0.599, 0.1782),
        "y": (1.1019, -1.3237, -0.0066),
        "z": (0.9831, -0.534, 0.2982),
    },
    "with": {
        "rx": (0.0622, 0.0137, 0.0432),
        "ry": (0.0661, -0.0404, 0.0158),
        "rz": (0.0405, -0.0347, -0.0012),
        "x": (0.3988, -0.2354, 0.1188),
        "y": (0.6159, -0.3031, 0.0065),
        "z": (0.2436, -0.1523, 0.1002),
    },
}
#: Paper 000, 5.1 text: per-axis RMSE and total position RMSE, without / with sync.
PAPER_RMSE = {
    "without": {"rx": 0.077, "ry": 0.040, "rz": 0.032, "x": 0.31, "y": 0.42, "z": 0.38},
    "with": {"rx": 0.044, "ry": 0.030, "rz": 0.015, "x": 0.15, "y": 0.14, "z": 0.12},
}
PAPER_TOTAL_MM = {"without": 0.65, "with": 0.24}

#: The AGV's closed path in the 8 m x 8 m field (GCS x, y, mm).
AGV_WAYPOINTS_MM = np.array(
    [
        [1500.0, 2000.0],
        [4000.0, 1200.0],
        [6500.0, 2200.0],
        [6800.0, 5000.0],
        [5000.0, 6800.0],
        [2500.0, 6500.0],
        [1200.0, 4500.0],
    ]
)

#: The default synchronisation of each mode name printed by the experiment.
DEFAULT_MODE = "motion"


def mode_settings() -> dict[str, MeasureSettings]:
    """The settings compared by the experiment, by label (smoothing and causal).

    ``none`` takes scans up to a revolution apart as simultaneous, so on a
    moving body its residuals carry the dynamic error, far beyond the angle
    noise: it is measured with the run's variance factor applied
    (``noise_scale="run"``), which widens its covariance to that error; with
    the noise model as given its poses would all be ``inconsistent``.
    """
    return {
        "none": MeasureSettings(mode="none", noise_scale="run"),
        "lagrange1": MeasureSettings(mode="lagrange1"),
        "lagrange2": MeasureSettings(mode="lagrange2"),
        "motion": MeasureSettings(mode="motion", window_s=0.5, model="accel"),
        "lagrange1-causal": MeasureSettings(mode="lagrange1", causal=True, latency_s=0.0),
        "motion-causal": MeasureSettings(
            mode="motion", causal=True, latency_s=0.0, window_s=0.3, model="accel"
        ),
    }


def agv_trajectory(speed_mm_s: float = 200.0) -> CurvilinearTrajectory:
    """The AGV path: a smooth closed curve in the field, heading along the tangent.

    A small constant tilt (0.05 deg about x, -0.03 deg about y) keeps every
    rotation axis in play.
    """
    return CurvilinearTrajectory(
        AGV_WAYPOINTS_MM,
        speed_mm_s=speed_mm_s,
        z_mm=0.0,
        closed=True,
        tilt_x_rad=np.deg2rad(0.05),
        tilt_y_rad=np.deg2rad(-0.03),
    )


@dataclass
class ModeResult:
    """One sync mode on one run."""

    label: str
    settings: MeasureSettings
    series: MeasuredPoses
    errors_truth: PoseErrors
    summary_truth: EvaluationSummary
    errors_ref: PoseErrors | None
    summary_ref: EvaluationSummary | None
    seconds: float


def _rows(series: MeasuredPoses) -> tuple[np.ndarray, np.ndarray]:
    return series.xyz_euler_deg(), series.ok


def measure_run(
    network: Network,
    body: Body,
    trajectory,
    t_start_s: float,
    t_end_s: float,
    settings: dict[str, MeasureSettings],
    rng: np.random.Generator,
    rate_hz: float = 20.0,
    noise: NoiseModel | None = None,
    reference: ReferenceInstrument | None = None,
    margin_s: float = 0.5,
    stamped_none: bool = False,
    progress=None,
) -> tuple[dict[str, ModeResult], PoseSeries, PoseSeries | None]:
    """Simulate raw events on ``[t_start, t_end]`` and measure them in every mode.

    Nodes run from ``t_start + margin`` to ``t_end - margin`` (every window fits).
    With ``stamped_none`` the ``none`` poses are also evaluated at the mean time
    of the hits they were made from (label ``none-stamped``): an unsynchronised
    system's natural time stamp.  ``progress(1)`` is called after each mode.

    Returns
    -------
    results : dict label -> ModeResult
    truth : PoseSeries at the nodes
    reference : PoseSeries of the instrument (own stamps), or None
    """
    sim = simulate_events(network, body, trajectory, t_start_s, t_end_s, noise=noise, rng=rng)
    hits = hits_from_events(sim.events, network)
    nodes = node_times(t_start_s + margin_s, t_end_s - margin_s, rate_hz)
    truth = trajectory.pose_series(nodes)
    ref = reference.measure(trajectory.pose_at, nodes, rng) if reference is not None else None
    out = {}
    for label, st in settings.items():
        t0 = time.perf_counter()
        series = measure_poses(hits, network, body, nodes, st)
        secs = time.perf_counter() - t0
        rows, ok = _rows(series)
        e_t, s_t = evaluate_poses(nodes, rows, ok, truth)
        e_r, s_r = evaluate_poses(nodes, rows, ok, ref) if ref is not None else (None, None)
        out[label] = ModeResult(label, st, series, e_t, s_t, e_r, s_r, secs)
        if progress is not None:
            progress(1)
        if label == "none" and stamped_none:
            # the same unsynchronised poses, stamped at the mean time of their hits
            ok2 = ok & np.isfinite(series.mean_source_time_s)
            ts = np.where(ok2, series.mean_source_time_s, nodes)
            srt = np.argsort(ts, kind="stable")
            tt = np.unique(ts[ok2]) if ok2.any() else nodes
            truth_s = trajectory.pose_series(tt)
            e_t2, s_t2 = evaluate_poses(ts[srt], rows[srt], ok2[srt], truth_s)
            e_r2, s_r2 = (None, None)
            if ref is not None:
                e_r2, s_r2 = evaluate_poses(ts[srt], rows[srt], ok2[srt], ref)
            out["none-stamped"] = ModeResult(
                "none-stamped", st, series, e_t2, s_t2, e_r2, s_r2, secs
            )
    return out, truth, ref


@dataclass
class SweepResult:
    """Total position / orientation RMSE against truth, per speed and mode."""

    speeds_mm_s: np.ndarray
    labels: list[str]
    position_rmse_mm: np.ndarray  # (S, L)
    orientation_rmse_deg: np.ndarray  # (S, L)
    static_position_rmse_mm: np.ndarray  # (L,)
    static_orientation_rmse_deg: np.ndarray  # (L,)
    unsolved: np.ndarray  # (S, L)


def _pooled(errs: list[PoseErrors]) -> tuple[float, float, int]:
    dx = np.concatenate([e.d_xyz_mm for e in errs])
    da = np.concatenate([e.d_rxryrz_deg for e in errs])
    uns = sum(e.n_unsolved for e in errs)
    if len(dx) == 0:
        return np.nan, np.nan, uns
    return (
        float(np.sqrt(np.sum(np.mean(dx**2, 0)))),
        float(np.sqrt(np.sum(np.mean(da**2, 0)))),
        uns,
    )


def speed_sweep(
    network: Network,
    body: Body,
    speeds_mm_s,
    settings: dict[str, MeasureSettings],
    seed: int,
    n_segments: int = 4,
    segment_s: float = 2.5,
    noise: NoiseModel | None = None,
    progress=None,
) -> SweepResult:
    """Dynamic error against speed on ``n_segments`` places spread along the path.

    Segment ``j`` starts where the AGV is at arc length ``j L / n_segments``
    (``L`` the loop length), whatever the speed, so every speed is measured at
    the same places; the static value parks the AGV at those same places.
    ``progress(1)`` is called after each mode of each segment.
    """
    labels = list(settings)
    speeds = np.asarray(speeds_mm_s, dtype=float)
    pos = np.full((len(speeds), len(labels)), np.nan)
    ang = np.full_like(pos, np.nan)
    uns = np.zeros_like(pos, dtype=int)
    rng = np.random.default_rng(seed + 1)
    L = agv_trajectory(200.0).length_mm

    def pooled_errors(segments):
        """Per mode: (position RMSE, angle RMSE, unsolved) pooled over ``(trajectory, t0)``."""
        errs = {lab: [] for lab in labels}
        for traj, t0 in segments:
            res, _, _ = measure_run(
                network,
                body,
                traj,
                t0,
                t0 + segment_s + 1.0,
                settings,
                rng,
                noise=noise,
                progress=progress,
            )
            for lab in labels:
                errs[lab].append(res[lab].errors_truth)
        return [_pooled(errs[lab]) for lab in labels]

    for i, v in enumerate(speeds):
        traj = agv_trajectory(v)
        segments = [(traj, j * L / n_segments / v) for j in range(n_segments)]
        for k, figs in enumerate(pooled_errors(segments)):
            pos[i, k], ang[i, k], uns[i, k] = figs
    # static: the AGV parked at the same places
    traj = agv_trajectory(200.0)
    parked = []
    for j in range(n_segments):
        R, t = traj.pose_at([j * L / n_segments / 200.0])
        parked.append((StaticTrajectory(Pose(R[0], t[0])), 0.0))
    static = pooled_errors(parked)
    spos = np.array([f[0] for f in static])
    sang = np.array([f[1] for f in static])
    return SweepResult(speeds, labels, pos, ang, spos, sang, uns)


@dataclass
class AccuracyResult:
    """Everything the accuracy experiment measured."""

    speed_mm_s: float
    duration_s: float
    seed: int
    modes: dict[str, ModeResult]
    truth: PoseSeries
    reference: PoseSeries
    sweep: SweepResult | None
    seconds: float
    figures: list = field(default_factory=list)


def run_accuracy(
    seed: int = 1,
    duration_s: float = 60.0,
    speed_mm_s: float = 200.0,
    sweep_speeds_mm_s=(50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0),
    sweep_segment_s: float = 2.5,
    network: Network | None = None,
    body: Body | None = None,
    settings: dict[str, MeasureSettings] | None = None,
    progress=None,
) -> AccuracyResult:
    """Run experiment 1 (and its speed sweep) and return the measurements.

    Parameters
    ----------
    seed : int
        Seeds every random draw (phases, speeds, noise, reference).
    duration_s : float
        Length of the main run, s (nodes at 20 Hz, 0.5 s margins).
    speed_mm_s : float
        AGV speed of the main run (paper: 200 mm/s).
    sweep_speeds_mm_s : sequence of float or None
        Speeds of the sweep (None or empty: no sweep).
    progress : callable, optional
        ``progress(n)`` after each measured mode of each run; the total is
        :func:`accuracy_work` of the same arguments.
    """
    t_begin = time.perf_counter()
    network = network or read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = body or read_body(config_path("wmps/agv_accuracy_body.yaml"))
    settings = settings or mode_settings()
    rng = np.random.default_rng(seed)
    traj = agv_trajectory(speed_mm_s)
    modes, truth, ref = measure_run(
        network,
        body,
        traj,
        0.0,
        duration_s,
        settings,
        rng,
        reference=ReferenceInstrument(),
        stamped_none=True,
        progress=progress,
    )
    sweep = None
    if sweep_speeds_mm_s is not None and len(sweep_speeds_mm_s):
        sweep_settings = {k: v for k, v in settings.items() if "causal" not in k}
        sweep = speed_sweep(
            network,
            body,
            sweep_speeds_mm_s,
            sweep_settings,
            seed,
            segment_s=sweep_segment_s,
            progress=progress,
        )
    return AccuracyResult(
        speed_mm_s, duration_s, seed, modes, truth, ref, sweep, time.perf_counter() - t_begin
    )


def accuracy_work(
    sweep_speeds_mm_s=None, settings: dict[str, MeasureSettings] | None = None
) -> int:
    """Units of work of :func:`run_accuracy` (mode measurements), for a progress bar."""
    settings = settings or mode_settings()
    n = len(settings)
    if sweep_speeds_mm_s is not None and len(sweep_speeds_mm_s):
        n_sweep = sum("causal" not in k for k in settings)
        n += n_sweep * 4 * (len(sweep_speeds_mm_s) + 1)
    return n


def _label_chunks(labels, fixed: int, per: int, width: int) -> list[list[str]]:
    """Mode labels in groups whose table (``fixed`` + ``per`` columns each) fits ``width``."""
    k = max(1, (width - fixed) // per)
    return [labels[i : i + k] for i in range(0, len(labels), k)] or [[]]


def format_accuracy(result: AccuracyResult, width: int | None = 100) -> str:
    """Plain-text report: Table 2 per mode, RMSEs side by side with the paper, sweep.

    Tables are split into groups of modes that fit ``width`` columns (None: one
    wide table each).
    """
    L = []
    m = result.modes
    L.append(
        f"Paper 000 5.1 accuracy experiment: AGV at {result.speed_mm_s / 1000:.2f} m/s, "
        f"{result.duration_s:.0f} s, 20 Hz, seed {result.seed} "
        f"({result.truth.times_s.size} nodes)"
    )
    L.append("")
    L += _latency_lines(m, width)
    L += _table2_lines(m, width)
    L += _rmse_lines(m, width)
    if result.sweep is not None:
        L += _sweep_lines(result.sweep, width)
    L.append("")
    L.append(f"compute time {result.seconds:.1f} s")
    return "\n".join(L)


def _chunks(labels, first, each, width):
    """Groups of mode labels whose table fits ``width`` columns (all in one: ``width`` None)."""
    return [labels] if width is None else _label_chunks(labels, first, each, width)


def _latency_lines(m, width) -> list[str]:
    """The latency of each mode, one line each (two where wider than ``width``)."""
    wide = width is None
    L = []
    L.append("Latency of each mode (largest look-ahead used past the node, s):")
    for lab, r in m.items():
        bound = r.settings.effective_latency_s
        bound_txt = "smoothing" if not np.isfinite(bound) else f"causal, bound {bound:.3f}"
        line = (
            f"  {lab:<17} {r.series.max_lookahead_s:7.4f}  ({bound_txt}; "
            f"{int(np.sum(~r.series.ok))} unsolved; {r.series.hit_filter.n_removed} hits "
            f"filtered, {int(r.series.n_rejected.sum())} constraints rejected; "
            f"{r.seconds:.1f} s compute)"
        )
        if not wide and len(line) > width:  # the counts on a second, indented line
            cut = line.index("; ", line.index("unsolved")) + 2
            line = line[:cut].rstrip() + "\n" + " " * 29 + line[cut:]
        L.extend(line.split("\n"))
    L.append("")
    return L


def _table2_lines(m, width) -> list[str]:
    """Table 2 per mode beside the paper's, in chunks of modes that fit ``width``."""
    L = []
    L.append("Table 2 (max / min / mean of estimate - reference instrument; paper: vs T-mac)")
    labels = list(m)
    for chunk in _chunks(labels, 71, 27, width):
        L.append(
            f"{'':<23}{'paper without':>24}{'paper with':>24}"
            + "".join(f"{lab:>27}" for lab in chunk)
        )
        for ax in AXES:
            row = f"{AXIS_LABELS[ax]:<23}"
            for key in ("without", "with"):
                a = PAPER_TABLE2[key][ax]
                row += f"{a[0]:>8.4f}{a[1]:>8.4f}{a[2]:>8.4f}"
            for lab in chunk:
                s = m[lab].summary_ref.axis(ax)
                row += f"   {s.max:>8.4f}{s.min:>8.4f}{s.mean:>8.4f}"
            L.append(row)
    L.append("")
    return L


def _rmse_lines(m, width) -> list[str]:
    """RMSE per axis against truth and the reference instrument, beside the paper's."""
    L = []
    labels = list(m)
    L.append("RMSE per axis: T = against the true pose, R = against the reference instrument")
    for chunk in _chunks(labels, 44, 28, width):
        L.append(
            f"{'':<23}{'paper w/o':>10}{'paper with':>11}"
            + "".join(f"{lab + ' T':>19}{'R':>9}" for lab in chunk)
        )
        for ax in AXES:
            row = f"{AXIS_LABELS[ax]:<23}{PAPER_RMSE['without'][ax]:>10.3f}"
            row += f"{PAPER_RMSE['with'][ax]:>11.3f}"
            for lab in chunk:
                row += f"{m[lab].summary_truth.axis(ax).rmse:>19.4f}"
                row += f"{m[lab].summary_ref.axis(ax).rmse:>9.4f}"
            L.append(row)
        row = f"{'Total position (mm)':<23}{PAPER_TOTAL_MM['without']:>10.3f}"
        row += f"{PAPER_TOTAL_MM['with']:>11.3f}"
        for lab in chunk:
            row += f"{m[lab].summary_truth.position_rmse_mm:>19.4f}"
            row += f"{m[lab].summary_ref.position_rmse_mm:>9.4f}"
        L.append(row)
    return L


def _sweep_lines(sw, width) -> list[str]:
    """The speed sweep: position and orientation RMSE per speed and mode."""
    L = []
    L.append("")
    L.append("Speed sweep: total position RMSE (mm) / orientation RMSE (deg) against truth,")
    L.append("4 segments along the path")
    for chunk in _chunks(sw.labels, 12, 22, width):
        hdr = f"{'speed m/s':<12}"
        for lab in chunk:
            hdr += f"{lab:>22}"
        L.append(hdr)
        ks = [sw.labels.index(lab) for lab in chunk]
        row = f"{'static':<12}"
        for k in ks:
            sp, so = sw.static_position_rmse_mm[k], sw.static_orientation_rmse_deg[k]
            row += f"{sp:>13.4f} {so:>8.5f}"
        L.append(row)
        for i, v in enumerate(sw.speeds_mm_s):
            row = f"{v / 1000:<12.2f}"
            for k in ks:
                pos, ang = sw.position_rmse_mm[i, k], sw.orientation_rmse_deg[i, k]
                row += f"{pos:>13.4f} {ang:>8.5f}"
            L.append(row)
    if DEFAULT_MODE in sw.labels and np.any(np.isclose(sw.speeds_mm_s, 1000.0)):
        k = sw.labels.index(DEFAULT_MODE)
        i = int(np.flatnonzero(np.isclose(sw.speeds_mm_s, 1000.0))[0])
        ratio = sw.position_rmse_mm[i, k] / sw.static_position_rmse_mm[k]
        L.append(f"{DEFAULT_MODE} at 1 m/s / static: {ratio:.2f}x total position RMSE")
    return L


def save_accuracy_outputs(result: AccuracyResult, out_dir) -> list:
    """Write the report, fig. 10 and the speed-sweep figure into ``out_dir``.

    Returns
    -------
    list of Path
        ``truth.csv``, ``poses_none.csv`` and ``poses_<default mode>.csv`` (for
        ``dockpose evaluate`` and ``dockpose export tum``), ``accuracy_report.txt``,
        ``fig10_errors.png``, ``fig10_errors_truth.png``,
        ``speed_sweep.png`` (when a sweep was run).
    """
    import json
    from pathlib import Path

    from dockpose.io.poses_csv import write_poses, write_truth
    from dockpose.plots.wmps_figures import fig10_error_curves, speed_sweep_figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    p = out / "truth.csv"
    write_truth(p, result.truth.times_s, result.truth)
    paths.append(p)
    for lab in ("none", DEFAULT_MODE):
        if lab in result.modes:
            series = result.modes[lab].series
            rows, _ = _rows(series)
            p = out / f"poses_{lab}.csv"
            write_poses(p, series.times_s, rows, [str(s) for s in series.status])
            paths.append(p)
    p = out / "accuracy_report.txt"
    p.write_text(format_accuracy(result) + "\n")
    paths.append(p)
    shown = [lab for lab in ("none", "lagrange2", DEFAULT_MODE) if lab in result.modes]
    for suffix, attr, who in (
        ("", "errors_ref", "reference instrument"),
        ("_truth", "errors_truth", "true pose"),
    ):
        curves = {}
        for lab in shown:
            e = getattr(result.modes[lab], attr)
            curves[lab] = (e.times_s, e.d_rxryrz_deg, e.d_xyz_mm)
        paths.append(
            fig10_error_curves(
                out / f"fig10_errors{suffix}.png",
                curves,
                f"Paper 000 fig. 10: errors against the {who}, AGV at "
                f"{result.speed_mm_s / 1000:.2f} m/s (none = without synchronisation)",
            )
        )
    summary = {
        lab: {
            "truth": r.summary_truth.to_dict(),
            "reference": r.summary_ref.to_dict(),
            "max_lookahead_s": r.series.max_lookahead_s,
            "latency_bound_s": r.settings.effective_latency_s,
        }
        for lab, r in result.modes.items()
    }
    sw = result.sweep
    if sw is not None:
        paths.append(
            speed_sweep_figure(
                out / "speed_sweep.png",
                sw.speeds_mm_s,
                sw.labels,
                sw.position_rmse_mm,
                sw.orientation_rmse_deg,
                sw.static_position_rmse_mm,
            )
        )
        summary["speed_sweep"] = {
            "speeds_mm_s": sw.speeds_mm_s.tolist(),
            "labels": sw.labels,
            "position_rmse_mm": sw.position_rmse_mm.tolist(),
            "orientation_rmse_deg": sw.orientation_rmse_deg.tolist(),
            "static_position_rmse_mm": sw.static_position_rmse_mm.tolist(),
        }
    p = out / "accuracy_summary.json"
    p.write_text(json.dumps(summary, indent=1, default=lambda x: None if x != x else x))
    paths.append(p)
    return paths
