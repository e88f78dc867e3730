"""Continuous-time pose estimation: pose and twist at a time node from hits around it.

Beyond paper 000 (which re-times scan angles, section 4): every constraint is
used at its own hit time, and the body pose at that time is the node pose
advanced by a short-window motion model.  With ``dt = t_hit - t_node``::

    u(dt)  = omega dt + 1/2 alpha dt^2                 (rad, GCS axes)
    R(dt)  = Exp(u(dt)) @ R_node                       (BCS -> GCS)
    p(dt)  = p_node + v dt + 1/2 a dt^2                (mm, body origin in GCS)
    residual = n_g . (R(dt) x_b + p(dt)) + d_g         (mm, point-to-plane)

``model="static"`` keeps only ``(R_node, p_node)`` (used for the ``none`` and
Lagrange modes, whose constraints all have ``dt = 0``), ``"velocity"`` adds the
twist ``(omega, v)`` (constant over the window), ``"accel"`` adds
``(alpha, a)``.  The fit is Gauss-Newton with Levenberg damping on a left
perturbation of ``R_node``; residuals are exact, the Jacobian is the
first-order one in ``u`` (|u| is milliradians over a window), so the fixed
point is the exact least-squares solution.

Initial values: the previous node's estimate advanced by its twist (tracking),
or, when there is none or it fits badly, a fresh start: each receiver is
located from its planes (>= 3 planes, i.e. >= 2 transmitters) and the body
points are fitted to those locations (Kabsch, through scipy's
``Rotation.align_vectors``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from dockpose.geometry.transforms import Pose
from dockpose.wmps.body import Body
from dockpose.wmps.kernels import node_fit_kernel
from dockpose.wmps.network import Network
from dockpose.wmps.observations import Hits
from dockpose.wmps.sync import (
    SYNC_MODES,
    Constraints,
    constraints_lagrange,
    constraints_latest,
    constraints_window,
)

MODELS = {"static": 6, "velocity": 12, "accel": 18}

STATUS_OK = "ok"
STATUS_TOO_FEW = "too_few_constraints"
STATUS_NO_INIT = "no_initial_value"
STATUS_BAD_FIT = "bad_fit"
STATUS_NOT_CONVERGED = "not_converged"


@dataclass
class NodeFit:
    """One node's estimate.

    Attributes
    ----------
    pose : Pose
        BCS -> GCS at the node time.
    omega_rad_s, v_mm_s : ndarray, shape (3,)
        Angular velocity (GCS axes) and body-origin velocity (zeros for ``static``).
    alpha_rad_s2, a_mm_s2 : ndarray, shape (3,)
    residual_rms_mm : float
    n_constraints : int
    std6 : ndarray, shape (6,)
        1-sigma of (rotation vector of the left perturbation, rad; position, mm),
        from the residual scatter and the Jacobian.
    status : str
    iterations : int
    cov6 : ndarray, shape (6, 6)
        Covariance of the node pose, same parameters as ``std6`` (the twist
        marginalised out); NaN when it cannot be computed.
    """

    pose: Pose | None
    omega_rad_s: np.ndarray
    v_mm_s: np.ndarray
    alpha_rad_s2: np.ndarray
    a_mm_s2: np.ndarray
    residual_rms_mm: float
    n_constraints: int
    std6: np.ndarray
    status: str
    iterations: int = 0
    cov6: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))


def fit_node(
    x_b_mm,
    plane_gcs,
    dt_s,
    init: Pose,
    model: str = "velocity",
    init_twist=None,
    max_iter: int = 30,
    sweep_gcs=None,
    sweep_offset_mm=None,
    weights=None,
) -> NodeFit:
    """Fit pose (and twist) at one node to its plane constraints.

    The compiled :func:`dockpose.wmps.kernels.node_fit_kernel`: Gauss-Newton
    with Levenberg damping on the model of the module docstring.

    Parameters
    ----------
    x_b_mm : ndarray, shape (C, 3)
        The constrained receiver of each row, body frame, mm.
    plane_gcs : ndarray, shape (C, 4)
        The row's plane in the GCS (unit normal).
    dt_s : ndarray, shape (C,)
        Row time minus node time, s.
    init : Pose
        Initial BCS -> GCS pose at the node.
    model : {"static", "velocity", "accel"}
    init_twist : ndarray, shape (6,), optional
        Initial ``(omega_rad_s, v_mm_s)``.
    max_iter : int
    sweep_gcs, sweep_offset_mm : ndarray, shapes (C, 3) and (C,), optional
        ``axis x n`` and ``(axis x n) . centre`` of each row: when given, each
        row is weighted by ``1 / |sweep . x_g - offset|`` (its distance noise
        per rad of head-angle noise at the initial pose), the maximum-likelihood
        weighting for equal angle noise on every hit; these weights are scaled
        to an RMS of 1 over the rows used, so residuals stay in mm on average.
    weights : ndarray, shape (C,), optional
        >= 0, multiply each row's residual on top of the lever weights (0
        removes the row: it is not counted in ``n_constraints``, the degrees of
        freedom or ``residual_rms_mm``).

    Returns
    -------
    NodeFit
        ``cov6`` is ``inv(J^T J) * cost / dof`` over the rows used (the
        residual scatter, not a noise model); ``residual_rms_mm`` the RMS of
        the unweighted distances of the rows used.
    """
    npar = MODELS[model]
    x_b = np.ascontiguousarray(x_b_mm, dtype=np.float64).reshape(-1, 3)
    planes = np.asarray(plane_gcs, dtype=np.float64).reshape(-1, 4)
    dt = np.ascontiguousarray(dt_s, dtype=np.float64).reshape(-1)
    C = len(dt)
    active = np.ones(C, dtype=bool) if weights is None else np.asarray(weights, float) > 0
    if weights is not None and (len(weights) != C or np.any(np.asarray(weights) < 0)):
        raise ValueError(f"fit_node: {C} weights >= 0 expected")
    n_used = int(active.sum())
    if n_used < npar + 1:
        return _failed_fit(STATUS_TOO_FEW, n_used)
    R_node = np.ascontiguousarray(init.R, dtype=np.float64)
    p_node = np.ascontiguousarray(init.t_mm, dtype=np.float64)
    params = np.zeros(18)
    if init_twist is not None and model != "static":
        params[6:12] = np.asarray(init_twist, float)
    if sweep_gcs is not None:
        xg0 = x_b @ R_node.T + p_node
        lever = np.abs(np.einsum("ci,ci->c", sweep_gcs, xg0) - sweep_offset_mm)
        w = 1.0 / np.maximum(lever, 1.0)
        w = w / np.sqrt(np.mean(w[active] ** 2))  # keep the residual scale in mm on average
    else:
        w = np.ones(C)
    if weights is not None:
        w = w * np.asarray(weights, dtype=float)
    n_g = np.ascontiguousarray(planes[:, :3] * w[:, None])
    d_g = np.ascontiguousarray(planes[:, 3] * w)
    cov = np.empty((6, 6))
    R, p, par, r, cost, it, converged = node_fit_kernel(
        x_b, n_g, d_g, dt, R_node, p_node, params, npar, int(max_iter), cov
    )
    dof = max(n_used - npar, 1)
    cov6 = cov * (cost / dof)
    std6 = np.sqrt(np.clip(np.diag(cov6), 0, None))
    rms = float(np.sqrt(np.mean((r[active] / w[active]) ** 2)))  # unweighted, mm
    status = STATUS_OK if converged else STATUS_NOT_CONVERGED
    return NodeFit(
        Pose(R, p),
        par[6:9].copy(),
        par[9:12].copy(),
        par[12:15].copy(),
        par[15:18].copy(),
        rms,
        n_used,
        std6,
        status,
        int(it),
        cov6,
    )


def init_from_point_fixes(x_b_mm, plane_gcs, receiver_index) -> Pose | None:
    """A starting pose: locate each receiver from its planes, then fit the body to them.

    Parameters
    ----------
    x_b_mm : ndarray, shape (M, 3)
        All receivers' body positions, mm.
    plane_gcs : ndarray, shape (C, 4)
    receiver_index : ndarray, shape (C,)

    Returns
    -------
    Pose or None
        None when fewer than three receivers can be located (>= 3 independent planes).
    """
    located, body_pts = [], []
    for m in np.unique(receiver_index):
        P = plane_gcs[receiver_index == m]
        if len(P) < 3:
            continue
        A, b = P[:, :3], -P[:, 3]
        sv = np.linalg.svd(A, compute_uv=False)
        if sv[-1] < 1e-3 * sv[0]:
            continue
        x, *_ = np.linalg.lstsq(A, b, rcond=None)
        located.append(x)
        body_pts.append(x_b_mm[m])
    if len(located) < 3:
        return None
    G = np.asarray(located)
    B = np.asarray(body_pts)
    gc, bc = G.mean(0), B.mean(0)
    if np.linalg.matrix_rank(B - bc, tol=1e-6 * max(1.0, np.abs(B).max())) < 2:
        return None
    rot, _ = Rotation.align_vectors(G - gc, B - bc)
    R = rot.as_matrix()
    return Pose(R, gc - R @ bc)


_SCAN_MM = tuple(float(v) for v in np.arange(-3000.0, 3001.0, 250.0) if v != 0.0)


def _failed_fit(status, n):
    z = np.zeros(3)
    return NodeFit(None, z, z, z, z, np.nan, n, np.full(6, np.nan), status)


def _fresh_fit(x_all, x_b, planes, dt, rx, tx, pl, model, wkw, bad_fit_rms_mm) -> NodeFit:
    """Fit a node without a prior: point-fix and linear starts, then a multi-start scan.

    Roof and floor transmitters turn about (nearly) vertical axes, and with few
    transmitters per receiver the pose along the mean axis direction is the
    weak one: a start far off in that direction can converge to a false
    minimum with mm-level residuals.  When both starts fit badly, starts
    shifted along the mean axis by +-0.25..3 m are tried on the rows nearest the
    node (static model, cheap) and the best three are refitted fully.
    """
    # one row per receiver x transmitter x plane (the one nearest the node): the
    # linear start needs one consistent instant, not several revolutions mixed
    key = rx * 100_000 + tx * 10 + pl
    order = np.lexsort((np.abs(dt), key))
    first = order[np.r_[True, np.diff(key[order]) != 0]]
    near = np.zeros(len(dt), dtype=bool)
    near[first] = True
    starts = [init_from_point_fixes(x_all, planes[near], rx[near])]
    starts.append(_linear_init(planes[near], x_b[near], rx[near], tx[near]))
    starts = [s for s in starts if s is not None]
    if not starts:
        return _failed_fit(STATUS_NO_INIT, len(rx))
    fits = [fit_node(x_b, planes, dt, s0, model, **wkw) for s0 in starts]
    best = min(fits, key=lambda f: (f.status != STATUS_OK, f.residual_rms_mm))
    if best.status == STATUS_OK and best.residual_rms_mm <= bad_fit_rms_mm:
        return best
    axis = np.mean(np.cross(planes[near, :3], np.cross(planes[near, :3], [0.0, 0.0, 1.0])), 0)
    axis = np.array([0.0, 0.0, 1.0]) if np.linalg.norm(axis) < 1e-9 else axis
    axis = axis / np.linalg.norm(axis)
    wn = {k: v[near] for k, v in wkw.items()}
    trials = []
    for s0 in starts:
        for shift in _SCAN_MM:
            cand = Pose(s0.R, s0.t_mm + shift * axis)
            f = fit_node(x_b[near], planes[near], dt[near], cand, "static", max_iter=15, **wn)
            if f.pose is not None and f.status == STATUS_OK:
                trials.append((f.residual_rms_mm, f.pose))
    trials.sort(key=lambda z: z[0])
    for _, pose in trials[:3]:
        f = fit_node(x_b, planes, dt, pose, model, **wkw)
        if f.status == STATUS_OK and f.residual_rms_mm < best.residual_rms_mm:
            best = f
    return best


def _linear_init(planes, x_b, rx, tx) -> Pose | None:
    """Section 3.3's linear initial value (:func:`dockpose.wmps.solve.initial_pose_linear`)."""
    from dockpose.wmps.solve import EpochConstraints, initial_pose_linear

    z = np.zeros((len(rx), 3))
    cons = EpochConstraints(planes, x_b, z, np.zeros(len(rx)), rx, tx)
    pose, _status = initial_pose_linear(cons)
    return pose


