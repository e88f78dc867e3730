"""The wMPS simulator: the raw events a real network records for a moving body.

For every transmitter the simulator draws a random phase (its syncs are not
aligned with the other transmitters) and per-revolution head speeds (constant
within a revolution, wandering between revolutions: :class:`NoiseModel`).  The
revolution boundaries ``s_0 < s_1 < ...`` are the instants of head angle 0, so
inside revolution ``r`` the head angle is exactly
``theta(t) = 2 pi (t - s_r) / (s_{r+1} - s_r)`` -- the spec's sync rule.

Events, for every revolution of every transmitter and every receiver:

- ``sync``: at ``s_r`` (plus sync jitter) for each receiver inside the
  transmitter's coverage at that instant (the pulse comes from the base and is
  omnidirectional);
- ``plane1`` / ``plane2``: at the exact instant the rotating fan passes the
  *moving* receiver, i.e. the root of ``plane_i(theta(t)) . [x_lcs(t), 1] = 0``
  inside the revolution, kept when the receiver is inside the coverage at that
  instant (then hit jitter, dropouts and occlusions are applied).  Crossings are
  solved only in revolutions where the receiver is inside the coverage grown by
  2 deg and 200 mm at one of the two syncs, so this is exact unless a receiver
  moves more than 2 deg (as seen from the transmitter) within one revolution,
  i.e. faster than about 1 m/s at 1 m range or 4 m/s at 7 m.

Root finding, vectorised over all revolutions and receivers of a transmitter:
the crossings in revolution ``r`` are where ``theta(t) = theta*(t) (mod 2 pi)``,
``theta*(t)`` being the fixed-point head angle
(:meth:`Transmitter.head_angle_of_point_lcs`) of the receiver's position at time
``t``.  From ``theta*`` at both ends of the revolution (unwrapped) we know how
many crossings it holds (0, 1, or 2 when the bearing crosses angle 0 during the
revolution) and a linearised start value; each is then refined by the
fixed-point iteration ``theta <- theta*(x(s_r + theta / omega_r))``, whose
contraction factor is (bearing rate of the receiver) / (head rate), ~1e-4 for
the papers' motions, to ``1e-12`` rad.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from dockpose.geometry.series import PoseSeries
from dockpose.wmps.body import Body
from dockpose.wmps.network import Network
from dockpose.wmps.noise import NoiseModel
from dockpose.wmps.observations import KIND_PLANE1, KIND_SYNC, EventTable
from dockpose.wmps.trajectory import Trajectory
from dockpose.wmps.transmitter import TWO_PI, CoverageModel, Transmitter

ROOT_TOL_RAD = 1e-12
ROOT_MAX_ITER = 30
#: crossings are solved in revolutions where the receiver lies inside the coverage
#: grown by these margins at either sync (the hit itself is then judged exactly)
COVERAGE_MARGIN_RAD = np.deg2rad(2.0)
COVERAGE_MARGIN_MM = 200.0


@dataclass(frozen=True)
class TransmitterTiming:
    """The true head timing of one transmitter during a simulation.

    Attributes
    ----------
    transmitter_id : str
    sync_times_s : ndarray, shape (n_rev + 1,)
        Instants of head angle 0 (revolution boundaries), noise-free, s.  The
        first lies at or before ``t_start_s``, the last after ``t_end_s``.
    speed_rev_s : ndarray, shape (n_rev,)
        Head speed of each revolution, rev/s.
    """

    transmitter_id: str
    sync_times_s: np.ndarray
    speed_rev_s: np.ndarray


@dataclass(frozen=True)
class SimulationStats:
    """Counts of what the simulator produced and lost.

    Attributes
    ----------
    hits : ndarray, shape (M, K), int
        Plane hits written, per receiver (row, body order) and transmitter
        (column, network order).
    syncs : ndarray, shape (M, K), int
        Sync rows written.
    hits_dropped : int
        Hits lost to the random dropout.
    syncs_dropped : int
        Syncs lost to the random dropout.
    occluded : int
        Events (syncs and hits) lost inside occlusion windows.
    out_of_coverage_hits : int
        Plane crossings outside the coverage volume (never recorded).  Those of
        revolutions with the receiver well outside the coverage at both syncs
        are counted without being solved.
    unconverged : int
        Crossings whose root iteration did not converge (not recorded; 0 in
        every case we have seen).
    """

    hits: np.ndarray
    syncs: np.ndarray
    hits_dropped: int
    syncs_dropped: int
    occluded: int
    out_of_coverage_hits: int
    unconverged: int


@dataclass(frozen=True)
class SimulationResult:
    """Output of :func:`simulate_events`.

    Attributes
    ----------
    events : EventTable
        The raw events in time order (ties: receiver, transmitter, kind).
    truth : PoseSeries
        True body pose (BCS -> GCS) at the truth sample times.
    timings : tuple of TransmitterTiming
        True sync instants and revolution speeds, network order.
    stats : SimulationStats
    """

    events: EventTable
    truth: PoseSeries
    timings: tuple[TransmitterTiming, ...]
    stats: SimulationStats


def _wrap_pi(a):
    return np.mod(a + np.pi, TWO_PI) - np.pi


def revolution_timing(
    tx: Transmitter,
    t_start_s: float,
    t_end_s: float,
    noise: NoiseModel,
    rng: np.random.Generator,
) -> TransmitterTiming:
    """Draw the phase and the per-revolution speeds of one transmitter.

    The first revolution starts at ``t_start_s - u / speed`` with ``u`` uniform
    in [0, 1) (``u = 0`` without ``noise.random_phase``); revolutions are
    generated until one ends after ``t_end_s``.

    Returns
    -------
    TransmitterTiming
    """
    u = rng.uniform() if noise.random_phase else 0.0
    first = t_start_s - u / tx.speed_rev_s
    v_min = tx.speed_rev_s - noise.speed_wander_rpm / 60.0
    if v_min <= 0:
        raise ValueError(f"transmitter {tx.id}: speed wander exceeds the nominal speed")
    n_rev = int(np.ceil((t_end_s - first) * v_min)) + 2
    speeds = tx.speed_rev_s + noise.speed_offsets_rev_s(n_rev, rng)
    bounds = first + np.concatenate([[0.0], np.cumsum(1.0 / speeds)])
    # keep the revolutions that start at or before t_end_s
    n_keep = int(np.searchsorted(bounds, t_end_s, side="right"))
    return TransmitterTiming(tx.id, bounds[: n_keep + 1], speeds[:n_keep])


def _crossings(
    tx: Transmitter,
    plane: int,
    trajectory: Trajectory,
    pos_bcs: np.ndarray,
    bounds: np.ndarray,
    theta_b: np.ndarray,
    near: np.ndarray,
):
    """Exact crossing times of one plane with every receiver in every revolution.

    Parameters
    ----------
    pos_bcs : ndarray, shape (M, 3)
    bounds : ndarray, shape (R + 1,)
        Revolution boundaries, s.
    theta_b : ndarray, shape (R + 1, M)
        Fixed-point head angle of each receiver at each boundary (NaN: never hit).
    near : ndarray of bool, shape (R, M)
        Revolutions worth solving (receiver near the coverage at either sync).

    Returns
    -------
    rev, rcv : ndarray of int, shape (H,)
    t_hit : ndarray, shape (H,)
        Crossing times (inside their revolution), s.
    x_lcs : ndarray, shape (H, 3)
        Receiver position at the crossing, LCS, mm.
    n_unconverged : int
    t_skipped : ndarray, shape (S,)
        Linearised times of the crossings not solved because ``near`` is False.
    """
    a = theta_b[:-1]
    b = theta_b[1:]
    a = np.where(np.isnan(a), b, a)
    b = np.where(np.isnan(b), a, b)
    b = a + _wrap_pi(b - a)
    slope = 1.0 - (b - a) / TWO_PI  # theta* ~ a + (b - a) theta / 2 pi
    revs, rcvs, th0 = [], [], []
    t_skipped = []
    for n_turn, valid in ((0, b < TWO_PI), (1, b < 0.0)):
        valid = valid & np.isfinite(a)
        r, m = np.nonzero(valid & ~near)
        th_est = (a[r, m] + TWO_PI * n_turn) / slope[r, m]
        inside = (th_est >= 0.0) & (th_est < TWO_PI)
        t_skipped.append((bounds[r] + th_est / TWO_PI * (bounds[r + 1] - bounds[r]))[inside])
        r, m = np.nonzero(valid & near)
        revs.append(r)
        rcvs.append(m)
        th0.append((a[r, m] + TWO_PI * n_turn) / slope[r, m])
    rev = np.concatenate(revs)
    rcv = np.concatenate(rcvs)
    theta = np.concatenate(th0)
    s0 = bounds[rev]
    period = bounds[rev + 1] - s0
    x_lcs = np.empty((len(rev), 3))
    active = np.arange(len(rev))
    ok = np.zeros(len(rev), dtype=bool)
    for _ in range(ROOT_MAX_ITER):
        if len(active) == 0:
            break
        t = s0[active] + theta[active] / TWO_PI * period[active]
        xl = tx.lcs_from_gcs(trajectory.positions_gcs(t, pos_bcs[rcv[active]]))
        x_lcs[active] = xl
        th_new = tx.head_angle_of_point_lcs(plane, xl)
        step = _wrap_pi(th_new - theta[active])
        theta[active] += step
        bad = ~np.isfinite(step)
        done = ~bad & (np.abs(step) < ROOT_TOL_RAD)
        ok[active[done]] = True
        theta[active[bad]] = np.nan
        active = active[~(done | bad)]
    n_unconverged = int(len(active))
    t_hit = s0 + theta / TWO_PI * period
    keep = ok & (theta >= 0.0) & (theta < TWO_PI)
    return rev[keep], rcv[keep], t_hit[keep], x_lcs[keep], n_unconverged, np.concatenate(t_skipped)


def _widened(cov):
    """The coverage grown by ``COVERAGE_MARGIN_RAD`` / ``_MM`` (which revolutions to solve)."""
    if not isinstance(cov, CoverageModel):
        return cov
    m, r = COVERAGE_MARGIN_RAD, COVERAGE_MARGIN_MM
    return dataclasses.replace(
        cov,
        elev_min_rad=cov.elev_min_rad - m,
        elev_max_rad=cov.elev_max_rad + m,
        cone_half_angle_rad=cov.cone_half_angle_rad + m,
        blind_half_angle_rad=max(cov.blind_half_angle_rad - m, 0.0),
        range_min_mm=max(cov.range_min_mm - r, 0.0),
        range_max_mm=cov.range_max_mm + r,
    )


def _occlusion_mask(noise, body, network, times, rcv, k):
    mask = np.zeros(len(times), dtype=bool)
    tx_id = network[k].id
    for occ in noise.occlusions:
        if occ.transmitter is not None and occ.transmitter != tx_id:
            continue
        m = body.index_of(occ.receiver)
        mask |= (rcv == m) & (times >= occ.t_begin_s) & (times < occ.t_end_s)
    return mask


@dataclass
class _Tally:
    """What the simulation lost on the way, counted while it runs."""

    hits_dropped: int = 0
    syncs_dropped: int = 0
    occluded: int = 0
    out_of_coverage_hits: int = 0
    unconverged: int = 0


@dataclass
class _Scene:
    """What every transmitter's events are drawn from."""

    network: Network
    body: Body
    trajectory: Trajectory
    t_start_s: float
    t_end_s: float
    noise: NoiseModel
    rng: np.random.Generator
    tally: _Tally

    def in_window(self, t):
        return (t >= self.t_start_s) & (t <= self.t_end_s)


