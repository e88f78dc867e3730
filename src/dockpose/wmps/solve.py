"""Single-epoch body pose from wMPS plane constraints (paper 000, section 3).

A constraint says: receiver ``m`` (known position ``x_b`` in the BCS) lay on the
GCS plane ``n_g . x + d_g = 0`` (unit normal) of transmitter ``k``'s plane ``i``
at its measured head angle.  The body pose BCS -> GCS ``x_g = R x_b + t``
minimises the point-to-plane distances ``e = n_g . (R x_b + t) + d_g`` (eq. 3.4).

Weighting (maximum likelihood under Gaussian head-angle noise ``sigma_theta``):
a head-angle error ``dtheta`` moves the plane past the point by
``dtheta * d(dist)/d(theta)``, where (eq. 2.2 differentiated, mapped to the GCS)
``d(dist)/d(theta) = (a_k x n_g) . (x_g - p_k)`` with ``a_k = R_k e_z`` the head
axis and ``p_k`` the LCS origin.  Each distance is divided by
``sigma_theta * |d(dist)/d(theta)|`` (floored at 1 mm/rad * sigma_theta),
evaluated once, at the starting pose of the refinement (the prior or the
linear value, both within about a millimetre of the solution, where the rates
differ by ~1e-4 relative).  The manifold method's covariance uses those weights;
the ``paper``/``scipy`` methods' covariance re-evaluates them at the solution.

Methods
-------
``"manifold"`` (default)
    Levenberg-Marquardt on 6 parameters, a rotation-vector increment applied on
    the left (``R <- exp([dphi]) R``, GCS axes) and the translation, with the
    analytic Jacobian ``de/ddphi = (R x_b) x n_g``, ``de/dt = n_g``.  A lean
    numpy loop (the real-time path).
``"paper"``
    The paper's parametrisation (eq. 3.5-3.8): the 12 entries of ``R`` and ``t``
    as free unknowns, the orthogonality penalty ``lambda * sum f_j^2`` with
    ``f_j`` the six distinct entries of ``R R^T - I`` (eq. 3.7), solved with
    ``scipy.optimize.least_squares(method="lm")``, then ``R`` projected onto
    SO(3).  Same ML weights as the manifold method, so the two differ only in
    parametrisation.  ``lambda = 1e4 * sum_k (w_k L)^2`` where ``w_k`` are the
    weights and ``L`` the rms receiver distance from the receivers' centroid:
    a scale change ``s`` of ``R`` costs about ``s^2 sum (w L)^2`` in the data term
    and ``12 lambda s^2`` in the penalty, so the penalty is ~1e5 times stiffer
    than the data and the orthogonality defect left by noise is negligible
    (and removed by the final projection anyway).
``"scipy"``
    The manifold problem solved by ``scipy.optimize.least_squares`` (baseline
    for the benchmark).

Initial value (section 3.3): each constraint gives one row ``[n_g (x) x_b, n_g]``
of ``A X = -d`` in ``X = [r11..r33, tx, ty, tz]``; as in the paper the system is
made homogeneous, ``[A | d] [X; 1] = 0``, solved by the SVD (last right
singular vector, scaled so that its 13th entry is 1), after centring and
scaling both frames and equilibrating the columns.  ``R`` is projected onto
SO(3) and ``t`` re-solved by linear least squares.  A coplanar body
(smallest/largest singular value of the centred receiver positions < 1e-3), or a
nearly coplanar one (< 0.05) whose 13-unknown system is degenerate, uses the
10-unknown planar variant (first two columns of ``R`` in the body's principal
frame; the third is their cross product).

If the linear value is degenerate, receivers seen by >= 2 transmitters are located
and the body aligned to them (:func:`initial_pose_from_points`) as a fallback.

Rules: the linear initial value needs >= 12 constraints and a well separated
null space (``s12 >= 4 s13`` and ``s12 >= 1e-8 s1`` of the equilibrated system;
otherwise ``degenerate_geometry``); refinement from a prior pose needs >= 6
constraints.  A receiver contributes when it has at least one constraint (paper
section 3.2: every receiver should see at least one transmitter).  After the
refinement the normal matrix must have full rank (reciprocal 1-norm condition
number of the diagonally scaled normal matrix >= 1e-12), else ``degenerate_geometry``
(e.g. all receivers collinear).  A single transmitter is degenerate for the
linear initial value (its planes pass through, or within a fraction of a
millimetre of, its centre, which leaves a scale family of solutions
``(s R, s (t - p) + p)``), and the nonlinear problem is then PnP-like (range
fixed only through the body size): a single transmitter's constraints are
solved only from a prior (the tracked previous pose), and the rank check and
the covariance say how well (``degenerate_geometry`` without a prior).

Covariance: ``(J_w^T J_w)^-1`` at the solution with the known ``sigma_theta``
(default 2 arcsec, the paper's angle accuracy), not scaled by the a-posteriori
variance factor unless ``scale_by_variance_factor=True``; the factor is always
reported (``variance_factor``).  It is in the tangent parameters
``[dphi (rad, GCS, left), t (mm)]`` and mapped to the user's ``x, y, z`` (mm) and
``rx, ry, rz`` (deg, ``R = Rz Ry Rx``) by the analytic Jacobian of the Euler map
(:func:`euler_jacobian_from_R`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dockpose.geometry.rotations import R_nearest_from_matrix
from dockpose.geometry.so3 import cov_user_from_tangent
from dockpose.geometry.transforms import Pose
from dockpose.wmps.body import Body
from dockpose.wmps.kernels import (
    epoch_covariance_kernel,
    epoch_lm_kernel,
    epoch_normal_kernel,
    epoch_solve_kernel,
)
from dockpose.wmps.network import Network
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD

STATUS_OK = "ok"
STATUS_TOO_FEW = "too_few_constraints"
STATUS_DEGENERATE = "degenerate_geometry"
STATUS_NOT_CONVERGED = "not_converged"
STATUS_NO_DATA = "no_data"
STATUSES = (STATUS_OK, STATUS_TOO_FEW, STATUS_DEGENERATE, STATUS_NOT_CONVERGED, STATUS_NO_DATA)
METHODS = ("manifold", "paper", "scipy")

MIN_CONSTRAINTS_LINEAR = 12
MIN_CONSTRAINTS_PRIOR = 6
MIN_RATE_MM_PER_RAD = 1.0
RANK_TOL = 1e-12
PLANAR_RATIO = 0.05


# --------------------------------------------------------------------------- constraints


@dataclass(frozen=True)
class EpochConstraints:
    """The plane constraints of one epoch (one row per plane hit used).

    Attributes
    ----------
    planes_gcs : ndarray, shape (K, 4)
        ``(a, b, c, d)`` in the GCS, unit normal (mm for ``d``).
    points_bcs_mm : ndarray, shape (K, 3)
        The constraint's receiver position in the BCS, mm.
    sweep_gcs : ndarray, shape (K, 3)
        ``a_k x n_g``: ``d(dist)/d(theta) = sweep . x_g - sweep_offset_mm``.
    sweep_offset_mm : ndarray, shape (K,)
        ``sweep . p_k``, mm.
    receiver_index, transmitter_index : ndarray, shape (K,), int
    angle_sigma_rad : ndarray, shape (K,), or None
        Head-angle standard deviation of each constraint, rad (the noise model
        of :class:`dockpose.wmps.noise.MeasurementNoise`); None: the scalar
        ``angle_sigma_rad`` the solver is given applies to every row.
    """

    planes_gcs: np.ndarray
    points_bcs_mm: np.ndarray
    sweep_gcs: np.ndarray
    sweep_offset_mm: np.ndarray
    receiver_index: np.ndarray
    transmitter_index: np.ndarray
    angle_sigma_rad: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.planes_gcs)

    @classmethod
    def from_planes(
        cls, network: Network, body: Body | None, planes_gcs, receiver_index, transmitter_index
    ) -> EpochConstraints:
        """Constraints from GCS planes and the receivers / transmitters they belong to.

        Parameters
        ----------
        network : Network
        body : Body or None
            Receiver positions (None: ``points_bcs_mm`` is NaN, for point location).
        planes_gcs : array_like, shape (K, 4), unit normals
        receiver_index, transmitter_index : array_like of int, shape (K,)
        """
        planes = np.asarray(planes_gcs, dtype=float).reshape(-1, 4)
        ri = np.asarray(receiver_index, dtype=np.int64).reshape(-1)
        ti = np.asarray(transmitter_index, dtype=np.int64).reshape(-1)
        axes = np.stack([tx.R_lcs2gcs[:, 2] for tx in network]) if len(network) else None
        centres = np.stack([tx.p_lcs_in_gcs_mm for tx in network]) if len(network) else None
        if len(planes):
            sweep = np.cross(axes[ti], planes[:, :3])
            offset = np.einsum("ij,ij->i", sweep, centres[ti])
        else:
            sweep, offset = np.zeros((0, 3)), np.zeros(0)
        if body is None:
            pts = np.full((len(planes), 3), np.nan)
        else:
            pts = body.positions_bcs_mm[ri] if len(ri) else np.zeros((0, 3))
        return cls(planes, pts, sweep, offset, ri, ti)

    @classmethod
    def from_hits(cls, hits, network: Network, body: Body | None) -> EpochConstraints:
        """All hits of a :class:`~dockpose.wmps.observations.Hits` as one epoch's constraints."""
        from dockpose.wmps.sync import planes_gcs_from_angles

        planes = planes_gcs_from_angles(
            network, hits.transmitter_index, hits.plane_index, hits.theta_rad
        )
        return cls.from_planes(network, body, planes, hits.receiver_index, hits.transmitter_index)

    def select(self, index) -> EpochConstraints:
        """The constraints at ``index`` (bool mask or index array)."""
        return EpochConstraints(
            self.planes_gcs[index],
            self.points_bcs_mm[index],
            self.sweep_gcs[index],
            self.sweep_offset_mm[index],
            self.receiver_index[index],
            self.transmitter_index[index],
            None if self.angle_sigma_rad is None else self.angle_sigma_rad[index],
        )

    def distances_mm(self, pose: Pose) -> np.ndarray:
        """Signed point-to-plane distances at ``pose`` (BCS -> GCS), mm, shape (K,)."""
        xg = self.points_bcs_mm @ pose.R.T + pose.t_mm
        return np.einsum("ij,ij->i", self.planes_gcs[:, :3], xg) + self.planes_gcs[:, 3]

    def sigma_mm(self, R, t_mm, angle_sigma_rad: float) -> np.ndarray:
        """Distance standard deviation of each constraint at pose ``(R, t)``, mm, (K,)."""
        xg = self.points_bcs_mm @ np.asarray(R).T + t_mm
        return sigma_of_points(self, xg, angle_sigma_rad)