@dataclass
class MotionSeries:
    """Estimates at every time node.

    Attributes
    ----------
    times_s : ndarray, shape (K,)
    t_mm : ndarray, shape (K, 3)
        BCS origin in the GCS (NaN only where ``status != "ok"``).
    R : ndarray, shape (K, 3, 3)
    omega_rad_s, v_mm_s : ndarray, shape (K, 3)
    residual_rms_mm : ndarray, shape (K,)
    n_constraints : ndarray, shape (K,)
    std6 : ndarray, shape (K, 6)
    status : list of str
    mode : str
    model : str
    latency_s : float
        The latency bound of the constraints (``inf``: smoothing).
    max_lookahead_s : float
        The largest ``t_available - t_node`` actually used.
    n_hits_rejected : int
        Hits not used because their revolution period is inconsistent with the
        transmitter's speed (:func:`usable_hits`).
    mean_source_time_s : ndarray, shape (K,)
        Mean instant the node's constraints belong to (hit times for ``none``
        and ``motion``, the node for Lagrange); NaN for a node without rows.
        For ``none`` this is the natural time stamp of an unsynchronised pose.
    """

    times_s: np.ndarray
    t_mm: np.ndarray
    R: np.ndarray
    omega_rad_s: np.ndarray
    v_mm_s: np.ndarray
    residual_rms_mm: np.ndarray
    n_constraints: np.ndarray
    std6: np.ndarray
    status: list
    mode: str
    model: str
    latency_s: float
    max_lookahead_s: float
    n_hits_rejected: int = 0
    mean_source_time_s: np.ndarray | None = None
    cov6: np.ndarray | None = None
    n_receivers: np.ndarray | None = None
    n_transmitters: np.ndarray | None = None

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == STATUS_OK for s in self.status], dtype=bool)

    def sd_user(self) -> np.ndarray:
        """1-sigma of ``[x, y, z (mm), rx, ry, rz (deg)]`` per node, shape (K, 6); NaN if unsolved.

        From ``cov6`` (left rotation perturbation, position) through the
        Jacobian of the paper's Euler angles
        (:func:`dockpose.geometry.so3.cov_user_from_tangent`).
        """
        from dockpose.geometry.so3 import cov_user_from_tangent

        out = np.full((len(self.times_s), 6), np.nan)
        ok = self.ok
        if self.cov6 is None or not ok.any():
            return out
        C = cov_user_from_tangent(self.cov6[ok], self.R[ok])
        out[ok] = np.sqrt(np.maximum(np.diagonal(C, axis1=-2, axis2=-1), 0.0))
        return out

    def pose(self, k: int) -> Pose:
        return Pose(self.R[k], self.t_mm[k])