def _sync_events(scene: _Scene, k: int, bounds, cov_b):
    """Sync times (s) and receiver indices of transmitter ``k`` at its revolution bounds."""
    noise, rng = scene.noise, scene.rng
    r_idx, m_idx = np.nonzero(cov_b & scene.in_window(bounds)[:, None])
    ts = bounds[r_idx].copy()
    if noise.sync_dropout_prob > 0:
        lost = rng.random(len(ts)) < noise.sync_dropout_prob
        scene.tally.syncs_dropped += int(lost.sum())
        ts, m_idx = ts[~lost], m_idx[~lost]
    occ = _occlusion_mask(noise, scene.body, scene.network, ts, m_idx, k)
    scene.tally.occluded += int(occ.sum())
    ts, m_idx = ts[~occ], m_idx[~occ]
    if noise.sync_sigma_s > 0:
        ts = ts + rng.normal(0.0, noise.sync_sigma_s, len(ts))
    return ts, m_idx


def _plane_events(scene: _Scene, k: int, plane: int, timing, bounds, xl_b, near):
    """Hit times (s) and receiver indices of one plane of transmitter ``k``."""
    tx, noise, rng, tally = scene.network[k], scene.noise, scene.rng, scene.tally
    theta_b = tx.head_angle_of_point_lcs(plane, xl_b)
    rev, rcv, th, xl, n_unc, t_skip = _crossings(
        tx, plane, scene.trajectory, scene.body.positions_bcs_mm, bounds, theta_b, near
    )
    tally.unconverged += n_unc
    tally.out_of_coverage_hits += int(np.count_nonzero(scene.in_window(t_skip)))
    in_win = scene.in_window(th)
    cov = tx.coverage.reaches_lcs(xl)
    tally.out_of_coverage_hits += int(np.count_nonzero(~cov & in_win))
    sel = cov & in_win
    rev, rcv, th = rev[sel], rcv[sel], th[sel]
    if noise.hit_dropout_prob > 0:
        lost = rng.random(len(th)) < noise.hit_dropout_prob
        rev, rcv, th = rev[~lost], rcv[~lost], th[~lost]
        tally.hits_dropped += int(np.count_nonzero(lost))
    occ = _occlusion_mask(noise, scene.body, scene.network, th, rcv, k)
    tally.occluded += int(occ.sum())
    rev, rcv, th = rev[~occ], rcv[~occ], th[~occ]
    if noise.angle_sigma_arcsec > 0:
        omega = TWO_PI * timing.speed_rev_s[rev]
        th = th + rng.normal(0.0, 1.0, len(th)) * (noise.angle_sigma_rad / omega)
    return th, rcv


