"""``dockpose stream echo`` and ``dockpose stream record``: watch or save a live pose stream."""

from __future__ import annotations

import math
from collections import Counter

import click


@click.group("stream")
def stream():
    """Live pose stream (the messages of ``wmps live`` / ``vision live``)."""


def _client_summary(by_status: Counter, counts: Counter, n_heartbeats: int) -> str:
    poses = ", ".join(f"{k} {v}" for k, v in sorted(by_status.items())) or "none"
    return (
        f"poses: {poses}; heartbeats {n_heartbeats}; gaps {counts['gaps']} "
        f"({counts['missing']} messages missing); undecodable {counts['bad']}"
    )


def _check(address: str) -> str:
    from dockpose.stream.transport import check_zmq_address

    return check_zmq_address(address, option="ADDRESS")


def _items(sub, timeout_s, stop):
    """Items of a subscription until ``stop`` is set or nothing came for ``timeout_s``."""
    import time

    last = time.monotonic()
    while not stop.is_set():
        item = sub.receive(0.2)
        if item is not None:
            last = time.monotonic()
            yield item
        elif timeout_s is not None and time.monotonic() - last > timeout_s:
            return


def _fmt(v, nd=2):
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


@stream.command("echo")
@click.argument("address")
@click.option("--timeout", type=float, default=None, help="Stop after this long without messages.")
@click.option("--plain", is_flag=True, help="One line per message instead of the live table.")
def echo(address, timeout, plain):
    """Show the stream at ADDRESS as a live table (one row per stream) until end or Ctrl-C."""
    from rich.console import Console
    from rich.live import Live
    from rich.table import Table

    from dockpose.cli.live_signals import stop_on_signals
    from dockpose.stream.client import Gap, Subscription

    _check(address)
    rows: dict[str, list] = {}
    by_status: Counter = Counter()
    n_hb = 0
    console = Console()

    def table() -> Table:
        t = Table(title=f"dockpose stream {address}")
        for c in ("stream", "seq", "kind", "status", "t_valid s", "x mm", "y mm", "z mm"):
            t.add_column(c, justify="right")
        for c in ("rx deg", "ry deg", "rz deg", "latency ms", "gaps"):
            t.add_column(c, justify="right")
        for name, r in sorted(rows.items()):
            t.add_row(name, *r)
        return t

    sub = Subscription(address)
    gaps: Counter = Counter()
    ended: set = set()
    try:
        with (
            stop_on_signals() as stop,
            Live(table(), console=console, refresh_per_second=10, transient=plain) as live,
        ):
            for item in _items(sub, timeout, stop):
                if isinstance(item, Gap):
                    gaps[item.stream] += 1
                    continue
                if item.kind == "pose":
                    by_status[str(item.status)] += 1
                elif item.kind == "heartbeat":
                    n_hb += 1
                t = item.t_mm or (None, None, None)
                e = item.euler_deg or (None, None, None)
                row = [str(item.seq), item.kind, str(item.status), _fmt(item.t_valid_s, 3)]
                row += [_fmt(v) for v in t] + [_fmt(v, 4) for v in e]
                row += [_fmt(item.latency_s * 1e3, 1), str(gaps[item.stream])]
                rows[item.stream] = row
                if plain:
                    console.print("  ".join([item.stream, *row]))
                else:
                    live.update(table())
                if item.kind == "end":
                    ended.add(item.stream)
                    if ended >= set(rows):
                        break
    finally:
        sub.close()
    click.echo(_client_summary(by_status, sub.counts, n_hb))


@stream.command("record")
@click.argument("address")
@click.option(
    "--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Poses CSV."
)
@click.option("--tum", "tum_path", default=None, type=click.Path(dir_okay=False), help="Also TUM.")
@click.option("--stream-id", "stream_id", default=None, help="Only this stream (default: all).")
@click.option("--timeout", type=float, default=None, help="Stop after this long without messages.")
def record(address, out_path, tum_path, stream_id, timeout):
    """Write the pose messages at ADDRESS as the spec's poses file until end or Ctrl-C.

    Columns: the seven pose columns, status, then stream, seq, quaternion,
    standard deviations, constraints used/rejected, residual and latency.
    Messages without a pose keep their row with empty pose fields.
    """
    import numpy as np

    from dockpose.cli.live_signals import stop_on_signals
    from dockpose.io.poses_csv import write_poses
    from dockpose.stream.client import Gap, Subscription

    _check(address)
    msgs = []
    by_status: Counter = Counter()
    n_hb = 0
    sub = Subscription(address, streams=[stream_id] if stream_id else ())
    ended: set = set()
    from dockpose.cli.progress import stage

    try:
        with stop_on_signals() as stop, stage(f"recording {address}", None, "poses") as advance:
            for item in _items(sub, timeout, stop):
                if isinstance(item, Gap):
                    continue
                if item.kind == "pose":
                    msgs.append(item)
                    by_status[str(item.status)] += 1
                    advance(1)
                elif item.kind == "heartbeat":
                    n_hb += 1
                elif item.kind == "end":
                    ended.add(item.stream)
                    if ended >= set(sub.last_seq):
                        break
    finally:
        sub.close()
    n = len(msgs)
    X = np.full((n, 6), np.nan)
    q = np.full((n, 4), np.nan)
    sd = np.full((n, 6), np.nan)
    for i, m in enumerate(msgs):
        if m.ok:
            X[i, :3], X[i, 3:], q[i] = m.t_mm, m.euler_deg, m.quat_wxyz
            if m.cov is not None:
                sd[i] = np.sqrt(np.maximum(np.diag(m.cov_6x6()), 0.0))
    times = np.array([m.t_valid_s for m in msgs], dtype=float)
    extra = {
        "stream": [m.stream for m in msgs],
        "seq": np.array([m.seq for m in msgs], dtype=int),
        "qw": q[:, 0],
        "qx": q[:, 1],
        "qy": q[:, 2],
        "qz": q[:, 3],
    }
    for j, c in enumerate(("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")):
        extra["sd_" + c] = sd[:, j]
    extra["n_used"] = np.array([m.quality.n_used for m in msgs], dtype=int)
    extra["n_rejected"] = np.array([m.quality.n_rejected for m in msgs], dtype=int)
    extra["residual"] = np.array([m.quality.residual for m in msgs], dtype=float)
    extra["latency_s"] = np.array([m.latency_s for m in msgs], dtype=float)
    write_poses(out_path, times, X, [str(m.status) for m in msgs], extra=extra)
    if tum_path:
        from dockpose.io.tum import write_tum

        write_tum(tum_path, times, X[:, :3], q, ok=np.array([m.ok for m in msgs], dtype=bool))
    click.echo(f"{_client_summary(by_status, sub.counts, n_hb)}; wrote {out_path}")
