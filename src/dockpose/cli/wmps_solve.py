"""``dockpose wmps solve`` and ``dockpose wmps locate``: poses and points from raw events."""

from __future__ import annotations

import click
import numpy as np

from dockpose.cli.viewer_option import rerun_option
from dockpose.errors import InputError


def _common_options(f):
    opts = [
        click.option(
            "--network",
            "network_path",
            type=click.Path(dir_okay=False),
            required=True,
            help="Network YAML (transmitters).",
        ),
        click.option(
            "--body",
            "body_path",
            type=click.Path(dir_okay=False),
            required=True,
            help="Body YAML (receivers in the BCS).",
        ),
        click.option(
            "--events",
            "events_path",
            type=click.Path(dir_okay=False),
            required=True,
            help="Events file (.csv or .parquet), spec columns time_s,receiver,transmitter,kind.",
        ),
        click.option(
            "--rate",
            type=click.FloatRange(min=0, min_open=True),
            default=20.0,
            show_default=True,
            help="Time nodes per second.",
        ),
        click.option(
            "--angle-sigma-arcsec",
            type=click.FloatRange(min=0, min_open=True),
            default=None,
            help="1-sigma head-angle noise of every transmitter, arcsec (default: the network "
            "file's angle_sigma_arcsec per transmitter, else 2).",
        ),
        click.option(
            "--sync-jitter-ns",
            type=click.FloatRange(min=0),
            default=None,
            help="1-sigma sync-event time jitter of every transmitter, ns (default: the network "
            "file's sync_jitter_ns per transmitter, else 10).",
        ),
        click.option("--skip-bad-rows", is_flag=True, help="Skip (and count) bad event rows."),
        click.option(
            "--reorder-window-ms",
            type=click.FloatRange(min=0),
            default=2.0,
            show_default=True,
            help="Event rows out of time order by up to this are put back in order (counted); "
            "larger disorder is an error naming the line.",
        ),
        click.option(
            "--start",
            type=float,
            default=None,
            help="First node, s (default: first event + the longest nominal revolution).",
        ),
        click.option(
            "--end", type=float, default=None, help="Last node time, s (default: last event)."
        ),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _load(network_path, body_path, events_path, skip_bad_rows, reorder_window_ms=2.0):
    """Read the three inputs and compute the head angles (spec rule)."""
    from dockpose.io.wmps_files import read_body, read_events, read_network
    from dockpose.wmps.angles import hits_from_events

    network = read_network(network_path)
    body = read_body(body_path)
    events, report = read_events(
        events_path,
        network,
        body,
        skip_bad_rows=skip_bad_rows,
        reorder_window_s=reorder_window_ms * 1e-3,
    )
    if len(events) == 0:
        raise InputError("no events to solve (the file has no data rows)", source=events_path)
    hits = hits_from_events(events, network)
    n_nosync = hits.dropped.get("no_sync_from_transmitter", 0)
    if n_nosync and not skip_bad_rows:
        n_tx = len(network)
        key = events.receiver_index * n_tx + events.transmitter_index
        has_sync = np.zeros(len(body) * n_tx, bool)
        has_sync[key[events.kind == 0]] = True
        lost = hits.dropped_event_index[~has_sync[key[hits.dropped_event_index]]]
        row = int(lost[0])
        raise InputError(
            f"missing sync: receiver '{body.receiver_ids[events.receiver_index[row]]}' has "
            f"plane hits of transmitter '{network.ids[events.transmitter_index[row]]}' but no "
            f"sync from it ({n_nosync} such hits, first at time_s={events.times_s[row]:.9f}; "
            "--skip-bad-rows drops them)",
            source=events_path,
            key="kind",
        )
    if len(hits) == 0:
        raise InputError(
            "no plane hit can be given a head angle (no sync/plane events)", source=events_path
        )
    return network, body, events, report, hits


def _noise(network, angle_sigma_arcsec, sync_jitter_ns):
    from dockpose.wmps.noise import ARCSEC_RAD, MeasurementNoise

    return MeasurementNoise.from_network(
        network,
        None if angle_sigma_arcsec is None else angle_sigma_arcsec * ARCSEC_RAD,
        None if sync_jitter_ns is None else sync_jitter_ns * 1e-9,
    )


#: Longest silence between two events that ``--start``/``--end`` may span by default, s.
#: A longer one is almost always a stray time stamp (a clock jump, a mistyped row), and
#: spanning it would make every node in it an empty epoch: the command says so instead.
MAX_EVENT_GAP_S = 60.0


def _nodes(events, network, rate, start, end, events_path):
    from dockpose.wmps.sync import node_times

    t0 = float(events.times_s[0]) + max(tx.period_s for tx in network) if start is None else start
    t1 = float(events.times_s[-1]) if end is None else end
    t = events.times_s[(events.times_s >= t0 - MAX_EVENT_GAP_S) & (events.times_s <= t1)]
    gaps = np.diff(t)
    if len(gaps) and gaps.max() > MAX_EVENT_GAP_S:
        k = int(np.argmax(gaps))
        raise InputError(
            f"no event for {gaps[k]:.6g} s between time_s {t[k]:.6f} and {t[k + 1]:.6f} "
            f"(over {MAX_EVENT_GAP_S:g} s): a stray time stamp or two recordings; "
            "solve each part with --start/--end",
            source=str(events_path),
            key="time_s",
        )
    if t1 < t0:
        raise InputError(f"no time nodes: start {t0:.6f} s is after end {t1:.6f} s", key="--start")
    return node_times(t0, t1, rate)


def _drop_text(hits, report) -> str:
    parts = [f"{report.n_skipped} bad rows skipped"]
    if report.n_reordered:
        parts.append(f"{report.n_reordered} rows restored to time order")
    if hits.n_dropped:
        why = ", ".join(f"{k} {v}" for k, v in hits.dropped.items() if v)
        parts.append(f"{hits.n_dropped} plane hits without an angle ({why})")
    if hits.n_bridged:
        parts.append(f"{hits.n_bridged} hits across a missing sync")
    return "; ".join(parts)


@click.command("solve")
@_common_options
@click.option(
    "--out", "out_path", type=click.Path(dir_okay=False), required=True, help="Poses CSV to write."
)
@click.option(
    "--method",
    type=click.Choice(["manifold", "paper"]),
    default=None,
    help="Single-epoch refinement for --sync none/lagrange1/lagrange2: LM on SO(3) x R^3 "
    "(manifold, the default) or the paper's 12 unknowns + orthogonality penalty.",
)
@click.option(
    "--tum",
    "tum_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write a TUM trajectory (s, m, quaternion).",
)
@click.option(
    "--sync",
    type=click.Choice(["none", "lagrange1", "lagrange2", "motion"]),
    default="motion",
    show_default=True,
    help=(
        "Transmitter synchronisation: motion = pose + twist from every hit at its own time "
        "(default); lagrange1/2 = the paper's angle re-timing; none = latest revolution "
        "taken as simultaneous."
    ),
)
@click.option(
    "--latency",
    type=click.FloatRange(min=0),
    default=None,
    help="Real-time (causal) path with this look-ahead, s (0: strictly causal); "
    "default: smoothing.",
)
@click.option(
    "--noise-scale",
    type=click.Choice(["model", "run"]),
    default="model",
    show_default=True,
    help="model: gate and covariance from the noise model as given (the run's variance "
    "factor is reported); run: the run's robust variance factor applied to both.",
)
@click.option(
    "--no-reject",
    is_flag=True,
    help="Do not reject gross errors: a pose failing the chi-square gate is reported bad_fit.",
)
@click.option(
    "--diagnostics",
    "diagnostics_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write the per receiver-transmitter account (hits removed, constraints "
    "rejected) as CSV.",
)
@rerun_option("transmitters, receivers, poses and covariance ellipsoids")
def solve(
    network_path,
    body_path,
    events_path,
    rate,
    angle_sigma_arcsec,
    sync_jitter_ns,
    skip_bad_rows,
    reorder_window_ms,
    start,
    end,
    out_path,
    method,
    tum_path,
    sync,
    latency,
    noise_scale,
    no_reject,
    diagnostics_path,
    rerun_target,
):
    """Measure the body pose (BCS -> GCS) at time nodes from raw wMPS events.

    Every mode goes through the same pipeline: hit filter, constraints,
    robust estimate, chi-square gate against the noise model.  Writes the
    spec's poses CSV (seven pose columns, then status, quaternion, quality and
    standard deviations) and prints a one-line summary.
    """
    from dockpose.io.wmps_poses import write_pair_diagnostics, write_wmps_poses
    from dockpose.wmps.pipeline import MeasureSettings, measure_poses
    from dockpose.wmps.robust import GateSettings

    if method is not None and sync == "motion":
        raise InputError(
            "--method chooses the single-epoch solver of --sync none/lagrange1/lagrange2; "
            "--sync motion fits pose + twist over a window instead",
            key="--method",
        )
    causal = latency is not None
    settings = MeasureSettings.default(
        causal=causal,
        latency_s=latency or 0.0,
        mode=sync,
        method=method or "manifold",
        noise_scale=noise_scale,
        gate=GateSettings(reject=not no_reject),
    )
    network, body, events, report, hits = _load(
        network_path, body_path, events_path, skip_bad_rows, reorder_window_ms
    )
    noise = _noise(network, angle_sigma_arcsec, sync_jitter_ns)
    nodes = _nodes(events, network, rate, start, end, events_path)
    from dockpose.cli.progress import compile_note, stage
    from dockpose.io.common import check_writable

    for path in (out_path, tum_path, diagnostics_path):
        if path:
            check_writable(path)

    with stage("solving", len(nodes), "nodes", first_note=compile_note("wmps")) as advance:
        done = 0

        def completed(k):  # measure_poses reports the count done so far
            nonlocal done
            advance(k - done)
            done = k

        poses = measure_poses(hits, network, body, nodes, settings, noise, progress=completed)
    write_wmps_poses(out_path, poses, tum_path)
    if diagnostics_path:
        write_pair_diagnostics(diagnostics_path, poses.pairs)
    if rerun_target:
        from dockpose.viewer import RerunViewer, log_wmps

        viewer = RerunViewer(rerun_target, "dockpose wmps solve")
        log_wmps(viewer, poses, network, body)
        viewer.close()
    path = "smoothing" if not causal else f"causal latency {latency:g} s"
    extra = f", method {settings.method.value}" if sync != "motion" else ""
    click.echo(f"{poses.summary()}; {path}{extra}; {_drop_text(hits, report)}; wrote {out_path}")


@click.command("locate")
@_common_options
@click.option(
    "--out", "out_path", type=click.Path(dir_okay=False), required=True, help="Points CSV to write."
)
def locate(
    network_path,
    body_path,
    events_path,
    rate,
    angle_sigma_arcsec,
    sync_jitter_ns,
    skip_bad_rows,
    reorder_window_ms,
    start,
    end,
    out_path,
):
    """GCS coordinates of every receiver at time nodes (>= 2 transmitters each).

    Writes one row per node per receiver: time_s, receiver, x/y/z (mm), their
    standard deviations, residual RMS, planes and transmitters used, status.
    """
    from dockpose.io.points_csv import write_points_csv
    from dockpose.wmps.locate import locate_points

    network, body, events, report, hits = _load(
        network_path, body_path, events_path, skip_bad_rows, reorder_window_ms
    )
    nodes = _nodes(events, network, rate, start, end, events_path)
    noise = _noise(network, angle_sigma_arcsec, sync_jitter_ns)
    from dockpose.cli.progress import stage
    from dockpose.io.common import check_writable

    check_writable(out_path)
    with stage(f"locating {len(body)} receivers at {len(nodes)} nodes", None):
        pts = locate_points(hits, network, nodes, noise=noise, n_receivers=len(body))
    n = write_points_csv(
        out_path,
        pts.times_s,
        pts.receiver_ids,
        pts.x_gcs_mm,
        pts.std_mm(),
        pts.rms_mm,
        pts.n_planes,
        pts.n_transmitters,
        pts.status,
    )
    ok = int(pts.ok.sum())
    click.echo(
        f"located {ok}/{n} receiver-nodes ({len(nodes)} nodes x {len(body)} receivers); "
        f"{_drop_text(hits, report)}; wrote {out_path}"
    )