def sigma_of_points(cons: EpochConstraints, x_gcs_mm, angle_sigma_rad: float) -> np.ndarray:
    """``sigma_theta * |d(dist)/d(theta)|`` at GCS points ``x_gcs_mm`` (K, 3), mm.

    ``sigma_theta`` is ``cons.angle_sigma_rad`` (per row) when the constraints
    carry it, else the scalar ``angle_sigma_rad``: the one place where the
    noise model enters the weights and the covariance.
    """
    rate = np.abs(np.einsum("ij,ij->i", cons.sweep_gcs, x_gcs_mm) - cons.sweep_offset_mm)
    sig = angle_sigma_rad if cons.angle_sigma_rad is None else cons.angle_sigma_rad
    return sig * np.maximum(rate, MIN_RATE_MM_PER_RAD)


#: A row's predicted systematic error enters :func:`systematic_shift` only beyond this
#: many of its own estimation sds (below, it cannot be told from the noise it was
#: estimated from).
SIGNIFICANT_ERROR_Z = 3.0


def systematic_shift(
    cons: EpochConstraints,
    pose: Pose,
    cov_tangent: np.ndarray,
    error_rad: np.ndarray,
    sigma_mm,
    error_sd_rad=None,
) -> tuple[np.ndarray, float]:
    """The pose shift a known systematic angle error of the rows would cause, and its size.

    A row whose head angle is off by ``e`` rad (a lag, an interpolation
    remainder) is off by ``s e`` mm, with ``s = sweep . x - sweep_offset`` the
    signed distance rate.  The weighted least-squares solution moves by
    ``delta = -C J^T W (s e)`` (``C`` the covariance, ``J`` the distance
    Jacobian in ``(dphi, dt)``, ``W = 1 / sigma^2``): one error moves every
    row, so it is a bias of the pose, not noise that averages out.

    Parameters
    ----------
    cons : EpochConstraints
    pose : Pose
        The solution (BCS -> GCS).
    cov_tangent : ndarray, shape (6, 6)
        Its covariance in ``(dphi (rad, left, GCS), t (mm))``.
    error_rad : ndarray, shape (K,)
        Signed head-angle error of each row, rad.
    sigma_mm : ndarray, shape (K,)
        Distance standard deviation of each row, mm.
    error_sd_rad : ndarray, shape (K,), optional
        Standard deviation of each ``error_rad`` (it is itself estimated from
        noisy angles); errors within ``SIGNIFICANT_ERROR_Z`` of it count as 0.

    Returns
    -------
    delta : ndarray, shape (6,)
        Shift of ``(dphi, t)``.
    mahalanobis2 : float
        ``delta^T C^-1 delta``: the shift's size in units of the covariance.
    """
    y = cons.points_bcs_mm @ pose.R.T
    x = y + pose.t_mm
    n = cons.planes_gcs[:, :3]
    rate = np.einsum("ij,ij->i", cons.sweep_gcs, x) - cons.sweep_offset_mm
    err = np.asarray(error_rad, dtype=float)
    if error_sd_rad is not None:
        err = np.where(np.abs(err) > SIGNIFICANT_ERROR_Z * np.asarray(error_sd_rad), err, 0.0)
    le = rate * err / np.asarray(sigma_mm, dtype=float) ** 2
    g = np.concatenate([np.cross(y, n).T @ le, n.T @ le])
    delta = -cov_tangent @ g
    return delta, float(max(g @ cov_tangent @ g, 0.0))


