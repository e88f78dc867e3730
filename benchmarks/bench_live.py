"""Live measurement on loopback: latency, missed epochs, CPU and memory (issue 12).

wMPS: the Table 1 network (10 roof transmitters) and Table 3 bodies (6
receivers each) on experiment 2's approach line; the raw events are simulated,
then replayed in real time as UDP datagrams by a separate process into the
live service (this process), which solves causally (motion, latency 0) at
20, 100 and 200 Hz for 1 and 4 bodies.  The *added latency* of a pose (the
bar's figure, ASTM E3124 style p50 / p99 / max) runs from the kernel's arrival
time of the last datagram its epoch needs to the publication: the later of the
last datagram holding an event the epoch could use and the first datagram whose
sender's clock reached the epoch's time (plus the setting's latency), since
until then an event of the epoch may still come and no service could publish
it.  The message's own ``latency_s`` (from the last event datagram only) is
given beside it: it also holds the epoch's own data time, the span from the
body's last hit before the node to the node (up to 9 ms at 200 Hz on the
Table 1 network), which is the sweeps', not the service's.  ``missed`` counts
the epochs published ``late`` (not solved within 0.5 s of their data) or not
published at all.  CPU per pose is this process's CPU time over the poses
published; memory is its resident set, sampled every second (first and last
minute of the run compared).  CPU per pose is per
*solved* pose (a ``late`` epoch costs nothing), so ``1000 / CPU ms`` is the
number of poses one core could solve per second.  On a shared machine the
wall-clock latency is mostly waiting for the CPU, so the table also gives the
*free-core latency* of each ok pose: the wall time from the last datagram it
needed to the datagram that made it ready (the 2 ms guard and the datagram
spacing, set by the data and the replaying process) plus the CPU time the
service thread spent from the start of that node's solves to the publication
(the bodies solved before it included): the latency it would have had with a
core to itself.  Nodes solved cold after the service fell behind (late
epochs) are costlier, so the figure errs high under load.  The *steady
sender* column replaces the wait by its data time (from the last event the
node needed to the latest event in when it became ready): a sender without
the replaying process's scheduling jitter.

Vision: an approach (Z = 110 to 40 mm, the range of Table 3, with lateral and
angular motion) rendered as 36 frames, played forward and back for
``--frames`` frames (a smooth motion, so each frame is tracked from the last,
as from a camera), measured by the live service as fast as possible with the
images read ahead in threads: from memory, and from folders of the same pixels
as uncompressed PGM and TIFF and as the renderer's PNG (one and two decoding
threads).  The batch ``measure_frames`` on the in-memory frames is the
reference.  Latency is the message's own: from the image ready (decoded) to
the pose published.

    .venv/bin/python benchmarks/bench_live.py [--seconds S] [--minutes M] [--frames N]
        [--skip-vision] [--skip-wmps] [--rates 20,100,200] [--bodies 1,4]
        [--long-rate HZ] [--long-bodies N] [--skip-live] [--skip-capacity] [--baseline REV]
        [--breakdown]

``--breakdown`` adds to each loopback run a table of its ok poses' latency by step
(``_EpochTrace``: the data wait, the wake-up, queueing, solves, messages, publishing,
the garbage collector's pauses).

The capacity runs also time the baseline revision's live engine and batch
pipeline (``BASELINE_FILES`` of ``BASELINE_REV``: the motion path at the end
of session 4) in the same process (``--baseline ''`` skips them).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import resource
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dockpose.configs import config_path
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps.body import Body
from dockpose.wmps.observations import EventTable

START_DISTANCES_M = (20.0, 15.0, 10.0, 5.0)  # four trackers on the approach line
#: the end of session 4 (the incremental hit stream, each node's constraints, planes and
#: gating rebuilt in Python around the compiled fit): its live engine and batch pipeline
#: are the speed baseline
BASELINE_REV = "b5c326f"
#: names of today's modules that the baseline's code calls under an older spelling
RENAMED_SINCE_BASELINE = ()
#: the modules of the motion path taken from the baseline revision (in import order)
BASELINE_FILES = (
    ("sync", "wmps/sync.py"),
    ("kernels", "wmps/kernels.py"),
    ("motion", "wmps/motion.py"),
    ("robust", "wmps/robust.py"),
    ("hit_stream", "wmps/hit_stream.py"),
    ("pipeline", "wmps/pipeline.py"),
    ("wmps_engine", "stream/wmps_engine.py"),
)


def load_baseline(rev: str = BASELINE_REV):
    """``rev``'s wMPS hit filter, pipeline and live engine, imported beside today's
    modules (so both run in this process).

    Returns a namespace with ``WmpsLiveEngine``, ``live_settings`` and
    ``measure_poses`` (None when git or the revision is not available).
    """
    import types

    from _baseline import modules_at

    mods = modules_at(rev, BASELINE_FILES, RENAMED_SINCE_BASELINE)
    if mods is None:
        return None
    return types.SimpleNamespace(
        WmpsLiveEngine=mods["wmps_engine"].WmpsLiveEngine,
        live_settings=mods["wmps_engine"].live_settings,
        measure_poses=mods["pipeline"].measure_poses,
    )


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def bodies_and_events(n_bodies: int, seconds: float, seed: int = 1):
    """``n_bodies`` copies of the Table 3 body (ids B<k>_R<m>) on the approach, merged events."""
    from dockpose.experiments.docking import docking_trajectory
    from dockpose.wmps.simulate import simulate_events

    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    base = read_body(config_path("wmps/table3_body.yaml"))
    bodies, parts = {}, []
    for k in range(n_bodies):
        body = Body([f"B{k + 1}_{r}" for r in base.receiver_ids], base.positions_bcs_mm)
        bodies[f"tracker{k + 1}"] = body
        traj, _ = docking_trajectory(START_DISTANCES_M[k] * 1000.0)
        rng = np.random.default_rng(seed + k)
        ev = simulate_events(net, base, traj, 0.0, seconds, rng=rng).events
        parts.append((ev, k))
    times = np.concatenate([ev.times_s for ev, _ in parts])
    rx = np.concatenate([ev.receiver_index + 6 * k for ev, k in parts])
    tx = np.concatenate([ev.transmitter_index for ev, _ in parts])
    kind = np.concatenate([ev.kind for ev, _ in parts])
    order = np.argsort(times, kind="stable")
    ids = [r for b in bodies.values() for r in b.receiver_ids]
    events = EventTable(times[order], rx[order], tx[order], kind[order], ids, tuple(net.ids))
    return net, bodies, events


def _replayer(events, address, ready):
    from dockpose.stream.sources import replay_events

    ready.wait(30)
    replay_events(events, address, speed=1.0)


def run_wmps(
    rate_hz: float,
    n_bodies: int,
    seconds: float,
    progress_every_s: float = 0.0,
    breakdown: bool = False,
):
    from dockpose.stream import wmps_live
    from dockpose.stream.transport import PosePublisher, UdpEventReceiver
    from dockpose.stream.wmps_engine import WmpsLiveEngine, live_settings
    from dockpose.stream.wmps_live import WmpsLiveService

    net, bodies, events = bodies_and_events(n_bodies, seconds)
    engine = WmpsLiveEngine(net, bodies, rate_hz, live_settings())
    # load the compiled kernels (every path: tracked, cold, rejection) outside the measurement
    warm = WmpsLiveEngine(net, bodies, rate_hz, live_settings())
    e1 = events.select(events.times_s < 1.5)
    warm.add_event_table(e1)
    results = [warm.solve(next(iter(bodies)), t) for t in warm.ready_nodes()[:10]]
    _warm_service(results, e1)
    receiver = UdpEventReceiver("udp://127.0.0.1:0")
    publisher = PosePublisher("tcp://127.0.0.1:*")
    msgs = []
    added_ms = []  # the added latency of each ok pose (module docstring)
    # node k -> arrival of the first datagram whose clock passed it (k / rate + latency);
    # recent nodes only, so that the bench's bookkeeping does not grow the process
    completed: dict[int, float] = {}
    clock_at = {"next_k": None}
    free_core_ms = []  # latency if this process had had its core to itself (see below)
    steady_ms = []  # ... and the sender no jitter
    trigger = {"arrival": np.nan, "cpu": 0.0}
    first_body = engine.names[0]
    ids = list(events.receiver_ids)
    body_times = {}
    for name, body in bodies.items():
        mine = np.isin(events.receiver_index, [ids.index(r) for r in body.receiver_ids])
        body_times[name] = events.times_s[mine]

    def on_message(m):
        # only what the figures need: keeping every message would grow this process
        msgs.append(_Msg(m.kind, m.stream, m.t_valid_s, str(m.status), m.ok, m.latency_s))
        if m.kind == "pose" and m.ok:
            last_needed = m.t_published_s - m.latency_s
            done = completed.get(round(m.t_valid_s * rate_hz), math.inf)
            added_ms.append((m.t_published_s - max(last_needed, done)) * 1e3)
            wait = trigger["arrival"] - last_needed  # data-driven: guard and datagram spacing
            cpu = time.thread_time() - trigger["cpu"]
            free_core_ms.append((wait + cpu) * 1e3)
            # a real-time sender without jitter: the data time from the last event the
            # node needed to the latest event in (the trigger datagram's)
            bt = body_times[m.stream]
            t_need = bt[np.searchsorted(bt, m.t_valid_s + engine.settings.latency_s, "right") - 1]
            steady_ms.append((engine.data_clock_s - t_need + cpu) * 1e3)

    service = WmpsLiveService(engine, receiver, publisher, on_message=on_message)
    handle, solve = service.handle, engine.solve

    lat_s = engine.settings.latency_s

    def timed_handle(dg, t_arr, tag):
        trigger["arrival"] = t_arr
        clock = dg.clock_s if dg.clock_s == dg.clock_s else _last_time(dg)
        if clock == clock:  # the nodes this datagram's clock passes first
            k = clock_at["next_k"]
            if k is None:
                k = math.floor((clock - lat_s) * rate_hz)
            while k / rate_hz + lat_s < clock:
                completed[k] = t_arr
                k += 1
            if len(completed) > 4096:  # forget nodes published long ago
                for old in [j for j in completed if j < k - 2048]:
                    del completed[old]
            clock_at["next_k"] = k
        handle(dg, t_arr, tag)

    def timed_solve(body, t_node):
        if body == first_body:  # the node's solves start here (not the earlier nodes')
            trigger["cpu"] = time.thread_time()
        return solve(body, t_node)

    engine.solve = timed_solve
    service.handle = timed_handle
    trace = _EpochTrace(engine, body_times) if breakdown else None
    if trace is not None:
        trace.install(service, wmps_live)
    ready = mp.Event()
    proc = mp.get_context("fork").Process(
        target=_replayer, args=(events, receiver.address, ready), daemon=True
    )
    proc.start()
    rss = []
    stop = threading.Event()

    def sample():
        while not stop.wait(1.0):
            rss.append((time.monotonic(), _rss_mb(), engine.buffered_events()))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    cpu0, wall0 = time.process_time(), time.monotonic()
    ready.set()
    t_limit = seconds + 10.0
    serve = getattr(service, "serve", None)  # the service's own loop (an older one: none)
    if serve is None:

        def serve(timeout_s):
            for dg, t_arr, tag in receiver.receive(timeout_s=timeout_s):
                service.handle(dg, t_arr, tag)
            service._heartbeats()

    while proc.is_alive() and time.monotonic() - wall0 < t_limit:
        serve(0.01)
    for _ in range(50):  # what is still queued
        n_before = receiver.n_received
        serve(0.02)
        if receiver.n_received == n_before:
            break
    cpu = time.process_time() - cpu0
    wall = time.monotonic() - wall0
    stop.set()  # the memory samples end with the live run (not the baseline below)
    if trace is not None:
        trace.uninstall(wmps_live)
    sampler.join(timeout=5)
    batch_ms = _batch_ms_per_node(net, bodies, events, engine, msgs)
    proc.join(timeout=10)
    summary = service.finish()
    receiver.close()
    publisher.close()
    poses = [m for m in msgs if m.kind == "pose"]
    ok = [m for m in poses if m.ok]
    lat = np.array([m.latency_s for m in ok]) * 1e3
    added = np.array(added_ms)
    free = np.array(free_core_ms)
    steady = np.array(steady_ms)
    n_late = sum(m.status == "late" for m in poses)
    # every node from the first published to the last event, for every body
    t_first = min((m.t_valid_s for m in poses), default=np.nan)
    t_last = events.times_s[-1] - 0.01
    expected = (int(np.floor((t_last - t_first) * rate_hz)) + 1) * n_bodies if poses else 0
    missed = n_late + max(expected - len(poses), 0)
    first_min = [r for t, r, _ in rss if t - wall0 < 60.0]
    last_min = [r for t, r, _ in rss if t - wall0 > wall - 60.0]
    return {
        "rate": rate_hz,
        "bodies": n_bodies,
        "seconds": seconds,
        "poses": len(poses),
        "ok": len(ok),
        "missed": missed,
        "late": n_late,
        "p50": float(np.percentile(lat, 50)) if len(lat) else np.nan,
        "p99": float(np.percentile(lat, 99)) if len(lat) else np.nan,
        "max": float(lat.max()) if len(lat) else np.nan,
        "added": [float(np.percentile(added, q)) for q in (50, 99, 100)]
        if len(added)
        else [np.nan] * 3,
        "steady": [float(np.percentile(steady, q)) for q in (50, 99, 100)]
        if len(steady)
        else [np.nan] * 3,
        "free": [float(np.percentile(free, q)) for q in (50, 99, 100)]
        if len(free)
        else [np.nan] * 3,
        "cpu_ms_per_pose": cpu / max(len(poses) - n_late, 1) * 1e3,
        "batch_cpu_ms_per_node": batch_ms,
        "cpu_share": cpu / wall,
        "rss_first_mb": float(np.mean(first_min)) if first_min else np.nan,
        "rss_last_mb": float(np.mean(last_min)) if last_min else np.nan,
        "rss_max_mb": max((r for _, r, _ in rss), default=np.nan),
        "rss_per_min": [
            float(np.mean([r for t, r, _ in rss if k * 60.0 <= t - wall0 < (k + 1) * 60.0]))
            for k in range(int(wall // 60.0))
        ],
        "buffered_max": max((b for _, _, b in rss), default=0),
        "dropped": summary.get("dropped", {}),
        "trace": trace,
    }


class _EpochTrace:
    """Per-epoch breakdown of the loopback run's latency (``--breakdown``): wall-clock
    stamps (``time.time()``, the clock of the kernel's arrival stamps) taken around the
    service's steps by wrapping them, and the pauses of Python's cyclic garbage collector
    (``gc.callbacks``).

    For each ok pose: ``data`` the wait for the datagram that made its node ready (from
    the last datagram it needed: the guard and the datagram spacing in data time, the
    sender's jitter), ``wake`` from that datagram's arrival to the service handling it
    (the loop's wake-up, the datagrams handled before it, waiting for the CPU), ``queue``
    from there to the node's first solve (adding the datagram, earlier nodes), ``solve``
    the node's solves up to the last (``wait_bodies``: the solves of the other bodies in
    it), ``messages`` building the node's messages, ``publish`` to this message sent;
    ``gc`` the collector's pauses inside the whole span.
    """

    STEPS = ("data", "wake", "queue", "solve", "messages", "publish")

    def __init__(self, engine, body_times):
        self.engine = engine
        self.body_times = body_times
        self.rows = []  # per ok pose: latency, the steps, gc, data-time wait, solve of own body
        self.gc_pauses = []  # (start, end, generation)
        self._gc_t0 = 0.0
        self._dg = None  # the datagram being handled: (arrival, handle start, data clock)
        self._node = None

    def _gc(self, phase, info):
        if phase == "start":
            self._gc_t0 = time.time()
        else:
            self.gc_pauses.append((self._gc_t0, time.time(), info["generation"]))

    def install(self, service, wmps_live):
        import gc

        handle, solve, on_message = service.handle, self.engine.solve, service.on_message
        self._node_messages = build = wmps_live.node_messages

        def handle_traced(dg, t_arr, tag):
            self._dg = (t_arr, time.time())
            handle(dg, t_arr, tag)

        def solve_traced(body, t_node):
            t0 = time.time()
            if self._node is None or self._node["t"] != t_node:
                self._node = {"t": t_node, "dg": self._dg, "clock": self.engine.data_clock_s,
                              "s0": t0, "solves": {}}  # fmt: skip
            r = solve(body, t_node)
            self._node["solves"][body] = (t0, time.time())
            return r

        def build_traced(*args, **kw):
            t0 = time.time()
            out = build(*args, **kw)
            if self._node is not None:
                self._node["messages"] = (t0, time.time())
            return out

        def on_message_traced(m):
            on_message(m)
            node = self._node
            if m.kind != "pose" or not m.ok or node is None or node["t"] != m.t_valid_s:
                return
            now = time.time()
            arr, h0 = node["dg"]
            last_needed = m.t_published_s - m.latency_s
            s_first = node["s0"]
            s_last_end = max(e for _, e in node["solves"].values())
            own = node["solves"][m.stream]
            m0, m1 = node.get("messages", (s_last_end, s_last_end))
            steps = (arr - last_needed, h0 - arr, s_first - h0, s_last_end - s_first,
                     m1 - m0, now - m1)  # fmt: skip
            gc_ms = sum(
                max(0.0, min(e, now) - max(b, last_needed)) for b, e, _ in self.gc_pauses[-8:]
            )
            bt = self.body_times[m.stream]
            t_need = bt[np.searchsorted(bt, m.t_valid_s + self.engine.settings.latency_s,
                                        "right") - 1]  # fmt: skip
            self.rows.append(
                ((now - last_needed) * 1e3, *(x * 1e3 for x in steps), gc_ms * 1e3,
                 (node["clock"] - t_need) * 1e3, (own[1] - own[0]) * 1e3)
            )  # fmt: skip

        service.handle, self.engine.solve = handle_traced, solve_traced
        service.on_message = on_message_traced
        wmps_live.node_messages = build_traced
        gc.callbacks.append(self._gc)

    def uninstall(self, wmps_live):
        import gc

        gc.callbacks.remove(self._gc)
        wmps_live.node_messages = self._node_messages

    def table(self) -> str:
        """Mean ms of each step over all ok poses, those at or above the p99 latency, and
        each step's own p99; the collector's pauses."""
        if not self.rows:
            return "(no ok pose)"
        a = np.array(self.rows)
        lat = a[:, 0]
        tail = a[lat >= np.percentile(lat, 99)]
        names = ("latency", *self.STEPS, "gc", "data time", "own solve")
        lines = ["| ms | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for label, x in (("mean, all", a.mean(0)), (f"mean, tail (>= p99, {len(tail)})",
                         tail.mean(0)), ("p99 of each", np.percentile(a, 99, axis=0)),
                         ("max of each", a.max(0))):  # fmt: skip
            lines.append(f"| {label} | " + " | ".join(f"{v:.2f}" for v in x) + " |")
        g = np.array([(e - b) * 1e3 for b, e, _ in self.gc_pauses])
        gens = np.array([k for _, _, k in self.gc_pauses], dtype=int)
        if len(g):
            lines.append(
                f"gc pauses: {len(g)} (gen0 {int((gens == 0).sum())}, gen1 "
                f"{int((gens == 1).sum())}, gen2 {int((gens == 2).sum())}), p50 / p99 / max "
                f"{np.percentile(g, 50):.2f} / {np.percentile(g, 99):.2f} / {g.max():.2f} ms, "
                f"gen2 max {g[gens == 2].max() if (gens == 2).any() else 0:.2f} ms"
            )
        else:
            lines.append("gc pauses: none")
        return "\n".join(lines)


#: main before the service's cost was cut (session 6): its live service modules are the
#: baseline of the service-cost figures
SERVICE_BASELINE_REV = "eeda55e"
#: the modules of the service path taken from the baseline revision (in import order)
SERVICE_FILES = (
    ("rotations", "geometry/rotations.py"),
    ("datagrams", "stream/datagrams.py"),
    ("messages", "stream/messages.py"),
    ("wmps_engine", "stream/wmps_engine.py"),
    ("wmps_live", "stream/wmps_live.py"),
    ("live_record", "io/live_record.py"),
)


def load_service_baseline(rev: str = SERVICE_BASELINE_REV):
    """``rev``'s datagram decoder, live engine, service and recorder beside today's (None
    when git or the revision is not available)."""
    import types

    from _baseline import modules_at

    mods = modules_at(rev, SERVICE_FILES)
    if mods is None:
        return None
    return types.SimpleNamespace(
        decode=mods["datagrams"].decode,
        DatagramError=mods["datagrams"].DatagramError,
        WmpsLiveEngine=mods["wmps_engine"].WmpsLiveEngine,
        WmpsLiveService=mods["wmps_live"].WmpsLiveService,
        LiveRecorder=mods["live_record"].LiveRecorder,
    )


def _today_service():
    import types

    from dockpose.io.live_record import LiveRecorder
    from dockpose.stream.datagrams import DatagramError, decode
    from dockpose.stream.wmps_engine import WmpsLiveEngine
    from dockpose.stream.wmps_live import WmpsLiveService

    return types.SimpleNamespace(
        decode=decode,
        DatagramError=DatagramError,
        WmpsLiveEngine=WmpsLiveEngine,
        WmpsLiveService=WmpsLiveService,
        LiveRecorder=LiveRecorder,
    )


class _NoSocket:
    """The receiver's bookkeeping without its socket: the service-cost feed passes the
    datagrams to ``transport.accept_datagram`` itself, as ``UdpEventReceiver.receive`` does."""

    def __init__(self):
        from collections import Counter

        from dockpose.stream.transport import SequenceTracker

        self.tracker = SequenceTracker()
        self.dropped = Counter()


def _service_feed(impl, net, bodies, rate_hz, payloads, publisher, record_dir=None):
    """CPU s of one implementation's live service fed ``payloads`` in order (decoded and
    sequence-checked as the receiver does, every node solved: no wall-clock lag limit),
    and the poses it published."""
    from dockpose.configs import config_path
    from dockpose.stream.transport import accept_datagram
    from dockpose.stream.wmps_engine import live_settings

    engine = impl.WmpsLiveEngine(net, bodies, rate_hz, live_settings())
    recorder = None
    if record_dir is not None:
        recorder = impl.LiveRecorder(
            record_dir,
            config_path("wmps/table1_roof_network.yaml"),
            dict.fromkeys(bodies, config_path("wmps/table3_body.yaml")),
            {"rate_hz": rate_hz, "mode": "motion", "latency_s": 0.0, "guard_s": 0.002},
        )
    rx = _NoSocket()
    service = impl.WmpsLiveService(engine, rx, publisher, recorder, max_lag_s=math.inf)
    c0 = time.process_time()
    for p in payloads:
        got = accept_datagram(p, rx.tracker, rx.dropped, impl.decode, impl.DatagramError)
        if got is not None:
            service.handle(got[0], time.time(), got[1])
    if recorder is not None:
        recorder.close()
        service.recorder = None
    cpu = time.process_time() - c0
    return cpu, sum(service.counts.poses.values())


def service_cost(rate_hz, n_bodies, seconds, baseline=None, repeats: int = 3) -> dict:
    """CPU ms per pose of the whole live service (decoding, sequence checks, engine,
    messages, publishing; and with the recorder), against the engine's solve alone and,
    with ``baseline``, the baseline revision's service on the same datagrams, alternated
    in this process (best of ``repeats``)."""
    import shutil

    from dockpose.stream import datagrams
    from dockpose.stream.sources import datagram_slices
    from dockpose.stream.transport import PosePublisher
    from dockpose.stream.wmps_engine import WmpsLiveEngine, live_settings

    net, bodies, events = bodies_and_events(n_bodies, seconds)
    rx_ids = np.asarray(events.receiver_ids, dtype=object)
    tx_ids = np.asarray(events.transmitter_ids, dtype=object)
    payloads = [
        datagrams.encode(
            1, 7, i, events.times_s[a:b], rx_ids[events.receiver_index[a:b]],
            tx_ids[events.transmitter_index[a:b]], events.kind[a:b],
        )
        for i, (a, b) in enumerate(datagram_slices(events.times_s))
    ]  # fmt: skip
    warm = WmpsLiveEngine(net, bodies, rate_hz, live_settings())  # kernels loaded
    _feed_engine(warm, events.select(events.times_s < 1.0))
    impls = {"now": _today_service()}
    if baseline is not None:
        impls["baseline"] = baseline
    publisher = PosePublisher("tcp://127.0.0.1:*")
    root = Path(tempfile.mkdtemp(prefix="bench_live_service_"))
    best: dict = {}
    try:
        for r in range(repeats):
            for label, impl in impls.items():
                for rec in (False, True):
                    folder = root / f"{label}{r}" if rec else None
                    cpu, n = _service_feed(impl, net, bodies, rate_hz, payloads, publisher, folder)
                    key = (label, rec)
                    best[key] = min(best.get(key, math.inf), cpu / max(n, 1) * 1e3)
            engine = WmpsLiveEngine(net, bodies, rate_hz, live_settings())
            _, solve_cpu, n, _ = _feed_engine(engine, events)
            best["solve"] = min(best.get("solve", math.inf), solve_cpu / max(n, 1) * 1e3)
    finally:
        publisher.close()
        shutil.rmtree(root, ignore_errors=True)
    return best


def _warm_service(results, events) -> None:
    """Load what the service compiles besides the solver (the datagram decoder's kernel,
    the messages' rotation test) outside the measurement, as ``wmps live`` does."""
    from dockpose.stream import datagrams

    try:
        from dockpose.stream.wmps_live import node_messages
    except ImportError:  # an older service (--baseline runs of this file)
        node_messages = None
    k = np.arange(min(len(events.times_s), datagrams.MAX_EVENTS))
    rx_ids, tx_ids = np.asarray(events.receiver_ids), np.asarray(events.transmitter_ids)
    datagrams.decode(
        datagrams.encode(
            0, 0, 0, events.times_s[k], rx_ids[events.receiver_index[k]],
            tx_ids[events.transmitter_index[k]], events.kind[k],
        )
    )  # fmt: skip
    if node_messages is not None:
        node_messages(results, [0] * len(results), 0.0, [0] * len(results))


def _feed_engine(engine, events, n_max: int | None = None):
    """Feed ``events`` in datagram order, solving every node as it is ready.

    Returns (feed CPU s, solve CPU s, body-nodes solved, node times)."""
    from dockpose.stream.sources import datagram_slices

    solve_cpu, feed_cpu, n, t_nodes = 0.0, 0.0, 0, []
    for a, b in datagram_slices(events.times_s):
        c0 = time.process_time()
        engine.add_event_table(events.select(slice(a, b)))
        c1 = time.process_time()
        feed_cpu += c1 - c0
        for t in engine.ready_nodes():
            for name in engine.names:
                engine.solve(name, t)
                n += 1
            t_nodes.append(t)
        solve_cpu += time.process_time() - c1
        if n_max is not None and n >= n_max:
            break
    return feed_cpu, solve_cpu, n, t_nodes


def capacity(rate_hz: float, n_bodies: int, seconds: float, baseline=None) -> dict:
    """CPU per node of the live engine fed the events in order, without sockets or wall
    clock (every node solved), against the batch pipeline on the same nodes and, with
    ``baseline``, against the baseline revision's live engine on the same events."""
    from dockpose.stream.wmps_engine import WmpsLiveEngine, live_settings

    net, bodies, events = bodies_and_events(n_bodies, seconds)
    warm = WmpsLiveEngine(net, bodies, rate_hz, live_settings())  # kernels loaded
    _feed_engine(warm, events.select(events.times_s < 1.0))
    engine = WmpsLiveEngine(net, bodies, rate_hz, live_settings())
    feed_cpu, solve_cpu, n, t_nodes = _feed_engine(engine, events)
    msgs = [_Node(t, name) for t in t_nodes for name in bodies]
    out = {
        "solve_ms": solve_cpu / max(n, 1) * 1e3,
        "feed_ms_per_s": feed_cpu / seconds * 1e3,
        "batch_ms": _batch_ms_per_node(net, bodies, events, engine, msgs),
        "n": n,
    }
    if baseline is not None:
        old_warm = baseline.WmpsLiveEngine(net, bodies, rate_hz, baseline.live_settings())
        _feed_engine(old_warm, events.select(events.times_s < 1.0))  # its kernels compiled
        old = baseline.WmpsLiveEngine(net, bodies, rate_hz, baseline.live_settings())
        _, old_cpu, n_old, _ = _feed_engine(old, events, n_max=min(n, 120 * n_bodies))
        out["baseline_solve_ms"] = old_cpu / max(n_old, 1) * 1e3
        out["baseline_n"] = n_old
    return out


def batch_rate(seconds: float, rate_hz: float, baseline=None) -> dict:
    """Nodes/s of the batch pipeline (``wmps solve --sync motion --latency 0``, the live
    setting) on one Table 3 body, today's and (``baseline``) the baseline revision's,
    same hits."""
    from dockpose.stream.wmps_engine import live_settings
    from dockpose.wmps.angles import hits_from_events
    from dockpose.wmps.pipeline import measure_poses

    net, bodies, events = bodies_and_events(1, seconds)
    body = next(iter(bodies.values()))
    hits = hits_from_events(events, net)
    nodes = np.arange(np.ceil(0.5 * rate_hz), np.floor((seconds - 0.05) * rate_hz)) / rate_hz
    out = {"nodes": len(nodes)}
    runs = [("now", measure_poses, live_settings())]
    if baseline is not None:
        runs.append(("baseline", baseline.measure_poses, baseline.live_settings()))
    for label, fn, st in runs:
        fn(hits, net, body, nodes[:5], st)  # kernels loaded
        c0 = time.process_time()
        poses = fn(hits, net, body, nodes, st)
        cpu = time.process_time() - c0
        out[label] = len(nodes) / cpu
        out[label + "_ok"] = int(np.count_nonzero(poses.ok))
        out[label + "_t"] = poses.t_mm
    if baseline is not None:
        same = np.isfinite(out["now_t"]) & np.isfinite(out["baseline_t"])
        diff = np.abs(out["now_t"] - out["baseline_t"])[same]
        out["max_diff_mm"] = float(diff.max()) if len(diff) else float("nan")
    return out


@dataclass(frozen=True)
class _Msg:
    """The fields of a published message the live figures use."""

    kind: str
    stream: str
    t_valid_s: float
    status: str
    ok: bool
    latency_s: float


def _last_time(dg) -> float:
    """The latest event time of a datagram without a sender's clock (version 1)."""
    return float(np.max(dg.times_s)) if len(dg) else math.nan


class _Node:
    kind = "pose"

    def __init__(self, t, stream):
        self.t_valid_s, self.stream = t, stream


def _batch_ms_per_node(net, bodies, events, engine, msgs, n_max: int = 60) -> float:
    """CPU ms per node of the batch pipeline (``wmps solve``'s) on the same events and
    nodes, in this process: the baseline of the live figures (same machine load)."""
    from dockpose.wmps.angles import hits_from_events
    from dockpose.wmps.pipeline import measure_poses

    name, body = next(iter(bodies.items()))
    nodes = np.array([m.t_valid_s for m in msgs if m.kind == "pose" and m.stream == name])
    nodes = nodes[:n_max]
    if len(nodes) == 0:
        return float("nan")
    mine = np.isin(events.receiver_index, [events.receiver_ids.index(r) for r in body.receiver_ids])
    ev = events.select(mine & (events.times_s <= nodes[-1] + 1.0))  # what these nodes use
    ev = EventTable(
        ev.times_s,
        ev.receiver_index - int(ev.receiver_index.min()),
        ev.transmitter_index,
        ev.kind,
        body.receiver_ids,
        ev.transmitter_ids,
    )
    c0 = time.process_time()
    measure_poses(hits_from_events(ev, net), net, body, nodes, engine.settings)
    return (time.process_time() - c0) / len(nodes) * 1e3


VISION_SOURCES = (
    # label, image file suffix (None: in memory), decoding threads
    ("images in memory", None, 1),
    ("folder, PGM 8 bit (uncompressed)", ".pgm", 1),
    ("folder, TIFF 8 bit (uncompressed)", ".tif", 1),
    ("folder, PNG 8 bit (as rendered)", ".png", 1),
    ("folder, PNG 8 bit, 2 decoders", ".png", 2),
)
VISION_BAR_FPS, VISION_BAR_P99_MS = 100.0, 15.0


def approach_poses(path: Path, n: int, dt_s: float) -> None:
    """A poses file of ``n`` frames closing in from Z = 110 to 40 mm (Table 3's range)."""
    s = np.linspace(0.0, 1.0, n)
    rows = np.column_stack(
        [
            8.0 * np.sin(2.0 * np.pi * s),
            -6.0 * np.sin(np.pi * s),
            110.0 - 70.0 * s,
            1.5 * np.sin(2.0 * np.pi * s),
            -1.0 * np.sin(np.pi * s),
            2.0 * np.cos(np.pi * s),
        ]
    )
    lines = ["frame,time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg"]
    lines += [
        f"{k},{k * dt_s:.6f}," + ",".join(f"{v:.6f}" for v in row) for k, row in enumerate(rows)
    ]
    path.write_text("\n".join(lines) + "\n")


def _ping_pong(n_unique: int, n_frames: int) -> list[int]:
    """Image index of each of ``n_frames``: forward, backward, forward... (a smooth motion)."""
    period = max(2 * n_unique - 2, 1)
    return [k % period if k % period < n_unique else period - k % period for k in range(n_frames)]


def run_vision(n_frames: int, n_unique: int = 36, dt_s: float = 0.01) -> dict:
    """The vision live service on a rendered approach, per image source (see the docstring)."""
    import shutil

    import cv2

    from dockpose.cli.main import main as cli_main
    from dockpose.cli.vision_measure import default_measure_params
    from dockpose.io.vision_files import (
        read_camera,
        read_frames,
        read_image,
        read_mechanism,
        write_frames,
        write_image,
    )
    from dockpose.stream.sources import frames_from_table
    from dockpose.stream.transport import PosePublisher
    from dockpose.stream.vision_engine import VisionLiveEngine
    from dockpose.stream.vision_live import run_vision_live
    from dockpose.vision.measure import FrameInput, measure_frames

    cv2.setNumThreads(1)
    root = Path(tempfile.mkdtemp(prefix="bench_live_frames_"))
    try:
        rendered = root / "rendered"
        approach_poses(root / "approach.csv", n_unique, dt_s)
        try:
            cli_main(
                ["vision", "render", "--poses", str(root / "approach.csv"), "--out", str(rendered)]
            )
        except SystemExit as exc:
            if exc.code:
                raise
        cam = read_camera(rendered / "camera.yaml")
        params = default_measure_params(rendered / "passive.yaml")  # the command's
        eng = VisionLiveEngine(
            cam,
            read_mechanism(rendered / "active.yaml"),
            read_mechanism(rendered / "passive.yaml"),
            params,
        )
        base = read_frames(rendered / "frames.csv")
        order = _ping_pong(len(base.frames), n_frames)
        pngs = [rendered / im for im in base.images]
        # the same pixels in each file format, and one frames file per format listing the
        # sequence (the same files are read again on the way back, as a camera's would be)
        tables = {}
        for _, suffix, _ in VISION_SOURCES:
            if suffix is None or suffix in tables:
                continue
            images = []
            for png in pngs:
                if suffix == ".png":
                    images.append(png)
                    continue
                dst = root / suffix[1:] / png.with_suffix(suffix).name
                dst.parent.mkdir(exist_ok=True)
                write_image(dst, cv2.imread(str(png), cv2.IMREAD_UNCHANGED))
                images.append(dst)
            frames_csv = root / f"frames_{suffix[1:]}.csv"
            write_frames(
                frames_csv,
                list(range(n_frames)),
                [k * dt_s for k in range(n_frames)],
                [images[i].resolve() for i in order],
                [base.A2A_home[i] for i in order],
                [base.P2A[i] for i in order],
            )
            tables[suffix] = read_frames(frames_csv)
        arrays = [read_image(p) for p in pngs]
        in_memory = [
            FrameInput(k, k * dt_s, arrays[i], base.A2A_home[i], base.P2A[i])
            for k, i in enumerate(order)
        ]
        res = {}
        measure_frames(in_memory[:2], eng.camera, eng.active, eng.passive, params=params)
        c0, t0 = time.process_time(), time.perf_counter()  # the kernels loaded
        batch = measure_frames(in_memory, eng.camera, eng.active, eng.passive, params=params)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        res["batch measure_frames, in memory"] = {
            "frames": len(batch),
            "ok": sum(m.status == "ok" for _, m in batch),
            "fps": len(batch) / wall,
            "cpu_ms": cpu / len(batch) * 1e3,
        }
        pub = PosePublisher("tcp://127.0.0.1:*")
        try:
            for label, suffix, decoders in VISION_SOURCES:
                if suffix is None:
                    frames, load = in_memory, None
                else:
                    frames, load = list(frames_from_table(tables[suffix])), read_image
                got = []
                s = run_vision_live(
                    eng, frames, load, pub, on_message=got.append, decoders=decoders
                )
                poses = [m for m in got if m.kind == "pose"]
                lat = np.array([m.latency_s for m in poses]) * 1e3
                res[label] = {
                    "same": _same_as_batch(poses, batch),
                    "frames": s["frames"],
                    "ok": s["poses"].get("ok", 0),
                    "fps": s["frames"] / s["seconds"],
                    "cpu_ms": s["cpu_s"] / s["frames"] * 1e3,
                    "p50": float(np.percentile(lat, 50)),
                    "p99": float(np.percentile(lat, 99)),
                    "max": float(lat.max()),
                }
        finally:
            pub.close()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return res


def _same_as_batch(poses, batch) -> bool:
    """Every live pose message has the batch frame's status and exactly its position."""
    if len(poses) != len(batch):
        return False
    for msg, (_, m) in zip(poses, batch, strict=True):
        if str(msg.status) != str(m.status):
            return False
        if m.P2A is not None and tuple(float(v) for v in m.P2A.t_mm) != tuple(msg.t_mm):
            return False
    return True


def print_vision(res: dict) -> None:
    """The vision table (markdown) and the bar's verdict per source."""
    print(
        f"\nVision live ({VISION_BAR_FPS:.0f} frames/s and p99 <= {VISION_BAR_P99_MS:.0f} ms "
        "asked); latency from the image ready to the pose published; CPU per frame is the "
        "whole process (decoding threads included), and 1000 / it the rate one core of its "
        f"own would sustain; load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(
        "| source | frames (ok) | frames/s | CPU ms/frame (one core: frames/s) "
        "| latency p50 / p99 / max ms | = batch | bar |"
    )
    print("|---|---|---|---|---|---|---|")
    for label, v in res.items():
        if "p99" in v:
            lat = f"{v['p50']:.1f} / {v['p99']:.1f} / {v['max']:.1f}"
            met = v["fps"] >= VISION_BAR_FPS and v["p99"] <= VISION_BAR_P99_MS
            bar = "met" if met else "NOT met"
        else:
            lat, bar = "-", "-"
        same = {True: "yes", False: "NO"}.get(v.get("same"), "-")
        print(
            f"| {label} | {v['frames']} ({v['ok']}) | {v['fps']:.0f} | {v['cpu_ms']:.1f} "
            f"({1e3 / v['cpu_ms']:.0f}) | {lat} | {same} | {bar} |",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=12.0, help="data per wMPS configuration")
    ap.add_argument("--minutes", type=float, default=3.0, help="the long (memory) run, 20 Hz x 1")
    ap.add_argument("--frames", type=int, default=300, help="vision frames per source")
    ap.add_argument("--skip-vision", action="store_true")
    ap.add_argument("--skip-wmps", action="store_true")
    ap.add_argument("--rates", default="20,100,200", help="wMPS node rates, Hz")
    ap.add_argument("--bodies", default="1,4", help="wMPS body counts")
    ap.add_argument("--long-rate", type=float, default=20.0, help="node rate of the long run")
    ap.add_argument("--long-bodies", type=int, default=1, help="bodies of the long run")
    ap.add_argument("--skip-live", action="store_true", help="wMPS: no socket runs")
    ap.add_argument("--skip-capacity", action="store_true", help="wMPS: no capacity runs")
    ap.add_argument(
        "--baseline", default=BASELINE_REV, help="git revision of the speed baseline ('' : none)"
    )
    ap.add_argument("--skip-service", action="store_true", help="wMPS: no service-cost runs")
    ap.add_argument(
        "--breakdown", action="store_true", help="wMPS live runs: each epoch's latency by step"
    )
    ap.add_argument(
        "--service-baseline",
        default=SERVICE_BASELINE_REV,
        help="git revision of the service-cost baseline ('' : none)",
    )
    a = ap.parse_args()
    if not a.skip_wmps:
        wmps_main(a)
    if not a.skip_vision:
        print_vision(run_vision(a.frames))


def wmps_main(a) -> None:
    """The wMPS part: live runs over loopback, the long run, capacity, batch rate."""
    rates = [float(x) for x in a.rates.split(",") if x]
    counts = [int(x) for x in a.bodies.split(",") if x]
    if not a.skip_live:
        print(
            "| rate Hz | bodies | data s | poses | ok | missed (late) "
            "| added latency p50 / p99 / max ms | from the last event datagram ms "
            "| free-core latency p50 / p99 / max ms | free core, steady sender ms "
            "| CPU ms/solved pose (batch ms/node) "
            "| CPU share | RSS first / last min MB | dropped |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for rate in rates:
            for nb in counts:
                r = run_wmps(rate, nb, a.seconds, breakdown=a.breakdown)
                _row(r)
                if r["trace"] is not None:
                    print(r["trace"].table(), flush=True)
        if a.minutes > 0:
            r = run_wmps(a.long_rate, a.long_bodies, a.minutes * 60.0)
            _row(r)
            print(
                f"# long run: buffered events max {r['buffered_max']}, RSS max "
                f"{r['rss_max_mb']:.1f} MB, per minute "
                + " ".join(f"{v:.0f}" for v in r["rss_per_min"])
                + " MB"
            )
    if not a.skip_service:
        service_main(a, rates, counts)
    if a.skip_capacity:
        return
    baseline = load_baseline(a.baseline) if a.baseline else None
    print("\nCapacity (engine fed in order, every node solved, CPU time, same process):")
    for rate in rates:
        for nb in counts:
            c = capacity(rate, nb, min(a.seconds, 6.0), baseline)
            per_core = 1000.0 / (c["solve_ms"] + c["feed_ms_per_s"] / rate / nb)
            base = ""
            if "baseline_solve_ms" in c:
                base = (
                    f"; {a.baseline} engine {c['baseline_solve_ms']:.1f} ms "
                    f"(x{c['baseline_solve_ms'] / c['solve_ms']:.1f})"
                )
            print(
                f"  {rate:g} Hz x {nb}: {c['solve_ms']:.2f} ms CPU per node and body (batch "
                f"pipeline {c['batch_ms']:.2f} ms{base}), input {c['feed_ms_per_s']:.0f} ms "
                f"CPU per s of data; one core sustains about {per_core:.0f} body-nodes/s "
                f"({c['n']} solved)",
                flush=True,
            )
    r = batch_rate(min(a.seconds, 6.0), 100.0, baseline)
    line = f"batch pipeline, causal motion, 100 Hz, 1 body: {r['now']:.0f} nodes/s ({r['nodes']})"
    if baseline is not None:
        line += (
            f"; {a.baseline}: {r['baseline']:.0f} nodes/s (x{r['now'] / r['baseline']:.1f}), "
            f"ok {r['now_ok']} / {r['baseline_ok']}, largest position difference "
            f"{r['max_diff_mm']:.1e} mm"
        )
    print(line, flush=True)


def service_main(a, rates, counts) -> None:
    """The service-cost table: CPU per pose of the whole service, today's and the
    baseline's, against the engine's solve (same process, same datagrams)."""
    rev = a.service_baseline
    baseline = load_service_baseline(rev) if rev else None
    print(
        "\nService cost (datagrams decoded and fed in order, every node solved, CPU ms per "
        f"pose, best of 3, same process; load average {os.getloadavg()[0]:.1f}):"
    )
    head = "| rate Hz x bodies | engine solve | service | service + recorder |"
    if baseline is not None:
        head += f" {rev} service | {rev} service + recorder | ratio |"
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    for rate in rates:
        for nb in counts:
            c = service_cost(rate, nb, min(a.seconds, 6.0), baseline)
            row = (
                f"| {rate:g} x {nb} | {c['solve']:.3f} | {c[('now', False)]:.3f} | "
                f"{c[('now', True)]:.3f} |"
            )
            if baseline is not None:
                old, old_rec = c[("baseline", False)], c[("baseline", True)]
                row += (
                    f" {old:.3f} | {old_rec:.3f} | x{old / c[('now', False)]:.2f} "
                    f"(x{old_rec / c[('now', True)]:.2f} recording) |"
                )
            print(row, flush=True)


def _row(r) -> None:
    print(
        f"| {r['rate']:g} | {r['bodies']} | {r['seconds']:g} | {r['poses']} | {r['ok']} | "
        f"{r['missed']} ({r['late']}) | {' / '.join(f'{v:.1f}' for v in r['added'])} | "
        f"{r['p50']:.1f} / {r['p99']:.1f} / {r['max']:.1f} | "
        f"{' / '.join(f'{v:.1f}' for v in r['free'])} | "
        f"{' / '.join(f'{v:.1f}' for v in r['steady'])} | "
        f"{r['cpu_ms_per_pose']:.1f} ({r['batch_cpu_ms_per_node']:.1f}) | {r['cpu_share']:.2f} | "
        f"{r['rss_first_mb']:.0f} / {r['rss_last_mb']:.0f} | {r['dropped'] or '-'} |",
        flush=True,
    )


if __name__ == "__main__":
    main()
