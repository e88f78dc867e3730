"""Plane hits of a stream of raw events, kept up to date as events arrive (the live path).

:func:`dockpose.wmps.angles.hits_from_events` and
:func:`dockpose.wmps.hit_filter.filter_hits` work on a whole recording.  A
live service solving a node every few milliseconds cannot redo them over a
recent window at every node (that costs more than the pose itself); a
:class:`HitStream` does each hit's work once:

* events are queued as they arrive and processed in time order up to a
  *horizon* (the latest node time plus the latency), never beyond;
* a plane hit waits until the next sync of its transmitter (for that
  receiver) closes its revolution; then its head angle, revolution and period
  are those of the spec rule (``theta = 2 pi (t - s0) / (s1 - s0)``, the
  revolution reconstructed across missing syncs as in
  :mod:`dockpose.wmps.angles`) and the period checks of the hit filter apply;
* a hit that passes them is judged by the causal series test against the
  carried last hits of its series (:class:`dockpose.wmps.hit_filter.SeriesState`).

Each :meth:`HitStream.advance` is one compiled pass (:func:`_advance_kernel`);
the hits are stored in event order, so a node's window is a slice.  As a hit
enters the store its GCS plane and head-angle sigma are computed once and kept
with it (consecutive nodes share almost all their hits), and
:meth:`HitStream.window_rows` hands a ``motion`` node its rows in the
constraint builder's order in one compiled pass.

For every hit that the filter keeps this gives exactly what the whole-file
functions give with a causal filter (same angle, sync, period, verdict, to
the bit): those hits lie in a revolution of about one nominal period, where
the rule does not depend on anything but the two syncs.  Hits that cannot be
used are counted by reason; their reason can differ from the whole-file
account (a reconstructed revolution is judged against the syncs seen so far,
a hit still waiting after six revolutions is dropped as ``sync_gap``).

Events older than the processed horizon when they arrive (reordered beyond
the service's guard) are dropped and counted (``n_late_events``): the
stream's state is a function of the events it processed, in order.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dockpose.wmps.angles import MAX_BRIDGED_REVOLUTIONS, AngleDrop
from dockpose.wmps.hit_filter import (
    HitFilterReport,
    HitFilterSettings,
    HitRejection,
    SeriesState,
    series_stream_hit_kernel,
)
from dockpose.wmps.network import Network
from dockpose.wmps.noise import MeasurementNoise
from dockpose.wmps.observations import KIND_PLANE1, KIND_SYNC, Hits
from dockpose.wmps.sync import planes_gcs_from_angles
from dockpose.wmps.transmitter import TWO_PI

#: Sync intervals per receiver-transmitter group kept for the revolution period.
REF_INTERVALS = 16
#: A hit still without a closing sync this many nominal periods after its
#: revolution opened can no longer be used (``MAX_BRIDGED_REVOLUTIONS``, and the
#: 5 % period limit): it is dropped (``sync_gap``).
MAX_WAIT_PERIODS = MAX_BRIDGED_REVOLUTIONS + 2

# counters (``HitStream.counts``)
_C_NO_SYNC_BEFORE = 0  # plane events without an angle
_C_SYNC_GAP = 1
_C_BRIDGED = 2  # hits removed by the filter
_C_PERIOD = 3
_C_OUT_OF_SERIES = 4
_C_LATE = 5  # events older than the processed horizon when they arrived
_N_COUNTS = 6


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _median_kernel(x, n):
    y = np.sort(x[:n])
    h = n // 2
    if n % 2:
        return y[h]
    return 0.5 * (y[h - 1] + y[h])


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _move_pending_kernel(p_t, p_g, p_plane, p_seq, dst, src):
    """Pending hit ``src`` to row ``dst`` (compaction, ``dst <= src``)."""
    if dst != src:
        p_t[dst] = p_t[src]
        p_g[dst] = p_g[src]
        p_plane[dst] = p_plane[src]
        p_seq[dst] = p_seq[src]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _queue_row_kernel(t, rx, tx, kind, arr, i, q_t, q_rx, q_tx, q_kind, q_arr, w):
    """Event ``i`` of the columns ``t .. arr`` to row ``w`` of the queue's columns."""
    q_t[w] = t[i]
    q_rx[w] = rx[i]
    q_tx[w] = tx[i]
    q_kind[w] = kind[i]
    q_arr[w] = arr[i]