# --------------------------------------------------------------------------- result


_EMPTY_INT = np.zeros(0, np.int64)


def _used(index) -> np.ndarray:
    return np.flatnonzero(np.bincount(index)) if len(index) else _EMPTY_INT


@dataclass(frozen=True)
class PoseSolution:
    """The solved pose of one epoch.

    Attributes
    ----------
    status : str
        One of ``STATUSES``.
    pose : Pose or None
        BCS -> GCS; None unless ``status == "ok"`` (never NaN).
    cov_tangent : ndarray, shape (6, 6) or None
        Covariance of ``[dphi_x, dphi_y, dphi_z (rad, left, GCS), t_x, t_y, t_z (mm)]``.
    rms_mm : float
        RMS of the unweighted point-to-plane distances at the solution, mm (NaN if none).
    variance_factor : float
        A-posteriori variance factor ``sum(r_w^2) / (K - 6)`` (NaN if ``K <= 6``).
    n_constraints, n_receivers, n_transmitters : int
        Constraints, and distinct receivers and transmitters among them.
    iterations : int
        Refinement iterations (function evaluations for ``"paper"``/``"scipy"``).
    method : str
    used_prior : bool
        Whether the refinement started from the given prior pose.
    message : str
        Why the status is not ``ok`` (empty when ok).
    receivers_used, transmitters_used : ndarray of int
        Indices (body / network order) of the receivers and transmitters that
        have at least one constraint in this epoch.
    """

    status: str
    pose: Pose | None
    cov_tangent: np.ndarray | None
    rms_mm: float
    variance_factor: float
    n_constraints: int
    n_receivers: int
    n_transmitters: int
    iterations: int
    method: str
    used_prior: bool = False
    message: str = ""
    receivers_used: np.ndarray = field(default_factory=lambda: _EMPTY_INT)
    transmitters_used: np.ndarray = field(default_factory=lambda: _EMPTY_INT)

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    def cov_user(self) -> np.ndarray | None:
        """Covariance of ``[x, y, z (mm), rx, ry, rz (deg)]``, shape (6, 6), or None."""
        if self.pose is None or self.cov_tangent is None:
            return None
        return cov_user_from_tangent(self.cov_tangent, self.pose.R)

    def std_user(self) -> np.ndarray:
        """Standard deviations of ``[x, y, z (mm), rx, ry, rz (deg)]``; NaN if no pose."""
        c = self.cov_user()
        if c is None:
            return np.full(6, np.nan)
        return np.sqrt(np.maximum(np.diag(c), 0.0))


