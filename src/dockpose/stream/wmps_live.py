"""The wMPS live service: UDP event datagrams in, one pose message per body and node out.

One thread, one loop: read the datagrams waiting on the socket, and after each
one feed it to :class:`~dockpose.stream.wmps_engine.WmpsLiveEngine`, solve
every node it made ready and publish one message per body.  A node whose
trigger datagram is older than ``max_lag_s`` when its turn comes (the service
fell behind) is published as ``late`` without a pose, so nothing stale is ever
published as ok.  Without input, every stream gets a heartbeat every
``heartbeat_s``.  A sender restart (new session) resets the engine.  On
stop, or on the sender's END datagram with ``exit_on_end``, every stream gets
an end-of-stream message with the run's counts.

:func:`resolve_recording` feeds a recording's input to a fresh engine in the
recorded order: the same nodes become ready after the same datagrams, so its
ok poses are those the live run published, bit for bit.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from dockpose.status import Status
from dockpose.stream.messages import PoseMessage, Quality, pose_fields_many
from dockpose.stream.wmps_engine import InputOrder, NodeResult, WmpsLiveEngine


def node_messages(results, seqs, t_pub: float, n_gaps) -> list[PoseMessage]:
    """The pose messages of one node's results (one per body), published at ``t_pub``:
    the rotations of the ok ones converted in one call (:func:`pose_fields_many`)."""
    ok = [k for k, r in enumerate(results) if r.status is Status.OK]
    fields = [{}] * len(results)
    if ok:
        many = pose_fields_many(
            [results[k].R_body2gcs for k in ok],
            [results[k].t_mm for k in ok],
            [results[k].cov_user for k in ok],
        )
        for k, f in zip(ok, many, strict=True):
            fields[k] = f
    out = []
    for r, seq, gaps, f in zip(results, seqs, n_gaps, fields, strict=True):
        lat = t_pub - r.last_arrival_s if math.isfinite(r.last_arrival_s) else math.nan
        out.append(
            PoseMessage(
                kind="pose",
                stream=r.body,
                seq=seq,
                t_valid_s=r.t_node_s,
                t_published_s=t_pub,
                status=r.status,
                frame="BCS2GCS",
                quality=Quality(r.n_used, r.n_rejected, r.rms_mm, "mm", gaps),
                latency_s=lat,
                **f,
            )
        )
    return out


class EpochCollector:
    """Python's cyclic garbage collector run between epochs instead of inside them.

    The collector's automatic passes (every 700 net allocations of container
    objects) fall wherever the count runs out, often inside a node's solve: a
    pause of 0.3-6 ms on the latency of the poses waiting for it.  While the
    service runs (:meth:`start` ... :meth:`stop`), what the warm-up left is moved
    to the permanent generation (``gc.freeze``: never scanned again), the automatic
    thresholds are raised to a backstop, and :meth:`after_epoch`, called once a
    node's messages are out, runs the collection the default thresholds would
    have run by then (the same generations, as often): the pause then falls in
    the wait for the next node's data.
    """

    BACKSTOP = (50_000, 50, 50)
    # the collector is the process's: the first service started saves and sets it, the
    # last one stopped restores it (tests run several services in one process)
    _running = 0
    _defaults = None

    def __init__(self):
        self._saved = None

    def start(self) -> None:
        if self._saved is not None:
            return
        cls = EpochCollector
        if cls._running == 0:
            cls._defaults = gc.get_threshold()
            gc.collect()
            gc.freeze()
            gc.set_threshold(*self.BACKSTOP)
        cls._running += 1
        self._saved = cls._defaults

    def after_epoch(self) -> None:
        saved = self._saved
        if saved is None or not saved[0]:
            return
        c0, c1, c2 = gc.get_count()
        if c0 < saved[0]:
            return
        gen = 2 if c2 >= saved[2] and c1 >= saved[1] else 1 if c1 >= saved[1] else 0
        gc.collect(gen)

    def stop(self) -> None:
        if self._saved is None:
            return
        self._saved = None
        cls = EpochCollector
        cls._running -= 1
        if cls._running == 0:
            gc.set_threshold(*cls._defaults)
            gc.unfreeze()


@dataclass
class LiveCounts:
    """What a live run did (the summary line and the end-of-stream message)."""

    poses: Counter = field(default_factory=Counter)  # by status
    heartbeats: int = 0
    datagrams: int = 0
    events: int = 0
    unknown_ids: int = 0
    restarts: int = 0
    late_events: int = 0  # arrived after their time had been processed (dropped)
    clocks: int = 0  # datagrams of no event that reported the sender's clock

    def summary(self, receiver=None, publisher=None) -> dict:
        out = {
            "poses": dict(self.poses),
            "heartbeats": self.heartbeats,
            "datagrams": self.datagrams,
            "events": self.events,
            "unknown_id_events": self.unknown_ids,
            "late_events": self.late_events,
            "restarts": self.restarts,
            "clock_datagrams": self.clocks,
        }
        if receiver is not None:
            dropped = dict(receiver.dropped)
            lost = receiver.tracker.n_lost()
            if lost:
                dropped["lost"] = lost
            out["dropped"] = dropped
            out["gaps"] = int(receiver.tracker.counts["gaps"])
            out["reordered"] = int(receiver.tracker.counts["reordered"])
        if publisher is not None:
            out["published"] = publisher.n_sent
        return out


def summary_line(summary: dict) -> str:
    """One line: poses by status, datagrams dropped by reason, gaps."""
    poses = ", ".join(f"{k} {v}" for k, v in sorted(summary.get("poses", {}).items())) or "none"
    dropped = summary.get("dropped", {})
    drop = ", ".join(f"{k} {v}" for k, v in sorted(dropped.items()) if v) or "none"
    return (
        f"poses: {poses}; heartbeats {summary.get('heartbeats', 0)}; "
        f"datagrams {summary.get('datagrams', 0)}, dropped: {drop}; "
        f"input gaps {summary.get('gaps', 0)}, reordered {summary.get('reordered', 0)}, "
        f"late events {summary.get('late_events', 0)}, "
        f"sender restarts {summary.get('restarts', 0)}"
    )


class WmpsLiveService:
    """The live loop (module docstring).

    Parameters
    ----------
    engine : WmpsLiveEngine
    receiver : UdpEventReceiver
    publisher : PosePublisher
    recorder : LiveRecorder, optional
    max_lag_s : float
        A node not solved within this wall time of becoming ready is ``late``.
    heartbeat_s : float
    exit_on_end : bool
        Stop after the sender's END datagram.
    on_message : callable, optional
        Called with every message published (tests, the terminal table).
    """

    def __init__(
        self,
        engine: WmpsLiveEngine,
        receiver,
        publisher,
        recorder=None,
        max_lag_s: float = 0.5,
        heartbeat_s: float = 0.2,
        exit_on_end: bool = False,
        on_message=None,
    ):
        self.engine = engine
        self.receiver = receiver
        self.publisher = publisher
        self.recorder = recorder
        self.max_lag_s = float(max_lag_s)
        self.heartbeat_s = float(heartbeat_s)
        self.exit_on_end = exit_on_end
        self.on_message = on_message
        self.counts = LiveCounts()
        self.seq = dict.fromkeys(engine.names, 0)
        self.last_pub = dict.fromkeys(engine.names, -math.inf)
        self.gaps_seen = dict.fromkeys(engine.names, 0)
        self.input_index = 0
        self.order = InputOrder()
        self.collector = EpochCollector()
        # now, not at the first datagram: the full collection before the freeze takes
        # a few hundred ms in a process that has loaded the solver
        self.collector.start()
        self._published_node = False

    def _publish(self, msg: PoseMessage) -> None:
        self.publisher.publish(msg)
        self.seq[msg.stream] += 1
        self.last_pub[msg.stream] = time.monotonic()
        if self.recorder is not None:
            self.recorder.message(msg, self.input_index)
        if self.on_message is not None:
            self.on_message(msg)

    def _gaps(self, stream: str) -> int:
        lost = self.receiver.tracker.n_lost()
        new = lost - self.gaps_seen[stream]
        self.gaps_seen[stream] = lost
        return max(new, 0)

    def _solve_ready(self, trigger_arrival_s: float) -> None:
        nodes = self.engine.ready_nodes()
        # A node's messages go out together after its last body, their rotations in
        # one conversion: scipy's cost is per call (about 0.2 ms with the message),
        # and at 200 Hz x 4 one call per body cost more of the core than waiting for
        # the other bodies' solves (0.5 ms each) saved in latency: with the core 70-80 %
        # busy the service then took longer to catch up after a stall (BENCHMARKS.md,
        # "Session 7 merged: checks on the final code").
        names = self.engine.names
        for t_node in nodes:
            results = []
            for body in names:
                if time.time() - trigger_arrival_s > self.max_lag_s:
                    self.engine.skip(body, t_node)
                    results.append(NodeResult(body, t_node, Status.LATE))
                else:
                    results.append(self.engine.solve(body, t_node))
            self._publish_results(results)
            self._published_node = True

    def _publish_results(self, results) -> None:
        names = [r.body for r in results]
        msgs = node_messages(
            results, [self.seq[b] for b in names], time.time(), [self._gaps(b) for b in names]
        )
        for r, msg in zip(results, msgs, strict=True):
            self.counts.poses[str(r.status)] += 1
            self._publish(msg)

    def _heartbeats(self) -> None:
        now = time.monotonic()
        for body in self.engine.names:
            if now - self.last_pub[body] >= self.heartbeat_s:
                clock = self.engine.data_clock_s
                self._publish(
                    PoseMessage(
                        "heartbeat",
                        body,
                        self.seq[body],
                        clock if math.isfinite(clock) else math.nan,
                        time.time(),
                        Status.NO_DATA,
                    )
                )
                self.counts.heartbeats += 1

    def handle(self, dg, arrival_s: float, tag: str) -> None:
        """Feed one accepted datagram, then solve and publish what it made ready."""
        if tag == "restart":
            self.engine.reset()
            self.counts.restarts += 1
        if len(dg):
            self.counts.datagrams += 1
            self.counts.events += len(dg)
            if self.recorder is not None:
                self.recorder.datagram(self.input_index, arrival_s, dg, tag)
            complete = self.order.accept(dg.sender_id, dg.session, dg.seq)
            self.counts.unknown_ids += self.engine.add_datagram(dg, arrival_s, complete)
            self.input_index += 1
            self._solve_ready(arrival_s)
            self.counts.late_events = self.engine.late_events()
        elif dg.clock_s == dg.clock_s:  # no events, the sender's clock (not NaN)
            self.counts.clocks += 1
            if self.order.accept(dg.sender_id, dg.session, dg.seq):
                self.engine.add_clock(dg.clock_s)
                self._solve_ready(arrival_s)

    def run(
        self,
        stop: threading.Event | None = None,
        duration_s: float | None = None,
        status=None,
        status_every_s: float = 5.0,
    ) -> dict:
        """Serve until ``stop`` is set, ``duration_s`` passes or (``exit_on_end``) END.

        ``status(summary)``, if given, is called every ``status_every_s`` of wall
        time with the counts so far (what :func:`summary_line` prints), so that a
        terminal shows the service is alive between its first and last line.

        Returns the summary (also sent in every stream's end-of-stream message).
        """
        stop = stop or threading.Event()
        t_end = math.inf if duration_s is None else time.monotonic() + duration_s
        next_status = time.monotonic() + status_every_s
        ended = False
        try:
            while not stop.is_set() and time.monotonic() < t_end and not ended:
                if status is not None and time.monotonic() >= next_status:
                    status(self.counts.summary(self.receiver, self.publisher))
                    next_status = time.monotonic() + status_every_s
                ended = self.serve(timeout_s=0.01)
        finally:
            summary = self.finish()
        return summary

    def serve(self, timeout_s: float) -> bool:
        """One pass of the loop: the datagrams that arrive within ``timeout_s`` (and those
        already queued) handled, heartbeats, and the garbage collector's turn once a node
        is out (:class:`EpochCollector`).  True once the sender's END datagram was
        handled with ``exit_on_end``."""
        ended = False
        for dg, t_arr, tag in self.receiver.receive(timeout_s=timeout_s):
            self.handle(dg, t_arr, tag)
            if dg.end and self.exit_on_end:
                ended = True
                break
        self._heartbeats()
        if self._published_node:
            self._published_node = False
            self.collector.after_epoch()
        return ended

    def finish(self) -> dict:
        """Send end-of-stream on every stream, close the recording; returns the summary."""
        self.collector.stop()
        summary = self.counts.summary(self.receiver, self.publisher)
        for body in self.engine.names:
            clock = self.engine.data_clock_s
            self._publish(
                PoseMessage(
                    "end",
                    body,
                    self.seq[body],
                    clock if math.isfinite(clock) else math.nan,
                    time.time(),
                    Status.NO_DATA,
                    summary=summary,
                )
            )
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        return summary


def resolve_recording(recording) -> list[NodeResult]:
    """Solve a recording's input again, as the live run did (module docstring).

    The recorded datagrams are fed in their arrival order to a fresh engine;
    the nodes the live run published as ``late`` are skipped again (solving
    them would change the tracking state the later nodes start from), so
    every ok pose of the run comes out bit for bit.

    Parameters
    ----------
    recording : dockpose.io.live_record.Recording

    Returns
    -------
    list of NodeResult
        Every node of every body, in the order the live run published them.
    """
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.stream.wmps_engine import live_settings
    from dockpose.wmps.observations import KIND_CODES

    st = recording.settings
    network = read_network(recording.network_path)
    bodies = {name: read_body(p) for name, p in recording.body_paths.items()}
    engine = WmpsLiveEngine(
        network,
        bodies,
        float(st["rate_hz"]),
        live_settings(st["mode"], float(st["latency_s"])),
        guard_s=float(st["guard_s"]),
    )
    msgs = recording.messages.to_pydict()
    late = {
        (s, round(t, 9))
        for s, t, k, status in zip(
            msgs["stream"], msgs["t_valid_s"], msgs["kind"], msgs["status"], strict=True
        )
        if k == "pose" and status == str(Status.LATE)
    }
    tab = recording.inputs
    idx = np.asarray(tab.column("input_index").to_numpy())
    header = [tab.column(k).to_pylist() for k in ("sender", "session", "seq")]
    order = InputOrder()
    times = np.asarray(tab.column("time_s").to_numpy(), dtype=float)
    rx = tab.column("receiver").to_pylist()
    tx = tab.column("transmitter").to_pylist()
    tags = tab.column("tag").to_pylist()
    arrival = np.asarray(tab.column("arrival_s").to_numpy(), dtype=float)
    kinds = np.array([KIND_CODES[k] for k in tab.column("kind").to_pylist()], dtype=np.int8)
    cuts = np.flatnonzero(np.diff(idx)) + 1
    starts = np.concatenate([[0], cuts]) if len(idx) else np.zeros(0, int)
    ends = np.concatenate([cuts, [len(idx)]]) if len(idx) else np.zeros(0, int)
    out = []
    for a, b in zip(starts, ends, strict=True):
        if tags[a] == "restart":
            engine.reset()
        complete = order.accept(header[0][a], header[1][a], header[2][a])
        engine.add_events(
            times[a:b], rx[a:b], tx[a:b], kinds[a:b], float(arrival[a]), complete=complete
        )
        for t_node in engine.ready_nodes():
            for body in engine.names:
                if (body, round(t_node, 9)) in late:
                    engine.skip(body, t_node)
                    out.append(NodeResult(body, t_node, Status.LATE))
                else:
                    out.append(engine.solve(body, t_node))
    return out
