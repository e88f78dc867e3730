"""The one hit filter of every wMPS mode: plane hits that cannot be a true scan are removed.

Applied to the :class:`~dockpose.wmps.observations.Hits` before any constraint
is built (every sync mode, the point location and the live service alike), it
removes, counts and attributes to their receiver-transmitter pair:

``open_revolution``
    The revolution's closing sync was never seen: the angle comes from the
    spec's fallback period, off by the revolution-to-revolution speed change
    (tens of arcsec against a 2 arcsec noise).  In the causal path such a hit
    is not yet available anyway.
``bridged``
    The revolution was reconstructed across a missing sync (an interval of
    ``n`` revolutions split into ``n`` equal ones): under the revolution-to-
    revolution speed wander the angle is off by tens of arcsec, an error the
    noise model does not have.
``period``
    The revolution period differs from the nominal one by more than
    ``max_period_error`` (5 %): the revolution spans a coverage gap that was
    not bridged, so the angle is meaningless.
``out_of_series``
    The hit disagrees with its own series (the same receiver, transmitter and
    plane in neighbouring revolutions).  The head angle of a receiver changes
    smoothly from one revolution to the next, so every true hit lies near the
    line through two other hits of its series (in other revolutions: a pair
    steeper than ``max_angular_rate_rad_s`` is not used); a reflection or a
    multipath pulse lands anywhere in the revolution.  A hit is kept when at least one
    pair of nearby hits of its series predicts it within
    ``k sigma sqrt(1 + l_a^2 + l_b^2) + accel |t - t_a| |t - t_b| / 2``: the
    angle noise through the linear interpolant's weights ``l``, plus the
    interpolation error bound of a head-angle acceleration up to
    ``max_angular_accel_rad_s2``.  Causal filters use past hits only; a hit
    with no usable pair is kept (the pose gate judges it).

A systematic error (a biased receiver-transmitter pair, a misaligned
receiver) is self-consistent in its series and passes here: it is found by
the pose's residual gate (:mod:`dockpose.wmps.robust`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numba import njit

from dockpose.wmps.network import Network
from dockpose.wmps.noise import MeasurementNoise
from dockpose.wmps.observations import Hits

TWO_PI = 2.0 * np.pi


class HitRejection(StrEnum):
    """Why the hit filter removed a plane hit (module docstring)."""

    OPEN_REVOLUTION = "open_revolution"
    BRIDGED = "bridged"
    PERIOD = "period"
    OUT_OF_SERIES = "out_of_series"


#: Neighbour pairs (offsets in the series) tried by the smoothing filter, nearest first.
PAIRS_SMOOTHING = (
    (-1, 1), (-2, -1), (1, 2), (-2, 1), (-1, 2), (-3, -1), (1, 3), (-2, 2), (-3, -2),
    (2, 3), (-3, 1), (-1, 3), (-4, -1), (1, 4), (-3, 3), (-4, 2), (-2, 4),
)  # fmt: skip
#: Pairs from the past only (causal filter).
PAIRS_CAUSAL = (
    (-2, -1), (-3, -1), (-3, -2), (-4, -1), (-4, -2), (-4, -3), (-5, -1), (-5, -2),
    (-5, -3), (-6, -2), (-6, -3), (-6, -4),
)  # fmt: skip


@dataclass(frozen=True)
class HitFilterSettings:
    """Limits of the hit filter.

    Attributes
    ----------
    causal : bool
        Judge a hit by earlier hits only (the real-time path).
    max_period_error : float
        Largest relative deviation of a revolution period from nominal.
    series_k : float
        Noise multiple of the series test (a true hit fails it with
        probability ~1e-9 per pair at 6).
    max_angular_accel_rad_s2 : float
        Largest head-angle acceleration of a receiver the series test allows,
        rad/s^2 (20: a body at 3 m/s turning on a 2.5 m radius at 1 m from a
        transmitter stays below it).
    max_angular_rate_rad_s : float
        Largest head-angle rate of a receiver, rad/s: a pair of hits whose
        angles change faster is not used as a predictor (two hits of one
        revolution -- a true one and a reflection -- lie on the head's own
        sweep ``theta = omega (t - s0)``, hundreds of rad/s).  30: 3 m/s at
        0.1 m from a transmitter's axis.
    series : bool
        Run the series test (False: only the period checks).
    """

    causal: bool = False
    max_period_error: float = 0.05
    series_k: float = 6.0
    max_angular_accel_rad_s2: float = 20.0
    max_angular_rate_rad_s: float = 30.0
    series: bool = True


@dataclass(frozen=True)
class HitFilterReport:
    """What the hit filter removed.

    Attributes
    ----------
    n_hits : int
        Hits offered.
    removed : dict of HitRejection -> int
    pair_hits, pair_removed : ndarray of int, shape (M, N)
        Hits offered and removed, per receiver x transmitter.
    kept : ndarray of bool, shape (H,)
    """

    n_hits: int
    removed: dict
    pair_hits: np.ndarray
    pair_removed: np.ndarray
    kept: np.ndarray

    @property
    def n_removed(self) -> int:
        return int(sum(self.removed.values()))


def usable_periods(hits: Hits, network: Network, max_period_error: float = 0.05) -> np.ndarray:
    """Hits whose revolution closed and whose period is within ``max_period_error`` of nominal.

    Returns
    -------
    ndarray of bool, shape (H,)
    """
    nominal = np.array([tx.period_s for tx in network.transmitters])[hits.transmitter_index]
    return (np.abs(hits.period_s / nominal - 1.0) <= max_period_error) & hits.closed_mask()


#: Hits of a series before the judged one that the causal test can look at (``PAIRS_CAUSAL``).
CAUSAL_HISTORY = 6


def _pair_offsets(causal: bool) -> tuple[np.ndarray, np.ndarray]:
    pairs = PAIRS_CAUSAL if causal else PAIRS_SMOOTHING
    return (
        np.array([p[0] for p in pairs], dtype=np.int64),
        np.array([p[1] for p in pairs], dtype=np.int64),
    )


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _wrap_kernel(a):
    return (a + np.pi) % TWO_PI - np.pi


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _hit_in_series_kernel(t, theta, j, lo, hi, sigma_j, da, db, k, accel, rate):
    """Does some neighbour pair of ``t[lo:hi]`` predict hit ``j``? (module docstring).

    Pairs are tried in order; a hit with no usable pair is kept.
    """
    tried = False
    for q in range(len(da)):
        a = j + da[q]
        b = j + db[q]
        if a < lo or b < lo or a >= hi or b >= hi:
            continue
        span = t[b] - t[a]
        if not span > 0:
            continue
        d_ab = _wrap_kernel(theta[b] - theta[a])
        # a pair steeper than any receiver's angle rate is not two scans of one series
        # (two hits of one revolution lie on the head's own sweep, theta = omega (t - s0))
        if not abs(d_ab) <= rate * span:
            continue
        tried = True
        lb = (t[j] - t[a]) / span  # weight of b; 1 - lb of a
        pred = theta[a] + d_ab * lb
        err = abs(_wrap_kernel(theta[j] - pred))
        tol = k * sigma_j * np.sqrt(1.0 + (1.0 - lb) ** 2 + lb**2)
        tol += 0.5 * accel * abs((t[j] - t[a]) * (t[j] - t[b]))
        if err <= tol:
            return True
    return not tried


@njit(cache=True, nogil=True)
def _series_test_kernel(t, theta, sigma, lo, hi, da, db, k, accel, rate, keep):
    """The series test of hits sorted by series then time; ``[lo[j], hi[j])`` is hit
    ``j``'s series.  Writes ``keep`` (bool (H,))."""
    for j in range(len(t)):
        keep[j] = _hit_in_series_kernel(t, theta, j, lo[j], hi[j], sigma[j], da, db, k, accel, rate)