def _n_distinct(index) -> int:
    return int(np.count_nonzero(np.bincount(index))) if len(index) else 0


def _failed(status, cons, method, message, iterations=0, used_prior=False) -> PoseSolution:
    rx, tx = _used(cons.receiver_index), _used(cons.transmitter_index)
    return PoseSolution(
        status=status,
        pose=None,
        cov_tangent=None,
        rms_mm=float("nan"),
        variance_factor=float("nan"),
        n_constraints=len(cons),
        n_receivers=len(rx),
        n_transmitters=len(tx),
        iterations=iterations,
        method=method,
        used_prior=used_prior,
        message=message,
        receivers_used=rx,
        transmitters_used=tx,
    )


# --------------------------------------------------------------------------- initial value


def _homogeneous_null(A: np.ndarray, separated: bool = True):
    """Null vector of ``A`` (last right singular vector) after column equilibration.

    ``separated``: also require the null space to stand out (``s12 >= 4 s13``);
    off for the planar approximation of a nearly planar body, whose model error
    lifts the smallest singular value.

    Returns (vector scaled so its last entry is 1, or None; degenerate flag).
    """
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    _, s, Vt = np.linalg.svd(A / scale, full_matrices=False)
    if len(s) < A.shape[1]:
        return None, True
    v = Vt[-1] / scale
    degenerate = s[-2] < 1e-8 * s[0] or (separated and s[-2] < 4.0 * s[-1])
    if abs(v[-1]) < 1e-300 or degenerate:
        return None, True
    return v / v[-1], False


def _linear_general(n, u, dd):
    """12 + 1 unknowns ``[vec M, tau, 1]``; ``R`` = nearest rotation of ``M`` (or None)."""
    K = len(n)
    A = np.concatenate([(n[:, :, None] * u[:, None, :]).reshape(K, 9), n, dd[:, None]], axis=1)
    v, degenerate = _homogeneous_null(A)
    if degenerate:
        return None
    M = v[:9].reshape(3, 3)
    if np.linalg.det(M) <= 0:
        return None
    return R_nearest_from_matrix(M)


