"""The one wMPS measurement pipeline: plane hits -> body poses at time nodes, right or silent.

Every sync mode (``none``, ``lagrange1``, ``lagrange2``, ``motion``), the
command line, the experiments and the live service go through the same steps:

1. **Hit filter** (:func:`dockpose.wmps.hit_filter.filter_hits`): hits whose
   revolution did not close, whose period is inconsistent with the speed, or
   that disagree with their own series (reflections) are removed and counted
   per receiver-transmitter pair.
2. **Constraints** (:func:`build_constraints`): the mode's rule refers the
   remaining hits to each node (:mod:`dockpose.wmps.sync`).
3. **Noise model** (:class:`dockpose.wmps.noise.MeasurementNoise`): every
   constraint gets its head-angle standard deviation (per-transmitter angle
   noise and sync jitter; Lagrange rows through their interpolation weights).
4. **Robust estimate** (:func:`dockpose.wmps.robust.robust_solve`) per node,
   in time order: the tracked prediction (previous node advanced by its twist)
   or a cold start; the single-epoch solver
   (:func:`dockpose.wmps.solve.solve_pose`) for the static modes, the
   pose-and-twist fit (:func:`dockpose.wmps.motion.fit_node`) for ``motion``;
   gross errors rejected, the chi-square gate against the noise model.
5. **Result** (:class:`MeasuredPoses`): one row per node with a
   :class:`~dockpose.status.Status`; pose, covariance and twist only where
   ``ok`` (NaN elsewhere, written as empty fields), the quality figures of
   every node (constraints used and rejected, residual RMS, chi-square and
   variance factor) and a per-run diagnostics summary that names the
   receiver-transmitter pairs whose constraints were rejected.

The 6-vector of the covariance is ``[x, y, z (mm), rx, ry, rz (rad)]``: the
position of the body origin in the GCS, then the paper's Euler angles
(``R = Rz(rz) Ry(ry) Rx(rx)``); the poses file writes it in degrees.

Incremental use (the live service): a :class:`PoseMeasurer` keeps the
tracking state and the run's variance factor between calls.  The live
engine filters each hit once as it becomes available
(:class:`dockpose.wmps.hit_stream.HitStream`: the hits and verdicts of step 1
on the whole run, causal) and hands the recent kept hits to
:meth:`PoseMeasurer.measure_one` node by node: steps 2-5 as in a batch run,
so the poses are the batch's (the causal builders never use a hit that was
not available at ``t_node + latency_s``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from dockpose.choices import member_of
from dockpose.geometry.rotations import euler_zyx_from_R, quat_wxyz_from_R
from dockpose.geometry.so3 import (
    cov_user_from_tangent,
    cov_user_kernel,
    matrix_from_rotvec_kernel,
    rodrigues_coefficients_kernel,
    rotate_by_rotvec_kernel,
)
from dockpose.geometry.transforms import Pose
from dockpose.status import Status
from dockpose.wmps.body import Body
from dockpose.wmps.hit_filter import HitFilterReport, HitFilterSettings, filter_hits
from dockpose.wmps.kernels import left_jacobian_coefficients_kernel, node_fit_weighted_kernel
from dockpose.wmps.motion import MODELS, NodeFit, fit_node, fresh_fit
from dockpose.wmps.network import Network
from dockpose.wmps.noise import MeasurementNoise
from dockpose.wmps.observations import Hits
from dockpose.wmps.robust import GateOutcome, GateSettings, chi2_limit, robust_solve
from dockpose.wmps.solve import (
    MIN_RATE_MM_PER_RAD,
    SIGNIFICANT_ERROR_Z,
    EpochConstraints,
    solve_pose,
    systematic_shift,
)
from dockpose.wmps.sync import (
    Constraints,
    SyncMode,
    constraints_lagrange,
    constraints_latest,
    constraints_window,
)
from dockpose.wmps.sync import _stacked as _stacked_network

#: ``motion``: window lengths tried, as fractions of ``MeasureSettings.window_s``.
WINDOW_FRACTIONS = (1.0, 0.6, 0.4, 0.25, 0.15, 0.1)
#: ``motion``: after a shortened window passed, a longer one is tried again every this many nodes.
WINDOW_REGROW_NODES = 5
_WINDOW_RETRY = (Status.INCONSISTENT, Status.BAD_FIT, Status.NOT_CONVERGED)

#: Names of the covariance's 6-vector, in order (module docstring).
POSE_VECTOR = ("x_mm", "y_mm", "z_mm", "rx_rad", "ry_rad", "rz_rad")


class MotionModel(StrEnum):
    """The body's motion over one node's constraints (:mod:`dockpose.wmps.motion`)."""

    STATIC = "static"
    VELOCITY = "velocity"
    ACCEL = "accel"
    SCREW = "screw"
    #: ``accel`` plus the rates of the acceleration and angular acceleration (cubic
    #: polynomials in time): a speed or yaw rate that swings within the window
    JERK = "jerk"
    #: ``accel``, ``screw`` or (smoothing) ``jerk``, whichever the gate accepts on the
    #: longest window (the last one that passed is tried first)
    AUTO = "auto"


#: ``MotionModel.AUTO``: the models it chooses from, in the order first tried.
AUTO_MODELS = (MotionModel.ACCEL, MotionModel.SCREW, MotionModel.JERK)
#: ``MotionModel.AUTO`` in a causal run: without ``jerk``, whose cubic terms cost
#: precision at the end of a one-sided window (where a causal node lies)
AUTO_MODELS_CAUSAL = (MotionModel.ACCEL, MotionModel.SCREW)


class RefineMethod(StrEnum):
    """Refinement of the single-epoch solver (:func:`dockpose.wmps.solve.solve_pose`)."""

    MANIFOLD = "manifold"
    PAPER = "paper"
    SCIPY = "scipy"


class NoiseScale(StrEnum):
    """How the noise model's scale is used by the gate and the covariance.

    ``MODEL``: as given (the network file, the command line); the run's
    variance factor is reported.  ``RUN``: the run's robust variance factor
    (the median over the solved nodes of ``(1.4826 median |z|)^2``, running
    and causal) multiplies the model for the gate and the covariance, so a
    device noisier than its stated class is measured without hand-tuning.
    """

    MODEL = "model"
    RUN = "run"


@dataclass(frozen=True)
class MeasureSettings:
    """Everything that chooses how poses are measured.

    Attributes
    ----------
    mode : SyncMode
        How constraints are referred to the nodes (:mod:`dockpose.wmps.sync`).
    causal : bool
        True: only hits available (closing sync arrived) by
        ``t_node + latency_s`` (real time).  False: smoothing.
    latency_s : float
        The look-ahead a causal estimate may use, s.
    window_s : float
        ``motion``: window length, s (causal: ``[t - window + latency, t + latency]``).
    model : MotionModel
        ``motion``: the motion model (``velocity``, ``accel``, ``screw``, ``jerk``
        or ``auto``: accel, screw or (smoothing) jerk, chosen node by node by the
        gate and the nested-window test); the static modes always use ``static``.
    method : RefineMethod
        Static modes: refinement of the single-epoch solver.
    max_age_rev : float
        ``none``: a hit more than this many revolutions before the node is stale.
    gate : GateSettings
        Chi-square gate and gross-error rejection (:mod:`dockpose.wmps.robust`).
    series_filter : bool
        Run the hit filter's series test (reflections).
    noise_scale : NoiseScale
    max_prior_gap_s : float
        A node tracks from the previous solved node when it is at most this
        far back; otherwise it starts cold.
    """

    mode: SyncMode = SyncMode.MOTION
    causal: bool = False
    latency_s: float = 0.0
    window_s: float = 0.5
    model: MotionModel = MotionModel.AUTO
    method: RefineMethod = RefineMethod.MANIFOLD
    max_age_rev: float = 1.25
    gate: GateSettings = field(default_factory=GateSettings)
    series_filter: bool = True
    noise_scale: NoiseScale = NoiseScale.MODEL
    max_prior_gap_s: float = 0.5

    def __post_init__(self):
        object.__setattr__(self, "mode", member_of(SyncMode, self.mode, "sync mode"))
        object.__setattr__(self, "model", member_of(MotionModel, self.model, "motion model"))
        object.__setattr__(self, "method", member_of(RefineMethod, self.method, "method"))
        object.__setattr__(
            self, "noise_scale", member_of(NoiseScale, self.noise_scale, "noise scale")
        )
        if self.mode is SyncMode.MOTION and self.model is MotionModel.STATIC:
            raise ValueError("sync mode 'motion' needs the 'velocity' or 'accel' motion model")
        if not self.window_s > 0:
            raise ValueError("window_s must be positive")

    @classmethod
    def default(cls, causal: bool = False, latency_s: float = 0.0, **changes) -> MeasureSettings:
        """The measured best (``benchmarks/bench_wmps_dynamic.py``): constant
        acceleration over 0.5 s when smoothing, over 0.3 s when causal."""
        window = 0.3 if causal else 0.5
        base = {"causal": causal, "latency_s": latency_s, "window_s": window}
        return cls(**{**base, **changes})

    @property
    def effective_latency_s(self) -> float:
        """The look-ahead bound this setting imposes (``inf``: smoothing)."""
        return self.latency_s if self.causal else np.inf

    @property
    def solver_model(self) -> MotionModel:
        """The motion model the node solver uses (``static`` except for ``motion``)."""
        return self.model if self.mode is SyncMode.MOTION else MotionModel.STATIC


def build_constraints(
    hits: Hits, network: Network, node_times_s, settings: MeasureSettings
) -> Constraints:
    """The constraints of every node under ``settings`` (:mod:`dockpose.wmps.sync`)."""
    lat = settings.effective_latency_s
    mode = settings.mode
    if mode is SyncMode.NONE:
        return constraints_latest(
            hits, network, node_times_s, latency_s=lat, max_age_rev=settings.max_age_rev
        )
    if mode in (SyncMode.LAGRANGE1, SyncMode.LAGRANGE2):
        order = 1 if mode is SyncMode.LAGRANGE1 else 2
        return constraints_lagrange(hits, network, node_times_s, order=order, latency_s=lat)
    if settings.causal:
        before = settings.window_s - lat
        return constraints_window(
            hits, network, node_times_s, before_s=before, after_s=lat, latency_s=lat
        )
    half = settings.window_s / 2
    return constraints_window(hits, network, node_times_s, before_s=half, after_s=half)


def causal_window_s(settings: MeasureSettings, t_node_s: float) -> tuple[float, float, float]:
    """The hits a causal ``motion`` node uses (:func:`build_constraints`): those with
    ``first <= t <= last`` whose angle is final by ``available``; ``(first, last,
    available)``, s, computed as the builder computes them."""
    lat = float(settings.effective_latency_s)
    t = float(t_node_s)
    last = t + lat  # float64 arithmetic, as the builder's on its node array
    return t - (float(settings.window_s) - lat), last, last


@njit(cache=True, nogil=True)
def _gather_rows3_kernel(table, index, out):
    """``out[j] = table[index[j]]`` for a (K, 3) table: the per-row copies of a node's
    transmitter or receiver values (a fancy index costs several microseconds a call)."""
    for j in range(len(index)):
        i = index[j]
        out[j, 0] = table[i, 0]
        out[j, 1] = table[i, 1]
        out[j, 2] = table[i, 2]


#: the heads' axes of a stacked network (``R_lcs2gcs[:, :, 2]``), by the stack's id
_AXES: dict = {}


def node_window_constraints(
    rows: dict, network: Network, t_node_s: float, settings: MeasureSettings
) -> Constraints:
    """:func:`build_constraints` of one causal ``motion`` node from its window's hits.

    ``rows`` are the hits :func:`causal_window_s` selects, already in
    constraint order, with each hit's GCS plane
    (:meth:`dockpose.wmps.hit_stream.HitStream.window_rows`): the same rows
    with the same values as :func:`dockpose.wmps.sync.constraints_window`
    gives, without recomputing the planes (the live path: consecutive nodes
    share almost all their hits).  ``hit_index`` numbers the rows.
    """
    nodes = np.array([float(t_node_s)])
    tx = rows["tx"]
    n = len(tx)
    _, Rk, pk = _stacked_network(network)
    axes = _AXES.get(id(Rk))
    if axes is None or axes[0] is not Rk:  # the heads' axes (GCS), once per network
        if len(_AXES) >= 8:
            _AXES.pop(next(iter(_AXES)))
        axes = _AXES[id(Rk)] = (Rk, np.ascontiguousarray(Rk[:, :, 2]))
    axis, centre = np.empty((n, 3)), np.empty((n, 3))
    _gather_rows3_kernel(axes[1], tx, axis)
    _gather_rows3_kernel(pk, tx, centre)
    return Constraints(
        node_times_s=nodes,
        node_index=np.zeros(n, dtype=int),
        receiver_index=rows["rx"],
        transmitter_index=tx,
        plane_index=rows["plane"],
        theta_rad=rows["theta"],
        plane_gcs=rows["plane_gcs"],
        axis_gcs=axis,
        centre_gcs_mm=centre,
        dt_s=rows["t"] - nodes[0],
        latest_used_s=rows["available"],
        source_time_s=rows["t"],
        period_s=rows["period"],
        angle_noise_gain=np.ones(n),
        hit_index=np.arange(n),
        model_error_rad=np.zeros(n),
        model_error_gain=np.zeros(n),
        mode="motion",
        latency_s=float(settings.effective_latency_s),
    )


# --------------------------------------------------------------------------- node problems


@dataclass
class NodeEstimate:
    """A solved node: pose, twist and the noise-model covariance.

    Attributes
    ----------
    pose : Pose
        BCS -> GCS at the node time.
    omega_rad_s, v_mm_s, alpha_rad_s2, a_mm_s2 : ndarray, shape (3,)
        Twist and its rate (zeros where the model has none).
    cov_tangent : ndarray, shape (6, 6) or None
        Covariance of ``[dphi (rad, left, GCS), t (mm)]`` under the noise model
        (variance factor 1).
    """

    pose: Pose
    omega_rad_s: np.ndarray
    v_mm_s: np.ndarray
    alpha_rad_s2: np.ndarray
    a_mm_s2: np.ndarray
    cov_tangent: np.ndarray | None = None

    @classmethod
    def at_rest(cls, pose: Pose, omega=None, v=None) -> NodeEstimate:
        z = np.zeros(3)
        return cls(
            pose,
            z if omega is None else np.asarray(omega, float),
            z if v is None else np.asarray(v, float),
            z,
            z,
        )

    def advanced(self, h_s: float) -> NodeEstimate:
        """The prediction ``h_s`` later under the estimate's own motion (constant twist
        rate; the models without one have it zero), so that every row of the next
        window is predicted as the last fit explained it."""
        f8 = np.float64
        R, t, omega, v = _advanced_kernel(
            np.ascontiguousarray(self.pose.R, dtype=f8),
            np.ascontiguousarray(self.pose.t_mm, dtype=f8),
            np.ascontiguousarray(self.omega_rad_s, dtype=f8),
            np.ascontiguousarray(self.v_mm_s, dtype=f8),
            np.ascontiguousarray(self.alpha_rad_s2, dtype=f8),
            np.ascontiguousarray(self.a_mm_s2, dtype=f8),
            float(h_s),
            float(h_s) ** 2,  # Python's power, as before
        )
        return NodeEstimate(Pose(R, t), omega, v, self.alpha_rad_s2, self.a_mm_s2)


@njit(cache=True, nogil=True)
def _advanced_kernel(R, t, w, v, al, a, h, h2):
    """:meth:`NodeEstimate.advanced` in one call (``h2 = h**2``): the same operations in
    the same order as its numpy form, ``u = w h + (al / 2) h2``, ``Exp(u) R``,
    ``t + v h + (a / 2) h2``, ``w + al h``, ``v + a h``."""
    u = np.empty(3)
    t1 = np.empty(3)
    w1 = np.empty(3)
    v1 = np.empty(3)
    for i in range(3):
        u[i] = w[i] * h + (0.5 * al[i]) * h2
        t1[i] = (t[i] + v[i] * h) + (0.5 * a[i]) * h2
        w1[i] = w[i] + al[i] * h
        v1[i] = v[i] + a[i] * h
    return _advance_rotation_kernel(R, u, 1.0), t1, w1, v1


@njit(cache=True, nogil=True)
def _advance_rotation_kernel(R, omega, h):
    """``Exp(omega h) R``: the tracking prediction's rotation (every node of a run)."""
    u = np.empty(3)
    for i in range(3):
        u[i] = omega[i] * h
    E = matrix_from_rotvec_kernel(u)
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = E[i, 0] * R[0, j] + E[i, 1] * R[1, j] + E[i, 2] * R[2, j]
    return out