@njit(cache=True, nogil=True)
def _series_stream_kernel(
    series, t, theta, sigma, hist_t, hist_th, hist_n, da, db, k, accel, rate, keep
):
    """The causal series test of new hits (each series in time order) against the
    carried last ``CAUSAL_HISTORY`` hits of their series (``hist_*``, updated)."""
    nh = hist_t.shape[1]
    buf_t = np.empty(nh + 1)
    buf_th = np.empty(nh + 1)
    for i in range(len(t)):
        s = series[i]
        n = hist_n[s]
        for q in range(n):
            buf_t[q] = hist_t[s, q]
            buf_th[q] = hist_th[s, q]
        buf_t[n] = t[i]
        buf_th[n] = theta[i]
        keep[i] = _hit_in_series_kernel(
            buf_t, buf_th, n, 0, n + 1, sigma[i], da, db, k, accel, rate
        )
        if n == nh:  # drop the oldest
            for q in range(nh - 1):
                hist_t[s, q] = hist_t[s, q + 1]
                hist_th[s, q] = hist_th[s, q + 1]
            n -= 1
        hist_t[s, n] = t[i]
        hist_th[s, n] = theta[i]
        hist_n[s] = n + 1


def series_keys(receiver_index, transmitter_index, plane_index, n_transmitters: int) -> np.ndarray:
    """One integer per series (receiver, transmitter, plane): ``(rx N + tx) 2 + plane``."""
    return (receiver_index * n_transmitters + transmitter_index) * 2 + plane_index