def _linear_planar(n, u, dd, centred, strict):
    """Planar body: first two columns of ``R Q`` (principal frame ``Q``), 9 + 1 unknowns."""
    K = len(n)
    _, _, Vt = np.linalg.svd(centred)
    Q = Vt.T
    if np.linalg.det(Q) < 0:
        Q[:, 2] = -Q[:, 2]
    w = u @ Q
    A = np.concatenate([(n[:, :, None] * w[:, None, :2]).reshape(K, 6), n, dd[:, None]], axis=1)
    v, degenerate = _homogeneous_null(A, separated=strict)
    if degenerate:
        return None
    m12 = v[:6].reshape(3, 2)
    m3 = np.cross(m12[:, 0], m12[:, 1])
    nm = np.linalg.norm(m3)
    if nm == 0:
        return None
    m3 *= np.sqrt(np.linalg.norm(m12[:, 0]) * np.linalg.norm(m12[:, 1])) / nm
    RQ = R_nearest_from_matrix(np.column_stack([m12, m3]))
    return RQ @ Q.T


def initial_pose_linear(cons: EpochConstraints) -> tuple[Pose | None, str]:
    """The linear initial value of section 3.3 (homogeneous ``[A | d] X = 0`` by SVD).

    Parameters
    ----------
    cons : EpochConstraints

    Returns
    -------
    pose : Pose or None
        BCS -> GCS, ``R`` projected onto SO(3) and ``t`` re-solved by least squares.
    status : str
        ``"ok"``, ``"too_few_constraints"`` (< 12) or ``"degenerate_geometry"``.
    """
    K = len(cons)
    if K < MIN_CONSTRAINTS_LINEAR:
        return None, STATUS_TOO_FEW
    xb = cons.points_bcs_mm
    n = cons.planes_gcs[:, :3]
    d = cons.planes_gcs[:, 3]
    # centre and scale the BCS (per distinct receiver) and the GCS (transmitter side)
    _, first = np.unique(cons.receiver_index, return_index=True)
    uniq = xb[first]
    c_b = uniq.mean(axis=0)
    s_b = float(np.sqrt(np.mean(np.sum((uniq - c_b) ** 2, axis=1)))) or 1.0
    # GCS centre: the point nearest (least squares) to all the planes lies among the
    # receivers, so shifting the GCS there keeps the offsets of the order of the body size
    c_g, *_ = np.linalg.lstsq(n, -d, rcond=None)
    d_c = d + n @ c_g
    s_g = float(np.sqrt(np.mean(d_c**2)))
    s_g = s_g if s_g > 1e-9 * s_b else s_b
    u = (xb - c_b) / s_b
    dd = d_c / s_g
    if len(uniq) >= 3:
        sv = np.linalg.svd(uniq - c_b, compute_uv=False)
        ratio = sv[2] / sv[0] if sv[0] > 0 else 0.0
    else:
        ratio = 0.0
    R = _linear_general(n, u, dd) if ratio > 1e-3 else None
    if R is None and ratio < PLANAR_RATIO:
        R = _linear_planar(n, u, dd, uniq - c_b, strict=ratio < 1e-6)
    if R is None:
        return None, STATUS_DEGENERATE
    # re-solve t: n . t = -(d + n . R x_b)
    rhs = -(d + np.einsum("ij,ij->i", n, xb @ R.T))
    t, *_ = np.linalg.lstsq(n, rhs, rcond=None)
    return Pose(R, t), STATUS_OK


def initial_pose_from_points(cons: EpochConstraints) -> Pose | None:
    """Fallback initial value: locate receivers seen by >= 2 transmitters, then align.

    Each such receiver's GCS point is the least-squares intersection of its
    planes; with >= 3 non-collinear points the rotation is the best alignment
    of the centred BCS and GCS point sets (``Rotation.align_vectors``).  None
    if that is not possible.
    """
    pts_g, pts_b = [], []
    for m in np.unique(cons.receiver_index):
        sel = cons.receiver_index == m
        if _n_distinct(cons.transmitter_index[sel]) < 2 or sel.sum() < 3:
            continue
        n = cons.planes_gcs[sel, :3]
        F = n.T @ n
        ev = np.linalg.eigvalsh(F)
        if ev[0] < 1e-8 * ev[-1]:
            continue
        pts_g.append(np.linalg.solve(F, -(n.T @ cons.planes_gcs[sel, 3])))
        pts_b.append(cons.points_bcs_mm[np.argmax(sel)])
    if len(pts_g) < 3:
        return None
    G, B = np.array(pts_g), np.array(pts_b)
    gc, bc = G.mean(axis=0), B.mean(axis=0)
    sv = np.linalg.svd(B - bc, compute_uv=False)
    if sv[1] < 1e-6 * sv[0]:
        return None
    rot, _ = Rotation.align_vectors(G - gc, B - bc)
    R = rot.as_matrix()
    return Pose(R, gc - R @ bc)


# --------------------------------------------------------------------------- refinement