class _NodeRows:
    """One node's constraint rows with their noise (shared by both problems)."""

    def __init__(self, cons: Constraints, sl: slice, body: Body, angle_sigma_rad: np.ndarray):
        self.rx = cons.receiver_index[sl]
        self.tx = cons.transmitter_index[sl]
        self.pl = cons.plane_index[sl]
        self.planes = cons.plane_gcs[sl]
        self.dt = cons.dt_s[sl]
        self.n_rows = n = len(self.rx)
        self.angle_sigma_rad = np.ascontiguousarray(angle_sigma_rad, dtype=np.float64)
        self.planes = np.ascontiguousarray(self.planes, dtype=np.float64)
        self.dt = np.ascontiguousarray(self.dt, dtype=np.float64)
        # the receivers in the BCS, the head's sweep direction at the plane (axis x
        # normal) and its offset, in one compiled pass
        self.x_b, self.sweep, self.offset = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
        _node_rows_kernel(
            np.ascontiguousarray(body.positions_bcs_mm, dtype=np.float64),
            np.ascontiguousarray(self.rx, dtype=np.int64),
            np.ascontiguousarray(cons.axis_gcs[sl], dtype=np.float64),
            self.planes,
            np.ascontiguousarray(cons.centre_gcs_mm[sl], dtype=np.float64),
            self.x_b,
            self.sweep,
            self.offset,
        )
        self._cached = None
        self._all_rows = None
        self.screw = False
        err, gain = cons.model_error_rad, cons.model_error_gain
        self.model_error_rad = None if err is None else err[sl]
        self.model_error_sd = None if gain is None else gain[sl] * angle_sigma_rad

    def _at(self, est: NodeEstimate) -> tuple[np.ndarray, np.ndarray]:
        """Residuals and sigmas of every row at ``est`` (one compiled pass, kept for ``est``)."""
        if self._cached is not None and self._cached[0] is est:
            return self._cached[1], self._cached[2]
        r = np.empty(self.n_rows)
        sig = np.empty(self.n_rows)
        _rows_at_kernel(
            self.x_b, self.planes, self.sweep, self.offset, self.angle_sigma_rad, self.dt,
            np.ascontiguousarray(est.pose.R, dtype=np.float64),
            np.asarray(est.pose.t_mm, dtype=np.float64),
            np.asarray(est.omega_rad_s, dtype=np.float64),
            np.asarray(est.v_mm_s, dtype=np.float64),
            np.asarray(est.alpha_rad_s2, dtype=np.float64),
            np.asarray(est.a_mm_s2, dtype=np.float64),
            MIN_RATE_MM_PER_RAD, r, sig, self.screw,
        )  # fmt: skip
        self._cached = (est, r, sig)
        return r, sig

    def residuals_mm(self, est: NodeEstimate) -> np.ndarray:
        """Signed plane distance of every row's receiver at its own time, mm, (C,)."""
        return self._at(est)[0]

    def sigma_mm(self, est: NodeEstimate) -> np.ndarray:
        """Noise-model sigma of every row's distance at ``est``, mm, (C,)."""
        return self._at(est)[1]


