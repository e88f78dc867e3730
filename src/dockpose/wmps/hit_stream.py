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
)
from dockpose.wmps.network import Network
from dockpose.wmps.noise import MeasurementNoise
from dockpose.wmps.observations import KIND_PLANE1, KIND_SYNC, Hits
from dockpose.wmps.transmitter import TWO_PI

#: Sync intervals per receiver-transmitter group kept for the revolution period.
REF_INTERVALS = 16
#: A hit still without a closing sync this many nominal periods after its
#: revolution opened can no longer be used (``MAX_BRIDGED_REVOLUTIONS``, and the
#: 5 % period limit): it is dropped (``sync_gap``).
MAX_WAIT_PERIODS = MAX_BRIDGED_REVOLUTIONS + 2

# per emitted hit: what the period checks said
CODE_FIRST = 0  # closed, one whole revolution, period within limits: to the series test
CODE_BRIDGED = 1
CODE_PERIOD = 2
# per dropped plane event (counted only)
_DROP_NO_SYNC_BEFORE = 0
_DROP_SYNC_GAP = 1


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _median_kernel(x, n):
    y = np.sort(x[:n])
    h = n // 2
    if n % 2:
        return y[h]
    return 0.5 * (y[h - 1] + y[h])


@njit(cache=True, nogil=True)
def _angle_stream_kernel(
    ev_t, ev_g, ev_plane, ev_seq, ev_sync, nominal, max_period_error,
    last_sync, n_sync, ref_ring, ref_n, ref_pos,
    p_t, p_g, p_plane, p_seq, n_pend,
    o_t, o_g, o_plane, o_seq, o_theta, o_sync, o_period, o_bridged, o_code, drops,
):  # fmt: skip
    """Process time-ordered events of one body (module docstring); returns hits emitted.

    State (updated): ``last_sync, n_sync`` per group (receiver x transmitter),
    the ring of recent near-nominal sync intervals, the pending hits
    ``p_*[:n_pend[0]]`` (waiting for their closing sync).  Output: ``o_*``
    (capacity >= pending + plane events), ``drops`` counts by reason.
    """
    n_out = 0
    R = ref_ring.shape[1]
    for e in range(len(ev_t)):
        g = ev_g[e]
        t = ev_t[e]
        if not ev_sync[e]:
            if n_sync[g] == 0:
                drops[_DROP_NO_SYNC_BEFORE] += 1
                continue
            k = n_pend[0]
            p_t[k] = t
            p_g[k] = g
            p_plane[k] = ev_plane[e]
            p_seq[k] = ev_seq[e]
            n_pend[0] = k + 1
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
                    if keep != q:
                        p_t[keep] = p_t[q]
                        p_g[keep] = p_g[q]
                        p_plane[keep] = p_plane[q]
                        p_seq[keep] = p_seq[q]
                    keep += 1
                    continue
                if gap:
                    drops[_DROP_SYNC_GAP] += 1
                    continue
                th_t = p_t[q]
                phase = (th_t - s0) / period
                n_skip = np.floor(phase)
                bridged = n_rev > 1 or n_skip >= 1
                phase -= n_skip
                theta = TWO_PI * phase
                if theta >= TWO_PI:
                    theta -= TWO_PI
                o_t[n_out] = th_t
                o_g[n_out] = g
                o_plane[n_out] = p_plane[q]
                o_seq[n_out] = p_seq[q]
                o_theta[n_out] = theta
                o_sync[n_out] = s0 + n_skip * period
                o_period[n_out] = period
                o_bridged[n_out] = bridged
                if bridged:
                    o_code[n_out] = CODE_BRIDGED
                elif not abs(period / nom - 1.0) <= max_period_error:
                    o_code[n_out] = CODE_PERIOD
                else:
                    o_code[n_out] = CODE_FIRST
                n_out += 1
            n_pend[0] = keep
        last_sync[g] = t
        n_sync[g] += 1
    return n_out


@njit(cache=True, nogil=True)
def _drop_stale_kernel(horizon, nominal, last_sync, p_t, p_g, p_plane, p_seq, n_pend, drops):
    """Drop pending hits whose revolution opened over ``MAX_WAIT_PERIODS`` ago."""
    keep = 0
    for q in range(n_pend[0]):
        g = p_g[q]
        if horizon - last_sync[g] > MAX_WAIT_PERIODS * nominal[g]:
            drops[_DROP_SYNC_GAP] += 1
            continue
        if keep != q:
            p_t[keep] = p_t[q]
            p_g[keep] = p_g[q]
            p_plane[keep] = p_plane[q]
            p_seq[keep] = p_seq[q]
        keep += 1
    n_pend[0] = keep