def _row_weights(cons, weights) -> np.ndarray:
    if weights is None:
        return np.ones(len(cons))
    w = np.ascontiguousarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != len(cons) or not np.all(w >= 0):
        raise ValueError(f"weights: {len(cons)} values >= 0 expected, got {len(w)}")
    return w


_NOT_GIVEN = np.zeros(0)  # an empty row array: the kernels' "same for every row"


def _kernel_inputs(cons, angle_sigma_rad, weights):
    c = np.ascontiguousarray
    own = getattr(cons, "angle_sigma_rad", None)
    return (
        c(cons.planes_gcs, dtype=np.float64),
        c(cons.points_bcs_mm, dtype=np.float64),
        c(cons.sweep_gcs, dtype=np.float64),
        c(cons.sweep_offset_mm, dtype=np.float64),
        _NOT_GIVEN if own is None else c(own, dtype=np.float64),
        float(angle_sigma_rad),
        _NOT_GIVEN if weights is None else _row_weights(cons, weights),
    )


def _lm_manifold(cons, R, t, angle_sigma_rad, max_iter, xtol_mm, weights=None):
    """Lean LM on ``(dphi, t')`` with the analytic Jacobian, on the 13 x 13 Gram matrix.

    The compiled :func:`dockpose.wmps.kernels.epoch_lm_kernel` (its docstring
    has the model).  ``weights`` (K,), >= 0, multiply the rows' residuals (0
    removes a row).

    Returns ``(R, t, iterations, converged, extras)``; ``extras`` is
    ``(H, M, r_w, w)`` at the solution: normal matrix in ``(dphi, dt')``, the
    map ``M`` to ``(dphi, dt)``, weighted residuals ``weights * e / sigma``
    and the noise weights ``1 / sigma`` (without ``weights``), or None unless
    converged.
    """
    K = len(cons)
    H, M = np.empty((6, 6)), np.empty((6, 6))
    rw, w = np.empty(K), np.empty(K)
    R, t, it, ok = epoch_lm_kernel(
        *_kernel_inputs(cons, angle_sigma_rad, weights),
        np.ascontiguousarray(R, dtype=np.float64),
        np.ascontiguousarray(t, dtype=np.float64),
        int(max_iter),
        float(xtol_mm),
        H,
        M,
        rw,
        w,
    )
    return R, t, int(it), bool(ok), ((H, M, rw, w) if ok else None)


def _scipy_manifold(cons, R0, t0, angle_sigma_rad, max_iter, xtol_mm, weights=None):
    xb = cons.points_bcs_mm
    n = cons.planes_gcs[:, :3]
    w = _row_weights(cons, weights) / sigma_of_points(cons, xb @ R0.T + t0, angle_sigma_rad)
    nw = n * w[:, None]
    dw = cons.planes_gcs[:, 3] * w

    def unpack(p):
        return Rotation.from_rotvec(p[:3]).as_matrix() @ R0, t0 + p[3:]

    def fun(p):
        R, t = unpack(p)
        return ((xb @ R.T) * nw).sum(axis=1) + nw @ t + dw

    def jac(p):
        R, _ = unpack(p)
        y = xb @ R.T
        return np.concatenate([np.cross(y, nw), nw], axis=1)

    res = least_squares(
        fun, np.zeros(6), jac=jac, method="lm", xtol=1e-14, ftol=1e-14, max_nfev=max_iter * 10
    )
    R, t = unpack(res.x)
    return R, t, int(res.nfev), bool(res.status > 0), None


def _paper_lsq(cons, R0, t0, angle_sigma_rad, max_iter, xtol_mm):
    """Eq. 3.8: 12 unknowns, orthogonality penalty, LM, then projection onto SO(3)."""
    xb = cons.points_bcs_mm
    n = cons.planes_gcs[:, :3]
    K = len(cons)
    w = 1.0 / sigma_of_points(cons, xb @ R0.T + t0, angle_sigma_rad)
    A = np.concatenate([(n[:, :, None] * xb[:, None, :]).reshape(K, 9), n], axis=1) * w[:, None]
    b = cons.planes_gcs[:, 3] * w
    _, first = np.unique(cons.receiver_index, return_index=True)
    uniq = xb[first]
    L = float(np.sqrt(np.mean(np.sum((uniq - uniq.mean(0)) ** 2, axis=1)))) or 1.0
    lam = 1e4 * float(np.sum((w * L) ** 2))
    sl = np.sqrt(lam)
    pairs = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]

    def fun(X):
        M = X[:9].reshape(3, 3)
        MMt = M @ M.T
        f = np.array([MMt[p, q] - (1.0 if p == q else 0.0) for p, q in pairs])
        return np.concatenate([A @ X + b, sl * f])

    def jac(X):
        M = X[:9].reshape(3, 3)
        Jf = np.zeros((6, 12))
        for j, (p, q) in enumerate(pairs):
            Jf[j, 3 * p : 3 * p + 3] += M[q]
            Jf[j, 3 * q : 3 * q + 3] += M[p]
        return np.concatenate([A, sl * Jf], axis=0)

    X0 = np.concatenate([R0.ravel(), t0])
    res = least_squares(
        fun, X0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=max_iter * 20
    )
    R = R_nearest_from_matrix(res.x[:9].reshape(3, 3))
    return R, res.x[9:].copy(), int(res.nfev), bool(res.status > 0), None