@njit(cache=True, nogil=True)
def _node_rows_kernel(positions, rx, axis, planes, centre, x_b, sweep, offset):
    """:class:`_NodeRows`' per-row arrays: ``x_b = positions[rx]`` and
    :func:`_sweep_kernel`'s ``sweep``, ``offset``."""
    _gather_rows3_kernel(positions, rx, x_b)
    _sweep_kernel(axis, planes, centre, sweep, offset)


@njit(cache=True, nogil=True)
def _lever_weights_kernel(angle_sigma, sweep, offset, sweep_w, offset_w):
    """:class:`_MotionProblem`'s lever weights: ``g = sigma / median(sigma)`` (NaN if
    any sigma is), ``sweep_w = sweep g``, ``offset_w = offset g`` row by row."""
    n = len(angle_sigma)
    if n == 0:
        return
    nan = False
    for c in range(n):
        nan = nan or np.isnan(angle_sigma[c])
    med = np.nan if nan else _sorted_median_kernel(angle_sigma)
    for c in range(n):
        g = angle_sigma[c] / med
        for i in range(3):
            sweep_w[c, i] = sweep[c, i] * g
        offset_w[c] = offset[c] * g


@njit(cache=True, nogil=True)
def _sweep_kernel(axis, planes, centre, sweep, offset):
    """``sweep = axis x n`` and ``offset = sweep . centre`` of each row."""
    for c in range(len(offset)):
        ax, ay, az = axis[c, 0], axis[c, 1], axis[c, 2]
        nx, ny, nz = planes[c, 0], planes[c, 1], planes[c, 2]
        sx = ay * nz - az * ny
        sy = az * nx - ax * nz
        sz = ax * ny - ay * nx
        sweep[c, 0], sweep[c, 1], sweep[c, 2] = sx, sy, sz
        offset[c] = sx * centre[c, 0] + sy * centre[c, 1] + sz * centre[c, 2]


@njit(cache=True, nogil=True)
def _rows_at_kernel(
    x_b, planes, sweep, offset, angle_sigma, dt, R, t, w, v, al, a, min_rate, r, sig, screw
):
    """Residual and sigma of each row (:class:`_NodeRows`).

    Row ``c``'s receiver at its own time under the motion: ``y = Exp(u) R x_b +
    t + v dt + a dt^2 / 2`` with ``u = w dt + al dt^2 / 2`` (GCS, mm);
    ``r = n . y + d``; ``sig = angle_sigma max(|sweep . y - offset|, min_rate)``.
    ``screw``: ``v dt`` is ``dt J(w dt) v`` (:mod:`dockpose.wmps.motion`).
    """
    for c in range(len(dt)):
        h = dt[c]
        q = 0.5 * h * h
        y0x = R[0, 0] * x_b[c, 0] + R[0, 1] * x_b[c, 1] + R[0, 2] * x_b[c, 2]
        y0y = R[1, 0] * x_b[c, 0] + R[1, 1] * x_b[c, 1] + R[1, 2] * x_b[c, 2]
        y0z = R[2, 0] * x_b[c, 0] + R[2, 1] * x_b[c, 1] + R[2, 2] * x_b[c, 2]
        ux = w[0] * h + al[0] * q
        uy = w[1] * h + al[1] * q
        uz = w[2] * h + al[2] * q
        ca, cb = rodrigues_coefficients_kernel(ux * ux + uy * uy + uz * uz)
        yx, yy, yz = rotate_by_rotvec_kernel(ca, cb, ux, uy, uz, y0x, y0y, y0z)
        vx, vy, vz = v[0], v[1], v[2]
        if screw:
            wx, wy, wz = w[0] * h, w[1] * h, w[2] * h
            c1, c2 = left_jacobian_coefficients_kernel(wx * wx + wy * wy + wz * wz)
            vx, vy, vz = rotate_by_rotvec_kernel(c1, c2, wx, wy, wz, vx, vy, vz)
        yx += t[0] + vx * h + a[0] * q
        yy += t[1] + vy * h + a[1] * q
        yz += t[2] + vz * h + a[2] * q
        r[c] = planes[c, 0] * yx + planes[c, 1] * yy + planes[c, 2] * yz + planes[c, 3]
        rate = abs(sweep[c, 0] * yx + sweep[c, 1] * yy + sweep[c, 2] * yz - offset[c])
        sig[c] = angle_sigma[c] * max(rate, min_rate)


@njit(cache=True, nogil=True)
def _sorted_median_kernel(x):
    """The median of the sorted values (NaN sorted last); without a NaN by selection
    (``np.partition``, twice as fast as the sort for a node's rows; the same value)."""
    n = len(x)
    h = n // 2
    for c in range(n):
        if np.isnan(x[c]):
            y = np.sort(x)
            if n % 2:
                return y[h]
            return 0.5 * (y[h - 1] + y[h])
    y = np.partition(x, h)
    if n % 2:
        return y[h]
    below = y[0]  # the largest of the h smallest
    for c in range(1, h):
        if y[c] > below:
            below = y[c]
    return 0.5 * (below + y[h])


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _pairwise_block_kernel(a, lo, n):
    """numpy's sum of ``a[lo:lo + n]``, ``n <= 128``: eight running sums (fewer than
    eight values: one)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def pairwise_sum_kernel(a):
    """``a.sum()`` of a contiguous float64 array summed as numpy sums it (pairwise:
    blocks of at most 128 values in eight running sums; a longer span is the sum of
    its halves, the first a multiple of 8 long), so a kernel's chi-square or mean
    square equals the numpy one to the bit.  The halves are walked with a stack (a
    cached recursive kernel crashes numba)."""
    n = len(a)
    if n <= 128:
        return _pairwise_block_kernel(a, 0, n)
    lo_s = np.empty(64, np.int64)
    n_s = np.empty(64, np.int64)
    state = np.empty(64, np.int64)  # 0: left half next, 1: right half next, 2: add them
    vals = np.empty(64)
    sp, nv = 0, 0
    lo_s[0], n_s[0], state[0] = 0, n, 0
    while sp >= 0:
        lo, m = lo_s[sp], n_s[sp]
        if m <= 128:
            vals[nv] = _pairwise_block_kernel(a, lo, m)
            nv += 1
            sp -= 1
            continue
        half = m // 2
        half -= half % 8
        if state[sp] == 2:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
            sp -= 1
            continue
        first = state[sp] == 0
        state[sp] += 1
        sp += 1
        lo_s[sp] = lo if first else lo + half
        n_s[sp] = half if first else m - half
        state[sp] = 0
    return vals[0]


@njit(cache=True, nogil=True)
def _tracked_round_kernel(
    x_b, planes, sweep, offset, angle_sigma, dt, sweep_w, offset_w, R0, p0, motion0, params0,
    npar, screw, min_rate, sq_scale, zl, r, sig, R, p, par, cov, z, stats,
):  # fmt: skip
    """:meth:`_MotionProblem.tracked_first_round`: the rows at the start, the initial
    inlier test of :mod:`dockpose.wmps.robust` (``|z| <= max(zl, 5 s)``), the fit on
    every row (``fit_node`` with the lever weights ``sweep_w``, ``offset_w``) and the
    rows at the estimate (``r``, ``sig``).

    ``motion0`` (18,): the start's whole motion (``[., omega, v, alpha, a]``) for
    its rows; ``params0``: the fit's start (the entries the model has).

    Returns ``(code, vf)``: code -1 some row is not an initial inlier (nothing else
    done), 1 the fit did not converge, 2 its covariance is not finite, 0 solved
    (``R``, ``p``, ``par`` and ``cov``, the covariance ``fit_node`` reports, filled;
    ``vf`` the variance factor of the rows against their noise model).  Solved, also
    what the gate and the node's outcome take of the rows (as their numpy forms
    compute it): ``z = r / sig`` and ``stats`` ``[sum z^2, median |z|, sum r^2]``.
    """
    C = len(dt)
    z0 = np.empty(C)
    _rows_at_kernel(
        x_b, planes, sweep, offset, angle_sigma, dt, R0, p0, motion0[6:9], motion0[9:12],
        motion0[12:15], motion0[15:18], min_rate, r, sig, screw,
    )  # fmt: skip
    for c in range(C):
        z0[c] = abs(r[c]) / (sig[c] * sq_scale)
    s5 = 5.0 * (1.4826 * _sorted_median_kernel(z0))
    lim = s5 if s5 > zl else zl  # Python's max(zl, 5 s)
    for c in range(C):
        if not z0[c] <= lim:
            return -1, 0.0
    ones = np.ones(C)
    cov6 = np.empty((6, 6))
    R1, p1, par1, cost, it, converged, rms = node_fit_weighted_kernel(
        x_b,
        planes,
        dt,
        sweep_w,
        offset_w,
        True,
        ones,
        R0,
        p0,
        params0,
        npar,
        30,
        cov6,
        screw,
        False,
    )
    if not converged:
        return 1, 0.0
    dof = max(C - npar, 1)
    f = cost / dof
    for i in range(6):
        for j in range(6):
            cov[i, j] = cov6[i, j] * f
            if not np.isfinite(cov[i, j]):
                return 2, 0.0
    for i in range(3):
        p[i] = p1[i]
        for j in range(3):
            R[i, j] = R1[i, j]
    for i in range(18):
        par[i] = par1[i]
    _rows_at_kernel(
        x_b, planes, sweep, offset, angle_sigma, dt, R, p, par[6:9], par[9:12], par[12:15],
        par[15:18], min_rate, r, sig, screw,
    )  # fmt: skip
    zz = 0.0
    for c in range(C):
        zc = r[c] / sig[c]
        zz += zc * zc
        z[c] = zc
    w = np.empty(C)
    nan = False
    for c in range(C):
        w[c] = z[c] * z[c]
    stats[0] = pairwise_sum_kernel(w)
    for c in range(C):
        w[c] = abs(z[c])
        nan = nan or np.isnan(w[c])
    stats[1] = np.nan if nan else _sorted_median_kernel(w)
    for c in range(C):
        w[c] = r[c] * r[c]
    stats[2] = pairwise_sum_kernel(w)
    return 0, zz / dof


class _StaticProblem(_NodeRows):
    """Simultaneous constraints: the single-epoch solver (paper 000, section 3)."""

    def __init__(self, cons, sl, body, angle_sigma_rad, method: RefineMethod):
        super().__init__(cons, sl, body, angle_sigma_rad)
        self.n_params = 6
        self.method = method
        self.epoch = EpochConstraints(
            self.planes, self.x_b, self.sweep, self.offset, self.rx, self.tx, angle_sigma_rad
        )

    def solve(self, use, start):
        cons = self.epoch if use.all() else self.epoch.select(use)
        prior = None if start is None else start.pose
        sol = solve_pose(cons, prior=prior, method=self.method.value)
        if not sol.ok:
            return None, sol.status, sol.message
        return _with_cov(sol), Status.OK, ""

    def model_error_z(self, use) -> np.ndarray:
        """``|e| / sigma`` of the rows' predicted errors (the established ones, as
        :func:`~dockpose.wmps.solve.systematic_shift` counts them; zero elsewhere):
        the normalised residuals they alone would cause before the pose absorbs any."""
        err = self.model_error_rad
        if err is None:
            return np.zeros(int(np.count_nonzero(use)))
        e = err[use]
        if self.model_error_sd is not None:
            e = np.where(np.abs(e) > SIGNIFICANT_ERROR_Z * self.model_error_sd[use], e, 0.0)
        return np.abs(e / self.angle_sigma_rad[use])

    def model_bias(self, est: NodeEstimate, use):
        """Pose shift from the rows' predicted lag / remainder (``robust.NodeProblem``)."""
        err = self.model_error_rad
        if err is None or not np.any(err[use]):
            return None
        cons = self.epoch if use.all() else self.epoch.select(use)
        sd = None if self.model_error_sd is None else self.model_error_sd[use]
        sig = self.sigma_mm(est)[use]
        return systematic_shift(cons, est.pose, est.cov_tangent, err[use], sig, sd)


