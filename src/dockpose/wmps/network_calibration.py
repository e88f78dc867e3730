"""Network calibration with a scale bar (beyond paper 000, which takes it as given).

A bar carrying two or more receivers at known separations is set up at many
static positions ("stations") in the field; every receiver records the events
of the transmitters that reach it.  From the head angles alone the bundle
adjustment estimates every transmitter's pose (LCS -> GCS) and every bar
receiver's position at every station:

    unknowns   (omega_k, dp_k) for every transmitter but the anchor:
               R_k = exp([omega_k]x) R_k0, p_k = p_k0 + dp_k;
               X_sm (GCS, mm) for every station s and bar receiver m;
    residuals  plane hits:  (n_g . (X_sm - p_k) + d) / (sigma_theta_eff * lever)
               (the weighted point-to-plane distance of the solver; lever =
               |d dist / d theta| in mm/rad at the current estimate);
               bar:  (|X_sa - X_sb| - L_ab) / sigma_bar for every receiver pair.

Levenberg-Marquardt on the analytic Jacobian, built sparse (each row touches
one transmitter and one or two receiver positions), with the receiver
positions eliminated station by station (Schur complement: each step solves a
dense 6 (K-1) system however many stations there are); the weights are
recomputed at the first solution and the problem solved again (two passes).
We first used ``scipy.optimize.least_squares`` on the same sparse Jacobian:
with ``lsmr`` it did not reach its tolerances in 100 evaluations, with the
exact solver it took about 10x longer than this.  The plane coefficients in
the LCS (factory calibration) are kept fixed unless ``refine_planes``: then
plane 1's tilt (it keeps containing the LCS X axis, which with the origin on it
defines the LCS), plane 2's normal and its ``d`` are estimated too.

Because a receiver fixed by few transmitters with the wrong (nominal) network
can start metres off, the adjustment is staged (see :func:`calibrate_network`).

Datum
-----
The anchor transmitter (default: the first of the nominal network) keeps its
nominal pose: the GCS is defined by where that transmitter's LCS is said to be.
The scale comes from the bar.  All other poses are relative to it.

Observations
------------
Each station is static.  The hits of one (station, receiver, transmitter,
plane) are averaged (circular mean of the head angles, sigma / sqrt(n)).
Stations are separated in the events by gaps with no events longer than
``gap_s`` (the bar is carried with the receivers switched off, or its move
is cut out of the recording).  A station whose receivers cannot be located
with the nominal network (fewer than 2 transmitters, no initial value) is not
used and reported in :attr:`NetworkCalibration.skipped_stations`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from dockpose.errors import InputError, SolveError
from dockpose.wmps.body import Body
from dockpose.wmps.network import Network
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD
from dockpose.wmps.observations import Hits
from dockpose.wmps.transmitter import Transmitter

_LEVER_FLOOR_MM = 100.0  # mm/rad: a hit this close to an axis is weak anyway
_DENSE_MAX_PARAMS = 2500
_SINGULAR = "network calibration is singular (too few or degenerate bar stations)"


@dataclass(frozen=True)
class BarObservations:
    """Averaged head angles of the bar receivers at each station.

    Attributes
    ----------
    station_index, receiver_index, transmitter_index, plane_index : ndarray of int, (H,)
    theta_rad : ndarray, shape (H,)
        Circular mean head angle, rad.
    n_hits : ndarray of int, shape (H,)
        Hits averaged.
    station_times_s : ndarray, shape (S, 2)
        First and last event time of each station, s.
    n_unused_open_period : int
        Hits not used because their revolution has no closing sync
        (``Hits.period_closed`` False: the last revolution of each station, and
        any whose closing sync was missed; the spec rule extrapolates their
        period, so with speed wander the angle is off by up to
        2 pi * wander / speed).
    """

    station_index: np.ndarray
    receiver_index: np.ndarray
    transmitter_index: np.ndarray
    plane_index: np.ndarray
    theta_rad: np.ndarray
    n_hits: np.ndarray
    station_times_s: np.ndarray
    n_unused_open_period: int = 0

    @property
    def n_stations(self) -> int:
        return len(self.station_times_s)


def station_of_times(times_s, gap_s: float = 0.5) -> np.ndarray:
    """Station number (0, 1, ...) of each time; a new station after each gap > ``gap_s``."""
    t = np.asarray(times_s, dtype=float)
    if len(t) == 0:
        return np.zeros(0, dtype=int)
    return np.concatenate([[0], np.cumsum(np.diff(t) > gap_s)]).astype(int)


def bar_observations(hits: Hits, event_times_s, gap_s: float = 0.5) -> BarObservations:
    """Group hits into static stations and average each plane's head angle.

    Parameters
    ----------
    hits : Hits
        Head angles by the spec rule (:func:`dockpose.wmps.angles.hits_from_events`).
    event_times_s : array_like, shape (E,)
        All event times (sorted), used to find the gaps between stations.
    gap_s : float

    Returns
    -------
    BarObservations
    """
    ev_t = np.asarray(event_times_s, dtype=float)
    st_ev = station_of_times(ev_t, gap_s)
    n_st = int(st_ev[-1]) + 1 if len(st_ev) else 0
    bounds = np.zeros((n_st, 2))
    for s in range(n_st):
        sel = ev_t[st_ev == s]
        bounds[s] = sel[0], sel[-1]
    st = np.searchsorted(bounds[:, 0], hits.times_s, side="right") - 1
    n_tx = len(hits.transmitter_ids)
    n_rc = len(hits.receiver_ids)
    # a revolution without its closing sync (the last of every station: no events
    # between stations) has an extrapolated period (spec rule), wrong by the speed
    # wander, so its hits are not used
    grp = (st * n_rc + hits.receiver_index) * n_tx + hits.transmitter_index
    keep = hits.closed_mask()
    n_open = int(np.sum(~keep))
    st, grp = st[keep], grp[keep]
    theta_in = hits.theta_rad[keep]
    key = grp * 2 + hits.plane_index[keep]
    uk, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    z = np.zeros(len(uk), dtype=complex)
    np.add.at(z, inv, np.exp(1j * theta_in))
    theta = np.mod(np.angle(z), 2 * np.pi)
    plane = uk % 2
    rest = uk // 2
    tx = rest % n_tx
    rest //= n_tx
    rc = rest % n_rc
    stn = rest // n_rc
    return BarObservations(
        station_index=stn.astype(int),
        receiver_index=rc.astype(int),
        transmitter_index=tx.astype(int),
        plane_index=plane.astype(int),
        theta_rad=theta,
        n_hits=counts.astype(int),
        station_times_s=bounds,
        n_unused_open_period=n_open,
    )


@dataclass
class NetworkCalibration:
    """Result of :func:`calibrate_network`.

    Attributes
    ----------
    network : Network
        Calibrated transmitter poses (planes and ids as the nominal network).
    sigmas : dict
        ``{id: {"position_mm": [3], "rotation_deg": [3]}}`` 1-sigma of each
        transmitter's position and small rotation (GCS axes); zeros for the
        anchor (it defines the datum).
    covariance : ndarray, shape (6 (K-1), 6 (K-1))
        Of ``(omega_k (rad), dp_k (mm))`` of the non-anchor transmitters.
    points_gcs_mm : ndarray, shape (S, M, 3)
        Estimated bar receiver positions (NaN for skipped stations).
    anchor : str
    rms_plane_mm : float
        RMS point-to-plane distance of the hits, mm.
    rms_bar_mm : float
        RMS bar length error, mm.
    chi2_per_dof : float
    skipped_stations : dict
        ``{station: reason}``.
    n_hits : int
    iterations : int
    """

    network: Network
    sigmas: dict
    covariance: np.ndarray
    points_gcs_mm: np.ndarray
    anchor: str
    rms_plane_mm: float
    rms_bar_mm: float
    chi2_per_dof: float
    skipped_stations: dict = field(default_factory=dict)
    n_hits: int = 0
    iterations: int = 0


def _locate_linear(n_g, d_g):
    """Least-squares point on planes n . x + d = 0; None if (nearly) degenerate."""
    F = n_g.T @ n_g
    ev = np.linalg.eigvalsh(F)
    if len(n_g) < 3 or ev[0] < 1e-8 * ev[-1]:
        return None
    return np.linalg.solve(F, -(n_g.T @ d_g))


def _planes_gcs(Rk, pk, planes, k, i, theta):
    pl = planes[k, i]
    c, s = np.cos(theta), np.sin(theta)
    n_l = np.stack([pl[:, 0] * c - pl[:, 1] * s, pl[:, 0] * s + pl[:, 1] * c, pl[:, 2]], axis=1)
    n_g = np.einsum("hij,hj->hi", Rk[k], n_l)
    d_g = pl[:, 3] - np.einsum("hi,hi->h", n_g, pk[k])
    return n_g, d_g


def _locate_all(R, p, planes, obs, bar_ids, angle_sigma_rad, max_point_sigma_mm):
    """Receiver positions at every station with the network (R, p); reasons for skips."""
    S = obs.n_stations
    M = len(bar_ids)
    k_all = obs.transmitter_index
    n_g, d_g = _planes_gcs(R, p, planes, k_all, obs.plane_index, obs.theta_rad)
    X = np.full((S, M, 3), np.nan)
    skipped = {}
    order = np.lexsort((obs.receiver_index, obs.station_index))
    key = obs.station_index[order] * M + obs.receiver_index[order]
    cuts = np.flatnonzero(np.diff(key)) + 1
    groups = dict(zip(key[np.r_[0, cuts]], np.split(order, cuts), strict=True)) if len(key) else {}
    for s in range(S):
        for m in range(M):
            sel = groups.get(s * M + m, np.zeros(0, dtype=int))
            if len(np.unique(k_all[sel])) < 2:
                skipped[s] = f"receiver {bar_ids[m]} sees fewer than 2 transmitters"
                break
            x = _locate_linear(n_g[sel], d_g[sel])
            if x is None:
                skipped[s] = f"receiver {bar_ids[m]}: its planes do not fix a point"
                break
            # predicted sigma of this fix: a poorly conditioned one is no usable start
            ks = k_all[sel]
            axis = R[ks][:, :, 2]
            lev = np.abs(np.einsum("hi,hi->h", np.cross(axis, n_g[sel]), x - p[ks]))
            wt = obs.n_hits[sel] / (angle_sigma_rad * np.maximum(lev, _LEVER_FLOOR_MM)) ** 2
            F = (n_g[sel] * wt[:, None]).T @ n_g[sel]
            sig = float(np.sqrt(np.trace(np.linalg.inv(F))))
            if sig > max_point_sigma_mm:
                skipped[s] = f"receiver {bar_ids[m]}: poorly determined ({sig:.3g} mm predicted)"
                break
            X[s, m] = x
    return X, skipped


def _bar_errors(X, ia, ib, L):
    """Largest bar-length error of each station, mm (NaN where not located)."""
    d = np.linalg.norm(X[:, ia] - X[:, ib], axis=2) - L[None, :]
    return np.max(np.abs(d), axis=1)


@dataclass
class _BundleState:
    """The unknowns of one bundle adjustment.

    ``R`` (K, 3, 3) and ``p`` (K, 3) mm: every transmitter's LCS -> GCS pose;
    ``X`` (S_used, M, 3) mm: the bar receivers in the GCS per used station;
    ``planes`` (K, 2, 4): the plane coefficients in each LCS.
    """

    R: np.ndarray
    p: np.ndarray
    X: np.ndarray
    planes: np.ndarray


@dataclass
class _BundleResult:
    """One bundle adjustment's solution, its whitened residuals and covariances.

    ``r`` holds the ``n_plane_rows`` plane residuals (times their weights
    ``w``), then the bar residuals (over ``sigma_bar_mm``).  ``cov_tx`` is the
    covariance of the free transmitters' ``(omega, dp)`` (6 per transmitter, at
    ``col_of_tx``), ``cov_planes`` that of the plane parameters (4 per
    transmitter) when they are refined.
    """

    state: _BundleState
    r: np.ndarray
    w: np.ndarray
    n_plane_rows: int
    n_par: int
    cov_tx: np.ndarray
    cov_planes: np.ndarray
    col_of_tx: np.ndarray
    iterations: int
    n_hits: int


class _Bundle:
    """The least-squares problem of a bundle adjustment over some bar stations.

    Unknowns: the free transmitters' poses (left increments ``omega, dp``),
    optionally every transmitter's plane parameters (plane 1's tilt; plane 2's
    normal along two tangents and its ``d``), and every used station's bar
    receiver positions.  Rows: one per plane hit (the point's distance to the
    plane at the hit's head angle, weighted by the angle noise over the lever
    arm), one per bar distance (over ``sigma_bar_mm``).  The receiver positions
    are eliminated per station (Schur complement): each step solves a dense
    system of the transmitter (and plane) parameters only.
    """

    def __init__(
        self, obs, stations, n_tx, n_rx, free, ia, ib, L, angle_sigma_rad, sigma_bar_mm,
        refine_planes,
    ):  # fmt: skip
        self.K, self.M = n_tx, n_rx
        self.free = list(free)
        self.refine_planes = refine_planes
        self.sigma_bar_mm = sigma_bar_mm
        st_map = -np.ones(obs.n_stations, dtype=int)
        st_map[stations] = np.arange(len(stations))
        self.Su = len(stations)
        hsel = st_map[obs.station_index] >= 0
        self.hs = st_map[obs.station_index[hsel]]
        self.hm = obs.receiver_index[hsel]
        self.hk = obs.transmitter_index[hsel]
        self.hi = obs.plane_index[hsel]
        hth = obs.theta_rad[hsel]
        self.c_th, self.s_th = np.cos(hth), np.sin(hth)
        self.hsig = angle_sigma_rad / np.sqrt(obs.n_hits[hsel])
        self.n_hits = int(obs.n_hits[hsel].sum())
        self.H = len(self.hs)
        self.col_of_tx = -np.ones(self.K, dtype=int)
        self.col_of_tx[self.free] = 6 * np.arange(len(self.free))
        self.na_pose = 6 * len(self.free)
        self.na = self.na_pose + (4 * self.K if refine_planes else 0)
        self.nb = 3 * self.M
        self.n_par = self.na + self.nb * self.Su
        self.pts_col = self.na + 3 * (self.hs * self.M + self.hm)
        self.sa = np.repeat(np.arange(self.Su), len(ia))
        self.pa, self.pb = np.tile(ia, self.Su), np.tile(ib, self.Su)
        self.Lr = np.tile(L, self.Su)

    # -- model

    def head_planes(self, P):
        """Each hit's plane at its head angle in the LCS: normals (H, 3), offsets (H,)."""
        pl = P[self.hk, self.hi]
        c, s = self.c_th, self.s_th
        n_l = np.stack([pl[:, 0] * c - pl[:, 1] * s, pl[:, 0] * s + pl[:, 1] * c, pl[:, 2]], axis=1)
        return n_l, pl[:, 3]

    def tangents(self, P):
        """Unit tangents of each plane's normal used by the plane parameters, (K, 3, 3)."""
        n1, n2 = P[:, 0, :3], P[:, 1, :3]
        t1 = np.stack([np.zeros(self.K), n1[:, 2], -n1[:, 1]], axis=1)  # keeps a = 0 (X in plane 1)
        t1 /= np.linalg.norm(t1, axis=1)[:, None]
        helper = np.where(np.abs(n2[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = np.cross(n2, helper)
        e1 /= np.linalg.norm(e1, axis=1)[:, None]
        e2 = np.cross(n2, e1)
        return np.stack([t1, e1, e2], axis=1)

    def geometry(self, st: _BundleState):
        """GCS plane normals (H, 3), transmitter-to-point vectors (H, 3) mm, offsets (H,)."""
        n_l, d_l = self.head_planes(st.planes)
        n_g = np.einsum("hij,hj->hi", st.R[self.hk], n_l)
        v = st.X[self.hs, self.hm] - st.p[self.hk]
        return n_g, v, d_l

    def weights(self, st: _BundleState):
        """Plane-row weights: one over (angle sigma times lever arm), 1/mm."""
        n_g, v, _ = self.geometry(st)
        lev = np.abs(np.einsum("hi,hi->h", np.cross(st.R[self.hk][:, :, 2], n_g), v))
        return 1.0 / (self.hsig * np.maximum(lev, _LEVER_FLOOR_MM))

    def residuals(self, st: _BundleState, w):
        """Whitened plane rows, then bar rows, shape (H + bars,)."""
        n_g, v, d_l = self.geometry(st)
        r_pl = (np.einsum("hi,hi->h", n_g, v) + d_l) * w
        dX = st.X[self.sa, self.pa] - st.X[self.sa, self.pb]
        r_bar = (np.linalg.norm(dX, axis=1) - self.Lr) / self.sigma_bar_mm
        return np.concatenate([r_pl, r_bar])

    def jacobian(self, st: _BundleState, w):
        """d r / d (omega, dp of free transmitters; planes; X), at zero increment (sparse)."""
        n_g, v, _ = self.geometry(st)
        rows, cols, vals = [], [], []
        hr = np.arange(self.H)
        ctx = self.col_of_tx[self.hk]
        ok = ctx >= 0
        dom = np.cross(n_g, v) * w[:, None]
        for j in range(3):
            rows += [hr[ok], hr[ok], hr]
            cols += [ctx[ok] + j, ctx[ok] + 3 + j, self.pts_col + j]
            vals += [dom[ok, j], -n_g[ok, j] * w[ok], n_g[:, j] * w]
        if self.refine_planes:
            self._plane_columns(st, v, w, hr, rows, cols, vals)
        dX = st.X[self.sa, self.pa] - st.X[self.sa, self.pb]
        u = dX / np.linalg.norm(dX, axis=1)[:, None] / self.sigma_bar_mm
        br = self.H + np.arange(len(self.sa))
        ca = self.na + 3 * (self.sa * self.M + self.pa)
        cb = self.na + 3 * (self.sa * self.M + self.pb)
        for j in range(3):
            rows += [br, br]
            cols += [ca + j, cb + j]
            vals += [u[:, j], -u[:, j]]
        return csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(self.H + len(self.sa), self.n_par),
        )

    def _plane_columns(self, st, v, w, hr, rows, cols, vals):
        """The plane parameters' Jacobian entries, appended to ``rows, cols, vals``."""
        # r = n0 . (Rz(theta)^T R^T v) + d: derivative along the normal's tangents
        vl = np.einsum("hji,hj->hi", st.R[self.hk], v)  # R^T v
        c, s = self.c_th, self.s_th
        u_h = np.stack(
            [c * vl[:, 0] + s * vl[:, 1], -s * vl[:, 0] + c * vl[:, 1], vl[:, 2]], axis=1
        )
        T = self.tangents(st.planes)
        base = self.na_pose + 4 * self.hk
        one = self.hi == 0
        two = ~one
        rows += [hr[one]]
        cols += [base[one]]
        vals += [np.einsum("hi,hi->h", u_h[one], T[self.hk[one], 0]) * w[one]]
        for j in (1, 2):
            rows += [hr[two]]
            cols += [base[two] + j]
            vals += [np.einsum("hi,hi->h", u_h[two], T[self.hk[two], j]) * w[two]]
        rows += [hr[two]]
        cols += [base[two] + 3]
        vals += [w[two]]

    def apply(self, st: _BundleState, step) -> _BundleState:
        """The state moved by a parameter step (left increments on the poses)."""
        R, p = st.R.copy(), st.p.copy()
        q = step[: self.na_pose].reshape(-1, 6)
        if len(self.free):
            R[self.free] = Rotation.from_rotvec(q[:, :3]).as_matrix() @ R[self.free]
            p[self.free] = p[self.free] + q[:, 3:]
        P = st.planes
        if self.refine_planes:
            T = self.tangents(P)
            dq = step[self.na_pose : self.na].reshape(self.K, 4)
            P = P.copy()
            n1 = P[:, 0, :3] + dq[:, :1] * T[:, 0]
            n2 = P[:, 1, :3] + dq[:, 1:2] * T[:, 1] + dq[:, 2:3] * T[:, 2]
            P[:, 0, :3] = n1 / np.linalg.norm(n1, axis=1)[:, None]
            P[:, 1, :3] = n2 / np.linalg.norm(n2, axis=1)[:, None]
            P[:, 1, 3] += dq[:, 3]
        return _BundleState(R, p, st.X + step[self.na :].reshape(self.Su, self.M, 3), P)

    # -- linear algebra

    def normal_blocks(self, J, r):
        """``J^T J`` as blocks: U (na, na), W (na, nb Su), V (Su, nb, nb); and ``J^T r``."""
        na, nb = self.na, self.nb
        JtJ = (J.T @ J).tocsr()
        g = J.T @ r
        U = JtJ[:na, :na].toarray()
        W = JtJ[:na, na:].toarray()
        Vb = JtJ[na:, na:].tocoo()
        V = np.zeros((self.Su, nb, nb))
        blk = Vb.row // nb
        np.add.at(V, (blk, Vb.row % nb, Vb.col % nb), Vb.data)
        return U, W, V, g

    def schur(self, U, W, V, lam):
        """The damped reduced system ``S`` with ``W V^-1`` and ``V^-1`` per station."""
        na, nb, Su = self.na, self.nb, self.Su
        Vd = V + lam * np.einsum("sii->si", V)[:, :, None] * np.eye(nb)[None]
        Vinv = np.linalg.inv(Vd)
        WV = np.einsum("asi,sij->asj", W.reshape(na, Su, nb), Vinv)
        Sm = U + lam * np.diag(np.diag(U)) - np.einsum("asj,bsj->ab", WV, W.reshape(na, Su, nb))
        return Sm, WV, Vinv

    def damped_step(self, blocks, lam):
        """The Levenberg-Marquardt step for damping ``lam``; None if the system is singular."""
        U, W, V, g = blocks
        ga, gb = g[: self.na], g[self.na :].reshape(self.Su, self.nb)
        Sm, WV, Vinv = self.schur(U, W, V, lam)
        rhs = -(ga - np.einsum("asj,sj->a", WV, gb))
        try:
            da = np.linalg.solve(Sm, rhs) if self.na else np.zeros(0)
        except np.linalg.LinAlgError:
            return None
        wda = np.einsum("asi,a->si", W.reshape(self.na, self.Su, self.nb), da)
        db = -np.einsum("sij,sj->si", Vinv, gb + wda)
        return np.concatenate([da, db.ravel()])

    # -- solution

    def jacobian_check(self, st: _BundleState):
        """Analytic and central-difference Jacobians at ``st`` (a testing aid), dense."""
        w = self.weights(st)
        Ja = self.jacobian(st, w).toarray()
        Jn = np.zeros_like(Ja)
        for j in range(self.n_par):
            e = np.zeros(self.n_par)
            e[j] = 1e-6 if j < self.na else 1e-3
            rp = self.residuals(self.apply(st, e), w)
            rm = self.residuals(self.apply(st, -e), w)
            Jn[:, j] = (rp - rm) / (2 * e[j])
        return Ja, Jn

    def solve(self, st: _BundleState, max_iter: int) -> _BundleResult:
        """Two Levenberg-Marquardt passes (the second re-weights at the first solution).

        Raises
        ------
        SolveError
            If the reduced normal matrix at the solution is singular.
        """
        w = self.weights(st)
        n_it = 0
        for _pass in range(2):
            st, n = self._lm(st, w, max_iter)
            n_it += n
            w = self.weights(st)
        r = self.residuals(st, w)
        U, W, V, _ = self.normal_blocks(self.jacobian(st, w), r)
        Sm, _, _ = self.schur(U, W, V, 0.0)
        try:
            cov_a = np.linalg.inv(Sm) if self.na else np.zeros((0, 0))
        except np.linalg.LinAlgError:
            raise SolveError(_SINGULAR) from None
        k = self.na_pose
        return _BundleResult(
            st, r, w, self.H, self.n_par, cov_a[:k, :k], cov_a[k:, k:], self.col_of_tx, n_it,
            self.n_hits,
        )  # fmt: skip

    def _lm(self, st, w, max_iter):
        """Levenberg-Marquardt at fixed weights; returns the state and the iterations."""
        r = self.residuals(st, w)
        cost = float(r @ r)
        lam = 1e-4
        n_it = 0
        for _ in range(max_iter):
            n_it += 1
            blocks = self.normal_blocks(self.jacobian(st, w), r)
            improved = False
            for _try in range(10):
                step = self.damped_step(blocks, lam)
                if step is None:
                    lam *= 10.0
                    continue
                cand = self.apply(st, step)
                r_new = self.residuals(cand, w)
                c_new = float(r_new @ r_new)
                if c_new < cost:
                    st = cand
                    rel = (cost - c_new) / max(cost, 1e-300)
                    r, cost = r_new, c_new
                    lam = max(lam / 5.0, 1e-12)
                    improved = True
                    break
                lam *= 5.0
            if not improved or rel < 1e-12:
                break
        return st, n_it


def _calibrated_network(nominal: Network, out: _BundleResult, ka: int, refine_planes: bool):
    """The adjusted network and each transmitter's 1-sigma (the anchor's are zero)."""
    txs, sigmas = [], {}
    cov_tx = out.cov_tx
    for k, t in enumerate(nominal):
        txs.append(
            dataclasses.replace(
                t,
                planes_lcs=out.state.planes[k],
                R_lcs2gcs=out.state.R[k],
                p_lcs_in_gcs_mm=out.state.p[k],
            )
        )
        if k == ka:
            sigmas[t.id] = {"position_mm": [0.0, 0.0, 0.0], "rotation_deg": [0.0, 0.0, 0.0]}
        else:
            c0 = out.col_of_tx[k]
            d = np.sqrt(np.diag(cov_tx)[c0 : c0 + 6])
            sigmas[t.id] = {
                "position_mm": [float(v) for v in d[3:]],
                "rotation_deg": [float(v) for v in np.rad2deg(d[:3])],
            }
        if refine_planes:
            dq = np.sqrt(np.clip(np.diag(out.cov_planes)[4 * k : 4 * k + 4], 0.0, None))
            sigmas[t.id]["plane1_tilt_deg"] = float(np.rad2deg(dq[0]))
            sigmas[t.id]["plane2_normal_deg"] = [float(v) for v in np.rad2deg(dq[1:3])]
            sigmas[t.id]["plane2_d_mm"] = float(dq[3])
    return Network(txs), sigmas


def calibrate_network(
    obs: BarObservations,
    nominal: Network,
    bar: Body,
    bar_length_mm: float | None = None,
    anchor: str | None = None,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    sigma_bar_mm: float = 0.005,
    max_nfev: int = 100,
    max_point_sigma_mm: float = 0.5,
    bar_tolerance_mm: float = 1.0,
    max_stages: int = 6,
    refine_planes: bool = False,
    _check_jacobian: bool = False,
) -> NetworkCalibration:
    """Transmitter poses from scale-bar observations (bundle adjustment).

    Stages: locate every bar receiver with the current network (start: the
    nominal one), adjust over the stations whose bar lengths come out best
    (first the better half), re-locate with the adjusted network and repeat
    with more stations until every usable station's start agrees with the bar
    to ``bar_tolerance_mm``; the last stage adjusts over all usable stations.
    A start that is far off (a receiver fixed by few transmitters with a wrong
    network can be off by metres) would otherwise pull the adjustment into a
    false minimum.

    Parameters
    ----------
    obs : BarObservations
    nominal : Network
        Plane coefficients (kept unless ``refine_planes``) and approximate
        poses (initial values; the anchor's pose is kept exactly).
    bar : Body
        Bar receivers in the bar frame; their pairwise distances are the bar
        lengths.
    bar_length_mm : float, optional
        Separation of the first two bar receivers; all bar distances are scaled
        to it (default: as in ``bar``).
    anchor : str, optional
        Transmitter id of the datum (default: the first).
    angle_sigma_rad : float
        Head-angle noise of one hit, rad.
    sigma_bar_mm : float
        Uncertainty of the bar lengths, mm.
    max_nfev : int
        Levenberg-Marquardt iterations per pass (early stages use at most 8).
    max_point_sigma_mm : float
        A station is used only if every bar receiver's position there is
        predicted (from its hits) to better than this RSS 1-sigma, mm.
    bar_tolerance_mm : float
        Bar-length agreement of the starts that ends the staging.
    max_stages : int
    refine_planes : bool
        Also estimate each transmitter's plane coefficients in its LCS (final
        stage only): plane 1's tilt (it keeps containing the LCS X axis and
        origin, the LCS definition), plane 2's normal (2) and ``d``; their
        1-sigma go into ``sigmas`` (``plane1_tilt_deg``, ``plane2_normal_deg``,
        ``plane2_d_mm``).

    Returns
    -------
    NetworkCalibration

    Raises
    ------
    InputError
        Unknown anchor, bar with fewer than 2 receivers.
    SolveError
        Too few usable stations, or a transmitter no usable station sees.
    """
    K, M = len(nominal), len(bar)
    if M < 2:
        raise InputError("the bar needs at least 2 receivers", key="body")
    anchor = nominal.ids[0] if anchor is None else anchor
    if anchor not in nominal.ids:
        raise InputError(f"unknown anchor transmitter '{anchor}'", key="anchor")
    ka = nominal.index_of(anchor)
    pb = bar.positions_bcs_mm
    ia, ib = np.triu_indices(M, 1)
    L = np.linalg.norm(pb[ia] - pb[ib], axis=1)
    if bar_length_mm is not None:
        if not bar_length_mm > 0:
            raise InputError("bar length must be positive", key="bar-length-mm")
        L = L * (bar_length_mm / np.linalg.norm(pb[0] - pb[1]))
    planes = np.stack([t.planes_lcs for t in nominal])
    R = np.stack([t.R_lcs2gcs for t in nominal])
    p = np.stack([t.p_lcs_in_gcs_mm for t in nominal])
    free = [k for k in range(K) if k != ka]
    nfev = 0
    share = 0.5
    for stage in range(max_stages):
        X0, skipped = _locate_all(
            R, p, planes, obs, bar.receiver_ids, angle_sigma_rad, max_point_sigma_mm
        )
        usable = np.array([s not in skipped for s in range(obs.n_stations)])
        if usable.sum() < 2:
            raise SolveError(f"only {int(usable.sum())} usable bar stations (need many more)")
        err = _bar_errors(X0, ia, ib, L)
        good = usable & (err <= bar_tolerance_mm)
        last = good.sum() == usable.sum() or stage == max_stages - 1
        if last:
            stations = np.flatnonzero(usable)
        else:
            cut = np.quantile(err[usable], share)
            stations = np.flatnonzero(usable & (err <= max(cut, bar_tolerance_mm)))
            share = min(1.0, share + 0.25)
        seen = np.zeros(K, dtype=bool)
        seen[obs.transmitter_index[np.isin(obs.station_index, stations)]] = True
        if not seen.all():
            missing = ", ".join(nominal.ids[k] for k in np.flatnonzero(~seen))
            if last:
                raise SolveError(f"transmitter(s) {missing} seen at no usable bar station")
            stations = np.flatnonzero(usable)
        problem = _Bundle(
            obs, stations, K, M, free, ia, ib, L, angle_sigma_rad, sigma_bar_mm, refine_planes
        )
        start = _BundleState(R.copy(), p.copy(), X0[stations].copy(), np.array(planes, float))
        if _check_jacobian:
            return problem.jacobian_check(start)
        budget = max_nfev if last else min(max_nfev, 8)  # early stages only improve starts
        out = problem.solve(start, budget)
        nfev += out.iterations
        R, p, planes = out.state.R, out.state.p, out.state.planes
        if last:
            break
    r, H = out.r, out.n_plane_rows
    dof = len(r) - out.n_par
    cov_tx = out.cov_tx
    if not np.all(np.isfinite(cov_tx)) or np.any(np.diag(cov_tx) <= 0):
        raise SolveError(_SINGULAR)
    network, sigmas = _calibrated_network(nominal, out, ka, refine_planes)
    pts = np.full((obs.n_stations, M, 3), np.nan)
    pts[stations] = out.state.X
    return NetworkCalibration(
        network=network,
        sigmas=sigmas,
        covariance=cov_tx,
        points_gcs_mm=pts,
        anchor=anchor,
        rms_plane_mm=float(np.sqrt(np.mean((r[:H] / out.w) ** 2))),
        rms_bar_mm=float(np.sqrt(np.mean((r[H:] * sigma_bar_mm) ** 2))),
        chi2_per_dof=float(r @ r / dof) if dof > 0 else float("nan"),
        skipped_stations={int(s): v for s, v in skipped.items()},
        n_hits=out.n_hits,
        iterations=int(nfev),
    )


# ------------------------------------------------------------------ simulation


def random_bar_poses(
    n_stations: int,
    area_mm,
    heights_mm,
    rng: np.random.Generator,
) -> list:
    """Bar stations spread over the field: centre uniform over the area and the
    height band, direction uniform on the sphere.

    Parameters
    ----------
    n_stations : int
    area_mm : (x0, x1, y0, y1)
    heights_mm : (z0, z1)
    rng : numpy Generator

    Returns
    -------
    list of Pose (bar -> GCS)
    """
    from dockpose.geometry import Pose

    x0, x1, y0, y1 = area_mm
    z0, z1 = heights_mm
    out = []
    for _ in range(n_stations):
        c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(z0, z1)])
        out.append(Pose(Rotation.random(random_state=rng).as_matrix(), c))
    return out


