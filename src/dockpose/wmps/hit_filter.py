"""The one hit filter of every wMPS mode: plane hits that cannot be a true scan are removed.

Applied to the :class:`~dockpose.wmps.observations.Hits` before any constraint
is built (every sync mode, the point location and the live service alike), it
removes, counts and attributes to their receiver-transmitter pair:

``open_revolution``
    The revolution's closing sync was never seen: the angle comes from the
    spec's fallback period, off by the revolution-to-revolution speed change
    (tens of arcsec against a 2 arcsec noise).  In the causal path such a hit
    is not yet available anyway.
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

from dockpose.wmps.network import Network
from dockpose.wmps.noise import MeasurementNoise
from dockpose.wmps.observations import Hits

TWO_PI = 2.0 * np.pi


class HitRejection(StrEnum):
    """Why the hit filter removed a plane hit (module docstring)."""

    OPEN_REVOLUTION = "open_revolution"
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


def _wrap(a):
    return (a + np.pi) % TWO_PI - np.pi


def _series_consistent(t, theta, sigma, pairs, k, accel, rate) -> np.ndarray:
    """Per hit of one time-sorted series: does some neighbour pair predict it? (bool (n,))."""
    n = len(t)
    ok = np.zeros(n, dtype=bool)
    tried = np.zeros(n, dtype=bool)
    j = np.arange(n)
    for da, db in pairs:
        a, b = j + da, j + db
        valid = (a >= 0) & (b >= 0) & (a < n) & (b < n) & ~ok
        if not valid.any():
            continue
        jj, aa, bb = j[valid], a[valid], b[valid]
        span = t[bb] - t[aa]
        good = span > 0
        jj, aa, bb, span = jj[good], aa[good], bb[good], span[good]
        d_ab = _wrap(theta[bb] - theta[aa])
        # a pair steeper than any receiver's angle rate is not two scans of one series
        # (two hits of one revolution lie on the head's own sweep, theta = omega (t - s0))
        slow = np.abs(d_ab) <= rate * span
        jj, aa, bb, span, d_ab = jj[slow], aa[slow], bb[slow], span[slow], d_ab[slow]
        tried[jj] = True
        lb = (t[jj] - t[aa]) / span  # weight of b; 1 - lb of a
        pred = theta[aa] + d_ab * lb
        err = np.abs(_wrap(theta[jj] - pred))
        tol = k * sigma[jj] * np.sqrt(1.0 + (1.0 - lb) ** 2 + lb**2)
        tol += 0.5 * accel * np.abs((t[jj] - t[aa]) * (t[jj] - t[bb]))
        ok[jj[err <= tol]] = True
    return ok | ~tried


def series_consistent(
    hits: Hits, noise: MeasurementNoise, settings: HitFilterSettings = HitFilterSettings()
) -> np.ndarray:
    """The series test of the module docstring, bool (H,) (True: kept)."""
    H = len(hits)
    keep = np.ones(H, dtype=bool)
    if H == 0:
        return keep
    pairs = PAIRS_CAUSAL if settings.causal else PAIRS_SMOOTHING
    key = (hits.receiver_index * (len(noise.angle_sigma_rad) + 1) + hits.transmitter_index) * 2
    key = key + hits.plane_index
    order = np.lexsort((hits.times_s, key))
    cuts = np.flatnonzero(np.diff(key[order])) + 1
    sigma = noise.angle_sigma_rad[hits.transmitter_index]
    for grp in np.split(order, cuts):
        if len(grp) < 3:
            continue
        keep[grp] = _series_consistent(
            hits.times_s[grp],
            hits.theta_rad[grp],
            sigma[grp],
            pairs,
            settings.series_k,
            settings.max_angular_accel_rad_s2,
            settings.max_angular_rate_rad_s,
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
    period_ok = usable_periods(hits, network, settings.max_period_error) | ~closed
    first = closed & period_ok
    keep = first.copy()
    if settings.series and first.any():
        idx = np.flatnonzero(first)
        keep[idx] = series_consistent(hits.select(idx), noise, settings)
    removed = {
        HitRejection.OPEN_REVOLUTION: int(np.count_nonzero(~closed)),
        HitRejection.PERIOD: int(np.count_nonzero(closed & ~period_ok)),
        HitRejection.OUT_OF_SERIES: int(np.count_nonzero(first & ~keep)),
    }
    pair = hits.receiver_index * N + hits.transmitter_index
    pair_hits = np.bincount(pair, minlength=M * N).reshape(M, N)
    pair_removed = np.bincount(pair[~keep], minlength=M * N).reshape(M, N)
    report = HitFilterReport(len(hits), removed, pair_hits, pair_removed, keep)
    return hits.select(keep), report