@njit(cache=True, nogil=True)
def _advance_kernel(
    horizon, prev_horizon, N, nominal, max_period_error, series_on, sigma_tx,
    q_t, q_rx, q_tx, q_kind, q_arr, nq,
    e_t, e_arr, ne, seq_next,
    last_sync, n_sync, ref_ring, ref_n, ref_pos,
    p_t, p_g, p_plane, p_seq, n_pend,
    hist_t, hist_th, hist_n, da, db, k, accel, rate,
    h_t, h_rx, h_tx, h_plane, h_seq, h_theta, h_sync, h_period, h_bridged, h_kept, nh,
    counts, pair_hits, pair_removed, changed,
):  # fmt: skip
    """Process the queued events up to ``horizon`` (module docstring); returns the hits
    that became available.

    Queue ``q_*[:nq[0]]`` (compacted to what is later than ``horizon``); events
    store ``e_*[:ne[0]]`` (time order); per group (receiver x transmitter,
    ``g = rx N + tx``) the last sync and the ring of near-nominal sync intervals;
    pending hits ``p_*[:n_pend[0]]`` waiting for their closing sync; the series
    history ``hist_*``; the hit store ``h_*[:nh[0]]`` in event order (so in time
    order); counters; ``changed[0]`` is lowered to the first store row that moved
    or is new.  The caller sizes every array for ``nq[0]`` more rows.
    """
    # 1. the queued events now due, in time order, syncs before plane hits of the same time
    n_q = nq[0]
    now = np.empty(n_q, np.int64)
    n_now = 0
    w = 0
    t_now = np.empty(n_q)
    for i in range(n_q):
        t = q_t[i]
        if t <= prev_horizon:
            counts[_C_LATE] += 1
        elif t <= horizon:
            now[n_now] = i
            t_now[n_now] = t
            n_now += 1
    order = np.argsort(t_now[:n_now], kind="mergesort")
    ev = np.empty(n_now, np.int64)
    a = 0
    while a < n_now:  # runs of equal time: syncs first, both stable
        b = a + 1
        while b < n_now and t_now[order[b]] == t_now[order[a]]:
            b += 1
        m = a
        for j in range(a, b):
            if q_kind[now[order[j]]] == KIND_SYNC:
                ev[m] = now[order[j]]
                m += 1
        for j in range(a, b):
            if q_kind[now[order[j]]] != KIND_SYNC:
                ev[m] = now[order[j]]
                m += 1
        a = b
    # 2. each event: store it; a plane hit waits, a sync closes its group's pending hits
    R = ref_ring.shape[1]
    buf_t = np.empty(hist_t.shape[1] + 1)
    buf_th = np.empty(hist_t.shape[1] + 1)
    n_out = 0
    for j in range(n_now):
        i = ev[j]
        t = q_t[i]
        g = q_rx[i] * N + q_tx[i]
        seq = seq_next[0]
        seq_next[0] = seq + 1
        e_t[ne[0]] = t
        e_arr[ne[0]] = q_arr[i]
        ne[0] += 1
        if q_kind[i] != KIND_SYNC:
            if n_sync[g] == 0:
                counts[_C_NO_SYNC_BEFORE] += 1
                continue
            c = n_pend[0]
            p_t[c] = t
            p_g[c] = g
            p_plane[c] = q_kind[i] - KIND_PLANE1
            p_seq[c] = seq
            n_pend[0] = c + 1
            continue
        if n_sync[g] > 0:
            s0 = last_sync[g]
            dS = t - s0
            nom = nominal[g]
            if abs(dS / nom - 1.0) < 0.1:
                ref_ring[g, ref_pos[g]] = dS
                ref_pos[g] = (ref_pos[g] + 1) % R
                if ref_n[g] < R:
                    ref_n[g] += 1
            ref = _median_kernel(ref_ring[g], ref_n[g]) if ref_n[g] > 0 else nom
            ratio = dS / ref
            n_rev = np.rint(ratio)
            whole = abs(ratio - n_rev) < 0.1
            gap = ratio > 1.9 and not (whole and n_rev <= MAX_BRIDGED_REVOLUTIONS)
            if not (n_rev >= 2 and whole and not gap):
                n_rev = 1.0
            period = dS / n_rev
            keep = 0
            for q in range(n_pend[0]):
                if p_g[q] != g:
                    _move_pending_kernel(p_t, p_g, p_plane, p_seq, keep, q)
                    keep += 1
                    continue
                if gap:
                    counts[_C_SYNC_GAP] += 1
                    continue
                th_t = p_t[q]
                phase = (th_t - s0) / period
                n_skip = np.floor(phase)
                bridged = n_rev > 1 or n_skip >= 1
                phase -= n_skip
                theta = TWO_PI * phase
                if theta >= TWO_PI:
                    theta -= TWO_PI
                rx = g // N
                tx = g % N
                kept = False
                if bridged:
                    counts[_C_BRIDGED] += 1
                elif not abs(period / nom - 1.0) <= max_period_error:
                    counts[_C_PERIOD] += 1
                elif series_on:
                    s = (rx * N + tx) * 2 + p_plane[q]
                    kept = series_stream_hit_kernel(
                        s, th_t, theta, sigma_tx[tx], hist_t, hist_th, hist_n,
                        da, db, k, accel, rate, buf_t, buf_th,
                    )  # fmt: skip
                    if not kept:
                        counts[_C_OUT_OF_SERIES] += 1
                else:
                    kept = True
                pair_hits[g] += 1
                if not kept:
                    pair_removed[g] += 1
                # into the store, kept in event order (a hit waits at most for its sync)
                pos = nh[0]
                while pos > 0 and h_seq[pos - 1] > p_seq[q]:
                    pos -= 1
                for r in range(nh[0], pos, -1):
                    h_t[r] = h_t[r - 1]
                    h_rx[r] = h_rx[r - 1]
                    h_tx[r] = h_tx[r - 1]
                    h_plane[r] = h_plane[r - 1]
                    h_seq[r] = h_seq[r - 1]
                    h_theta[r] = h_theta[r - 1]
                    h_sync[r] = h_sync[r - 1]
                    h_period[r] = h_period[r - 1]
                    h_bridged[r] = h_bridged[r - 1]
                    h_kept[r] = h_kept[r - 1]
                if pos < changed[0]:
                    changed[0] = pos
                h_t[pos] = th_t
                h_rx[pos] = rx
                h_tx[pos] = tx
                h_plane[pos] = p_plane[q]
                h_seq[pos] = p_seq[q]
                h_theta[pos] = theta
                h_sync[pos] = s0 + n_skip * period
                h_period[pos] = period
                h_bridged[pos] = bridged
                h_kept[pos] = kept
                nh[0] += 1
                n_out += 1
            n_pend[0] = keep
        last_sync[g] = t
        n_sync[g] += 1
    # 3. the queue keeps what is later than the horizon; stale pending hits go
    for i in range(n_q):
        if q_t[i] > horizon:
            _queue_row_kernel(q_t, q_rx, q_tx, q_kind, q_arr, i, q_t, q_rx, q_tx, q_kind, q_arr, w)
            w += 1
    nq[0] = w
    keep = 0
    for q in range(n_pend[0]):
        g = p_g[q]
        if horizon - last_sync[g] > MAX_WAIT_PERIODS * nominal[g]:
            counts[_C_SYNC_GAP] += 1
            continue
        _move_pending_kernel(p_t, p_g, p_plane, p_seq, keep, q)
        keep += 1
    n_pend[0] = keep
    return n_out


