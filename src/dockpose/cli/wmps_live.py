"""``dockpose wmps replay`` and ``dockpose wmps live``: raw events over UDP, poses over ZeroMQ."""

from __future__ import annotations

import math
from pathlib import Path

import click

from dockpose.cli.viewer_option import rerun_option
from dockpose.errors import InputError

DEFAULT_NETWORK = "wmps/table1_roof_network.yaml"
DEFAULT_BODY = "wmps/table3_body.yaml"
_FILE = click.Path(dir_okay=False)


def _speed(text: str) -> float:
    if text.strip().lower() == "max":
        return math.inf
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (v > 0 and math.isfinite(v)):
        raise InputError(f"expected a positive number or 'max', got {text!r}", key="--speed")
    return v


def _merged_body(bodies: list):
    """One Body holding the receivers of several (for reading a multi-body events file)."""
    import numpy as np

    from dockpose.wmps.body import Body

    ids = [r for b in bodies for r in b.receiver_ids]
    return Body(ids, np.concatenate([b.positions_bcs_mm for b in bodies]))


def docking_events(start_distance_m: float, seed: int):
    """Raw events of paper 000 5.2 (experiment 2) simulated from ``start_distance_m`` out."""
    import numpy as np

    from dockpose.configs import config_path
    from dockpose.experiments.docking import docking_trajectory
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.wmps.simulate import simulate_events

    if not 0.5 <= start_distance_m <= 40.0:
        raise InputError("must lie in 0.5..40 m", key="--start-distance")
    net = read_network(config_path(DEFAULT_NETWORK))
    body = read_body(config_path(DEFAULT_BODY))
    traj, _target = docking_trajectory(start_distance_m * 1000.0)
    t_end = traj.base.t_end_s + 2.0
    sim = simulate_events(net, body, traj, 0.0, t_end, rng=np.random.default_rng(seed))
    return sim.events


@click.command("replay")
@click.argument("events_path", required=False, type=_FILE)
@click.option("--to", "address", required=True, help="Destination udp://HOST:PORT.")
@click.option(
    "--network", "network_path", type=_FILE, default=None, help="Network YAML (ids of the file)."
)
@click.option(
    "--body", "body_paths", type=_FILE, multiple=True, help="Body YAML (repeat for several bodies)."
)
@click.option(
    "--experiment",
    type=click.Choice(["docking"]),
    default=None,
    help="Instead of EVENTS: simulate paper 000's experiment 2 (the docking approach).",
)
@click.option(
    "--start-distance",
    type=float,
    default=2.0,
    show_default=True,
    help="--experiment docking: initial tracker-target distance, m.",
)
@click.option("--speed", default="1", show_default=True, help="Times real time, or 'max'.")
@click.option("--loss", type=float, default=0.0, help="Probability a datagram is lost.")
@click.option("--burst-ms", type=float, default=0.0, help="Loss bursts of this length, ms.")
@click.option("--bursts-per-s", type=float, default=1.0, show_default=True, help="Mean burst rate.")
@click.option("--duplicate", type=float, default=0.0, help="Probability a datagram is doubled.")
@click.option("--reorder", type=float, default=0.0, help="Probability a datagram is delayed.")
@click.option("--seed", type=int, default=1, show_default=True, help="Seed of the faults.")
@click.option(
    "--batch-ms", type=float, default=1.0, show_default=True, help="Data time per datagram, ms."
)
@click.option("--sender-id", type=int, default=1, show_default=True, help="Header sender id.")
@click.option("--end", "end_s", type=float, default=None, help="Stop at this data time, s.")
def replay(
    events_path,
    address,
    network_path,
    body_paths,
    experiment,
    start_distance,
    speed,
    loss,
    burst_ms,
    bursts_per_s,
    duplicate,
    reorder,
    seed,
    batch_ms,
    sender_id,
    end_s,
):
    """Play an events file to udp://HOST:PORT as hardware would (the stand-in for it).

    Events go out in time order in datagrams of at most --batch-ms of data time,
    each when its last event has happened (--speed times real time), with the
    faults asked for.  Ends with one summary line.
    """
    from dockpose.stream.sources import Faults, replay_events
    from dockpose.stream.transport import parse_udp_address

    parse_udp_address(address, option="--to")
    s = _speed(speed)
    try:
        faults = Faults(loss, burst_ms, bursts_per_s, duplicate, reorder)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if (events_path is None) == (experiment is None):
        raise InputError("give an EVENTS file or --experiment docking (one of them)")
    if experiment == "docking":
        events = docking_events(start_distance, seed)
    else:
        from dockpose.configs import config_path
        from dockpose.io.wmps_files import read_body, read_events, read_network

        net = read_network(network_path or config_path(DEFAULT_NETWORK))
        bodies = [read_body(p) for p in body_paths] or [read_body(config_path(DEFAULT_BODY))]
        events, _ = read_events(events_path, net, _merged_body(bodies))
    if end_s is not None:
        events = events.select(events.times_s <= end_s)
    from dockpose.cli.live_signals import stop_on_signals
    from dockpose.cli.progress import stage

    span_s = float(events.times_s[-1] - events.times_s[0]) if len(events) else 0.0
    with (
        stop_on_signals() as stop,  # Ctrl-C: stop cleanly, END is still sent
        stage(f"replaying {span_s:.1f} s of events", None, "datagrams") as advance,
    ):
        counts = replay_events(
            events,
            address,
            s,
            faults,
            seed=seed,
            batch_s=batch_ms * 1e-3,
            sender_id=sender_id,
            stop=stop,
            progress=lambda _t: advance(1),
        )
    dropped = counts["lost"] + counts["burst_lost"]
    verb = "stopped after" if stop.is_set() else "replayed"
    click.echo(
        f"{verb} {counts['events']} events in {counts['datagrams']} datagrams to {address}: "
        f"sent {counts['sent']}, lost {dropped} (bursts {counts['burst_lost']}), "
        f"duplicated {counts['duplicated']}, reordered {counts['reordered']}"
    )