def simulate_bar_events(
    network: Network,
    bar: Body,
    bar_poses: list,
    rng: np.random.Generator,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    duration_s: float = 0.2,
    gap_s: float = 1.0,
    speed_wander_rev_min: float = 1.0,
):
    """Raw events of a static bar at each station, stations separated by gaps.

    Each station is :func:`dockpose.wmps.synthetic.static_events` (spec angle
    rule, per-revolution speed wander, head-angle noise) over ``duration_s``,
    limited to the transmitters whose coverage model reaches each receiver.

    Returns
    -------
    EventTable
        All stations, in time order; station j starts at ``j * (duration_s + gap_s)``.
    """
    from dockpose.wmps.layout import reach_mask
    from dockpose.wmps.observations import EventTable
    from dockpose.wmps.synthetic import static_events

    parts = []
    for j, pose in enumerate(bar_poses):
        vis = reach_mask(network, pose.apply(bar.positions_bcs_mm)).T  # (M, K)
        if not vis.any():
            continue
        ev, _ = static_events(
            network,
            bar,
            pose,
            duration_s,
            rng,
            angle_sigma_rad=angle_sigma_rad,
            speed_wander_rev_min=speed_wander_rev_min,
            visible=vis,
        )
        parts.append((j * (duration_s + gap_s), ev))
    if not parts:
        raise SolveError("no bar station is reached by any transmitter")
    cat = np.concatenate
    return EventTable(
        cat([t0 + ev.times_s for t0, ev in parts]),
        cat([ev.receiver_index for _, ev in parts]),
        cat([ev.transmitter_index for _, ev in parts]),
        cat([ev.kind for _, ev in parts]),
        bar.receiver_ids,
        network.ids,
    )


def perturbed_network(
    network: Network,
    rng: np.random.Generator,
    position_sigma_mm: float = 50.0,
    rotation_sigma_deg: float = 0.5,
    keep: str | None = None,
) -> Network:
    """A copy with every transmitter's pose disturbed (``keep``: one left as is).

    Used to make a "true" network that differs from the nominal design.
    """
    txs = []
    for t in network:
        if t.id == keep:
            txs.append(t)
            continue
        dR = Rotation.from_rotvec(rng.normal(0.0, np.deg2rad(rotation_sigma_deg), 3)).as_matrix()
        txs.append(
            Transmitter(
                id=t.id,
                speed_rev_s=t.speed_rev_s,
                planes_lcs=t.planes_lcs,
                R_lcs2gcs=dR @ t.R_lcs2gcs,
                p_lcs_in_gcs_mm=t.p_lcs_in_gcs_mm + rng.normal(0.0, position_sigma_mm, 3),
                kind=t.kind,
                coverage=t.coverage,
                angle_sigma_rad=t.angle_sigma_rad,
                sync_jitter_s=t.sync_jitter_s,
            )
        )
    return Network(txs)