@njit(cache=True, nogil=True)
def _window_rows_kernel(h_t, h_rx, h_tx, h_plane, h_sync, h_period, h_kept, a, b, avail_s, N, G2,
                        idx, avail):  # fmt: skip
    """Store rows ``a:b`` that are kept and final by ``avail_s``, stably sorted by
    ``(rx N + tx) 2 + plane`` (a counting sort), into ``idx`` with their ``available``;
    returns their number (:meth:`HitStream.window_rows`)."""
    count = np.zeros(G2 + 1, np.int64)
    n = 0
    for i in range(a, b):
        if h_kept[i] and max(h_t[i], h_sync[i] + h_period[i]) <= avail_s:
            count[(h_rx[i] * N + h_tx[i]) * 2 + h_plane[i] + 1] += 1
            n += 1
    for k in range(G2):
        count[k + 1] += count[k]
    for i in range(a, b):
        if h_kept[i]:
            av = max(h_t[i], h_sync[i] + h_period[i])
            if av <= avail_s:
                k = (h_rx[i] * N + h_tx[i]) * 2 + h_plane[i]
                idx[count[k]] = i
                avail[count[k]] = av
                count[k] += 1
    return n


@njit(cache=True, nogil=True)
def _node_span_kernel(e_t, e_arr, h_t, h_kept, lo_s, hi_s, first_s, last_s, out):
    """:meth:`HitStream.node_window`'s spans: ``out`` gets the processed events with
    ``lo < t <= hi`` (their number and, as a float, the latest arrival, NaN without
    one), the hits of that span the filter removed, and the store's rows ``first <= t
    <= last`` (start and end) as ``[n, arrival, removed, a, b]``; the searches and
    counts of :meth:`~HitStream.events_between`, :meth:`~HitStream.removed_between`
    and :meth:`~HitStream.window_rows`."""
    a = np.searchsorted(e_t, lo_s, side="right")
    b = np.searchsorted(e_t, hi_s, side="right")
    arrival = np.nan
    if b > a:
        arrival = e_arr[a]
        for i in range(a + 1, b):
            x = e_arr[i]
            if np.isnan(x) or x > arrival:  # np.max: NaN wins
                arrival = x
                if np.isnan(x):
                    break
    out[0] = max(b - a, 0)
    out[1] = arrival
    a = np.searchsorted(h_t, lo_s, side="right")
    b = np.searchsorted(h_t, hi_s, side="right")
    kept = 0
    for i in range(a, b):
        if h_kept[i]:
            kept += 1
    out[2] = (b - a) - kept
    out[3] = np.searchsorted(h_t, first_s, side="left")
    out[4] = np.searchsorted(h_t, last_s, side="right")