def series_consistent(
    hits: Hits, noise: MeasurementNoise, settings: HitFilterSettings = HitFilterSettings()
) -> np.ndarray:
    """The series test of the module docstring, bool (H,) (True: kept)."""
    H = len(hits)
    keep = np.ones(H, dtype=bool)
    if H == 0:
        return keep
    key = series_keys(
        hits.receiver_index, hits.transmitter_index, hits.plane_index, len(noise.angle_sigma_rad)
    )
    order = np.lexsort((hits.times_s, key))
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    ends = np.r_[starts[1:], H]
    size = np.diff(np.r_[starts, H])
    lo = np.repeat(starts, size).astype(np.int64)
    hi = np.repeat(ends, size).astype(np.int64)
    da, db = _pair_offsets(settings.causal)
    out = np.empty(H, dtype=np.bool_)
    _series_test_kernel(
        np.ascontiguousarray(hits.times_s[order], dtype=np.float64),
        np.ascontiguousarray(hits.theta_rad[order], dtype=np.float64),
        np.ascontiguousarray(noise.angle_sigma_rad[hits.transmitter_index[order]], np.float64),
        lo,
        hi,
        da,
        db,
        float(settings.series_k),
        float(settings.max_angular_accel_rad_s2),
        float(settings.max_angular_rate_rad_s),
        out,
    )
    keep[order] = out  # every pair needs three distinct hits of the series
    return keep


class SeriesState:
    """The causal series test carried over a stream of hits (the live path).

    Holds the last ``CAUSAL_HISTORY`` hits of every series (receiver,
    transmitter, plane) that reached the test, so that judging hits as they
    become available gives the verdicts :func:`series_consistent` gives on the
    whole run with ``causal=True`` (the causal pairs only look back).

    Parameters
    ----------
    n_receivers, n_transmitters : int
    noise : MeasurementNoise
    settings : HitFilterSettings
        Must be causal.
    """

    def __init__(self, n_receivers: int, n_transmitters: int, noise, settings: HitFilterSettings):
        if not settings.causal:
            raise ValueError("SeriesState needs causal filter settings")
        S = n_receivers * n_transmitters * 2
        self.n_transmitters = n_transmitters
        self.sigma = np.asarray(noise.angle_sigma_rad, dtype=np.float64)
        self.settings = settings
        self.hist_t = np.zeros((S, CAUSAL_HISTORY))
        self.hist_th = np.zeros((S, CAUSAL_HISTORY))
        self.hist_n = np.zeros(S, dtype=np.int64)
        self.da, self.db = _pair_offsets(True)

    def judge(self, receiver_index, transmitter_index, plane_index, times_s, theta_rad):
        """Verdicts (True: kept) of new hits, each series in time order, bool (n,)."""
        n = len(times_s)
        keep = np.ones(n, dtype=np.bool_)
        if n == 0 or not self.settings.series:
            return keep
        series = series_keys(receiver_index, transmitter_index, plane_index, self.n_transmitters)
        st = self.settings
        _series_stream_kernel(
            np.ascontiguousarray(series, dtype=np.int64),
            np.ascontiguousarray(times_s, dtype=np.float64),
            np.ascontiguousarray(theta_rad, dtype=np.float64),
            np.ascontiguousarray(self.sigma[transmitter_index]),
            self.hist_t,
            self.hist_th,
            self.hist_n,
            self.da,
            self.db,
            float(st.series_k),
            float(st.max_angular_accel_rad_s2),
            float(st.max_angular_rate_rad_s),
            keep,
        )
        return keep


def filter_hits(
    hits: Hits,
    network: Network,
    noise: MeasurementNoise,
    settings: HitFilterSettings = HitFilterSettings(),
    n_receivers: int | None = None,
) -> tuple[Hits, HitFilterReport]:
    """Remove the hits that cannot be true scans (module docstring), with the account.

    Parameters
    ----------
    hits : Hits
    network : Network
    noise : MeasurementNoise
    settings : HitFilterSettings
    n_receivers : int, optional
        Receivers of the body (default ``len(hits.receiver_ids)``).

    Returns
    -------
    kept : Hits
    report : HitFilterReport
    """
    M = len(hits.receiver_ids) if n_receivers is None else n_receivers
    N = len(network)
    closed = hits.closed_mask()
    whole = ~hits.bridged_mask() | ~closed
    period_ok = usable_periods(hits, network, settings.max_period_error) | ~closed | ~whole
    first = closed & whole & period_ok
    keep = first.copy()
    if settings.series and first.any():
        idx = np.flatnonzero(first)
        keep[idx] = series_consistent(hits.select(idx), noise, settings)
    removed = {
        HitRejection.OPEN_REVOLUTION: int(np.count_nonzero(~closed)),
        HitRejection.BRIDGED: int(np.count_nonzero(closed & ~whole)),
        HitRejection.PERIOD: int(np.count_nonzero(closed & whole & ~period_ok)),
        HitRejection.OUT_OF_SERIES: int(np.count_nonzero(first & ~keep)),
    }
    pair = hits.receiver_index * N + hits.transmitter_index
    pair_hits = np.bincount(pair, minlength=M * N).reshape(M, N)
    pair_removed = np.bincount(pair[~keep], minlength=M * N).reshape(M, N)
    report = HitFilterReport(len(hits), removed, pair_hits, pair_removed, keep)
    return hits.select(keep), report