def fit_constraints(
    constraints: Constraints,
    body: Body,
    model: str = "velocity",
    bad_fit_rms_mm: float | None = None,
    weighted: bool = True,
) -> MotionSeries:
    """Fit every node of a :class:`Constraints` set, tracking from node to node.

    Parameters
    ----------
    constraints : Constraints
    body : Body
    model : {"static", "velocity", "accel"}
    bad_fit_rms_mm : float, optional
        A node whose residual RMS exceeds this is refitted from a fresh start
        (with a multi-start scan along the weak direction if needed) and, if
        still above, reported as ``bad_fit``.  Default: 3 mm (noise-level
        residuals are expected once constraints are synchronised), 100 mm for
        mode ``none`` (its residuals carry the dynamic error by design).
    weighted : bool
        Weight each row by the inverse of its lever arm (equal head-angle noise
        on every hit: distance noise grows with the range); default True.

    Returns
    -------
    MotionSeries
    """
    if bad_fit_rms_mm is None:
        bad_fit_rms_mm = 100.0 if constraints.mode == "none" else 3.0
    K = len(constraints.node_times_s)
    b = constraints.bounds()
    x_all = body.positions_bcs_mm
    t_out = np.full((K, 3), np.nan)
    R_out = np.full((K, 3, 3), np.nan)
    om = np.full((K, 3), np.nan)
    vel = np.full((K, 3), np.nan)
    rms = np.full(K, np.nan)
    ncon = np.zeros(K, dtype=int)
    nrx = np.zeros(K, dtype=int)
    ntx = np.zeros(K, dtype=int)
    std = np.full((K, 6), np.nan)
    cov = np.full((K, 6, 6), np.nan)
    status = []
    prev: NodeFit | None = None
    prev_t = None
    for k in range(K):
        sl = slice(b[k], b[k + 1])
        rx = constraints.receiver_index[sl]
        tx_i = constraints.transmitter_index
        planes = constraints.plane_gcs[sl]
        dt = constraints.dt_s[sl]
        x_b = x_all[rx]
        ncon[k] = len(rx)
        nrx[k] = len(np.unique(rx))
        ntx[k] = len(np.unique(tx_i[sl]))
        wkw = {}
        if weighted and constraints.axis_gcs is not None and len(rx):
            sweep = np.cross(constraints.axis_gcs[sl], planes[:, :3])
            offset = np.einsum("ci,ci->c", sweep, constraints.centre_gcs_mm[sl])
            wkw = {"sweep_gcs": sweep, "sweep_offset_mm": offset}
        fit = None
        tried_fresh = False
        if prev is not None and prev.pose is not None and prev_t is not None:
            h = constraints.node_times_s[k] - prev_t
            if h < 0.5:
                Rp = Rotation.from_rotvec(prev.omega_rad_s * h).as_matrix() @ prev.pose.R
                tp = prev.pose.t_mm + prev.v_mm_s * h
                twist = np.concatenate([prev.omega_rad_s, prev.v_mm_s])
                fit = fit_node(x_b, planes, dt, Pose(Rp, tp), model, init_twist=twist, **wkw)
        if fit is None or fit.status != STATUS_OK or fit.residual_rms_mm > bad_fit_rms_mm:
            if len(rx) < MODELS[model] + 1:
                fit = NodeFit(
                    None,
                    np.zeros(3),
                    np.zeros(3),
                    np.zeros(3),
                    np.zeros(3),
                    np.nan,
                    len(rx),
                    np.full(6, np.nan),
                    STATUS_TOO_FEW,
                )
            else:
                tried_fresh = True
                fit = _fresh_fit(
                    x_all,
                    x_b,
                    planes,
                    dt,
                    rx,
                    tx_i[sl],
                    constraints.plane_index[sl],
                    model,
                    wkw,
                    bad_fit_rms_mm,
                )
        if fit.status == STATUS_OK and fit.residual_rms_mm > bad_fit_rms_mm and tried_fresh:
            fit.status = STATUS_BAD_FIT
        status.append(fit.status)
        if fit.status == STATUS_OK:
            t_out[k] = fit.pose.t_mm
            R_out[k] = fit.pose.R
            om[k] = fit.omega_rad_s
            vel[k] = fit.v_mm_s
            rms[k] = fit.residual_rms_mm
            std[k] = fit.std6
            cov[k] = fit.cov6
            prev, prev_t = fit, constraints.node_times_s[k]
        else:
            prev, prev_t = None, None
    mean_src = np.full(K, np.nan)
    if constraints.source_time_s is not None and len(constraints):
        cnt = np.bincount(constraints.node_index, minlength=K)
        tot = np.bincount(constraints.node_index, weights=constraints.source_time_s, minlength=K)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_src = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
    return MotionSeries(
        mean_source_time_s=mean_src,
        times_s=constraints.node_times_s.copy(),
        t_mm=t_out,
        R=R_out,
        omega_rad_s=om,
        v_mm_s=vel,
        residual_rms_mm=rms,
        n_constraints=ncon,
        std6=std,
        status=status,
        mode=constraints.mode,
        model=model,
        latency_s=constraints.latency_s,
        max_lookahead_s=constraints.max_lookahead_s(),
        cov6=cov,
        n_receivers=nrx,
        n_transmitters=ntx,
    )


