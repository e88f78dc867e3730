"""Seeded fault injection on raw wMPS events: what a real hall does to a clean recording.

Every function takes an :class:`~dockpose.wmps.observations.EventTable` (as
the simulator or a file gives it) and returns a :class:`FaultedEvents`: the
new table (in time order, except :func:`disorder_rows`, whose whole point is
rows written out of order) and a mask of the rows the fault added or changed,
so a test or a benchmark can check whether a solver named the bad hits.

Faults (each seeded by the caller's ``numpy.random.Generator``):

- :func:`add_spurious_hits` -- reflections / multipath: extra plane hits of a
  receiver-transmitter pair at a random head angle within half a revolution of
  a real hit of that pair (a reflected fan reaches the receiver at another
  head angle);
- :func:`bias_pair` -- a constant head-angle bias on one receiver-transmitter
  pair (a misaligned receiver, a reflecting surface next to it);
- :func:`silence_transmitter` -- a transmitter emits nothing for an interval;
- :func:`drop_syncs` -- sync loss: the sync pulses of one or all transmitters
  are not recorded for an interval (plane hits still are);
- :func:`block_receiver` -- a receiver sees nothing (of one or all
  transmitters) for an interval;
- :func:`sparse_revolutions` -- a lighthouse-style logger that keeps only a
  share of the revolutions (whole revolutions: their sync and their hits);
- :func:`disorder_rows` -- a logger that writes some rows late, so the file's
  rows are out of time order by less than a bound.

Times in s, angles in rad.  Head speeds come from the network's nominal
``speed_rev_s`` (a fault does not know the true per-revolution speed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dockpose.wmps.network import Network
from dockpose.wmps.observations import KIND_PLANE1, KIND_SYNC, EventTable
from dockpose.wmps.transmitter import TWO_PI


@dataclass(frozen=True)
class FaultedEvents:
    """Events after a fault, and which of their rows the fault touched.

    Attributes
    ----------
    events : EventTable
    faulty : ndarray of bool, shape (len(events),)
        Rows added or changed by the fault (removed rows are gone).
    n_added, n_removed, n_changed : int
        Rows added, removed and altered (time moved, or written out of order).
    """

    events: EventTable
    faulty: np.ndarray
    n_added: int = 0
    n_removed: int = 0
    n_changed: int = 0


def _sorted(times, rcv, trm, kind, faulty, like: EventTable) -> tuple[EventTable, np.ndarray]:
    order = np.lexsort((kind, trm, rcv, times))
    ev = EventTable(
        times[order], rcv[order], trm[order], kind[order], like.receiver_ids, like.transmitter_ids
    )
    return ev, np.asarray(faulty, dtype=bool)[order]


def _window_mask(events: EventTable, t_begin_s: float, t_end_s: float) -> np.ndarray:
    return (events.times_s >= t_begin_s) & (events.times_s < t_end_s)


def _removed(events: EventTable, drop: np.ndarray) -> FaultedEvents:
    kept = events.select(~drop)
    return FaultedEvents(kept, np.zeros(len(kept), dtype=bool), n_removed=int(drop.sum()))


def _periods(network: Network, events: EventTable) -> np.ndarray:
    if tuple(network.ids) != tuple(events.transmitter_ids):
        raise ValueError("faults: the network's transmitters differ from the events'")
    return np.array([tx.period_s for tx in network])


def add_spurious_hits(
    events: EventTable, network: Network, fraction: float, rng: np.random.Generator
) -> FaultedEvents:
    """Add ``fraction`` (of the plane hits) extra, spurious plane hits.

    Each extra hit copies the receiver and transmitter of a real hit drawn at
    random, gets plane 1 or 2 at random and a time uniform within half a
    nominal revolution of that hit (a head-angle error uniform in
    [-pi, pi)), clipped to the recording.

    Parameters
    ----------
    events : EventTable
    network : Network
        Nominal speeds (same transmitter order as ``events``).
    fraction : float
        Extra hits per real hit, >= 0 (0.05 = 5 %).
    rng : numpy.random.Generator

    Returns
    -------
    FaultedEvents
        ``faulty`` marks the added rows.
    """
    if fraction < 0:
        raise ValueError("add_spurious_hits: fraction must be >= 0")
    period = _periods(network, events)
    hit_rows = np.flatnonzero(events.kind != KIND_SYNC)
    n_extra = int(round(fraction * len(hit_rows)))
    if n_extra == 0 or len(hit_rows) == 0:
        return FaultedEvents(events, np.zeros(len(events), dtype=bool))
    src = rng.choice(hit_rows, size=n_extra, replace=n_extra > len(hit_rows))
    k = events.transmitter_index[src]
    t_new = events.times_s[src] + rng.uniform(-0.5, 0.5, n_extra) * period[k]
    t_new = np.clip(t_new, events.times_s[0], events.times_s[-1])
    kind_new = (KIND_PLANE1 + rng.integers(0, 2, n_extra)).astype(np.int8)
    ev, faulty = _sorted(
        np.concatenate([events.times_s, t_new]),
        np.concatenate([events.receiver_index, events.receiver_index[src]]),
        np.concatenate([events.transmitter_index, k]),
        np.concatenate([events.kind, kind_new]),
        np.concatenate([np.zeros(len(events), bool), np.ones(n_extra, bool)]),
        events,
    )
    return FaultedEvents(ev, faulty, n_added=n_extra)


def bias_pair(
    events: EventTable,
    network: Network,
    receiver_index: int,
    transmitter_index: int,
    bias_rad: float,
) -> FaultedEvents:
    """Shift every plane hit of one receiver-transmitter pair by a constant head angle.

    The hit time moves by ``bias_rad / (2 pi speed_rev_s)`` (nominal speed), so
    the spec's angle rule gives angles ``bias_rad`` larger (to ~0.1 %).

    Returns
    -------
    FaultedEvents
        ``faulty`` marks the shifted rows.
    """
    sel = events.receiver_index == receiver_index
    return _bias_hits(events, network, sel, transmitter_index, bias_rad)


def bias_transmitter(
    events: EventTable, network: Network, transmitter_index: int, bias_rad: float
) -> FaultedEvents:
    """Shift every plane hit of one transmitter, at every receiver, by a constant head angle.

    A misaligned or miscalibrated head: each of its pairs is biased as by
    :func:`bias_pair`, so the transmitter's rows agree with one another and
    only the other transmitters can outvote them.
    """
    sel = np.ones(len(events.times_s), dtype=bool)
    return _bias_hits(events, network, sel, transmitter_index, bias_rad)


def _bias_hits(events, network, sel, transmitter_index, bias_rad) -> FaultedEvents:
    period = _periods(network, events)
    sel = sel & (events.transmitter_index == transmitter_index) & (events.kind != KIND_SYNC)
    t = events.times_s.copy()
    t[sel] += bias_rad / TWO_PI * period[transmitter_index]
    ev, faulty = _sorted(
        t, events.receiver_index, events.transmitter_index, events.kind, sel, events
    )
    return FaultedEvents(ev, faulty, n_changed=int(sel.sum()))


def silence_transmitter(
    events: EventTable, transmitter_index: int, t_begin_s: float, t_end_s: float
) -> FaultedEvents:
    """Remove every row (syncs and hits) of one transmitter in ``[t_begin_s, t_end_s)``."""
    drop = (events.transmitter_index == transmitter_index) & _window_mask(
        events, t_begin_s, t_end_s
    )
    return _removed(events, drop)


def drop_syncs(
    events: EventTable, t_begin_s: float, t_end_s: float, transmitter_index: int | None = None
) -> FaultedEvents:
    """Sync loss: remove the sync rows (of one transmitter, or all) in ``[t_begin_s, t_end_s)``."""
    drop = (events.kind == KIND_SYNC) & _window_mask(events, t_begin_s, t_end_s)
    if transmitter_index is not None:
        drop &= events.transmitter_index == transmitter_index
    return _removed(events, drop)


def block_receiver(
    events: EventTable,
    receiver_index: int,
    t_begin_s: float,
    t_end_s: float,
    transmitter_index: int | None = None,
) -> FaultedEvents:
    """Remove every row of one receiver (of one transmitter, or all) in ``[t_begin_s, t_end_s)``."""
    drop = (events.receiver_index == receiver_index) & _window_mask(events, t_begin_s, t_end_s)
    if transmitter_index is not None:
        drop &= events.transmitter_index == transmitter_index
    return _removed(events, drop)


def revolution_index(events: EventTable, network: Network) -> np.ndarray:
    """Revolution of each row within its transmitter, from the recorded syncs, shape (N,).

    A transmitter's syncs seen by all receivers are grouped into pulses
    (a gap of over a quarter of a nominal revolution starts a new one);
    revolution ``r`` runs from pulse ``r`` to pulse ``r + 1``; rows before the
    first pulse get -1.
    """
    period = _periods(network, events)
    out = np.full(len(events), -1, dtype=np.int64)
    for k in range(len(period)):
        rows = np.flatnonzero(events.transmitter_index == k)
        if len(rows) == 0:
            continue
        ts = np.sort(events.times_s[rows[events.kind[rows] == KIND_SYNC]])
        if len(ts) == 0:
            continue
        starts = ts[np.concatenate([[True], np.diff(ts) > 0.25 * period[k]])]
        # a row at a pulse (up to the jitter between receivers) belongs to the new revolution
        out[rows] = np.searchsorted(starts, events.times_s[rows] + 1e-6 * period[k], "right") - 1
    return out


def sparse_revolutions(
    events: EventTable, network: Network, keep_fraction: float, rng: np.random.Generator
) -> FaultedEvents:
    """Keep each revolution of each transmitter (sync and hits) with probability ``keep_fraction``.

    A lighthouse-style logger samples whole sweeps: the rows of a revolution
    that is not logged are all missing, so the next logged sync may be several
    revolutions later.  Rows before a transmitter's first sync are kept.

    Returns
    -------
    FaultedEvents
        ``n_removed`` counts the rows lost.
    """
    if not 0.0 <= keep_fraction <= 1.0:
        raise ValueError("sparse_revolutions: keep_fraction must lie in [0, 1]")
    rev = revolution_index(events, network)
    n_rev = int(rev.max()) + 1 if len(rev) else 0
    keep_rev = rng.random((len(events.transmitter_ids), max(n_rev, 1))) < keep_fraction
    keep = (rev < 0) | keep_rev[events.transmitter_index, np.maximum(rev, 0)]
    return _removed(events, ~keep)


def disorder_rows(
    events: EventTable, max_delay_s: float, fraction: float, rng: np.random.Generator
) -> FaultedEvents:
    """Write ``fraction`` of the rows late by up to ``max_delay_s``: rows out of time order.

    A delayed row is written where a row of time ``t + delay`` would be
    (``delay`` uniform in ``[0, max_delay_s)``), so no row is more than
    ``max_delay_s`` out of place in time.  The returned table is NOT in time
    order (an :class:`EventTable` does not require it; files written from it
    must not be sorted by the writer).

    Returns
    -------
    FaultedEvents
        ``faulty`` marks the delayed rows; ``n_changed`` counts the rows now
        earlier in time than a row before them.
    """
    if max_delay_s < 0 or not 0.0 <= fraction <= 1.0:
        raise ValueError("disorder_rows: max_delay_s must be >= 0 and fraction in [0, 1]")
    n = len(events)
    late = rng.random(n) < fraction
    key = events.times_s + np.where(late, rng.uniform(0.0, max_delay_s, n), 0.0)
    order = np.argsort(key, kind="stable")
    ev = events.select(order)
    t = ev.times_s
    behind = t < np.maximum.accumulate(t)
    return FaultedEvents(ev, late[order], n_changed=int(behind.sum()))
