"""Transmitter synchronisation: time nodes and the constraints referred to them.

Paper 000, section 4.  A moving body is scanned by every transmitter at a
different instant, so constraints taken "as they come" describe the body at
different times (the paper's *dynamic error*).  This module builds, for every
time node of a timed shaft (fig. 7), the set of plane constraints a solver
uses at that node, in one of three ways:

``none``
    The latest hit of every receiver x transmitter x plane at or before the
    node (plus the allowed latency), taken as simultaneous at the node: the
    paper's "without synchronisation".
``lagrange1`` / ``lagrange2``
    The paper's method (eq. 4.1-4.7): the scan-angle sequence ``theta_j(t_j)``
    of every receiver x transmitter x plane, unwrapped across revolutions, is
    interpolated by a Lagrange polynomial of order 1 or 2 to the node time, so
    that every constraint refers to the node instant.
``motion``
    Every hit in a window around the node, each kept at its own hit time
    (``dt_s = t_hit - t_node``); :mod:`dockpose.wmps.motion` fits pose *and*
    twist to them.

Causal versus smoothing: a real-time path may only use data up to
``t_node + latency_s``.  A hit's head angle is final only once the sync that
closes its revolution has arrived (the spec's rule divides by ``s1 - s0``), so
a hit is *available* at ``max(t_hit, s0 + period)``.  Every builder takes
``latency_s`` and never uses a hit available later than ``t_node +
latency_s`` (``latency_s = inf`` is smoothing; the Lagrange builder then
centres its stencil on the node).

Frames and units: planes are in the GCS with unit normals, so
``plane . [x_gcs_mm, 1]`` is a signed distance in mm; times in s.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numba import njit

from dockpose.wmps.network import Network
from dockpose.wmps.observations import Hits

TWO_PI = 2.0 * np.pi


class SyncMode(StrEnum):
    """How constraints are referred to a time node (module docstring)."""

    NONE = "none"
    LAGRANGE1 = "lagrange1"
    LAGRANGE2 = "lagrange2"
    MOTION = "motion"


SYNC_MODES = tuple(m.value for m in SyncMode)


def node_times(t_start_s: float, t_end_s: float, rate_hz: float) -> np.ndarray:
    """The time nodes of the timed shaft (paper fig. 7): ``t_start + k / rate``.

    Parameters
    ----------
    t_start_s, t_end_s : float
        First node and the last time a node may take, s.
    rate_hz : float
        Measurement frequency (the paper: 20 Hz).

    Returns
    -------
    ndarray, shape (K,)
    """
    if rate_hz <= 0:
        raise ValueError("rate_hz must be positive")
    n = int(np.floor((t_end_s - t_start_s) * rate_hz + 1e-9)) + 1
    return t_start_s + np.arange(max(n, 0)) / rate_hz


def lagrange_at(t_s, t_samples_s, values) -> np.ndarray:
    """Lagrange polynomial through ``(t_j, values_j)`` evaluated at ``t`` (eq. 4.1).

    Parameters
    ----------
    t_s : float or ndarray, shape (...)
        Where to evaluate, s.
    t_samples_s : ndarray, shape (..., n + 1)
        Sample times (distinct), broadcast against ``t_s[..., None]``.
    values : ndarray, shape (..., n + 1)
        Sample values (e.g. unwrapped scan angles, rad).

    Returns
    -------
    ndarray, shape (...)
        ``L_n(t) = sum_j values_j prod_{i != j} (t - t_i) / (t_j - t_i)``.
    """
    return np.sum(lagrange_weights(t_s, t_samples_s) * np.asarray(values, dtype=float), axis=-1)


def lagrange_weights(t_s, t_samples_s) -> np.ndarray:
    """The Lagrange basis ``l_j(t) = prod_{i != j} (t - t_i) / (t_j - t_i)``, shape (..., n + 1).

    ``L_n(t) = sum_j l_j(t) values_j`` (:func:`lagrange_at`); ``sqrt(sum l_j^2)``
    is the noise gain of the interpolated value for independent samples.
    """
    ts = np.asarray(t_samples_s, dtype=float)
    t = np.asarray(t_s, dtype=float)[..., None]
    m = ts.shape[-1]
    shape = np.broadcast_shapes(t.shape[:-1], ts.shape[:-1])
    out = np.ones(shape + (m,))
    for j in range(m):
        for i in range(m):
            if i != j:
                out[..., j] = out[..., j] * (t[..., 0] - ts[..., i]) / (ts[..., j] - ts[..., i])
    return out


@dataclass(frozen=True)
class Constraints:
    """Plane constraints for a set of time nodes, flat and grouped by node.

    Row ``r`` says: receiver ``receiver_index[r]`` lay on ``plane_gcs[r]`` at time
    ``t_node[node_index[r]] + dt_s[r]``.

    Attributes
    ----------
    node_times_s : ndarray, shape (K,)
    node_index : ndarray, shape (C,), int, non-decreasing
    receiver_index, transmitter_index, plane_index : ndarray, shape (C,), int
    theta_rad : ndarray, shape (C,)
        Head angle of the constraint (interpolated for the Lagrange modes).
    plane_gcs : ndarray, shape (C, 4)
        ``(a, b, c, d)`` in the GCS, unit normal.
    dt_s : ndarray, shape (C,)
        Constraint time minus node time (0 for ``none`` and Lagrange modes).
    latest_used_s : ndarray, shape (C,)
        When the latest hit this constraint was made from became available
        (its closing sync), s; for latency checks.
    mode : str
    latency_s : float
        The latency bound the builder obeyed (``inf`` for smoothing).
    axis_gcs : ndarray, shape (C, 3)
        Rotation axis (LCS +Z in the GCS) of the row's transmitter.
    centre_gcs_mm : ndarray, shape (C, 3)
        LCS origin of the row's transmitter in the GCS, mm.  With the axis it
        gives the lever arm of a point ``x``: ``|(axis x n) . (x - centre)|`` mm
        of distance per rad of head angle (for weighting by angle noise).
    source_time_s : ndarray, shape (C,)
        The instant the row's angle belongs to: the hit time (``none``,
        ``motion``) or the node time (Lagrange re-timing).
    period_s : ndarray, shape (C,)
        Revolution period of the row's (latest) hit, s: maps sync jitter to
        head-angle noise (:class:`dockpose.wmps.noise.MeasurementNoise`).
    angle_noise_gain : ndarray, shape (C,)
        Standard deviation of the row's head angle in units of one hit's:
        1 for a hit used as it is, ``sqrt(sum l_j^2)`` for a Lagrange
        combination ``sum l_j theta_j`` of independent hits.
    hit_index : ndarray, shape (C,), int
        Row of the :class:`~dockpose.wmps.observations.Hits` the constraint
        was made from (for Lagrange rows: the stencil's latest hit).
    model_error_rad : ndarray, shape (C,), or None
        Predicted systematic error of the row's head angle from the mode's
        approximation of motion, rad (angle used minus the true angle at the
        row's time), estimated from the row's own series: for ``none``, the
        lag of the latest hit, ``-theta_dot (t_node - t_hit)`` with
        ``theta_dot`` the median slope of the series' last
        :data:`LAG_RATE_INTERVALS` intervals; for the Lagrange modes, the
        polynomial's remainder ``-f[t_0..t_n, t'] prod (t_node - t_j)`` with the
        divided difference taken over the stencil and its neighbour ``t'``;
        0 for ``motion`` (the motion model carries it) and where the series
        gives no estimate.  Not noise: one motion moves every row's angle, so
        the solver propagates it to the pose as a bias
        (:func:`dockpose.wmps.solve.systematic_shift`).
    model_error_gain : ndarray, shape (C,), or None
        Standard deviation of ``model_error_rad`` from the angle noise of the
        hits it was estimated from, in units of the row's own angle sigma
        (``angle_noise_gain`` times one hit's); the estimate is trusted only
        where it stands out of that noise.
    """

    node_times_s: np.ndarray
    node_index: np.ndarray
    receiver_index: np.ndarray
    transmitter_index: np.ndarray
    plane_index: np.ndarray
    theta_rad: np.ndarray
    plane_gcs: np.ndarray
    dt_s: np.ndarray
    latest_used_s: np.ndarray
    mode: str
    latency_s: float
    axis_gcs: np.ndarray | None = None
    centre_gcs_mm: np.ndarray | None = None
    source_time_s: np.ndarray | None = None
    period_s: np.ndarray | None = None
    angle_noise_gain: np.ndarray | None = None
    hit_index: np.ndarray | None = None
    model_error_rad: np.ndarray | None = None
    model_error_gain: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.node_index)

    def bounds(self) -> np.ndarray:
        """Row ranges per node: node ``k`` owns rows ``b[k]:b[k+1]``; shape (K + 1,)."""
        return np.searchsorted(self.node_index, np.arange(len(self.node_times_s) + 1))

    def max_lookahead_s(self) -> float:
        """Largest ``latest_used - t_node`` over all rows (the latency actually used)."""
        if len(self) == 0:
            return 0.0
        return float(np.max(self.latest_used_s - self.node_times_s[self.node_index]))


def planes_gcs_from_angles(
    network: Network, transmitter_index, plane_index, theta_rad
) -> np.ndarray:
    """GCS planes of the given transmitters' planes at head angles ``theta``.

    ``n_g = R_k Rz(theta) n_l``, ``d_g = d_l - n_g . p_k`` (paper eq. 2.2, 3.3).

    Parameters
    ----------
    network : Network
    transmitter_index, plane_index : ndarray, shape (C,), int
    theta_rad : ndarray, shape (C,)

    Returns
    -------
    ndarray, shape (C, 4)
    """
    ti = np.ascontiguousarray(transmitter_index, dtype=np.int64).reshape(-1)
    pi = np.ascontiguousarray(plane_index, dtype=np.int64).reshape(-1)
    th = np.ascontiguousarray(theta_rad, dtype=np.float64).reshape(-1)
    planes, Rk, pk = _stacked(network)
    out = np.empty((len(th), 4))
    planes_gcs_kernel(planes, Rk, pk, ti, pi, th, out)
    return out


@njit(cache=True, nogil=True)
def planes_gcs_kernel(planes_lcs, R_lcs2gcs, p_gcs_mm, tx, pl, theta, out):
    """:func:`planes_gcs_from_angles` row by row into ``out`` (C, 4): scalar code, so a
    hit's plane is the same to the bit whichever rows it is computed with (the live
    hit stream computes each hit's once, the batch builders per constraint row)."""
    for c in range(len(theta)):
        k = tx[c]
        j = pl[c]
        co = np.cos(theta[c])
        si = np.sin(theta[c])
        a = planes_lcs[k, j, 0]
        b = planes_lcs[k, j, 1]
        l0 = a * co - b * si
        l1 = a * si + b * co
        l2 = planes_lcs[k, j, 2]
        n0 = R_lcs2gcs[k, 0, 0] * l0 + R_lcs2gcs[k, 0, 1] * l1 + R_lcs2gcs[k, 0, 2] * l2
        n1 = R_lcs2gcs[k, 1, 0] * l0 + R_lcs2gcs[k, 1, 1] * l1 + R_lcs2gcs[k, 1, 2] * l2
        n2 = R_lcs2gcs[k, 2, 0] * l0 + R_lcs2gcs[k, 2, 1] * l1 + R_lcs2gcs[k, 2, 2] * l2
        out[c, 0] = n0
        out[c, 1] = n1
        out[c, 2] = n2
        out[c, 3] = planes_lcs[k, j, 3] - (
            n0 * p_gcs_mm[k, 0] + n1 * p_gcs_mm[k, 1] + n2 * p_gcs_mm[k, 2]
        )


#: The last networks' stacked transmitter arrays (:func:`_stacked`), by ``id``.
_STACKED: dict[int, tuple] = {}


def _stacked(network: Network) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``planes_lcs`` (T, 2, 4), ``R_lcs2gcs`` (T, 3, 3), ``p_lcs_in_gcs_mm`` (T, 3) stacked.

    Kept for the last few networks (the live path builds one node at a time);
    an entry holds its network, so its ``id`` cannot be reused while cached.
    """
    hit = _STACKED.get(id(network))
    if hit is not None and hit[0] is network:
        return hit[1]
    arrays = tuple(
        np.ascontiguousarray(np.stack([getattr(t, a) for t in network.transmitters]), np.float64)
        for a in ("planes_lcs", "R_lcs2gcs", "p_lcs_in_gcs_mm")
    )
    if len(_STACKED) >= 8:
        _STACKED.pop(next(iter(_STACKED)))
    _STACKED[id(network)] = (network, arrays)
    return arrays


@dataclass(frozen=True)
class _Series:
    """The hits of one receiver x transmitter x plane, time-sorted, angles unwrapped."""

    receiver: int
    transmitter: int
    plane: int
    times_s: np.ndarray
    theta_unwrapped_rad: np.ndarray
    available_s: np.ndarray
    period_s: np.ndarray
    hit_index: np.ndarray


def hit_available_s(hits: Hits) -> np.ndarray:
    """When each hit's angle is final: ``max(t_hit, s0 + period)``, shape (H,), s."""
    return np.maximum(hits.times_s, hits.sync_s + hits.period_s)


def hit_series(hits: Hits) -> list[_Series]:
    """Group hits by receiver x transmitter x plane; unwrap each angle sequence.

    The head angle of one receiver changes little from one revolution to the
    next, but may cross the 0 / 2 pi seam; ``np.unwrap`` makes the sequence
    continuous so that polynomial interpolation is meaningful.
    """
    key = (
        np.asarray(hits.receiver_index) * 1_000_000
        + np.asarray(hits.transmitter_index) * 10
        + np.asarray(hits.plane_index)
    )
    order = np.lexsort((hits.times_s, key))
    avail = hit_available_s(hits)
    ks = key[order]
    cuts = np.flatnonzero(np.diff(ks)) + 1
    out = []
    for grp in np.split(order, cuts):
        if len(grp) == 0:
            continue
        t = hits.times_s[grp]
        th = np.unwrap(hits.theta_rad[grp])
        av = np.maximum.accumulate(avail[grp])
        out.append(
            _Series(
                int(hits.receiver_index[grp[0]]),
                int(hits.transmitter_index[grp[0]]),
                int(hits.plane_index[grp[0]]),
                t,
                th,
                av,
                hits.period_s[grp],
                grp,
            )
        )
    return out


def _assemble(network, node_times_s, parts, mode, latency_s) -> Constraints:
    if len(parts) == 1:
        cat = parts[0]
    elif parts:
        cat = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    else:
        cat = {
            name: np.zeros(0, dtype=int if name in ("node", "rx", "tx", "pl", "hit") else float)
            for name in _PART_NAMES
        }
    order = np.lexsort((cat["pl"], cat["tx"], cat["rx"], cat["node"]))
    cat = {name: v[order] for name, v in cat.items()}
    planes = (
        planes_gcs_from_angles(network, cat["tx"], cat["pl"], np.mod(cat["theta"], TWO_PI))
        if len(order)
        else np.zeros((0, 4))
    )
    return Constraints(
        node_times_s=np.asarray(node_times_s, dtype=float),
        node_index=cat["node"].astype(int),
        receiver_index=cat["rx"].astype(int),
        transmitter_index=cat["tx"].astype(int),
        plane_index=cat["pl"].astype(int),
        theta_rad=cat["theta"],
        plane_gcs=planes,
        axis_gcs=_stacked(network)[1][:, :, 2][cat["tx"]] if len(order) else np.zeros((0, 3)),
        centre_gcs_mm=_stacked(network)[2][cat["tx"]] if len(order) else np.zeros((0, 3)),
        dt_s=cat["dt"],
        latest_used_s=cat["latest"],
        source_time_s=cat["src"],
        period_s=cat["period"],
        angle_noise_gain=cat["gain"],
        hit_index=cat["hit"].astype(int),
        model_error_rad=cat["err"],
        model_error_gain=cat["errgain"],
        mode=mode,
        latency_s=float(latency_s),
    )


_PART_NAMES = (
    "node", "rx", "tx", "pl", "theta", "dt", "latest", "src", "period", "gain", "hit", "err",
    "errgain",
)  # fmt: skip

#: ``none``: the series' angle rate is taken over up to this many of its last intervals.
LAG_RATE_INTERVALS = 8


def _series_rate(s: _Series, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle rate of series ``s`` at its hits ``j``, rad/s (NaN at a series' first hit).

    The median of the chord slopes from hit ``j`` back over ``m`` intervals,
    ``m`` from half to all of ``min(j, LAG_RATE_INTERVALS)``: long chords keep
    the angle noise small, the median keeps one bad hit from setting the rate.
    Only hits up to ``j`` enter (they were available before hit ``j``).  Also
    returns the rate's noise per unit hit-angle sigma, ``sqrt(2) / chord``
    (1/s), for the median chord.
    """
    t, th = s.times_s, s.theta_unwrapped_rad
    m_max = np.minimum(j, LAG_RATE_INTERVALS)
    m = np.arange(1, LAG_RATE_INTERVALS + 1)[None, :]
    valid = (m <= m_max[:, None]) & (2 * m >= m_max[:, None])
    back = np.clip(j[:, None] - m, 0, None)
    jj = j[:, None]
    span = np.maximum(t[jj] - t[back], 1e-9)
    slope = (th[jj] - th[back]) / span
    rate = np.full(len(j), np.nan)
    noise = np.full(len(j), np.nan)
    has = m_max > 0
    rate[has] = np.nanmedian(np.where(valid, slope, np.nan)[has], axis=1)
    noise[has] = np.sqrt(2.0) / np.nanmedian(np.where(valid, span, np.nan)[has], axis=1)
    return rate, noise


def _divided_difference(t: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Highest divided difference ``f[t_0, ..., t_m]`` per row of ``t``, ``f`` (S, m + 1).

    Also returns its noise gain: the sd for independent unit-sd values ``f``.
    """
    d = t[:, :, None] - t[:, None, :]
    m1 = t.shape[1]
    d[:, np.arange(m1), np.arange(m1)] = 1.0
    c = 1.0 / np.prod(d, axis=2)
    fc = f - f.mean(axis=1, keepdims=True)
    return np.sum(fc * c, axis=1), np.sqrt(np.sum(c**2, axis=1))


def constraints_latest(
    hits: Hits,
    network: Network,
    node_times_s,
    latency_s: float = np.inf,
    max_age_rev: float = 1.25,
    lookahead_s: float = 0.0,
) -> Constraints:
    """``none``: the latest hit of every series, taken as simultaneous with the node.

    Parameters
    ----------
    hits : Hits
    network : Network
    node_times_s : ndarray, shape (K,)
    latency_s : float
        Only hits available (closing sync arrived) by ``t_node + latency_s``
        (``inf``: smoothing, any hit at or before the node).
    lookahead_s : float
        Hits up to ``t_node + lookahead_s`` (by hit time) are eligible; the
        paper's "latest angles at the node" is 0.
    max_age_rev : float
        A hit more than this many of its own revolution periods before the
        node is not used (the receiver lost that transmitter, or missed the
        hit); 1.25: one revolution and a margin.

    Returns
    -------
    Constraints with ``dt_s = 0``.
    """
    nodes = np.asarray(node_times_s, dtype=float)
    parts = []
    for s in hit_series(hits):
        j = np.searchsorted(s.available_s, nodes + latency_s, side="right") - 1
        j = np.minimum(
            j, np.searchsorted(s.times_s, nodes + min(lookahead_s, latency_s), side="right") - 1
        )
        ok = j >= 0
        jj = np.clip(j, 0, None)
        ok &= s.times_s[jj] >= nodes - max_age_rev * s.period_s[jj]
        if not ok.any():
            continue
        idx = np.flatnonzero(ok)
        jj = jj[ok]
        lag = nodes[idx] - s.times_s[jj]
        rate, rate_noise = _series_rate(s, jj)
        parts.append(
            _part(
                idx,
                s,
                s.theta_unwrapped_rad[jj],
                np.zeros(len(idx)),
                s.available_s[jj],
                s.times_s[jj],
                s.period_s[jj],
                np.ones(len(idx)),
                s.hit_index[jj],
                -rate * lag,
                rate_noise * np.abs(lag),
            )
        )
    return _assemble(network, nodes, parts, "none", latency_s)


def _remainder(s: _Series, idx: np.ndarray, nodes: np.ndarray, n_allowed: np.ndarray):
    """Predicted Lagrange remainder at the nodes and its noise gain, rad and per unit sigma.

    ``f(t) - P(t) = f[t_0, ..., t_n, t] prod (t - t_j)``, with the divided
    difference taken over the stencil and one neighbouring hit.  Each of the
    up to four nearest neighbours (two before, two after, as far as allowed)
    gives an estimate; the median of three or more, the smaller of two: a
    reflection the hit filter left next to the stencil does not set it.
    """
    S, m = idx.shape
    n_s = len(s.times_s)
    ts = s.times_s[idx]
    w = np.prod(nodes[:, None] - ts, axis=1)
    cands = np.full((S, 4), np.nan)
    gains = np.full((S, 4), np.nan)
    lim = np.minimum(n_allowed, n_s)
    for c, nb in enumerate((idx[:, 0] - 1, idx[:, -1] + 1, idx[:, 0] - 2, idx[:, -1] + 2)):
        has = (nb >= 0) & (nb < lim)
        if not has.any():
            continue
        ext = np.concatenate([idx[has], nb[has, None]], axis=1)
        dd, g = _divided_difference(s.times_s[ext], s.theta_unwrapped_rad[ext])
        cands[has, c], gains[has, c] = -dd * w[has], g * np.abs(w[has])
    n = np.sum(np.isfinite(cands), axis=1)
    err = np.zeros(S)
    gain = np.zeros(S)
    one = n == 1
    err[one] = np.nanmax(cands[one], axis=1) if one.any() else 0.0
    two = n == 2
    if two.any():
        pick = np.nanargmin(np.where(np.isfinite(cands[two]), np.abs(cands[two]), np.inf), axis=1)
        err[two] = cands[two][np.arange(two.sum()), pick]
    many = n >= 3
    if many.any():
        err[many] = np.nanmedian(cands[many], axis=1)
    has = n > 0
    if has.any():
        gain[has] = np.nanmax(gains[has], axis=1)
    return err, gain


def _part(node_idx, s: _Series, theta, dt, latest, src, period, gain, hit, err=None, eg=None):
    n = len(node_idx)
    return {
        "node": np.asarray(node_idx, dtype=int),
        "rx": np.full(n, s.receiver),
        "tx": np.full(n, s.transmitter),
        "pl": np.full(n, s.plane),
        "theta": np.asarray(theta, dtype=float),
        "dt": np.asarray(dt, dtype=float),
        "latest": np.asarray(latest, dtype=float),
        "src": np.asarray(src, dtype=float),
        "period": np.asarray(period, dtype=float),
        "gain": np.asarray(gain, dtype=float),
        "hit": np.asarray(hit, dtype=int),
        "err": np.zeros(n) if err is None else np.nan_to_num(np.asarray(err, dtype=float)),
        "errgain": np.zeros(n) if eg is None else np.nan_to_num(np.asarray(eg, dtype=float)),
    }


#: Farthest a Lagrange stencil may extrapolate, in revolutions of its latest hit.  The
#: causal path needs under two (a hit's angle is final one revolution after it, and the
#: node may lie up to one more revolution later); a series that starts after the node or
#: ends before it by more (a receiver entering or leaving a transmitter's coverage, or
#: its revolutions missing) would be extrapolated over several revolutions: its
#: remainder, the same for every receiver of that transmitter on a rigid body, grows as
#: the cube of the reach, and its estimate from the series is then noise.
MAX_EXTRAPOLATION_REV = 2.5


def constraints_lagrange(
    hits: Hits,
    network: Network,
    node_times_s,
    order: int = 1,
    latency_s: float = np.inf,
    max_span_s: float = 0.25,
    max_missing_rev: float = 2.0,
    max_extrapolation_rev: float = MAX_EXTRAPOLATION_REV,
) -> Constraints:
    """Lagrange re-timing (paper eq. 4.1-4.7): every series' angle at the node time.

    For each receiver x transmitter x plane the stencil is ``order + 1``
    consecutive hits, chosen as centred on the node as the latency allows: for
    order 1 the two hits bracketing the node (linear interpolation, eq. 4.6),
    for order 2 those two and the nearer neighbour (eq. 4.7).  When the latency
    forbids the hit after the node the stencil ends at the latest allowed hit
    and the polynomial extrapolates.

    Parameters
    ----------
    hits : Hits
    network : Network
    node_times_s : ndarray, shape (K,)
    order : int
        1 or 2 (any n >= 1 works).
    latency_s : float
        Hits up to ``t_node + latency_s`` are eligible; ``inf`` for smoothing.
    max_span_s : float
        A stencil reaching further than this from the node is not used.
    max_missing_rev : float
        A stencil spanning more than ``order + max_missing_rev`` revolutions
        (hits of several revolutions missing) is not used: its interpolation
        error grows with the square of the span and is not in the noise model.
    max_extrapolation_rev : float
        A stencil whose nearest end lies more than this many revolutions from
        the node (the series starts after the node or ends before it) is not
        used (:data:`MAX_EXTRAPOLATION_REV`).

    Returns
    -------
    Constraints with ``dt_s = 0`` and ``theta_rad`` the re-timed angles.
    """
    if order < 1:
        raise ValueError("Lagrange order must be >= 1")
    nodes = np.asarray(node_times_s, dtype=float)
    m = order + 1
    parts = []
    for s in hit_series(hits):
        n_s = len(s.times_s)
        if n_s < m:
            continue
        k = np.searchsorted(s.times_s, nodes, side="right")  # first hit after the node
        # centred stencil start: [k - 1, k + 1) for order 1; order 2 picks the nearer side
        start = k - (m // 2)
        if m % 2 == 1:  # odd number of points: the extra one on the nearer side
            after = s.times_s[np.clip(k + m // 2, 0, n_s - 1)] - nodes
            before = nodes - s.times_s[np.clip(k - m // 2 - 1, 0, n_s - 1)]
            start = np.where(after < before, k - m // 2, k - m // 2 - 1)
        # latency: the stencil may not end after the last allowed hit
        n_allowed = np.searchsorted(s.available_s, nodes + latency_s, side="right")
        start = np.minimum(start, n_allowed - m)
        start = np.clip(start, 0, n_s - m)
        ok = start + m <= n_allowed
        idx = start[:, None] + np.arange(m)[None, :]
        ts = s.times_s[idx]
        ok &= (nodes - ts[:, 0] <= max_span_s) & (ts[:, -1] - nodes <= max_span_s)
        period = s.period_s[idx[:, -1]]
        ok &= ts[:, -1] - ts[:, 0] <= (order + max_missing_rev) * period
        # extrapolation past a series' end: the remainder grows as the cube of the reach
        reach = np.maximum(ts[:, 0] - nodes, nodes - ts[:, -1])
        ok &= reach <= max_extrapolation_rev * period
        if not ok.any():
            continue
        sel = np.flatnonzero(ok)
        theta = lagrange_at(nodes[sel], ts[sel], s.theta_unwrapped_rad[idx[sel]])
        gain = np.sqrt(np.sum(lagrange_weights(nodes[sel], ts[sel]) ** 2, axis=-1))
        # remainder: the next divided difference, over the stencil and one neighbour
        # (:func:`_remainder`)
        last = idx[sel, -1]
        err, err_gain = _remainder(s, idx[sel], nodes[sel], n_allowed[sel])
        err_gain = err_gain / gain  # in units of the row's sigma
        parts.append(
            _part(
                sel,
                s,
                theta,
                np.zeros(len(sel)),
                s.available_s[last],
                nodes[sel],
                s.period_s[last],
                gain,
                s.hit_index[last],
                err,
                err_gain,
            )
        )
    return _assemble(network, nodes, parts, f"lagrange{order}", latency_s)


def constraints_window(
    hits: Hits,
    network: Network,
    node_times_s,
    before_s: float = 0.1,
    after_s: float = 0.1,
    latency_s: float = np.inf,
) -> Constraints:
    """``motion``: every hit in ``[t_node - before_s, t_node + after_s]``, at its own time.

    Parameters
    ----------
    hits, network, node_times_s
    before_s, after_s : float
        The window around each node, by hit time, s.
    latency_s : float
        Only hits available (closing sync arrived) by ``t_node + latency_s``;
        ``inf`` for smoothing.  A causal estimate uses ``after_s = latency_s``.

    Returns
    -------
    Constraints with ``dt_s = t_hit - t_node``.
    """
    nodes = np.asarray(node_times_s, dtype=float)
    order = np.argsort(hits.times_s, kind="stable")
    t = hits.times_s[order]
    lo = np.searchsorted(t, nodes - before_s, side="left")
    hi = np.searchsorted(t, nodes + after_s, side="right")
    counts = hi - lo
    node_idx = np.repeat(np.arange(len(nodes)), counts)
    rows = (
        np.concatenate([np.arange(a, b) for a, b in zip(lo, hi, strict=True)])
        if len(nodes)
        else np.zeros(0, int)
    )
    rows = rows.astype(int)
    h = order[rows]
    avail = hit_available_s(hits)[h]
    keep = avail <= nodes[node_idx] + latency_s
    h, node_idx = h[keep], node_idx[keep]
    part = {
        "node": node_idx,
        "rx": hits.receiver_index[h],
        "tx": hits.transmitter_index[h],
        "pl": hits.plane_index[h],
        "theta": hits.theta_rad[h],
        "dt": hits.times_s[h] - nodes[node_idx],
        "latest": avail[keep],
        "src": hits.times_s[h],
        "period": hits.period_s[h],
        "gain": np.ones(len(h)),
        "hit": h,
        "err": np.zeros(len(h)),
        "errgain": np.zeros(len(h)),
    }
    return _assemble(network, nodes, [part], "motion", min(after_s, latency_s))