def _transmitter_events(scene: _Scene, k: int):
    """Transmitter ``k``'s timing and its event pieces ``(times, receivers, kind)``."""
    tx = scene.network[k]
    timing = revolution_timing(tx, scene.t_start_s, scene.t_end_s, scene.noise, scene.rng)
    bounds = timing.sync_times_s
    nb, M = len(bounds), len(scene.body)
    # receivers at every boundary: (nb, M, 3)
    tb = np.repeat(bounds, M)
    xg_b = scene.trajectory.positions_gcs(tb, np.tile(scene.body.positions_bcs_mm, (nb, 1)))
    xl_b = tx.lcs_from_gcs(xg_b).reshape(nb, M, 3)
    cov_wide = _widened(tx.coverage).reaches_lcs(xl_b)
    near = cov_wide[:-1] | cov_wide[1:]
    pieces = [(*_sync_events(scene, k, bounds, tx.coverage.reaches_lcs(xl_b)), KIND_SYNC)]
    for plane in (0, 1):
        th, rcv = _plane_events(scene, k, plane, timing, bounds, xl_b, near)
        pieces.append((th, rcv, KIND_PLANE1 + plane))
    return timing, pieces


def _truth_times(times_s, t_start_s, t_end_s, truth_rate_hz):
    """When the truth is sampled: at ``truth_rate_hz`` (plus the end), or every event time."""
    if truth_rate_hz is None:
        truth_t = np.unique(times_s)
        return truth_t if len(truth_t) else np.array([t_start_s])
    if not truth_rate_hz > 0:
        raise ValueError("simulate_events: truth_rate_hz must be positive")
    n = int(np.floor((t_end_s - t_start_s) * truth_rate_hz + 1e-9))
    truth_t = t_start_s + np.arange(n + 1) / truth_rate_hz
    if t_end_s - truth_t[-1] > 1e-9:
        truth_t = np.append(truth_t, t_end_s)
    return truth_t