@dataclass(frozen=True)
class SyncSettings:
    """How to refer constraints to the nodes, and with what latency.

    Attributes
    ----------
    mode : {"none", "lagrange1", "lagrange2", "motion"}
    causal : bool
        True: only hits available (closing sync arrived) by
        ``t_node + latency_s`` (real time).  False: smoothing (``none`` takes
        the latest hit at or before the node, Lagrange stencils are centred on
        the node, the motion window is symmetric).
    latency_s : float
        The look-ahead a causal estimate may use, s.
    window_s : float
        Motion window length, s (causal: ``[t - window + latency, t + latency]``).
        Default 0.5 s (smoothing); 0.3 s is the measured best when causal.
    model : {"velocity", "accel"}
        Motion model of the ``motion`` mode (default constant acceleration).
    """

    mode: str = "motion"
    causal: bool = False
    latency_s: float = 0.0
    window_s: float = 0.5
    model: str = "accel"

    def __post_init__(self):
        if self.mode not in SYNC_MODES:
            raise ValueError(f"unknown sync mode '{self.mode}' (use one of {SYNC_MODES})")
        if self.model not in ("velocity", "accel"):
            raise ValueError(f"unknown motion model '{self.model}'")

    @classmethod
    def default(cls, causal: bool = False, latency_s: float = 0.0) -> SyncSettings:
        """The measured best (``benchmarks/bench_wmps_dynamic.py``): constant
        acceleration over 0.5 s when smoothing, over 0.3 s when causal."""
        if causal:
            return cls("motion", True, latency_s, 0.3, "accel")
        return cls("motion", False, 0.0, 0.5, "accel")

    @property
    def effective_latency_s(self) -> float:
        """The look-ahead bound this setting imposes (``inf`` = none for Lagrange smoothing)."""
        if self.causal:
            return self.latency_s
        return np.inf