def _with_cov(sol) -> NodeEstimate:
    est = NodeEstimate.at_rest(sol.pose)
    est.cov_tangent = sol.cov_tangent
    return est


class _MotionProblem(_NodeRows):
    """Constraints at their own times: pose and twist (:func:`dockpose.wmps.motion.fit_node`)."""

    def __init__(self, cons, sl, body, angle_sigma_rad, model: MotionModel, gate: GateSettings):
        super().__init__(cons, sl, body, angle_sigma_rad)
        self.model = model
        self.screw = model is MotionModel.SCREW
        self.n_params = MODELS[model.value]
        self.gate = gate
        self.x_all = body.positions_bcs_mm
        # fit_node weights each row by 1 / (its rate); the rate scaled by the row's angle
        # noise (relative to the node's median) makes that 1 / sigma_mm
        n = self.n_rows
        self.sweep_w, self.offset_w = np.empty((n, 3)), np.empty(n)
        _lever_weights_kernel(
            self.angle_sigma_rad, self.sweep, self.offset, self.sweep_w, self.offset_w
        )

    @staticmethod
    def _estimate_of(fit: NodeFit) -> NodeEstimate:
        return NodeEstimate(fit.pose, fit.omega_rad_s, fit.v_mm_s, fit.alpha_rad_s2, fit.a_mm_s2)

    def tracked_first_round(self, start: NodeEstimate, scale: float, zl: float):
        """The rejection loop's start and first solve from a tracked start, in one
        compiled call (:func:`_tracked_round_kernel`), for the usual case that every
        row is an initial inlier (``robust._initial_inliers``).

        Returns None when some row is not (the general loop then), else what
        :meth:`solve` on every row returns, ``(estimate or None, status,
        message)``, with the residuals at the estimate kept for it.
        """
        C = self.n_rows
        if C < self.n_params + 1 or self.n_params > 18:  # the jerk model: the general loop
            return None
        R0 = np.ascontiguousarray(start.pose.R, dtype=np.float64)
        p0 = np.ascontiguousarray(start.pose.t_mm, dtype=np.float64)
        motion = np.zeros(18)
        motion[6:] = np.concatenate(
            [start.omega_rad_s, start.v_mm_s, start.alpha_rad_s2, start.a_mm_s2]
        )
        twist = np.zeros(18)  # the fit's start: the parameters its model has
        twist[6 : self.n_params] = motion[6 : self.n_params]
        r, sig = np.empty(C), np.empty(C)
        R, p, cov = np.empty((3, 3)), np.empty(3), np.empty((6, 6))
        par = np.empty(18)
        z, stats = np.empty(C), np.empty(3)
        code, vf = _tracked_round_kernel(
            self.x_b, self.planes, self.sweep, self.offset, self.angle_sigma_rad, self.dt,
            self.sweep_w, self.offset_w, R0, p0, motion, twist, self.n_params, self.screw,
            MIN_RATE_MM_PER_RAD, float(np.sqrt(scale)), float(zl), r, sig, R, p, par, cov,
            z, stats,
        )  # fmt: skip
        if code < 0:
            return None
        if code > 0 or not vf > 0:
            status = Status.NOT_CONVERGED if code == 1 else Status.DEGENERATE_GEOMETRY
            return None, status, f"motion fit: {status.value}"
        est = NodeEstimate(Pose(R, p), par[6:9], par[9:12], par[12:15], par[15:18])
        est.cov_tangent = cov / vf  # fit_node's covariance is scaled by its own factor
        self._cached = (est, r, sig)
        c2, med, rr = stats.tolist()
        self._all_rows = (est, z, c2, med, rr)
        return est, Status.OK, ""

    def all_rows_stats(self, est: NodeEstimate):
        """What :meth:`tracked_first_round` computed of its estimate ``est`` on every row:
        ``(z, sum z^2, median |z|, sum r^2)`` (``z = r / sigma``), or None for another
        estimate (``robust_solve`` and :func:`node_outcome` take them instead of
        computing them again)."""
        got = self._all_rows
        if got is None or got[0] is not est:
            return None
        return got[1:]

    def _estimate(self, fit: NodeFit, use) -> NodeEstimate | None:
        if fit.pose is None or fit.status != Status.OK or not np.all(np.isfinite(fit.cov_6x6)):
            return None
        est = self._estimate_of(fit)
        z = self.residuals_mm(est)[use] / self.sigma_mm(est)[use]
        dof = max(int(np.count_nonzero(use)) - self.n_params, 1)
        vf = float(z @ z) / dof
        # fit_node's covariance is scaled by its own variance factor: undo it
        est.cov_tangent = fit.cov_6x6 / vf if vf > 0 else None
        return est if est.cov_tangent is not None else None

    def _acceptable(self, use):
        dof = int(np.count_nonzero(use)) - self.n_params
        limit = chi2_limit(max(dof, 1), self.gate.alpha)

        def ok(fit: NodeFit) -> bool:
            if fit.pose is None or fit.status != Status.OK:
                return False
            est = self._estimate_of(fit)
            z = self.residuals_mm(est)[use] / self.sigma_mm(est)[use]
            return float(z @ z) <= limit

        return ok

    def solve(self, use, start):
        n = int(np.count_nonzero(use))
        if n < self.n_params + 1:
            return None, Status.TOO_FEW_CONSTRAINTS, f"{n} constraints (< {self.n_params + 1})"
        if start is None:
            wkw = {"sweep_gcs": self.sweep_w[use], "sweep_offset_mm": self.offset_w[use]}
            fit = fresh_fit(
                self.x_all,
                self.x_b[use],
                self.planes[use],
                self.dt[use],
                self.rx[use],
                self.tx[use],
                self.pl[use],
                self.model.value,
                wkw,
                self._acceptable(use),
            )
        else:
            # the whole tracked motion (twist and its rate) starts the fit
            twist = np.concatenate(
                [start.omega_rad_s, start.v_mm_s, start.alpha_rad_s2, start.a_mm_s2]
            )
            every = n == self.n_rows  # all rows: no copies
            fit = fit_node(
                self.x_b if every else self.x_b[use],
                self.planes if every else self.planes[use],
                self.dt if every else self.dt[use],
                start.pose,
                self.model.value,
                init_twist=twist,
                sweep_gcs=self.sweep_w if every else self.sweep_w[use],
                sweep_offset_mm=self.offset_w if every else self.offset_w[use],
            )
        est = self._estimate(fit, use)
        if est is None:
            status = Status(fit.status) if fit.status != Status.OK else Status.DEGENERATE_GEOMETRY
            return None, status, f"motion fit: {status.value}"
        return est, Status.OK, ""