def simulate_events(
    network: Network,
    body: Body,
    trajectory: Trajectory,
    t_start_s: float,
    t_end_s: float,
    noise: NoiseModel | None = None,
    rng: np.random.Generator | None = None,
    truth_rate_hz: float | None = 100.0,
) -> SimulationResult:
    """Simulate the raw events of a wMPS network measuring a moving body.

    Parameters
    ----------
    network : Network
        Transmitters (LCS -> GCS poses, planes, nominal speeds, coverage).
    body : Body
        Receivers, BCS, mm.
    trajectory : Trajectory
        Body pose BCS -> GCS over time; must cover ``[t_start_s, t_end_s]``.
    t_start_s, t_end_s : float
        Recording window, s; events with ``t_start_s <= t <= t_end_s`` are kept.
    noise : NoiseModel, optional
        Default :meth:`NoiseModel.paper`; :meth:`NoiseModel.none` gives exact data.
    rng : numpy.random.Generator, optional
        Source of every random draw (phases, speeds, jitter, dropouts).
    truth_rate_hz : float or None
        Truth sampled every ``1 / truth_rate_hz`` s from ``t_start_s`` (plus
        ``t_end_s``); None samples it at every distinct event time instead.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError
        Empty window, a window the trajectory does not cover, a speed wander
        larger than a nominal speed.
    KeyError
        An occlusion naming an unknown receiver or transmitter.

    Notes
    -----
    Hits before a receiver's first sync of a transmitter inside the window are
    written, as a recorder switched on mid-revolution would; the spec rule gives
    them no angle.  Syncs and hits are independent: a receiver at the coverage
    edge may record a hit in a revolution whose sync it missed.
    """
    if noise is None:
        noise = NoiseModel.paper()
    if rng is None:
        rng = np.random.default_rng()
    if not t_end_s > t_start_s:
        raise ValueError("simulate_events: t_end_s must be after t_start_s")
    trajectory.check_covers(t_start_s, t_end_s)
    for occ in noise.occlusions:
        body.index_of(occ.receiver)
        if occ.transmitter is not None:
            network.index_of(occ.transmitter)
    scene = _Scene(network, body, trajectory, t_start_s, t_end_s, noise, rng, _Tally())
    parts_t, parts_r, parts_k, parts_kind = [], [], [], []
    timings = []
    for k in range(len(network)):
        timing, pieces = _transmitter_events(scene, k)
        timings.append(timing)
        for t, r, kind in pieces:
            parts_t.append(t)
            parts_r.append(r)
            parts_k.append(np.full(len(t), k))
            parts_kind.append(np.full(len(t), kind))
    times = np.concatenate(parts_t)
    rcv = np.concatenate(parts_r).astype(np.int64)
    kk = np.concatenate(parts_k).astype(np.int64)
    kind = np.concatenate(parts_kind).astype(np.int8)
    keep = scene.in_window(times)
    times, rcv, kk, kind = times[keep], rcv[keep], kk[keep], kind[keep]
    order = np.lexsort((kind, kk, rcv, times))
    times, rcv, kk, kind = times[order], rcv[order], kk[order], kind[order]
    is_hit = kind != KIND_SYNC
    hits_count = np.zeros((len(body), len(network)), dtype=np.int64)
    syncs_count = np.zeros_like(hits_count)
    np.add.at(hits_count, (rcv[is_hit], kk[is_hit]), 1)
    np.add.at(syncs_count, (rcv[~is_hit], kk[~is_hit]), 1)
    events = EventTable(times, rcv, kk, kind, body.receiver_ids, network.ids)
    truth = trajectory.pose_series(_truth_times(times, t_start_s, t_end_s, truth_rate_hz))
    stats = SimulationStats(hits=hits_count, syncs=syncs_count, **dataclasses.asdict(scene.tally))
    return SimulationResult(events, truth, tuple(timings), stats)