class _Columns:
    """Columns of equal length in preallocated arrays (append in place, grow by doubling)."""

    def __init__(self, dtypes: dict, capacity: int = 1024):
        self.dtypes = dtypes
        self.n = 0
        self.data = {k: np.empty(capacity, dt) for k, dt in dtypes.items()}

    def __len__(self):
        return self.n

    def col(self, name: str) -> np.ndarray:
        return self.data[name][: self.n]

    def append(self, **parts):
        m = len(next(iter(parts.values())))
        need = self.n + m
        cap = len(next(iter(self.data.values())))
        if need > cap:
            cap = max(2 * cap, need)
            for k, v in self.data.items():
                grown = np.empty(cap, self.dtypes[k])
                grown[: self.n] = v[: self.n]
                self.data[k] = grown
        for k, v in parts.items():
            self.data[k][self.n : need] = v
        self.n = need

    def keep(self, mask: np.ndarray):
        """Keep the rows where ``mask`` (bool, shape (n,)), in order."""
        m = int(np.count_nonzero(mask))
        for v in self.data.values():
            v[:m] = v[: self.n][mask]
        self.n = m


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
        self._alloc_pending(256)
        self.drops = np.zeros(2, np.int64)
        self.horizon_s = -np.inf
        self.n_late_events = 0
        self._seq = 0
        self._queue: list[tuple] = []
        self.hits = _Columns(
            {
                "t": np.float64, "rx": np.int64, "tx": np.int64, "plane": np.int64,
                "seq": np.int64, "theta": np.float64, "sync": np.float64,
                "period": np.float64, "bridged": np.bool_, "kept": np.bool_,
            }
        )  # fmt: skip
        self.events = _Columns({"t": np.float64, "arrival": np.float64})
        self.removed = dict.fromkeys(HitRejection, 0)
        self.pair_hits = np.zeros((M, N), np.int64)
        self.pair_removed = np.zeros((M, N), np.int64)

    def _alloc_pending(self, cap: int):
        n = int(self.n_pend[0])
        new = (np.zeros(cap), *(np.zeros(cap, np.int64) for _ in range(3)))
        if n:
            for dst, src in zip(new, (self.p_t, self.p_g, self.p_plane, self.p_seq), strict=True):
                dst[:n] = src[:n]
        self.p_t, self.p_g, self.p_plane, self.p_seq = new

    # ------------------------------------------------------------------ input
    def push(self, times_s, receiver_index, transmitter_index, kind, arrival_s: float = 0.0):
        """Queue events (any order; processed by :meth:`advance`)."""
        t = np.asarray(times_s, dtype=np.float64)
        if len(t):
            self._queue.append(
                (
                    t,
                    np.asarray(receiver_index, np.int64),
                    np.asarray(transmitter_index, np.int64),
                    np.asarray(kind, np.int8),
                    np.full(len(t), float(arrival_s)),
                )
            )

    def queued(self) -> int:
        return sum(len(q[0]) for q in self._queue)

    def advance(self, horizon_s: float) -> int:
        """Process the queued events up to ``horizon_s`` (inclusive) in time order.

        Syncs go before plane hits of the same time (a hit at a sync's time
        belongs to the revolution that sync opens, as in the spec rule).
        Returns the number of hits that became available.
        """
        if horizon_s <= self.horizon_s or not self._queue:
            self.horizon_s = max(self.horizon_s, horizon_s)
            return 0
        t, rx, tx, kind, arr = (np.concatenate([q[i] for q in self._queue]) for i in range(5))
        late = t <= self.horizon_s
        if late.any():
            self.n_late_events += int(np.count_nonzero(late))
            t, rx, tx, kind, arr = (a[~late] for a in (t, rx, tx, kind, arr))
        now = t <= horizon_s
        later = ~now
        self._queue = [tuple(a[later] for a in (t, rx, tx, kind, arr))] if later.any() else []
        self.horizon_s = horizon_s
        if not now.any():
            return 0
        t, rx, tx, kind, arr = (a[now] for a in (t, rx, tx, kind, arr))
        is_sync = kind == KIND_SYNC
        order = np.lexsort((~is_sync, t))
        t, rx, tx, kind, arr, is_sync = (a[order] for a in (t, rx, tx, kind, arr, is_sync))
        seq = self._seq + np.arange(len(t), dtype=np.int64)
        self._seq += len(t)
        self.events.append(t=t, arrival=arr)
        n_plane = int(np.count_nonzero(~is_sync))
        need = int(self.n_pend[0]) + n_plane
        if need > len(self.p_t):
            self._alloc_pending(max(2 * len(self.p_t), need))
        cap = need
        o_t, o_theta, o_sync, o_period = (np.empty(cap) for _ in range(4))
        o_g, o_plane, o_seq = (np.empty(cap, np.int64) for _ in range(3))
        o_bridged = np.empty(cap, np.bool_)
        o_code = np.empty(cap, np.int8)
        n = _angle_stream_kernel(
            t, rx * self.N + tx, (kind.astype(np.int64) - KIND_PLANE1), seq, is_sync,
            self.nominal, float(self.settings.max_period_error),
            self.last_sync, self.n_sync, self.ref_ring, self.ref_n, self.ref_pos,
            self.p_t, self.p_g, self.p_plane, self.p_seq, self.n_pend,
            o_t, o_g, o_plane, o_seq, o_theta, o_sync, o_period, o_bridged, o_code, self.drops,
        )  # fmt: skip
        _drop_stale_kernel(
            horizon_s, self.nominal, self.last_sync, self.p_t, self.p_g, self.p_plane,
            self.p_seq, self.n_pend, self.drops,
        )  # fmt: skip
        if n == 0:
            return 0
        o_t, o_g, o_plane, o_seq, o_theta, o_sync, o_period, o_bridged, o_code = (
            a[:n] for a in (o_t, o_g, o_plane, o_seq, o_theta, o_sync, o_period, o_bridged, o_code)
        )
        o_rx, o_tx = o_g // self.N, o_g % self.N
        first = o_code == CODE_FIRST
        kept = first.copy()
        if first.any():
            kept[first] = self.series.judge(
                o_rx[first], o_tx[first], o_plane[first], o_t[first], o_theta[first]
            )
        self.removed[HitRejection.BRIDGED] += int(np.count_nonzero(o_code == CODE_BRIDGED))
        self.removed[HitRejection.PERIOD] += int(np.count_nonzero(o_code == CODE_PERIOD))
        self.removed[HitRejection.OUT_OF_SERIES] += int(np.count_nonzero(first & ~kept))
        G = self.M * self.N
        self.pair_hits += np.bincount(o_g, minlength=G).reshape(self.M, self.N)
        self.pair_removed += np.bincount(o_g[~kept], minlength=G).reshape(self.M, self.N)
        self.hits.append(
            t=o_t, rx=o_rx, tx=o_tx, plane=o_plane, seq=o_seq, theta=o_theta, sync=o_sync,
            period=o_period, bridged=o_bridged, kept=kept,
        )  # fmt: skip
        return n

    # ----------------------------------------------------------------- output
    def trim_before(self, t_s: float, slack_s: float = 0.0) -> None:
        """Forget hits and events before ``t_s`` (nothing later will ask for them);
        with ``slack_s``, only once the oldest is that much older (amortised)."""
        et = self.events.col("t")
        if not len(et) or et[0] >= t_s - slack_s:
            return
        self.events.keep(et >= t_s)
        ht = self.hits.col("t")  # in the order hits closed: not sorted by time
        self.hits.keep(ht >= t_s)

    def window(self, lo_s: float, hi_s: float) -> tuple[Hits, int]:
        """The kept hits with ``lo_s < t <= hi_s`` in event order, and how many hits
        of that span the filter removed.

        Returns
        -------
        hits : Hits
            Every row closed (its closing sync processed), not bridged.
        n_removed : int
        """
        c = {k: self.hits.col(k) for k in ("t", "rx", "tx", "plane", "seq", "theta", "sync")}
        c.update(period=self.hits.col("period"), bridged=self.hits.col("bridged"))
        c["kept"] = self.hits.col("kept")
        span = (c["t"] > lo_s) & (c["t"] <= hi_s)
        sel = np.flatnonzero(span & c["kept"])
        sel = sel[np.argsort(c["seq"][sel], kind="stable")]
        n_removed = int(np.count_nonzero(span & ~c["kept"]))
        hits = Hits(
            times_s=c["t"][sel],
            receiver_index=c["rx"][sel],
            transmitter_index=c["tx"][sel],
            plane_index=c["plane"][sel],
            theta_rad=c["theta"][sel],
            sync_s=c["sync"][sel],
            period_s=c["period"][sel],
            receiver_ids=self.receiver_ids,
            transmitter_ids=self.transmitter_ids,
            period_closed=np.ones(len(sel), bool),
            bridged=c["bridged"][sel],
        )
        return hits, n_removed

    def events_between(self, lo_s: float, hi_s: float) -> tuple[int, float]:
        """Processed events with ``lo_s < t <= hi_s``: their number and latest arrival."""
        et = self.events.col("t")
        a = int(np.searchsorted(et, lo_s, side="right"))
        b = int(np.searchsorted(et, hi_s, side="right"))
        if b <= a:
            return 0, float("nan")
        return b - a, float(self.events.col("arrival")[a:b].max())

    def report(self) -> HitFilterReport:
        """What the filter removed so far (``kept`` is not recorded: empty)."""
        removed = {k: int(v) for k, v in self.removed.items()}
        n = int(self.pair_hits.sum())
        return HitFilterReport(
            n, removed, self.pair_hits.copy(), self.pair_removed.copy(), np.zeros(0, bool)
        )

    def dropped(self) -> dict:
        """Plane events that got no angle, by reason (:class:`AngleDrop`)."""
        return {
            AngleDrop.NO_SYNC_BEFORE: int(self.drops[_DROP_NO_SYNC_BEFORE]),
            AngleDrop.SYNC_GAP: int(self.drops[_DROP_SYNC_GAP]),
        }

    def buffered(self) -> int:
        """Events held now, queued or processed (bounded by the trim; the hits held
        are fewer than the processed events)."""
        return self.queued() + len(self.events)