@dataclass
class _JerkEstimate(NodeEstimate):
    """A node estimate of the ``jerk`` model: also the rates of ``alpha`` and ``a``."""

    zeta_rad_s3: np.ndarray = field(default_factory=lambda: np.zeros(3))
    j_mm_s3: np.ndarray = field(default_factory=lambda: np.zeros(3))


class _JerkProblem(_MotionProblem):
    """:class:`_MotionProblem` with the cubic model (``MotionModel.JERK``).

    The rows at an estimate add ``zeta dt^3 / 6`` to the rotation vector and
    ``j dt^3 / 6`` to the position (:func:`_jerk_rows_at_kernel`); a start
    without them (the tracked prediction) has them zero.
    """

    @staticmethod
    def _estimate_of(fit: NodeFit) -> NodeEstimate:
        return _JerkEstimate(
            fit.pose, fit.omega_rad_s, fit.v_mm_s, fit.alpha_rad_s2, fit.a_mm_s2,
            None, fit.zeta_rad_s3, fit.j_mm_s3,
        )  # fmt: skip

    def _at(self, est: NodeEstimate) -> tuple[np.ndarray, np.ndarray]:
        if self._cached is not None and self._cached[0] is est:
            return self._cached[1], self._cached[2]
        z3 = np.zeros(3)
        zeta = getattr(est, "zeta_rad_s3", z3)
        jerk = getattr(est, "j_mm_s3", z3)
        r = np.empty(self.n_rows)
        sig = np.empty(self.n_rows)
        par = np.concatenate(
            [est.omega_rad_s, est.v_mm_s, est.alpha_rad_s2, est.a_mm_s2, zeta, jerk]
        ).astype(np.float64)
        _jerk_rows_at_kernel(
            self.x_b, self.planes, self.sweep, self.offset, self.angle_sigma_rad, self.dt,
            np.ascontiguousarray(est.pose.R, dtype=np.float64),
            np.asarray(est.pose.t_mm, dtype=np.float64), par, MIN_RATE_MM_PER_RAD, r, sig,
        )  # fmt: skip
        self._cached = (est, r, sig)
        return r, sig


@njit(cache=True, nogil=True)
def _jerk_rows_at_kernel(x_b, planes, sweep, offset, angle_sigma, dt, R, t, par, min_rate, r, sig):
    """Residual and sigma of each row under the cubic model (:class:`_JerkProblem`).

    ``par = [omega, v, alpha, a, zeta, j]`` (18,); ``y = Exp(u) R x_b + t + v dt
    + a dt^2 / 2 + j dt^3 / 6`` with ``u = omega dt + alpha dt^2 / 2 + zeta
    dt^3 / 6``; ``r`` and ``sig`` as :func:`_rows_at_kernel`.
    """
    for c in range(len(dt)):
        h = dt[c]
        q = 0.5 * h * h
        k = h * h * h / 6.0
        y0x = R[0, 0] * x_b[c, 0] + R[0, 1] * x_b[c, 1] + R[0, 2] * x_b[c, 2]
        y0y = R[1, 0] * x_b[c, 0] + R[1, 1] * x_b[c, 1] + R[1, 2] * x_b[c, 2]
        y0z = R[2, 0] * x_b[c, 0] + R[2, 1] * x_b[c, 1] + R[2, 2] * x_b[c, 2]
        ux = par[0] * h + par[6] * q + par[12] * k
        uy = par[1] * h + par[7] * q + par[13] * k
        uz = par[2] * h + par[8] * q + par[14] * k
        ca, cb = rodrigues_coefficients_kernel(ux * ux + uy * uy + uz * uz)
        yx, yy, yz = rotate_by_rotvec_kernel(ca, cb, ux, uy, uz, y0x, y0y, y0z)
        yx += t[0] + par[3] * h + par[9] * q + par[15] * k
        yy += t[1] + par[4] * h + par[10] * q + par[16] * k
        yz += t[2] + par[5] * h + par[11] * q + par[17] * k
        r[c] = planes[c, 0] * yx + planes[c, 1] * yy + planes[c, 2] * yz + planes[c, 3]
        rate = abs(sweep[c, 0] * yx + sweep[c, 1] * yy + sweep[c, 2] * yz - offset[c])
        sig[c] = angle_sigma[c] * max(rate, min_rate)


# --------------------------------------------------------------------------- results


@dataclass
class PairDiagnostics:
    """Per receiver x transmitter account of a run (shape (M, N) each).

    Attributes
    ----------
    receiver_ids, transmitter_ids : tuple of str
    hits : ndarray of int
        Plane hits offered to the hit filter.
    hits_removed : ndarray of int
        Removed by the hit filter.
    rows_used, rows_rejected : ndarray of int
        Constraints used in, and rejected from, the nodes' final solves.
    sum_z2_used : ndarray of float
        Sum of the squared normalised residuals of the used constraints.
    """

    receiver_ids: tuple
    transmitter_ids: tuple
    hits: np.ndarray
    hits_removed: np.ndarray
    rows_used: np.ndarray
    rows_rejected: np.ndarray
    sum_z2_used: np.ndarray

    def rejected_share(self) -> np.ndarray:
        """Rejected constraints over all constraints offered, per pair (NaN without any)."""
        tot = self.rows_used + self.rows_rejected
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(tot > 0, self.rows_rejected / np.maximum(tot, 1), np.nan)

    def suspects(self, min_share: float = 0.5, min_rows: int = 10) -> list[tuple[str, str, float]]:
        """Pairs whose constraints were mostly rejected: ``(receiver, transmitter, share)``.

        A biased pair (a misaligned receiver, a reflecting surface, a wrong
        plane calibration) is rejected at nearly every node; random gross
        errors spread over all pairs.  Sorted by share, largest first.
        """
        share = self.rejected_share()
        tot = self.rows_used + self.rows_rejected
        out = []
        for m, k in zip(*np.nonzero((tot >= min_rows) & (share >= min_share)), strict=True):
            out.append((self.receiver_ids[m], self.transmitter_ids[k], float(share[m, k])))
        return sorted(out, key=lambda x: -x[2])


@dataclass
class MeasuredPoses:
    """Body poses (BCS -> GCS) at the time nodes, with status and quality per node.

    Arrays have one row per node; pose, covariance and twist fields are NaN
    where ``status`` is not ok (never a stale or partial pose).

    Attributes
    ----------
    times_s : ndarray, shape (K,)
    status : list of Status
    message : list of str
        Why a node is not ok (empty when ok).
    R_body2gcs : ndarray, shape (K, 3, 3)
    t_mm : ndarray, shape (K, 3)
        BCS origin in the GCS, mm.
    cov : ndarray, shape (K, 6, 6)
        Covariance of ``[x, y, z (mm), rx, ry, rz (rad)]`` (``POSE_VECTOR``):
        the noise model's, times the variance factor in use
        (``noise_scale``).
    omega_rad_s, v_mm_s : ndarray, shape (K, 3)
        Angular velocity (GCS axes) and body-origin velocity; NaN unless the
        mode estimates them (``motion``).
    n_used, n_rejected : ndarray of int, shape (K,)
        Constraints used in the final solve and rejected as gross errors.
    n_receivers, n_transmitters : ndarray of int, shape (K,)
        Distinct receivers and transmitters among the used constraints.
    residual_rms_mm : ndarray, shape (K,)
        RMS point-to-plane distance of the used constraints, mm.
    chi2, dof : ndarray, shape (K,)
        The gate's statistic (noise model, unscaled) and its degrees of freedom.
    mean_source_time_s : ndarray, shape (K,)
        Mean instant the node's constraints belong to (hit times for ``none``
        and ``motion``, the node for Lagrange): the natural time stamp of an
        unsynchronised pose.
    settings : MeasureSettings
    variance_factor_run : float
        The run's robust variance factor (median over the ok nodes of
        ``(1.4826 median |z|)^2``); 1 when the noise model is right.
    scale_applied : ndarray, shape (K,)
        The variance factor the gate and the covariance used at each node.
    hit_filter : HitFilterReport
    pairs : PairDiagnostics
    latency_s, max_lookahead_s : float
        The latency bound of the constraints, and the largest look-ahead used.
    """

    times_s: np.ndarray
    status: list
    message: list
    R_body2gcs: np.ndarray
    t_mm: np.ndarray
    cov: np.ndarray
    omega_rad_s: np.ndarray
    v_mm_s: np.ndarray
    n_used: np.ndarray
    n_rejected: np.ndarray
    n_receivers: np.ndarray
    n_transmitters: np.ndarray
    residual_rms_mm: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    mean_source_time_s: np.ndarray
    settings: MeasureSettings
    variance_factor_run: float
    scale_applied: np.ndarray
    hit_filter: HitFilterReport
    pairs: PairDiagnostics
    latency_s: float
    max_lookahead_s: float

    def __len__(self) -> int:
        return len(self.times_s)

    @property
    def ok(self) -> np.ndarray:
        """Bool (K,): nodes with a pose."""
        return np.array([s is Status.OK for s in self.status], dtype=bool)

    @property
    def mode(self) -> SyncMode:
        return self.settings.mode

    def status_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for s in self.status:
            out[s.value] = out.get(s.value, 0) + 1
        return out

    def pose(self, k: int) -> Pose | None:
        """The pose of node ``k`` (None unless ok)."""
        return Pose(self.R_body2gcs[k], self.t_mm[k]) if self.status[k] is Status.OK else None

    def _of_rotations(self, fn, width: int) -> np.ndarray:
        """``fn(R)`` of the ok nodes' rotations, shape (K, width); NaN rows where not ok."""
        out = np.full((len(self), width), np.nan)
        ok = self.ok
        if ok.any():
            out[ok] = fn(self.R_body2gcs[ok]).reshape(-1, width)
        return out

    def euler_rad(self) -> np.ndarray:
        """``[rx, ry, rz]`` (rad, ``R = Rz Ry Rx``) per node, shape (K, 3); NaN where not ok."""
        return self._of_rotations(euler_zyx_from_R, 3)

    def xyz_euler_deg(self) -> np.ndarray:
        """``[x, y, z (mm), rx, ry, rz (deg)]`` per node, shape (K, 6); NaN where not ok."""
        return np.concatenate([self.t_mm, np.rad2deg(self.euler_rad())], axis=1)

    def quat_wxyz(self) -> np.ndarray:
        """Quaternions (w, x, y, z), shape (K, 4); NaN where not ok."""
        return self._of_rotations(quat_wxyz_from_R, 4)

    def std_xyz_mm_euler_rad(self) -> np.ndarray:
        """Standard deviations of ``[x, y, z (mm), rx, ry, rz (rad)]``, shape (K, 6)."""
        return np.sqrt(np.maximum(np.diagonal(self.cov, axis1=1, axis2=2), 0.0))

    def summary(self) -> str:
        """One line: solved share by status, rejections, variance factor, suspect pairs."""
        ok = self.ok
        by = ", ".join(f"{k} {v}" for k, v in sorted(self.status_counts().items()))
        parts = [
            f"solved {int(ok.sum())}/{len(self)} nodes ({by})",
            f"sync {self.settings.mode.value}",
            f"hits removed by the filter {self.hit_filter.n_removed}/{self.hit_filter.n_hits}",
            f"constraints rejected {int(self.n_rejected.sum())}",
            f"run variance factor {self.variance_factor_run:.3g}"
            + (" (applied)" if self.settings.noise_scale is NoiseScale.RUN else ""),
        ]
        sus = self.pairs.suspects()
        if sus:
            parts.append(
                "suspect pairs: "
                + ", ".join(f"{r}-{t} ({100 * s:.0f} % rejected)" for r, t, s in sus[:5])
            )
        return "; ".join(parts)