def _body_specs(body_paths) -> dict:
    """``[NAME=]PATH`` options -> {stream id: path}; the id defaults to the file stem."""
    out: dict[str, Path] = {}
    for spec in body_paths:
        name, sep, path = spec.partition("=")
        if not sep:
            name, path = Path(spec).stem, spec
        if not name or name in out:
            raise InputError(f"body stream id {name!r} empty or used twice", key="--body")
        out[name] = Path(path)
    return out


@click.command("live")
@click.option("--network", "network_path", type=_FILE, required=True, help="Network YAML.")
@click.option(
    "--body",
    "body_specs",
    multiple=True,
    required=True,
    help="[NAME=]Body YAML; repeat for several bodies (stream id: NAME or the file stem).",
)
@click.option("--listen", required=True, help="udp://HOST:PORT to receive event datagrams on.")
@click.option("--publish", required=True, help="ZeroMQ endpoint to publish poses on (tcp://...).")
@click.option("--record", "record_dir", default=None, help="Record input and poses (Parquet) here.")
@click.option("--rate", type=float, default=20.0, show_default=True, help="Nodes per second.")
@click.option(
    "--latency",
    type=float,
    default=0.0,
    show_default=True,
    help="Look-ahead past each node, s (0: causal; > 0: bounded-latency smoothing).",
)
@click.option(
    "--sync",
    type=click.Choice(["motion", "lagrange1"]),
    default="motion",
    show_default=True,
    help="Causal synchronisation: pose + twist over 0.3 s, or the paper's re-timing.",
)
@click.option(
    "--max-lag",
    type=float,
    default=0.5,
    show_default=True,
    help="A node not solved within this wall time of its data is published as 'late'.",
)
@click.option("--hwm", type=int, default=1000, show_default=True, help="Send high-water mark.")
@click.option("--exit-on-end", is_flag=True, help="Stop when the sender says END.")
@click.option("--duration", type=float, default=None, help="Stop after this many seconds.")
@rerun_option("the transmitters, each body's receivers, poses and covariance ellipsoids")
def live(
    network_path,
    body_specs,
    listen,
    publish,
    record_dir,
    rate,
    latency,
    sync,
    max_lag,
    hwm,
    exit_on_end,
    duration,
    rerun_target,
):
    """Solve body poses live from UDP event datagrams; publish them on ZeroMQ.

    Causal: each node is solved as soon as the data clock passes it (plus
    --latency); several bodies on one network, one stream each.  Ctrl-C ends
    it cleanly with one summary line.
    """
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.stream.transport import PosePublisher, UdpEventReceiver, check_zmq_address
    from dockpose.stream.wmps_engine import DEFAULT_GUARD_S, WmpsLiveEngine, live_settings
    from dockpose.stream.wmps_live import WmpsLiveService, summary_line

    check_zmq_address(publish)
    paths = _body_specs(body_specs)
    network = read_network(network_path)
    bodies = {name: read_body(p) for name, p in paths.items()}
    settings = live_settings(sync, latency)
    engine = WmpsLiveEngine(network, bodies, rate, settings)
    click.echo("loading the solver (a first run compiles it: about a minute)", err=True)
    _warm_up()
    recorder = None
    if record_dir:
        from dockpose.io.live_record import LiveRecorder

        recorder = LiveRecorder(
            record_dir,
            network_path,
            paths,
            {"rate_hz": rate, "mode": sync, "latency_s": latency, "guard_s": DEFAULT_GUARD_S},
        )
    receiver = UdpEventReceiver(listen)
    publisher = PosePublisher(publish, hwm=hwm)
    viewer = None
    if rerun_target:
        from dockpose.viewer import RerunViewer

        viewer = RerunViewer(rerun_target, "dockpose wmps live")
        viewer.transmitters(network)
        for name, body in bodies.items():
            viewer.body_points(name, body.positions_bcs_mm, body.receiver_ids)
    service = WmpsLiveService(
        engine,
        receiver,
        publisher,
        recorder,
        max_lag_s=max_lag,
        exit_on_end=exit_on_end,
        on_message=None if viewer is None else viewer.message,
    )
    # after the service's set-up (its garbage collection before the freeze): a sender
    # that starts on this line finds the loop ready
    click.echo(
        f"listening on {receiver.address}, publishing on {publisher.address}; "
        f"streams {', '.join(bodies)}; sync {sync}, latency {latency:g} s, {rate:g} Hz",
        err=True,
    )
    from dockpose.cli.live_signals import stop_on_signals

    try:
        with stop_on_signals() as stop:
            summary = service.run(
                stop=stop,
                duration_s=duration,
                status=lambda now: click.echo("live: " + summary_line(now), err=True),
            )
    finally:
        receiver.close()
        publisher.close()
        if viewer is not None:
            viewer.close()
    click.echo(summary_line(summary))