@njit(cache=True, nogil=True)
def _gather_rows_kernel(idx, h_t, h_rx, h_tx, h_plane, h_theta, h_period, h_pg, h_sig,
                        t, rx, tx, plane, theta, period, pg, sig):  # fmt: skip
    """Store rows ``idx`` of each column into the window's arrays (one pass instead of
    a fancy index per column; the values are copied, not computed)."""
    for j in range(len(idx)):
        i = idx[j]
        t[j] = h_t[i]
        rx[j] = h_rx[i]
        tx[j] = h_tx[i]
        plane[j] = h_plane[i]
        theta[j] = h_theta[i]
        period[j] = h_period[i]
        for k in range(4):
            pg[j, k] = h_pg[i, k]
        sig[j] = h_sig[i]


@njit(cache=True, nogil=True)
def _push_routed_kernel(t, rx, tx, kind, arrival, body, b, q_t, q_rx, q_tx, q_kind, q_arr, n):
    """Append the events with ``body == b``, in order, to the queue from row ``n``."""
    w = n
    for i in range(len(t)):
        if body[i] == b:
            _queue_row_kernel(t, rx, tx, kind, arrival, i, q_t, q_rx, q_tx, q_kind, q_arr, w)
            w += 1


def _grown(a: np.ndarray, need: int, n: int) -> np.ndarray:
    """``a`` with room for ``need`` rows (its first ``n`` kept), doubling."""
    if need <= len(a):
        return a
    out = np.empty((max(2 * len(a), need), *a.shape[1:]), a.dtype)
    out[:n] = a[:n]
    return out