# --------------------------------------------------------------------------- the measurer


def cov_xyz_euler_from_tangent(cov_tangent, R) -> np.ndarray:
    """Map ``[dphi (rad), t (mm)]`` covariances to ``[x, y, z (mm), rx, ry, rz (rad)]``.

    Parameters
    ----------
    cov_tangent : ndarray, shape (..., 6, 6)
    R : ndarray, shape (..., 3, 3)
    """
    C = cov_user_from_tangent(cov_tangent, R)  # angles in degrees
    d = np.array([1.0, 1.0, 1.0, _RAD_PER_DEG, _RAD_PER_DEG, _RAD_PER_DEG])
    return C * d[:, None] * d[None, :]


_RAD_PER_DEG = np.pi / 180.0
_DEG_PER_RAD = 180.0 / np.pi  # np.rad2deg's factor


@njit(cache=True, nogil=True)
def _cov_deg_kernel(cov_tangent, R, out):
    """:meth:`NodeOutcome.cov_deg` in one pass: the same operations, in the same order,
    as ``np.rad2deg`` of the angle rows, then columns, of ``cov_xyz_euler_from_tangent
    (cov_tangent, R)``."""
    cu, _ = cov_user_kernel(R, cov_tangent)
    for i in range(6):
        for j in range(6):
            x = cu[i, j] * (_RAD_PER_DEG if i >= 3 else 1.0)
            x = x * (_RAD_PER_DEG if j >= 3 else 1.0)
            if i >= 3:
                x = x * _DEG_PER_RAD
            if j >= 3:
                x = x * _DEG_PER_RAD
            out[i, j] = x


#: ``motion``: false-alarm probability of the nested-window test (``PoseMeasurer._nested_check``).
NESTED_ALPHA = 1e-3


def _nested_differ(long: NodeEstimate, short: NodeEstimate) -> bool:
    """Whether the long window's pose differs from the short one's beyond their noise.

    ``d = [rotvec(R_long R_short^T), t_long - t_short]`` against ``C_short - C_long``
    (tangent covariances; the nested windows' difference, Hausman), as a
    chi-square with as many degrees of freedom as that matrix has clearly
    positive eigenvalues, at ``NESTED_ALPHA``.
    """
    if long.cov_tangent is None or short.cov_tangent is None:
        return False
    dphi = Rotation.from_matrix(long.pose.R @ short.pose.R.T).as_rotvec()
    d = np.concatenate([dphi, long.pose.t_mm - short.pose.t_mm])
    D = short.cov_tangent - long.cov_tangent
    # rotation (rad) and position (mm) scaled alike before the eigen-decomposition
    s = np.sqrt(np.maximum(np.diag(short.cov_tangent), 1e-300))
    w, V = np.linalg.eigh(D / np.outer(s, s))
    keep = w > 1e-3 * max(float(w.max()), 0.0)
    if not keep.any():
        return False
    proj = V[:, keep].T @ (d / s)
    m2 = float(np.sum(proj**2 / w[keep]))
    return m2 > chi2_limit(int(keep.sum()), NESTED_ALPHA)