def _warm_up() -> None:
    """Compile (first run) or load the solver's kernels before the first datagram arrives.

    Solves a few nodes of a second of experiment 2's simulated events with the
    built-in Table 1 network and Table 3 body: the kernels depend on the types,
    not on the network, so the first live node costs no compile time.
    """
    import numpy as np

    from dockpose.configs import config_path
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.stream import datagrams
    from dockpose.stream.wmps_engine import WmpsLiveEngine, live_settings
    from dockpose.stream.wmps_live import node_messages

    events = docking_events(1.0, seed=1)
    events = events.select(events.times_s < 1.0)
    net = read_network(config_path(DEFAULT_NETWORK))
    body = read_body(config_path(DEFAULT_BODY))
    engine = WmpsLiveEngine(net, {"warm-up": body}, 20.0, live_settings())
    # the datagram decoder's kernel as well, and the pose messages' rotation test
    first = events.select(np.arange(min(len(events.times_s), datagrams.MAX_EVENTS)))
    rx_ids, tx_ids = np.asarray(first.receiver_ids), np.asarray(first.transmitter_ids)
    payload = datagrams.encode(
        0, 0, 0, first.times_s, rx_ids[first.receiver_index],
        tx_ids[first.transmitter_index], first.kind,
    )  # fmt: skip
    datagrams.decode(payload)
    engine.add_event_table(events)
    results = [engine.solve("warm-up", t) for t in engine.ready_nodes()[:4]]
    node_messages(results, [0] * len(results), 0.0, [0] * len(results))