def build_constraints(hits: Hits, network: Network, node_times_s, settings: SyncSettings):
    """The constraints of every node under ``settings`` (see :mod:`dockpose.wmps.sync`)."""
    lat = settings.effective_latency_s
    if settings.mode == "none":
        # without synchronisation the latest hits *at or before* the node are used
        return constraints_latest(hits, network, node_times_s, latency_s=lat, lookahead_s=0.0)
    if settings.mode in ("lagrange1", "lagrange2"):
        order = int(settings.mode[-1])
        return constraints_lagrange(hits, network, node_times_s, order=order, latency_s=lat)
    if settings.causal:
        before = settings.window_s - lat
        return constraints_window(
            hits, network, node_times_s, before_s=before, after_s=lat, latency_s=lat
        )
    half = settings.window_s / 2
    return constraints_window(hits, network, node_times_s, before_s=half, after_s=half)


def measure_synced(
    hits: Hits, network: Network, body: Body, node_times_s, settings: SyncSettings
) -> MotionSeries:
    """Body poses at the time nodes under a synchronisation setting.

    Parameters
    ----------
    hits : Hits
        From :func:`dockpose.wmps.angles.hits_from_events` (spec angle rule).
    network, body
    node_times_s : ndarray, shape (K,)
    settings : SyncSettings

    Returns
    -------
    MotionSeries (``mode`` / ``model`` record what was used; every node has a status).
    """
    usable = usable_hits(hits, network)
    n_rejected = int(np.sum(~usable))
    if n_rejected:
        hits = hits.select(usable)
    cons = build_constraints(hits, network, node_times_s, settings)
    model = settings.model if settings.mode == "motion" else "static"
    out = fit_constraints(cons, body, model=model)
    out.n_hits_rejected = n_rejected
    return out


def usable_hits(hits: Hits, network: Network, max_period_error: float = 0.05) -> np.ndarray:
    """Hits whose revolution closed and whose period is within ``max_period_error`` of nominal.

    Returns an (H,) bool array.  A hit whose closing sync was not seen (the
    last revolution of a receiver's data) has its angle from the spec's
    fallback period, off by the revolution-to-revolution speed change -- tens
    of arcsec against the 2 arcsec noise -- so it is not used; in the causal
    path such a hit is not yet available anyway (its closing sync is awaited).

    The spec's angle rule divides by ``s1 - s0``; when a receiver leaves a
    transmitter's coverage just after a sync and returns much later, and the
    gap is not bridged (not close to a whole number of revolutions), that hit's
    "period" spans the gap and its angle is meaningless.  Such hits are not
    used; their number is reported (``MotionSeries.n_hits_rejected``).
    """
    nominal = np.array([tx.period_s for tx in network.transmitters])[hits.transmitter_index]
    return (np.abs(hits.period_s / nominal - 1.0) <= max_period_error) & hits.closed_mask()