class PoseMeasurer:
    """The pipeline with its state: tracking and the run's variance factor.

    Parameters
    ----------
    network, body : Network, Body
    settings : MeasureSettings
    noise : MeasurementNoise, optional
        Default: the network's per-transmitter values.
    """

    def __init__(
        self,
        network: Network,
        body: Body,
        settings: MeasureSettings | None = None,
        noise: MeasurementNoise | None = None,
    ):
        self.network = network
        self.body = body
        self.settings = settings or MeasureSettings()
        self.noise = noise or MeasurementNoise.from_network(network)
        self._track: tuple[float, NodeEstimate] | None = None
        self._start_memo: tuple | None = None  # (track, t_node, its prediction)
        self._prev_static: tuple[float, Pose] | None = None
        self._robust_vf: deque = deque(maxlen=400)
        self._window_step = 0
        self._window_age = 0
        self._window_checked = False
        model = self.settings.solver_model
        self._model = AUTO_MODELS[0] if model is MotionModel.AUTO else model

    # -- state -------------------------------------------------------------------------

    def run_variance_factor(self) -> float:
        """Median of the robust variance factors of the ok nodes so far (NaN before any)."""
        return float(np.median(self._robust_vf)) if self._robust_vf else float("nan")

    def _first_scale(self, problem, start) -> float:
        """``NoiseScale.RUN`` before any node is solved: the node's own robust factor."""
        trial = robust_solve(problem, start, GateSettings(reject=False))
        vf = trial.robust_variance_factor
        return max(vf, 1e-6) if np.isfinite(vf) else 1.0

    def _scale(self) -> float:
        if self.settings.noise_scale is NoiseScale.RUN and self._robust_vf:
            return max(self.run_variance_factor(), 1e-6)
        return 1.0

    def _start(self, t_node: float) -> NodeEstimate | None:
        """The tracked prediction at ``t_node`` (None without a usable track); made once
        per track and node (a node asks for it on every window and model it tries; the
        solvers only read it)."""
        track = self._track
        if track is None:
            return None
        memo = self._start_memo
        if memo is not None and memo[0] is track and memo[1] == t_node:
            return memo[2]
        t_prev, est = track
        h = t_node - t_prev
        start = est.advanced(h) if 0.0 <= h <= self.settings.max_prior_gap_s else None
        self._start_memo = (track, t_node, start)
        return start

    def _remember(self, t_node: float, est: NodeEstimate) -> None:
        if self.settings.solver_model is MotionModel.STATIC:
            # the static modes estimate no twist: take it from the last two poses
            prev = self._track
            if prev is not None and 0 < t_node - prev[0] <= self.settings.max_prior_gap_s:
                h = t_node - prev[0]
                dR = est.pose.R @ prev[1].pose.R.T
                est = NodeEstimate(
                    est.pose,
                    Rotation.from_matrix(dR).as_rotvec() / h,
                    (est.pose.t_mm - prev[1].pose.t_mm) / h,
                    est.alpha_rad_s2,
                    est.a_mm_s2,
                    est.cov_tangent,
                )
        self._track = (t_node, est)

    # -- one node ----------------------------------------------------------------------

    def _problem(self, cons: Constraints, rows, angle_sigma, model: MotionModel):
        st = self.settings
        if model is MotionModel.STATIC:
            return _StaticProblem(cons, rows, self.body, angle_sigma, st.method)
        cls = _JerkProblem if model is MotionModel.JERK else _MotionProblem
        return cls(cons, rows, self.body, angle_sigma, model, st.gate)

    def _models(self) -> list[MotionModel]:
        """Motion models to try on a window: the current one, then (``auto``) the other."""
        if self.settings.solver_model is not MotionModel.AUTO:
            return [self._model]
        auto = AUTO_MODELS_CAUSAL if self.settings.causal else AUTO_MODELS
        return [self._model] + [m for m in auto if m is not self._model]

    def _solve_rows(
        self,
        t_node: float,
        cons: Constraints,
        rows,
        angle_sigma,
        model=None,
        starts="both",
        start=None,
    ):
        """Robust estimate from the given rows: tracked start, then a cold start if that fails.

        ``starts``: ``"both"`` (that), ``"tracked"`` (no cold retry; cold if there is
        no track and no ``start``) or ``"cold"`` (the cold start only).  ``start``, if
        given, is the estimate at ``t_node`` started from instead of the track's.
        """
        problem = self._problem(cons, rows, angle_sigma, self._model if model is None else model)
        if problem.n_rows == 0:
            out = GateOutcome(
                None, Status.NO_DATA, "no constraints at this node", np.zeros(0, bool)
            )
            return out, problem
        if starts == "cold":
            start = None
        elif start is None:
            start = self._start(t_node)
        scale = self._scale()
        if self.settings.noise_scale is NoiseScale.RUN and not self._robust_vf:
            scale = self._first_scale(problem, start)
        out = robust_solve(problem, start, self.settings.gate, scale)
        if out.status is not Status.OK and start is not None and starts == "both":
            # the track may have been lost (a jump, a bad prediction): start cold once
            cold = robust_solve(problem, None, self.settings.gate, scale)
            if cold.status is Status.OK:
                out = cold
        return out, problem

    def _window_steps(self) -> list[int]:
        """Window fractions to try, as indices into ``WINDOW_FRACTIONS``: the last that
        passed, preceded every ``WINDOW_REGROW_NODES`` nodes by one step longer."""
        last = self._window_step
        self._window_age += 1
        first = last
        if last > 0 and self._window_age >= WINDOW_REGROW_NODES:
            first, self._window_age = last - 1, 0
        return list(range(first, len(WINDOW_FRACTIONS)))

    def _nested_check(self, t_node, cons, idx, dt, angle_sigma, step, model, out, problem):
        """A longer window that passed the gate, tested against the next shorter one.

        A motion model that is one order short leaves an even-order error (the
        change of the acceleration's rate) that biases the node pose but spreads
        over hundreds of rows, which the chi-square gate barely sees.  The bias
        grows with the window as its fourth power, so the estimate of the next
        shorter window (the same model) has much less of it: the difference of
        the two, against its covariance ``C_short - C_long`` (nested data,
        Hausman), is tested at ``NESTED_ALPHA``.  If it fails, the shorter
        window's estimate is taken (and tested against the one below it).
        Checked when the window grows and at the first node, so a steady run pays
        one extra fit every ``WINDOW_REGROW_NODES`` nodes at most.
        """
        while step + 1 < len(WINDOW_FRACTIONS):
            m = self._window_rows(dt, WINDOW_FRACTIONS[step + 1])
            # without a track (the first node, a lost track) the shorter window starts from
            # the longer one's estimate, not from a second cold start (the costly part)
            start = self._start(t_node)
            if start is None:
                start = out.estimate
            short, sprob = self._solve_rows(
                t_node, cons, idx[m], angle_sigma[m], model, "tracked", start
            )
            if short.status is not Status.OK:
                break  # nothing to test against
            if not _nested_differ(out.estimate, short.estimate):
                break
            step, out, problem = step + 1, short, sprob
        self._window_checked = True
        return step, model, out, problem

    def _window_rows(self, dt: np.ndarray, fraction: float) -> np.ndarray:
        st = self.settings
        w = fraction * st.window_s
        if st.causal:
            return dt >= st.latency_s - w - 1e-12
        return np.abs(dt) <= 0.5 * w + 1e-12

    def measure_node(
        self, cons: Constraints, k: int, rows, angle_sigma
    ) -> tuple[GateOutcome, object]:
        """Robust estimate of node ``k`` from rows ``rows`` of ``cons``; updates the state.

        ``angle_sigma`` are the head-angle sigmas of those rows.  In the
        ``motion`` mode a window that the motion model cannot explain (the
        gate fails) is shortened step by step (``WINDOW_FRACTIONS``): high
        dynamics get a shorter window, a smooth motion the full one.  With
        the ``auto`` model each window is tried with the model that passed
        last, then with the other (``AUTO_MODELS``): the polynomial ``accel``
        or the ``screw`` whose velocity turns with the body (a vehicle on a
        curve), so the model as well as the window comes from the data.

        Returns the gate's outcome and the node problem (rows, residual model).
        """
        t_node = float(cons.node_times_s[k])
        if self.settings.solver_model is MotionModel.STATIC:
            out, problem = self._solve_rows(t_node, cons, rows, angle_sigma)
        else:
            idx = np.arange(len(cons))[rows]
            dt = cons.dt_s[idx]
            steps = self._window_steps()
            # the tracked start on every window and model first: a node that one of them
            # explains has not lost its track, and the cold start's scan is the costly part
            passes = ("tracked", "cold") if self._start(t_node) is not None else ("both",)
            for starts in passes:
                for step in steps:
                    m = self._window_rows(dt, WINDOW_FRACTIONS[step])
                    if m.all() and isinstance(rows, slice):  # the whole span: views, no copies
                        sel, sig = rows, angle_sigma
                    else:
                        sel, sig = idx[m], angle_sigma[m]
                    for model in self._models():
                        out, problem = self._solve_rows(t_node, cons, sel, sig, model, starts)
                        if out.status not in _WINDOW_RETRY:
                            break
                    if out.status is Status.OK:
                        if step < self._window_step or not self._window_checked:
                            step, model, out, problem = self._nested_check(
                                t_node, cons, idx, dt, angle_sigma, step, model, out, problem
                            )
                        self._model = model
                        if step != self._window_step:
                            self._window_step, self._window_age = step, 0
                        break
                    if out.status not in _WINDOW_RETRY:
                        break
                if out.status not in _WINDOW_RETRY:
                    break
        if out.status is Status.OK:
            self._remember(t_node, out.estimate)
            if np.isfinite(out.robust_variance_factor):
                self._robust_vf.append(out.robust_variance_factor)
        return out, problem

    # -- a batch of nodes -----------------------------------------------------------------

    def row_angle_sigma_rad(self, cons: Constraints) -> np.ndarray:
        """Head-angle standard deviation of every constraint row, rad, shape (C,)."""
        sig = self.noise.head_angle_sigma_rad(cons.transmitter_index, cons.theta_rad, cons.period_s)
        return sig * cons.angle_noise_gain

    def measure(
        self, hits: Hits, node_times_s, progress: Callable[[int], None] | None = None
    ) -> MeasuredPoses:
        """Poses at ``node_times_s`` (increasing) from ``hits``; the state carries on.

        Parameters
        ----------
        hits : Hits
            Plane hits with head angles (:func:`dockpose.wmps.angles.hits_from_events`).
        node_times_s : array_like, shape (K,)
        progress : callable, optional
            Called with the number of nodes done.

        Returns
        -------
        MeasuredPoses
        """
        kept, report = filter_hits(
            hits,
            self.network,
            self.noise,
            self.hit_filter_settings(),
            n_receivers=len(self.body),
        )
        return self.measure_kept(kept, node_times_s, report, progress)

    def hit_filter_settings(self) -> HitFilterSettings:
        """The hit filter this measurer applies (causal when the settings are)."""
        st = self.settings
        return HitFilterSettings(causal=st.causal, series=st.series_filter)

    def measure_one(self, kept: Hits, t_node_s: float) -> NodeOutcome:
        """One node from hits the filter kept: :meth:`measure_kept` for a single node
        without the run's arrays (the live path; the same per-node steps)."""
        nodes = np.array([float(t_node_s)])
        cons = build_constraints(kept, self.network, nodes, self.settings)
        return self._measure_single(cons, t_node_s)

    def measure_window(self, rows: dict, t_node_s: float) -> NodeOutcome:
        """:meth:`measure_one` of a causal ``motion`` node from its window's hits in
        constraint order (:func:`node_window_constraints`; the live hit stream's
        :meth:`~dockpose.wmps.hit_stream.HitStream.window_rows`).  ``rows["angle_sigma"]``,
        when given, must be this measurer's noise model's sigma of each hit (the
        rows' :meth:`row_angle_sigma_rad`: each row is one hit, gain 1)."""
        st = self.settings
        if not (st.mode is SyncMode.MOTION and st.causal):
            raise ValueError("measure_window is the causal motion mode's")
        cons = node_window_constraints(rows, self.network, t_node_s, st)
        return self._measure_single(cons, t_node_s, rows.get("angle_sigma"))

    def _measure_single(self, cons: Constraints, t_node_s: float, sigma=None) -> NodeOutcome:
        if sigma is None:
            sigma = self.row_angle_sigma_rad(cons)
        out, problem = self.measure_node(cons, 0, slice(0, len(cons)), sigma)
        return node_outcome(float(t_node_s), out, problem, self._scale())

    def measure_kept(
        self,
        kept: Hits,
        node_times_s,
        report: HitFilterReport,
        progress: Callable[[int], None] | None = None,
    ) -> MeasuredPoses:
        """:meth:`measure` on hits the filter already kept, with its report.

        The live path: a :class:`dockpose.wmps.hit_stream.HitStream` filters
        each hit once as it becomes available and hands the recent kept hits
        here, node by node.
        """
        st = self.settings
        nodes = np.asarray(node_times_s, dtype=float).reshape(-1)
        cons = build_constraints(kept, self.network, nodes, st)
        sigma = self.row_angle_sigma_rad(cons)
        acc = _Accumulator(len(nodes), len(self.body), len(self.network))
        b = cons.bounds()
        for k in range(len(nodes)):
            sl = slice(b[k], b[k + 1])
            out, problem = self.measure_node(cons, k, sl, sigma[sl])
            acc.add(k, out, problem, self._scale())
            if progress is not None:
                progress(k + 1)
        return acc.result(nodes, cons, st, self, report)