_HIT_COLUMNS = (
    ("t", np.float64), ("rx", np.int64), ("tx", np.int64), ("plane", np.int64),
    ("seq", np.int64), ("theta", np.float64), ("sync", np.float64),
    ("period", np.float64), ("bridged", np.bool_), ("kept", np.bool_),
)  # fmt: skip
#: per hit, computed once as it enters the store: its GCS plane (``planes_gcs_from_angles``)
_PLANE_COLUMN = "plane_gcs"
#: and its head-angle sigma (``MeasurementNoise.head_angle_sigma_rad``)
_SIGMA_COLUMN = "angle_sigma"
_QUEUE_COLUMNS = (
    ("t", np.float64), ("rx", np.int64), ("tx", np.int64), ("kind", np.int8),
    ("arrival", np.float64),
)  # fmt: skip


class HitStream:
    """Raw events of one body in, usable plane hits out (module docstring).

    Parameters
    ----------
    network : Network
    receiver_ids : sequence of str
        The body's receivers (``receiver_index`` of the events indexes them).
    noise : MeasurementNoise, optional
        Default: the network's values.
    settings : HitFilterSettings, optional
        Causal (the default here).
    """

    def __init__(
        self,
        network: Network,
        receiver_ids,
        noise: MeasurementNoise | None = None,
        settings: HitFilterSettings | None = None,
    ):
        self.network = network
        self.receiver_ids = tuple(receiver_ids)
        self.transmitter_ids = tuple(network.ids)
        M, N = len(self.receiver_ids), len(network)
        self.M, self.N = M, N
        self.settings = settings or HitFilterSettings(causal=True)
        noise = noise or MeasurementNoise.from_network(network)
        self.noise = noise
        self.series = SeriesState(M, N, noise, self.settings)
        G = M * N
        periods = np.array([tx.period_s for tx in network.transmitters], dtype=np.float64)
        self.nominal = np.tile(periods, M)  # group g = rx N + tx
        self.last_sync = np.zeros(G)
        self.n_sync = np.zeros(G, np.int64)
        self.ref_ring = np.zeros((G, REF_INTERVALS))
        self.ref_n = np.zeros(G, np.int64)
        self.ref_pos = np.zeros(G, np.int64)
        self.n_pend = np.zeros(1, np.int64)
        self.p_t = np.zeros(256)
        self.p_g, self.p_plane, self.p_seq = (np.zeros(256, np.int64) for _ in range(3))
        self.counts = np.zeros(_N_COUNTS, np.int64)
        self.pair_hits_g = np.zeros(G, np.int64)
        self.pair_removed_g = np.zeros(G, np.int64)
        self.horizon_s = -np.inf
        self.seq_next = np.zeros(1, np.int64)
        self.q = {k: np.empty(1024, dt) for k, dt in _QUEUE_COLUMNS}
        self.nq = np.zeros(1, np.int64)
        self.e_t, self.e_arr = np.empty(4096), np.empty(4096)
        self.ne = np.zeros(1, np.int64)
        self.h = {k: np.empty(4096, dt) for k, dt in _HIT_COLUMNS}
        self.h[_PLANE_COLUMN] = np.empty((4096, 4))
        self.h[_SIGMA_COLUMN] = np.empty(4096)
        self._changed = np.zeros(1, np.int64)
        self.nh = np.zeros(1, np.int64)

    @property
    def n_late_events(self) -> int:
        """Events that arrived after their time had been processed (dropped)."""
        return int(self.counts[_C_LATE])

    # ------------------------------------------------------------------ input
    def push(self, times_s, receiver_index, transmitter_index, kind, arrival_s: float = 0.0):
        """Queue events (any order; processed by :meth:`advance`)."""
        m = len(times_s)
        if not m:
            return
        n = int(self.nq[0])
        if n + m > len(self.q["t"]):
            for key, _ in _QUEUE_COLUMNS:
                self.q[key] = _grown(self.q[key], n + m, n)
        self.q["t"][n : n + m] = times_s
        self.q["rx"][n : n + m] = receiver_index
        self.q["tx"][n : n + m] = transmitter_index
        self.q["kind"][n : n + m] = kind
        self.q["arrival"][n : n + m] = arrival_s
        self.nq[0] = n + m

    def push_routed(self, times_s, receiver_index, transmitter_index, kind, arrival_s, body,
                    b: int, m: int):  # fmt: skip
        """:meth:`push` of the ``m`` events with ``body == b`` (arrays of one length), in
        their order: one body's share of several bodies' events."""
        n = int(self.nq[0])
        if n + m > len(self.q["t"]):
            for key, _ in _QUEUE_COLUMNS:
                self.q[key] = _grown(self.q[key], n + m, n)
        q = self.q
        _push_routed_kernel(
            times_s, receiver_index, transmitter_index, kind, arrival_s, body, b,
            q["t"], q["rx"], q["tx"], q["kind"], q["arrival"], n,
        )  # fmt: skip
        self.nq[0] = n + m

    def queued(self) -> int:
        return int(self.nq[0])

    def advance(self, horizon_s: float) -> int:
        """Process the queued events up to ``horizon_s`` (inclusive) in time order.

        Syncs go before plane hits of the same time (a hit at a sync's time
        belongs to the revolution that sync opens, as in the spec rule).
        Returns the number of hits that became available.
        """
        if horizon_s <= self.horizon_s:
            return 0
        prev, self.horizon_s = self.horizon_s, float(horizon_s)
        nq = int(self.nq[0])
        if nq == 0:
            return 0
        ne, npend, nh = int(self.ne[0]), int(self.n_pend[0]), int(self.nh[0])
        if ne + nq > len(self.e_t):
            self.e_t = _grown(self.e_t, ne + nq, ne)
            self.e_arr = _grown(self.e_arr, ne + nq, ne)
        if npend + nq > len(self.p_t):
            self.p_t = _grown(self.p_t, npend + nq, npend)
            self.p_g = _grown(self.p_g, npend + nq, npend)
            self.p_plane = _grown(self.p_plane, npend + nq, npend)
            self.p_seq = _grown(self.p_seq, npend + nq, npend)
        if nh + npend + nq > len(self.h["t"]):
            for key in self.h:
                self.h[key] = _grown(self.h[key], nh + npend + nq, nh)
        st, ser, q, h = self.settings, self.series, self.q, self.h
        self._changed[0] = nh
        n_out = _advance_kernel(
            self.horizon_s, prev, self.N, self.nominal, float(st.max_period_error),
            bool(st.series), ser.sigma,
            q["t"], q["rx"], q["tx"], q["kind"], q["arrival"], self.nq,
            self.e_t, self.e_arr, self.ne, self.seq_next,
            self.last_sync, self.n_sync, self.ref_ring, self.ref_n, self.ref_pos,
            self.p_t, self.p_g, self.p_plane, self.p_seq, self.n_pend,
            ser.hist_t, ser.hist_th, ser.hist_n, ser.da, ser.db, float(st.series_k),
            float(st.max_angular_accel_rad_s2), float(st.max_angular_rate_rad_s),
            h["t"], h["rx"], h["tx"], h["plane"], h["seq"], h["theta"], h["sync"],
            h["period"], h["bridged"], h["kept"], self.nh,
            self.counts, self.pair_hits_g, self.pair_removed_g, self._changed,
        )  # fmt: skip
        a, b = int(self._changed[0]), int(self.nh[0])
        if b > a:  # the planes and sigmas of the rows that are new or moved
            tx, theta = h["tx"][a:b], h["theta"][a:b]
            h[_PLANE_COLUMN][a:b] = planes_gcs_from_angles(
                self.network, tx, h["plane"][a:b], np.mod(theta, TWO_PI)
            )
            h[_SIGMA_COLUMN][a:b] = self.noise.head_angle_sigma_rad(tx, theta, h["period"][a:b])
        return n_out

    # ----------------------------------------------------------------- output
    def trim_before(self, t_s: float, slack_s: float = 0.0) -> None:
        """Forget hits and events before ``t_s`` (nothing later will ask for them);
        with ``slack_s``, only once the oldest is that much older (amortised)."""
        ne = int(self.ne[0])
        if not ne or self.e_t[0] >= t_s - slack_s:
            return
        a = int(np.searchsorted(self.e_t[:ne], t_s, side="left"))
        self.e_t[: ne - a] = self.e_t[a:ne]
        self.e_arr[: ne - a] = self.e_arr[a:ne]
        self.ne[0] = ne - a
        nh = int(self.nh[0])
        a = int(np.searchsorted(self.h["t"][:nh], t_s, side="left"))
        if a:
            for v in self.h.values():
                v[: nh - a] = v[a:nh]
            self.nh[0] = nh - a

    def window(self, lo_s: float, hi_s: float) -> tuple[Hits, int]:
        """The kept hits with ``lo_s < t <= hi_s`` in event order, and how many hits
        of that span the filter removed.

        Returns
        -------
        hits : Hits
            Every row closed (its closing sync processed), not bridged.
        n_removed : int
        """
        h, nh = self.h, int(self.nh[0])
        a = int(np.searchsorted(h["t"][:nh], lo_s, side="right"))
        b = int(np.searchsorted(h["t"][:nh], hi_s, side="right"))
        sel = a + np.flatnonzero(h["kept"][a:b])
        hits = Hits(
            times_s=h["t"][sel],
            receiver_index=h["rx"][sel],
            transmitter_index=h["tx"][sel],
            plane_index=h["plane"][sel],
            theta_rad=h["theta"][sel],
            sync_s=h["sync"][sel],
            period_s=h["period"][sel],
            receiver_ids=self.receiver_ids,
            transmitter_ids=self.transmitter_ids,
            period_closed=np.ones(len(sel), bool),
            bridged=h["bridged"][sel],
        )
        return hits, (b - a) - len(sel)

    def removed_between(self, lo_s: float, hi_s: float) -> int:
        """Hits with ``lo_s < t <= hi_s`` that the filter removed."""
        h, nh = self.h, int(self.nh[0])
        a = int(np.searchsorted(h["t"][:nh], lo_s, side="right"))
        b = int(np.searchsorted(h["t"][:nh], hi_s, side="right"))
        return (b - a) - int(np.count_nonzero(h["kept"][a:b]))

    def window_rows(self, first_s: float, last_s: float, available_s: float) -> dict:
        """The kept hits a node's time window holds, in constraint order.

        Those with ``first_s <= t <= last_s`` whose angle was final
        (``max(t, sync + period) <= available_s``), ordered by receiver,
        transmitter and plane, by time within: the rows
        :func:`dockpose.wmps.sync.constraints_window` makes of them, found in one
        compiled pass over the store.

        Returns
        -------
        dict of str -> ndarray
            ``t``, ``rx``, ``tx``, ``plane``, ``theta``, ``period``, ``available``
            (s), and computed once per hit as it entered the store: ``plane_gcs``
            (H, 4), its GCS plane (:func:`~dockpose.wmps.sync.planes_gcs_from_angles`)
            and ``angle_sigma`` (rad), its head-angle sigma under the stream's noise
            (:meth:`~dockpose.wmps.noise.MeasurementNoise.head_angle_sigma_rad`).
        """
        h, nh = self.h, int(self.nh[0])
        a = int(np.searchsorted(h["t"][:nh], first_s, side="left"))
        b = int(np.searchsorted(h["t"][:nh], last_s, side="right"))
        return self._window_rows(a, b, available_s)

    def node_window(self, lo_s, hi_s, first_s, last_s, available_s):
        """A node's data in one call: :meth:`events_between` ``(lo_s, hi_s)``,
        :meth:`window_rows` ``(first_s, last_s, available_s)`` and
        :meth:`removed_between` ``(lo_s, hi_s)``.

        Returns
        -------
        (n_events, last_arrival_s, rows or None, n_removed)
            ``rows`` None (not gathered) without an event in the span.
        """
        ne, nh = int(self.ne[0]), int(self.nh[0])
        out = np.empty(5)
        h = self.h
        _node_span_kernel(
            self.e_t[:ne], self.e_arr[:ne], h["t"][:nh], h["kept"][:nh], float(lo_s),
            float(hi_s), float(first_s), float(last_s), out,
        )  # fmt: skip
        n_events, arrival, removed, a, b = out.tolist()
        if n_events == 0:
            return 0, float("nan"), None, int(removed)
        return int(n_events), arrival, self._window_rows(int(a), int(b), available_s), int(removed)

    def _window_rows(self, a: int, b: int, available_s: float) -> dict:
        h = self.h
        idx = np.empty(max(b - a, 0), np.int64)
        avail = np.empty(max(b - a, 0))
        n = _window_rows_kernel(
            h["t"], h["rx"], h["tx"], h["plane"], h["sync"], h["period"], h["kept"], a, b,
            available_s, self.N, 2 * self.M * self.N, idx, avail,
        )  # fmt: skip
        out = {k: np.empty(n, h[k].dtype) for k in ("t", "rx", "tx", "plane", "theta", "period")}
        out[_PLANE_COLUMN] = np.empty((n, 4))
        out[_SIGMA_COLUMN] = np.empty(n)
        _gather_rows_kernel(
            idx[:n], h["t"], h["rx"], h["tx"], h["plane"], h["theta"], h["period"],
            h[_PLANE_COLUMN], h[_SIGMA_COLUMN], out["t"], out["rx"], out["tx"], out["plane"],
            out["theta"], out["period"], out[_PLANE_COLUMN], out[_SIGMA_COLUMN],
        )  # fmt: skip
        out["available"] = avail[:n]
        return out

    def events_between(self, lo_s: float, hi_s: float) -> tuple[int, float]:
        """Processed events with ``lo_s < t <= hi_s``: their number and latest arrival."""
        et = self.e_t[: int(self.ne[0])]
        a = int(np.searchsorted(et, lo_s, side="right"))
        b = int(np.searchsorted(et, hi_s, side="right"))
        if b <= a:
            return 0, float("nan")
        return b - a, float(self.e_arr[a:b].max())

    def report(self) -> HitFilterReport:
        """What the filter removed so far (``kept`` is not recorded: empty)."""
        c = self.counts
        removed = dict.fromkeys(HitRejection, 0)
        removed[HitRejection.BRIDGED] = int(c[_C_BRIDGED])
        removed[HitRejection.PERIOD] = int(c[_C_PERIOD])
        removed[HitRejection.OUT_OF_SERIES] = int(c[_C_OUT_OF_SERIES])
        shape = (self.M, self.N)
        return HitFilterReport(
            int(self.pair_hits_g.sum()),
            removed,
            self.pair_hits_g.reshape(shape).copy(),
            self.pair_removed_g.reshape(shape).copy(),
            np.zeros(0, bool),
        )

    def dropped(self) -> dict:
        """Plane events that got no angle, by reason (:class:`AngleDrop`)."""
        return {
            AngleDrop.NO_SYNC_BEFORE: int(self.counts[_C_NO_SYNC_BEFORE]),
            AngleDrop.SYNC_GAP: int(self.counts[_C_SYNC_GAP]),
        }

    def buffered(self) -> int:
        """Events held now, queued or processed (bounded by the trim; the hits held
        are fewer than the processed events)."""
        return int(self.nq[0]) + int(self.ne[0])