_REFINERS = {"manifold": _lm_manifold, "scipy": _scipy_manifold, "paper": _paper_lsq}


def normal_matrix(cons: EpochConstraints, pose: Pose, angle_sigma_rad: float, weights=None):
    """Gauss-Newton normal matrix of the weighted problem at ``pose``.

    Parameters
    ----------
    cons : EpochConstraints
    pose : Pose
    angle_sigma_rad : float
        Head-angle sd of rows without their own (``cons.angle_sigma_rad``), rad.
    weights : ndarray, shape (K,), optional
        >= 0, multiply each row's residual (0 removes the row).

    Returns
    -------
    H : ndarray, shape (6, 6)
        ``J_w^T J_w`` in ``(dphi, dt')``: left rotation increment about the
        receivers' centroid (rad, GCS axes) and translation (mm).
    M : ndarray, shape (6, 6)
        Maps ``(dphi, dt')`` to ``(dphi, dt)`` (increment of the pose's ``t_mm``).
    r_w : ndarray, shape (K,)
        Weighted residuals (``weights * distance / sigma``).
    w : ndarray, shape (K,)
        Noise weights ``1 / sigma_mm`` (without ``weights``).
    """
    K = len(cons)
    H, M = np.empty((6, 6)), np.empty((6, 6))
    rw, w = np.empty(K), np.empty(K)
    epoch_normal_kernel(
        *_kernel_inputs(cons, angle_sigma_rad, weights),
        np.ascontiguousarray(pose.R, dtype=np.float64),
        np.ascontiguousarray(pose.t_mm, dtype=np.float64),
        H,
        M,
        rw,
        w,
    )
    return H, M, rw, w


def solve_pose(
    cons: EpochConstraints,
    prior: Pose | None = None,
    method: str = "manifold",
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    scale_by_variance_factor: bool = False,
    max_iter: int = 50,
    xtol_mm: float = 1e-6,
    retry_chi: float = 10.0,
) -> PoseSolution:
    """Body pose BCS -> GCS of one epoch from its plane constraints.

    Parameters
    ----------
    cons : EpochConstraints
        The epoch's constraints (GCS planes, BCS receiver positions).
    prior : Pose, optional
        Starting pose (e.g. the previous epoch's solution: the real-time path);
        without it the linear initial value of section 3.3 is used.  If the
        refinement from the prior does not converge or fits badly (weighted RMS
        > ``retry_chi``) and the linear initial value is available, it is retried
        from the linear value and the better fit kept.
    method : {"manifold", "paper", "scipy"}
    angle_sigma_rad : float
        Head-angle standard deviation, rad (default 2 arcsec).
    scale_by_variance_factor : bool
        Multiply the covariance by the a-posteriori variance factor.
    max_iter : int
    xtol_mm : float
        Convergence: largest parameter step (rotation times body size) below this, mm.
    retry_chi : float

    Returns
    -------
    PoseSolution
        ``pose`` only when ``status == "ok"``.
    """
    if method not in _REFINERS:
        raise ValueError(f"unknown method '{method}' (use one of {METHODS})")
    K = len(cons)
    if K == 0:
        return _failed(STATUS_NO_DATA, cons, method, "no constraints at this epoch")
    starts = []
    if prior is not None:
        if K < MIN_CONSTRAINTS_PRIOR:
            return _failed(
                STATUS_TOO_FEW, cons, method, f"{K} constraints (< {MIN_CONSTRAINTS_PRIOR})"
            )
        starts.append(("prior", prior))
    elif K < MIN_CONSTRAINTS_LINEAR:
        return _failed(
            STATUS_TOO_FEW, cons, method, f"{K} constraints (< {MIN_CONSTRAINTS_LINEAR}, no prior)"
        )
    if prior is None and len(_used(cons.transmitter_index)) < 2:
        return _failed(
            STATUS_DEGENERATE,
            cons,
            method,
            "constraints from a single transmitter and no prior (its planes meet near its "
            "centre, so the linear initial value has a scale family; rule: >= 2 transmitters "
            "or a prior)",
        )
    best = None
    total_it = 0
    lin_status = None
    for attempt in range(2):
        if attempt == 0 and starts:
            start = prior
            used_prior = True
        else:
            if lin_status is not None:
                break
            start, lin_status = initial_pose_linear(cons)
            used_prior = False
            if start is None and lin_status == STATUS_DEGENERATE:
                start = initial_pose_from_points(cons)
            if start is None:
                if best is None:
                    return _failed(
                        lin_status,
                        cons,
                        method,
                        "linear initial value: " + lin_status.replace("_", " "),
                        total_it,
                    )
                break
        cand = _refined(method, cons, start, angle_sigma_rad, max_iter, xtol_mm)
        total_it += cand.iterations
        cand.used_prior = used_prior
        if (
            best is None
            or (cand.converged and not best.converged)
            or (cand.converged == best.converged and cand.cost < best.cost)
        ):
            best = cand
        chi = math.sqrt(cand.cost / K)
        if cand.converged and chi <= retry_chi:
            break
        if K < MIN_CONSTRAINTS_LINEAR:
            break
    used_prior = best.used_prior
    if best.rcond < RANK_TOL:
        return _failed(
            STATUS_DEGENERATE,
            cons,
            method,
            f"normal matrix rank-deficient (reciprocal condition {best.rcond:.1e})",
            total_it,
            used_prior,
        )
    if not best.converged:
        return _failed(
            STATUS_NOT_CONVERGED,
            cons,
            method,
            f"no convergence in {max_iter} iterations",
            total_it,
            used_prior,
        )
    cov = best.cov
    vf = best.cost / (K - 6) if K > 6 else float("nan")
    if scale_by_variance_factor and math.isfinite(vf):
        cov = cov * vf
    # the hot path of every static node: both frozen results are filled without their
    # per-field checks (the kernel's outputs are float64 arrays of the right shapes)
    pose = object.__new__(Pose)
    pose.__dict__.update(R=best.R, t_mm=best.t)
    sol = object.__new__(PoseSolution)
    sol.__dict__.update(
        status=STATUS_OK,
        pose=pose,
        cov_tangent=cov,
        rms_mm=math.sqrt(best.ssq / K),
        variance_factor=vf,
        n_constraints=K,
        n_receivers=len(best.rx_used),
        n_transmitters=len(best.tx_used),
        iterations=total_it,
        method=method,
        used_prior=used_prior,
        message="",
        receivers_used=best.rx_used,
        transmitters_used=best.tx_used,
    )
    return sol