@dataclass
class NodeOutcome:
    """One node's result, as :class:`MeasuredPoses` holds it in row ``k`` (the live path).

    Attributes
    ----------
    t_node_s : float
    status : Status
    message : str
    n_used, n_rejected, n_receivers, n_transmitters : int
        Constraints used and rejected; receivers and transmitters among the used.
    chi2 : float
    dof : int
    scale : float
        Variance factor applied to the noise model.
    R_body2gcs : ndarray, shape (3, 3), or None
        None unless ok (as every pose field below).
    t_mm : ndarray, shape (3,), or None
    cov_tangent : ndarray, shape (6, 6), or None
        Covariance of ``[dphi (rad, left, GCS), t (mm)]`` with ``scale`` applied.
    residual_rms_mm : float
    omega_rad_s, v_mm_s : ndarray, shape (3,), or None
        The twist (``motion`` only).
    """

    t_node_s: float
    status: Status
    message: str
    n_used: int
    n_rejected: int
    n_receivers: int = 0
    n_transmitters: int = 0
    chi2: float = float("nan")
    dof: int = 0
    scale: float = 1.0
    R_body2gcs: np.ndarray | None = None
    t_mm: np.ndarray | None = None
    cov_tangent: np.ndarray | None = None
    residual_rms_mm: float = float("nan")
    omega_rad_s: np.ndarray | None = None
    v_mm_s: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status is Status.OK

    def cov(self) -> np.ndarray | None:
        """Covariance of ``[x, y, z (mm), rx, ry, rz (rad)]`` (POSE_VECTOR), or None."""
        if self.cov_tangent is None:
            return None
        return cov_xyz_euler_from_tangent(self.cov_tangent, self.R_body2gcs)

    def cov_deg(self) -> np.ndarray | None:
        """:meth:`cov` with its angle rows and columns converted to degrees (``np.rad2deg``
        of the rows, then of the columns: the live messages' covariance), or None."""
        if self.cov_tangent is None:
            return None
        out = np.empty((6, 6))
        _cov_deg_kernel(
            np.ascontiguousarray(self.cov_tangent, dtype=np.float64),
            np.ascontiguousarray(self.R_body2gcs, dtype=np.float64),
            out,
        )
        return out


@njit(cache=True, nogil=True)
def _n_distinct_kernel(index, use):
    """How many distinct values (ints >= 0) ``index`` has where ``use``."""
    top = -1
    for c in range(len(index)):
        if use[c] and index[c] > top:
            top = index[c]
    seen = np.zeros(top + 1, np.bool_)
    n = 0
    for c in range(len(index)):
        if use[c] and not seen[index[c]]:
            seen[index[c]] = True
            n += 1
    return n


def node_outcome(t_node_s: float, out: GateOutcome, problem, scale: float) -> NodeOutcome:
    """The :class:`NodeOutcome` of a gate outcome on a node problem."""
    use = out.use
    n_used = int(np.count_nonzero(use))
    o = NodeOutcome(t_node_s, out.status, out.message, n_used, len(use) - n_used, scale=scale)
    if len(use):
        use_c = np.ascontiguousarray(use, dtype=np.bool_)
        o.n_receivers = _n_distinct_kernel(np.ascontiguousarray(problem.rx, np.int64), use_c)
        o.n_transmitters = _n_distinct_kernel(np.ascontiguousarray(problem.tx, np.int64), use_c)
    if out.z is not None:
        o.chi2, o.dof = out.chi2, out.dof
    est = out.estimate
    if out.status is not Status.OK or est is None:
        if out.status is Status.OK:
            o.status = Status.NO_DATA  # never an ok row without a pose
        return o
    o.R_body2gcs = est.pose.R
    o.t_mm = est.pose.t_mm
    o.cov_tangent = est.cov_tangent * scale
    stats = getattr(problem, "all_rows_stats", None)
    got = stats(est) if stats is not None and n_used == len(use) else None
    if got is not None:  # np.mean's sum and division
        o.residual_rms_mm = float(np.sqrt(got[3] / n_used))
    else:
        r = problem.residuals_mm(est)[use]
        o.residual_rms_mm = float(np.sqrt(np.mean(r**2)))
    if isinstance(problem, _MotionProblem):
        o.omega_rad_s = est.omega_rad_s
        o.v_mm_s = est.v_mm_s
    return o


class _Accumulator:
    """Collects the per-node outcomes into the arrays of :class:`MeasuredPoses`."""

    def __init__(self, K: int, M: int, N: int):
        self.K, self.M, self.N = K, M, N
        nan3 = np.full((K, 3), np.nan)
        self.status = [Status.NO_DATA] * K
        self.message = [""] * K
        self.R = np.full((K, 3, 3), np.nan)
        self.t = nan3.copy()
        self.cov_t = np.full((K, 6, 6), np.nan)
        self.omega = nan3.copy()
        self.v = nan3.copy()
        self.n_used = np.zeros(K, int)
        self.n_rej = np.zeros(K, int)
        self.n_rx = np.zeros(K, int)
        self.n_tx = np.zeros(K, int)
        self.rms = np.full(K, np.nan)
        self.chi2 = np.full(K, np.nan)
        self.dof = np.zeros(K, int)
        self.scale = np.ones(K)
        self.pair_used = np.zeros(M * N, int)
        self.pair_rej = np.zeros(M * N, int)
        self.pair_z2 = np.zeros(M * N)

    def add(self, k: int, out: GateOutcome, problem, scale: float) -> None:
        o = node_outcome(float("nan"), out, problem, scale)
        self.status[k] = o.status
        self.message[k] = o.message
        self.n_used[k] = o.n_used
        self.n_rej[k] = o.n_rejected
        self.scale[k] = scale
        self.n_rx[k] = o.n_receivers
        self.n_tx[k] = o.n_transmitters
        if out.z is not None:
            use = out.use
            self.chi2[k] = o.chi2
            self.dof[k] = o.dof
            pair = problem.rx * self.N + problem.tx
            self.pair_used += np.bincount(pair[use], minlength=self.M * self.N)
            self.pair_rej += np.bincount(pair[~use], minlength=self.M * self.N)
            self.pair_z2 += np.bincount(
                pair[use], weights=out.z[use] ** 2, minlength=self.M * self.N
            )
        if o.status is not Status.OK:
            return
        self.R[k] = o.R_body2gcs
        self.t[k] = o.t_mm
        self.cov_t[k] = o.cov_tangent
        self.rms[k] = o.residual_rms_mm
        if o.omega_rad_s is not None:
            self.omega[k] = o.omega_rad_s
            self.v[k] = o.v_mm_s

    def result(self, nodes, cons: Constraints, st, measurer: PoseMeasurer, report):
        ok = np.array([s is Status.OK for s in self.status], bool)
        cov = np.full((self.K, 6, 6), np.nan)
        if ok.any():
            cov[ok] = cov_xyz_euler_from_tangent(self.cov_t[ok], self.R[ok])
        mean_src = np.full(self.K, np.nan)
        if cons.source_time_s is not None and len(cons):
            cnt = np.bincount(cons.node_index, minlength=self.K)
            tot = np.bincount(cons.node_index, weights=cons.source_time_s, minlength=self.K)
            mean_src = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
        M, N = self.M, self.N
        pairs = PairDiagnostics(
            measurer.body.receiver_ids,
            tuple(measurer.network.ids),
            report.pair_hits,
            report.pair_removed,
            self.pair_used.reshape(M, N),
            self.pair_rej.reshape(M, N),
            self.pair_z2.reshape(M, N),
        )
        return MeasuredPoses(
            times_s=nodes.copy(),
            status=self.status,
            message=self.message,
            R_body2gcs=self.R,
            t_mm=self.t,
            cov=cov,
            omega_rad_s=self.omega,
            v_mm_s=self.v,
            n_used=self.n_used,
            n_rejected=self.n_rej,
            n_receivers=self.n_rx,
            n_transmitters=self.n_tx,
            residual_rms_mm=self.rms,
            chi2=self.chi2,
            dof=self.dof,
            mean_source_time_s=mean_src,
            settings=st,
            variance_factor_run=measurer.run_variance_factor(),
            scale_applied=self.scale,
            hit_filter=report,
            pairs=pairs,
            latency_s=cons.latency_s,
            max_lookahead_s=cons.max_lookahead_s(),
        )


def measure_poses(
    hits: Hits,
    network: Network,
    body: Body,
    node_times_s,
    settings: MeasureSettings | None = None,
    noise: MeasurementNoise | None = None,
    progress: Callable[[int], None] | None = None,
) -> MeasuredPoses:
    """Body poses (BCS -> GCS) at the time nodes: the pipeline of the module docstring.

    Parameters
    ----------
    hits : Hits
        Plane hits with head angles by the spec rule
        (:func:`dockpose.wmps.angles.hits_from_events`).
    network, body : Network, Body
    node_times_s : array_like, shape (K,)
        Increasing node times, s.
    settings : MeasureSettings, optional
        Default: ``MeasureSettings()`` (``motion``, smoothing, constant acceleration over 0.5 s).
    noise : MeasurementNoise, optional
        Default: the network's per-transmitter values.
    progress : callable, optional

    Returns
    -------
    MeasuredPoses
        One row per node, every row with a status.
    """
    return PoseMeasurer(network, body, settings, noise).measure(hits, node_times_s, progress)
