"""Head angles of plane hits from raw events, by the spec's sync rule (paper 000 eq. 2.1).

Rule (the wMPS data spec, normative; docs/formats.md): a hit of plane i at time
``t`` has the head angle ``theta = 2 pi (t - s0) / (s1 - s0)``, where ``s0`` is
the last sync of the same transmitter seen by the same receiver at or before
``t`` and ``s1`` the next one; without a next sync the period before ``s0`` is
used; without either, the transmitter's nominal speed.

Three situations the rule does not cover are handled, counted and reported
(never silently):

* a hit with no sync at or before it (from that transmitter, for that receiver)
  has no angle: it is dropped, reason ``"no_sync_before"`` (or
  ``"no_sync_from_transmitter"`` when that receiver never saw a sync of that
  transmitter at all);
* a missing sync (``s1 - s0`` within 10 % of a revolution of a whole number
  ``2 <= n <= MAX_BRIDGED_REVOLUTIONS`` of the group's revolution period: the
  median of its sync intervals within 10 % of the nominal period)
  is bridged by dividing the interval into ``n`` equal revolutions (the speed
  wander is ~0.1 %, so no real interval is mistaken for one); such hits are
  counted in ``n_bridged``.  A hit more than one revolution after the last
  sync, with no later sync, is dropped, reason ``"beyond_last_sync"``;
* a hit inside a longer sync gap (about two or more revolutions that are not a
  bridgeable whole number of them: the receiver left the transmitter's
  coverage and came back, so the syncs between were never seen) cannot be
  timed to the head: the literal rule would divide by the whole gap.  It is
  dropped, reason ``"sync_gap"``.

On data without missing syncs this is exactly the spec rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum, StrEnum

import numpy as np

from dockpose.wmps.network import Network
from dockpose.wmps.observations import KIND_PLANE1, KIND_SYNC, EventTable, Hits
from dockpose.wmps.transmitter import TWO_PI


class AngleDrop(StrEnum):
    """Why a plane event got no head angle (module docstring)."""

    NO_SYNC_FROM_TRANSMITTER = "no_sync_from_transmitter"
    NO_SYNC_BEFORE = "no_sync_before"
    BEYOND_LAST_SYNC = "beyond_last_sync"
    SYNC_GAP = "sync_gap"


DROP_REASONS = tuple(AngleDrop)


class _Code(IntEnum):
    """Per-hit codes of the vectorised rule (index into ``DROP_REASONS``; KEPT: has an angle)."""

    KEPT = -1
    NO_SYNC_FROM_TRANSMITTER = 0
    NO_SYNC_BEFORE = 1
    BEYOND_LAST_SYNC = 2
    SYNC_GAP = 3


MAX_BRIDGED_REVOLUTIONS = 4  # longest sync gap (in revolutions) whose hits are still timed


@dataclass(frozen=True)
class AngledHits(Hits):
    """:class:`Hits` plus the account of the plane events that got no angle.

    Attributes
    ----------
    dropped : dict of str -> int
        Number of plane events without an angle, by reason (keys :class:`AngleDrop`).
    dropped_event_index : ndarray of int
        Row indices (into the ``EventTable``) of those events.
    n_bridged : int
        Hits whose revolution was reconstructed across a missing sync.
    """

    dropped: dict = field(default_factory=dict)
    dropped_event_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    n_bridged: int = 0

    @property
    def n_dropped(self) -> int:
        return int(sum(self.dropped.values()))


def hits_from_events(events: EventTable, network: Network) -> AngledHits:
    """Head angle of every plane hit (spec rule), grouped per receiver x transmitter.

    Parameters
    ----------
    events : EventTable
        Raw events; ``transmitter_index`` indexes ``network`` (same order).
    network : Network
        Gives the nominal speeds (used only when a group has a single sync).

    Returns
    -------
    AngledHits
        One row per plane hit that got an angle, in time order; ``theta_rad`` in
        [0, 2 pi), ``sync_s`` the sync opening the hit's revolution, ``period_s``
        the revolution period used.  ``dropped`` counts the others by reason.
    """
    n_tx = len(events.transmitter_ids)
    if len(network) != n_tx:
        raise ValueError("events and network have different transmitter lists")
    nominal_period = np.array([tx.period_s for tx in network])
    kind = events.kind
    t_all = events.times_s
    key = events.receiver_index * n_tx + events.transmitter_index
    is_sync = kind == KIND_SYNC
    hit_rows = np.nonzero(~is_sync)[0]
    sync_rows = np.nonzero(is_sync)[0]

    # group rows by key (stable, so time order inside a group is kept)
    s_key = key[sync_rows]
    s_order = np.lexsort((t_all[sync_rows], s_key))
    s_sorted_rows = sync_rows[s_order]
    s_sorted_key = s_key[s_order]
    h_key = key[hit_rows]
    h_order = np.argsort(h_key, kind="stable")
    h_sorted_rows = hit_rows[h_order]
    h_sorted_key = h_key[h_order]

    H = len(hit_rows)
    theta = np.full(H, np.nan)
    sync_s = np.full(H, np.nan)
    period_s = np.full(H, np.nan)
    reason = np.full(H, _Code.KEPT, np.int8)
    closed = np.zeros(H, dtype=bool)
    bridged_all = np.zeros(H, dtype=bool)
    n_bridged = 0

    h_keys, h_start = np.unique(h_sorted_key, return_index=True)
    h_end = np.append(h_start[1:], H)
    s_lo = np.searchsorted(s_sorted_key, h_keys, side="left")
    s_hi = np.searchsorted(s_sorted_key, h_keys, side="right")
    for g, kk in enumerate(h_keys):
        hs = slice(h_start[g], h_end[g])
        th_t = t_all[h_sorted_rows[hs]]
        S = t_all[s_sorted_rows[s_lo[g] : s_hi[g]]]
        if len(S) == 0:
            reason[hs] = _Code.NO_SYNC_FROM_TRANSMITTER
            continue
        tx = int(kk % n_tx)
        dS = np.diff(S)
        # one revolution's period: the median of the sync intervals near the nominal one
        # (with revolutions missing, the median of all intervals may be two revolutions)
        near = dS[np.abs(dS / nominal_period[tx] - 1.0) < 0.1]
        ref = float(np.median(near)) if len(near) else nominal_period[tx]
        j = np.searchsorted(S, th_t, side="right") - 1
        before = j < 0
        jj = np.maximum(j, 0)
        s0 = S[jj]
        has_next = jj + 1 < len(S)
        s1 = S[np.minimum(jj + 1, len(S) - 1)]
        prev_period = np.where(jj >= 1, s0 - S[np.maximum(jj - 1, 0)], nominal_period[tx])
        period = np.where(has_next, s1 - s0, prev_period)
        ratio = period / ref
        n_rev = np.rint(ratio)
        whole = np.abs(ratio - n_rev) < 0.1
        # a long gap (coverage lost and regained): no reliable head angle
        gap = (ratio > 1.9) & ~(whole & (n_rev <= MAX_BRIDGED_REVOLUTIONS))
        # a missing sync: the interval is close to a whole number (>= 2) of revolutions
        n_rev = np.where((n_rev >= 2) & whole & ~gap, n_rev, 1.0)
        period = period / n_rev
        phase = (th_t - s0) / period
        n_skip = np.floor(phase)
        beyond = ~has_next & (n_skip >= 1)
        bridged = (n_rev > 1) | (n_skip >= 1)
        phase -= n_skip
        ok = ~before & ~beyond & ~gap
        n_bridged += int(np.count_nonzero(bridged & ok))
        bridged_all[hs] = bridged
        theta[hs] = np.where(ok, TWO_PI * phase, np.nan)
        sync_s[hs] = s0 + n_skip * period
        period_s[hs] = period
        closed[hs] = has_next
        r = np.full(len(th_t), _Code.KEPT, np.int8)
        r[before] = _Code.NO_SYNC_BEFORE
        r[beyond & ~before] = _Code.BEYOND_LAST_SYNC
        r[gap & ~before & ~beyond] = _Code.SYNC_GAP
        reason[hs] = r

    keep = reason == _Code.KEPT
    rows = h_sorted_rows[keep]
    order = np.argsort(rows, kind="stable")  # back to file (time) order
    rows = rows[order]
    dropped = {name: int(np.count_nonzero(reason == _Code[name.name])) for name in DROP_REASONS}
    theta_k = theta[keep][order]
    theta_k = np.where(theta_k >= TWO_PI, theta_k - TWO_PI, theta_k)
    return AngledHits(
        times_s=t_all[rows],
        receiver_index=events.receiver_index[rows],
        transmitter_index=events.transmitter_index[rows],
        plane_index=(kind[rows] - KIND_PLANE1).astype(np.int64),
        theta_rad=theta_k,
        sync_s=sync_s[keep][order],
        period_s=period_s[keep][order],
        receiver_ids=events.receiver_ids,
        transmitter_ids=events.transmitter_ids,
        period_closed=closed[keep][order],
        bridged=bridged_all[keep][order],
        dropped=dropped,
        dropped_event_index=np.sort(h_sorted_rows[~keep]),
        n_bridged=n_bridged,
    )