class _Refined:
    """One refinement of :func:`solve_pose`: the pose, its cost, covariance and rank check."""

    __slots__ = (
        "R", "t", "iterations", "converged", "cost", "ssq", "rcond", "cov", "rx_used", "tx_used",
        "used_prior",
    )  # fmt: skip

    def __init__(self, R, t, cov, rx_used, tx_used, iterations, converged, cost, ssq, rcond):
        self.R, self.t, self.iterations, self.converged = R, t, int(iterations), bool(converged)
        self.cost, self.ssq, self.rcond, self.cov = float(cost), float(ssq), float(rcond), cov
        self.rx_used, self.tx_used = rx_used, tx_used
        self.used_prior = False


def _refined(method, cons, start, angle_sigma_rad, max_iter, xtol_mm) -> _Refined:
    """Refine from ``start``; the normal matrix, rank check and covariance at the result.

    ``manifold`` is one compiled call (:func:`dockpose.wmps.kernels.epoch_solve_kernel`);
    the other refiners go through :func:`normal_matrix` and the same covariance kernel.
    """
    refine = _REFINERS[method]
    if refine is _lm_manifold:
        return _Refined(
            *epoch_solve_kernel(
                *_kernel_inputs(cons, angle_sigma_rad, None),
                np.ascontiguousarray(start.R, dtype=np.float64),
                np.ascontiguousarray(start.t_mm, dtype=np.float64),
                int(max_iter),
                float(xtol_mm),
                np.ascontiguousarray(cons.receiver_index, dtype=np.int64),
                np.ascontiguousarray(cons.transmitter_index, dtype=np.int64),
            )
        )
    cov = np.empty((6, 6))
    R, t, it, converged, extras = refine(
        cons, start.R, start.t_mm, angle_sigma_rad, max_iter, xtol_mm
    )
    R, t = np.asarray(R, dtype=float), np.asarray(t, dtype=float)
    if extras is None:
        extras = normal_matrix(cons, Pose(R, t), angle_sigma_rad)
    H, M, rw, w = extras
    rcond = epoch_covariance_kernel(
        np.ascontiguousarray(H, dtype=np.float64), np.ascontiguousarray(M, dtype=np.float64), cov
    )
    e = rw / w
    return _Refined(
        R, t, cov, _used(cons.receiver_index), _used(cons.transmitter_index), it, converged,
        float(rw @ rw), float(e @ e), rcond,
    )  # fmt: skip
