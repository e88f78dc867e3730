"""The wMPS pipeline fed incrementally: raw events in arrival order, one pose per node.

This adapter is the only place where the live service calls the wMPS
measurement chain, and it calls the same pipeline as ``dockpose wmps solve``:
per body, a :class:`dockpose.wmps.hit_stream.HitStream` (the head angles and
the causal hit filter, each hit done once as its revolution closes: the hits
``hits_from_events`` and ``filter_hits`` keep on the whole recording, bit for
bit) and one :class:`dockpose.wmps.pipeline.PoseMeasurer` (constraints, noise
model, robust estimate, chi-square gate), which keeps the tracking state from
node to node.  There is no second solver.  What the adapter adds is the
bookkeeping of a stream:

* events are routed by receiver id to their body (several bodies on one
  network; receiver ids must be distinct across the bodies) and queued in the
  body's hit stream;
* the *data clock* is the latest event time seen; node ``t`` (on the grid
  ``k / rate``) is ready once the data clock has passed ``t + latency +
  guard``: then every event the causal estimate may use (hits whose revolution
  closed by ``t + latency``) has arrived, unless it was lost or is reordered by
  more than ``guard``.  While the input is complete (one sender, no sequence
  number missing) and in time order across datagrams, the node is ready as soon
  as an event later than ``t + latency`` has arrived: nothing it may use can
  still come, so it gets the events it would have had after the guard;
* before node ``t`` is solved its hit stream processes the queued events up
  to ``t + latency`` (an event that arrives later than that is dropped and
  counted), and the node is solved from the kept hits in ``(t - lookback, t +
  latency]``, so the result depends only on which events had arrived and on
  the nodes solved before, never on when: feeding a recording's datagrams in
  their recorded order (and skipping the nodes the live run skipped)
  reproduces a live run exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from dockpose.errors import InputError
from dockpose.status import Status
from dockpose.wmps.hit_stream import HitStream, _grown
from dockpose.wmps.network import Network
from dockpose.wmps.observations import EventTable
from dockpose.wmps.pipeline import MeasureSettings, PoseMeasurer, causal_window_s
from dockpose.wmps.sync import SyncMode

LIVE_MODES = ("motion", "lagrange1")
DEFAULT_GUARD_S = 0.002  # the spec: a logger may reorder rows by up to a couple of ms


def live_settings(mode: str = "motion", latency_s: float = 0.0) -> MeasureSettings:
    """The causal setting of a live mode: ``motion`` (constant acceleration over
    0.3 s ending at ``t + latency``) or ``lagrange1`` (two-hit re-timing)."""
    if mode not in LIVE_MODES:
        raise InputError(f"live mode must be one of {LIVE_MODES}, got {mode!r}", key="--sync")
    if not (latency_s >= 0 and math.isfinite(latency_s)):
        raise InputError("must be a finite number >= 0", key="--latency")
    if mode == "motion":
        return MeasureSettings.default(causal=True, latency_s=latency_s)
    return MeasureSettings(mode=mode, causal=True, latency_s=latency_s)


@njit(cache=True, nogil=True)
def _route_kernel(
    times_s, receiver_code, transmitter_code, kind, body_of_id, rx_of_id, tx_of_id,
    t_out, rx_out, tx_out, kind_out, body_out, t_range,
):  # fmt: skip
    """Route a datagram's events by their id codes; returns how many have known ids.

    ``body_of_id``, ``rx_of_id``, ``tx_of_id`` map a code of the datagram's id table
    to the body, the receiver's index in it and the transmitter's index (-1: not
    one).  The events with a known receiver and transmitter are copied, in order, to
    the first entries of the outputs (time, receiver index, transmitter index, kind,
    body); ``t_range`` gets their earliest and latest time.  -1 (nothing copied)
    if a code lies outside the id table.
    """
    n_ids = body_of_id.shape[0]
    for i in range(times_s.shape[0]):
        if not (0 <= receiver_code[i] < n_ids and 0 <= transmitter_code[i] < n_ids):
            return -1
    m = 0
    lo, hi = np.inf, -np.inf
    for i in range(times_s.shape[0]):
        b = body_of_id[receiver_code[i]]
        x = tx_of_id[transmitter_code[i]]
        if b < 0 or x < 0:
            continue
        t = times_s[i]
        t_out[m] = t
        rx_out[m] = rx_of_id[receiver_code[i]]
        tx_out[m] = x
        kind_out[m] = kind[i]
        body_out[m] = b
        lo = min(lo, t)
        hi = max(hi, t)
        m += 1
    t_range[0] = lo
    t_range[1] = hi
    return m


_PENDING_COLUMNS = (
    ("t", np.float64), ("rx", np.int64), ("tx", np.int64), ("kind", np.int8),
    ("body", np.int64), ("arrival", np.float64),
)  # fmt: skip


class InputOrder:
    """Whether every datagram sent before the current one has arrived (``complete``
    of :meth:`WmpsLiveEngine.add_coded`): one sender so far and no sequence number
    missing in its session.  Fed the accepted datagrams in the order they are
    handed to the engine (the live service, and a recording solved again).  A
    recording holds the datagrams of events only: where the sender also sent its
    clock alone, the recording sees those sequence numbers missing and solves with
    the guard, which gives the same nodes (:meth:`WmpsLiveEngine.add_clock`)."""

    def __init__(self):
        from dockpose.stream.transport import SequenceTracker

        self.tracker = SequenceTracker()

    def accept(self, sender: int, session: int, seq: int) -> bool:
        self.tracker.accept(sender, session, seq)
        return len(self.tracker.senders) == 1 and self.tracker.n_missing() == 0


@dataclass(frozen=True)
class NodeResult:
    """One body's estimate at one node.

    Attributes
    ----------
    body : str
        The stream id of the body.
    t_node_s : float
        Node time in the events' clock, s.
    status : Status
    R_body2gcs : ndarray, shape (3, 3), or None
    t_mm : ndarray, shape (3,), or None
        Body origin in the GCS, mm.
    cov_user : ndarray, shape (6, 6), or None
        Covariance of ``(x, y, z mm, rx, ry, rz deg)``.
    n_used, n_rejected : int
        Constraints used; hits of the node's span ``(t - lookback, t +
        latency]`` removed by the hit filter plus constraints rejected as
        gross errors.
    rms_mm : float
    last_arrival_s : float
        Wall-clock arrival of the latest datagram holding an event the node
        could use (time <= t + latency); NaN without one.
    """

    body: str
    t_node_s: float
    status: Status
    R_body2gcs: np.ndarray | None = None
    t_mm: np.ndarray | None = None
    cov_user: np.ndarray | None = None
    n_used: int = 0
    n_rejected: int = 0
    rms_mm: float = math.nan
    last_arrival_s: float = math.nan


class WmpsLiveEngine:
    """Incremental causal solving of one or several bodies on one network.

    Parameters
    ----------
    network : Network
    bodies : dict of str -> Body
        Stream id -> body; receiver ids must be distinct across bodies.
    rate_hz : float
        Node rate; nodes lie on the grid ``k / rate_hz`` of the events' clock.
    settings : MeasureSettings
        A causal setting (:func:`live_settings`).
    guard_s : float
        Extra data time waited past ``t + latency`` before a node is solved.
    """

    def __init__(
        self,
        network: Network,
        bodies: dict,
        rate_hz: float,
        settings: MeasureSettings,
        guard_s: float = DEFAULT_GUARD_S,
    ):
        if not settings.causal:
            raise ValueError("the live engine needs a causal setting (live_settings)")
        if not rate_hz > 0:
            raise InputError("must be > 0", key="--rate")
        self.network = network
        self.bodies = dict(bodies)
        self.names = list(self.bodies)
        self.rate_hz = float(rate_hz)
        self.settings = settings
        self.guard_s = float(guard_s)
        self.tx_index = {tid: k for k, tid in enumerate(network.ids)}
        self.rx_route: dict[str, tuple[int, int]] = {}
        for b, name in enumerate(self.names):
            for m, rid in enumerate(self.bodies[name].receiver_ids):
                if rid in self.rx_route:
                    other = self.names[self.rx_route[rid][0]]
                    raise InputError(
                        f"receiver id {rid!r} is in two bodies ({other}, {name}): "
                        "ids must be distinct across the bodies of one network",
                        key="--body",
                    )
                self.rx_route[rid] = (b, m)
        periods = [tx.period_s for tx in network.transmitters]
        self.max_period_s = max(periods) if periods else 0.0
        span = settings.window_s if settings.mode == "motion" else 0.25
        self.lookback_s = span + 3.0 * self.max_period_s
        # causal motion nodes take their rows (planes, sigmas) straight from the streams
        self._window_rows = settings.mode is SyncMode.MOTION
        self.warmup_s = span + 2.0 * self.max_period_s
        self.reset()

    # ------------------------------------------------------------------ input
    def reset(self) -> None:
        """Forget all data (a sender restart): buffers, data clock, node schedule."""
        self._late_before = self.late_events() if hasattr(self, "streams") else 0
        self.measurers = [
            PoseMeasurer(self.network, self.bodies[n], self.settings) for n in self.names
        ]
        self.streams = [
            HitStream(self.network, self.bodies[n].receiver_ids, m.noise, m.hit_filter_settings())
            for n, m in zip(self.names, self.measurers, strict=True)
        ]
        self.data_clock_s = -math.inf
        # data time before which every event has arrived, as far as the input tells
        # (complete, time-ordered input from one sender: add_coded's ``complete``)
        self.complete_clock_s = -math.inf
        self._time_ordered = True  # no datagram so far began before the last one ended
        self._last_t_max = -math.inf
        self.next_node_k: int | None = None
        self.n_unknown_ids = 0
        self.n_events = 0
        self._adds = 0
        self._route_cache: dict = {}
        # events added, not yet pushed to the streams (_flush), and their body
        self._pending = {k: np.empty(1024, dt) for k, dt in _PENDING_COLUMNS}
        self._n_pending = 0

    def add_events(
        self, times_s, receiver_ids, transmitter_ids, kind, arrival_s: float, complete=False
    ) -> int:
        """Buffer one datagram's events; returns how many had unknown ids (dropped).

        Parameters
        ----------
        times_s : ndarray, shape (N,)
        receiver_ids, transmitter_ids : sequence of str, length N
        kind : ndarray of int, shape (N,)
        arrival_s : float
            Wall-clock arrival of the datagram.
        complete : bool
            Every datagram the input sent before this one has arrived (one sender, no
            sequence number missing; :class:`InputOrder`).  While such datagrams are
            also in time order, a node is ready as soon as an event later than ``t +
            latency`` has arrived, without the guard (:meth:`ready_nodes`).
        """
        n = len(times_s)
        ids, code = np.unique(
            np.asarray([*receiver_ids, *transmitter_ids], dtype=object).astype(str),
            return_inverse=True,
        )
        return self.add_coded(
            times_s, tuple(ids), code[:n], code[n:], kind, arrival_s, complete=complete
        )

    def add_datagram(self, dg, arrival_s: float, complete: bool = False) -> int:
        """:meth:`add_events` of a decoded :class:`~dockpose.stream.datagrams.EventDatagram`
        (its sender's clock, if reported, with it: :meth:`add_clock`)."""
        bad = self.add_coded(
            dg.times_s, dg.ids, dg.receiver_code, dg.transmitter_code, dg.kind, arrival_s,
            complete=complete,
        )  # fmt: skip
        if complete:
            self.add_clock(dg.clock_s)
        return bad

    def add_clock(self, clock_s: float) -> None:
        """The input's sender reports that no event earlier than ``clock_s`` is still to
        come, and every datagram it sent so far has arrived (the caller's
        :class:`InputOrder`): nodes up to ``clock_s - latency`` are ready without
        waiting for a later event or the guard (:meth:`ready_nodes`).  NaN: nothing.

        The nodes' events are the same either way (those up to ``t + latency``, all
        in), so a node solved on the clock is the node solved after the guard.
        """
        if clock_s > self.complete_clock_s:
            self.complete_clock_s = float(clock_s)

    def _routes(self, ids: tuple):
        """Per id of a table: body, receiver index in it, transmitter index (-1: none)."""
        got = self._route_cache.get(ids)
        if got is None:
            none = (-1, -1)
            body = np.array([self.rx_route.get(i, none)[0] for i in ids], dtype=np.int64)
            rx = np.array([self.rx_route.get(i, none)[1] for i in ids], dtype=np.int64)
            tx = np.array([self.tx_index.get(i, -1) for i in ids], dtype=np.int64)
            if len(self._route_cache) > 4096:
                self._route_cache.clear()
            got = self._route_cache[ids] = (body, rx, tx)
        return got

    def add_coded(
        self, times_s, ids, receiver_code, transmitter_code, kind, arrival_s, complete=False
    ) -> int:
        """:meth:`add_events` with the ids given as an id table and codes into it."""
        n = len(times_s)
        if n == 0:
            return 0
        body_t, rx_t, tx_t = self._routes(ids if isinstance(ids, tuple) else tuple(ids))
        # routed straight into the pending queue, handed to the bodies' streams in one go
        # before a stream is next used (_flush): a node comes every few datagrams, and
        # splitting each datagram by body cost more than the datagram's other work
        m = self._n_pending
        q = self._pending
        if m + n > len(q["t"]):
            for key in q:
                q[key] = _grown(q[key], m + n, m)
        t_range = np.empty(2)
        n_ok = _route_kernel(
            np.asarray(times_s, dtype=float), np.asarray(receiver_code, dtype=np.int64),
            np.asarray(transmitter_code, dtype=np.int64), np.asarray(kind, dtype=np.int8),
            body_t, rx_t, tx_t, q["t"][m:], q["rx"][m:], q["tx"][m:], q["kind"][m:],
            q["body"][m:], t_range,
        )  # fmt: skip
        if n_ok < 0:
            raise IndexError("an event's receiver or transmitter code lies outside its id table")
        bad = n - n_ok
        self.n_unknown_ids += bad
        if not n_ok:
            return bad
        q["arrival"][m : m + n_ok] = float(arrival_s)
        self._n_pending = m + n_ok
        self.n_events += n_ok
        t_min, t_max = t_range.tolist()
        self.data_clock_s = max(self.data_clock_s, t_max)
        if t_min < self._last_t_max:
            # the input is not in time order across datagrams (the spec allows a
            # logger's rows a couple of ms of disorder): the guard alone, from now on
            self._time_ordered = False
        self._last_t_max = max(self._last_t_max, t_max)
        if complete and self._time_ordered:
            self.complete_clock_s = max(self.complete_clock_s, self.data_clock_s)
        self._adds += 1
        if self._adds % 256 == 0 and self.next_node_k is not None:
            # no node still to come looks further back than this (nodes are handed
            # out in order and solved before the next datagram is added)
            floor = self.node_time(self.next_node_k) - self.lookback_s - self.max_period_s
            self._flush()
            for stream in self.streams:
                stream.trim_before(floor)
        if self.next_node_k is None:
            self.next_node_k = math.ceil((t_min + self.warmup_s) * self.rate_hz)
        return bad

    def _flush(self) -> None:
        """Push the events of the datagrams added since the last flush into their bodies'
        hit streams, in arrival order (each event with its datagram's arrival time)."""
        m = self._n_pending
        if not m:
            return
        self._n_pending = 0
        q = self._pending
        t, rx, tx, kd, arrival = (q[k][:m] for k in ("t", "rx", "tx", "kind", "arrival"))
        if len(self.streams) == 1:
            self.streams[0].push(t, rx, tx, kd, arrival)
            return
        body_of = q["body"][:m]
        counts = np.bincount(body_of, minlength=len(self.streams)).tolist()
        for b, stream in enumerate(self.streams):
            if counts[b]:  # body b's events, in arrival order
                stream.push_routed(t, rx, tx, kd, arrival, body_of, b, counts[b])

    def add_event_table(self, events: EventTable, arrival_s: float = 0.0) -> int:
        """Buffer the rows of an :class:`EventTable` (ids taken from the table) as one datagram."""
        ids = (*events.receiver_ids, *events.transmitter_ids)
        n_rx = len(events.receiver_ids)
        return self.add_coded(
            events.times_s, ids, events.receiver_index, events.transmitter_index + n_rx,
            events.kind, arrival_s,
        )  # fmt: skip

    # ---------------------------------------------------------------- schedule
    def node_time(self, k: int) -> float:
        return k / self.rate_hz

    def ready_nodes(self) -> list[float]:
        """Node times now ready (in order); each is handed out once.

        Node ``t`` is ready once the data clock has passed ``t + latency + guard``, or,
        while the input is complete and in time order (``complete`` datagrams), once
        an event later than ``t + latency`` has arrived: then no event the node may
        use can still come, and it is solved from the events it would have had after
        the guard (the same pose, up to 2 ms sooner)."""
        out = []
        if self.next_node_k is None:
            return out
        horizon = max(
            self.data_clock_s - self.settings.latency_s - self.guard_s,
            self.complete_clock_s - self.settings.latency_s,
        )
        while self.node_time(self.next_node_k) < horizon:
            out.append(self.node_time(self.next_node_k))
            self.next_node_k += 1
        return out

    # ------------------------------------------------------------------ solve
    def solve(self, body: str, t_node_s: float) -> NodeResult:
        """Solve one body at one node from the events buffered now."""
        b = self.names.index(body)
        stream = self.streams[b]
        lo = t_node_s - self.lookback_s
        hi = t_node_s + self.settings.latency_s
        self._advance(stream, t_node_s)
        if self._window_rows:
            # causal motion: the window's rows straight from the stream, each hit's
            # plane and sigma computed once as it entered it (the stream has the
            # measurer's noise model: reset)
            first, last, avail = causal_window_s(self.settings, t_node_s)
            n_events, last_arrival, rows, n_removed = stream.node_window(lo, hi, first, last, avail)
            if n_events == 0:
                return NodeResult(body, t_node_s, Status.NO_DATA)
            o = self.measurers[b].measure_window(rows, t_node_s)
        else:
            n_events, last_arrival = stream.events_between(lo, hi)
            if n_events == 0:
                return NodeResult(body, t_node_s, Status.NO_DATA)
            hits, n_removed = stream.window(lo, hi)
            o = self.measurers[b].measure_one(hits, t_node_s)
        n_rejected = n_removed + o.n_rejected
        if not o.ok:
            return NodeResult(
                body,
                t_node_s,
                o.status,
                n_used=o.n_used,
                n_rejected=n_rejected,
                last_arrival_s=last_arrival,
            )
        cov = o.cov_deg()  # [x, y, z mm, rx, ry, rz deg]
        return NodeResult(
            body,
            t_node_s,
            o.status,
            R_body2gcs=o.R_body2gcs.copy(),
            t_mm=o.t_mm.copy(),
            cov_user=cov,
            n_used=o.n_used,
            n_rejected=n_rejected,
            rms_mm=o.residual_rms_mm,
            last_arrival_s=last_arrival,
        )

    def buffered_events(self) -> int:
        """Events and hits held in the hit streams now (bounded by the lookback)."""
        self._flush()
        return sum(s.buffered() for s in self.streams)

    def late_events(self) -> int:
        """Events that arrived after their time had been processed (dropped), this run."""
        return getattr(self, "_late_before", 0) + sum(s.n_late_events for s in self.streams)

    def skip(self, body: str, t_node_s: float) -> None:
        """Pass node ``t_node_s`` of ``body`` without solving it (published ``late``): its
        events are processed all the same, so the input queue stays bounded and the
        hits of later nodes are those of a run that solved it."""
        self._advance(self.streams[self.names.index(body)], t_node_s)

    def _advance(self, stream: HitStream, t_node_s: float) -> None:
        """Process ``stream``'s events up to node ``t_node_s`` (plus the latency) and forget
        what no later node looks at."""
        self._flush()
        stream.advance(t_node_s + self.settings.latency_s)
        stream.trim_before(t_node_s - self.lookback_s - self.max_period_s, slack_s=0.1)
