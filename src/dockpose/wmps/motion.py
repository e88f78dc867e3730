"""Continuous-time pose estimation: pose and twist at a time node from hits around it.

Beyond paper 000 (which re-times scan angles, section 4): every constraint is
used at its own hit time, and the body pose at that time is the node pose
advanced by a short-window motion model.  With ``dt = t_hit - t_node``::

    u(dt)  = omega dt + 1/2 alpha dt^2                 (rad, GCS axes)
    R(dt)  = Exp(u(dt)) @ R_node                       (BCS -> GCS)
    p(dt)  = p_node + v dt + 1/2 a dt^2                (mm, body origin in GCS)
    residual = n_g . (R(dt) x_b + p(dt)) + d_g         (mm, point-to-plane)

``model="static"`` keeps only ``(R_node, p_node)`` (the cold start's
multi-start scan), ``"velocity"`` adds the
twist ``(omega, v)`` (constant over the window), ``"accel"`` adds
``(alpha, a)``.  ``"screw"`` has the parameters of ``"accel"``, but the
velocity turns with the body::

    p(dt)  = p_node + dt J(omega dt) v + 1/2 a dt^2    (J: the SO(3) left Jacobian)

which is exact for a constant twist (a vehicle driving a circle: the
translation of the polynomial model is off by ``|omega|^2 |v| dt^3 / 6``, 11 mm
at the ends of a 0.5 s window at 3 m/s and 69 deg/s), and equal to
``"accel"`` without rotation.  ``"jerk"`` adds the rates of the
acceleration and the angular acceleration (``u += zeta dt^3 / 6``, ``p += j
dt^3 / 6``; 24 parameters), fitted by its own kernel
(:func:`dockpose.wmps.kernels.node_fit_poly_kernel`).  The fit is
Gauss-Newton with Levenberg damping on a left perturbation of ``R_node``;
residuals are exact, the Jacobian is the first-order one in ``u`` (|u| is
milliradians over a window), so the fixed
point is the exact least-squares solution.

Initial values: the previous node's estimate advanced by its twist (tracking,
in :mod:`dockpose.wmps.pipeline`), or a cold start (:func:`fresh_fit`): each
receiver is located from its planes (>= 3 planes, i.e. >= 2 transmitters) and
the body points are fitted to those locations (Kabsch, through scipy's
``Rotation.align_vectors``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from dockpose.geometry.transforms import Pose
from dockpose.status import Status
from dockpose.wmps.kernels import node_fit_weighted_kernel

MODELS = {"static": 6, "velocity": 12, "accel": 18, "screw": 18, "jerk": 24}

STATUS_OK = Status.OK
STATUS_TOO_FEW = Status.TOO_FEW_CONSTRAINTS
STATUS_NO_INIT = Status.NO_INITIAL_VALUE
STATUS_NOT_CONVERGED = Status.NOT_CONVERGED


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
    std_tangent : ndarray, shape (6,)
        1-sigma of (rotation vector of the left perturbation, rad; position, mm),
        from the residual scatter and the Jacobian.
    status : str
    iterations : int
    cov_6x6 : ndarray, shape (6, 6)
        Covariance of the node pose, same parameters as ``std_tangent`` (the twist
        marginalised out); NaN when it cannot be computed.
    """

    pose: Pose | None
    omega_rad_s: np.ndarray
    v_mm_s: np.ndarray
    alpha_rad_s2: np.ndarray
    a_mm_s2: np.ndarray
    residual_rms_mm: float
    n_constraints: int
    std_tangent: np.ndarray
    status: str
    iterations: int = 0
    cov_6x6: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    zeta_rad_s3: np.ndarray = field(default_factory=lambda: np.zeros(3))
    j_mm_s3: np.ndarray = field(default_factory=lambda: np.zeros(3))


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

    The compiled :func:`dockpose.wmps.kernels.node_fit_weighted_kernel` (row
    weights, then :func:`~dockpose.wmps.kernels.node_fit_kernel`: Gauss-Newton
    with Levenberg damping on the model of the module docstring).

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
    model : {"static", "velocity", "accel", "screw", "jerk"}
    init_twist : ndarray, shape (6,) or (12,), optional
        Initial ``(omega_rad_s, v_mm_s)``, optionally followed by ``(alpha_rad_s2,
        a_mm_s2)`` (used by the models that have them: a tracked node starts
        from the last fit's whole motion).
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
        ``cov_6x6`` is ``inv(J^T J) * cost / dof`` over the rows used (the
        residual scatter, not a noise model); ``residual_rms_mm`` the RMS of
        the unweighted distances of the rows used.
    """
    npar = MODELS[model]
    x_b = np.ascontiguousarray(x_b_mm, dtype=np.float64).reshape(-1, 3)
    planes = np.ascontiguousarray(plane_gcs, dtype=np.float64).reshape(-1, 4)
    dt = np.ascontiguousarray(dt_s, dtype=np.float64).reshape(-1)
    C = len(dt)
    if weights is None:
        w_rows = np.ones(C)
        n_used = C
    else:
        w_rows = np.ascontiguousarray(weights, dtype=np.float64).reshape(-1)
        if len(w_rows) != C or np.any(w_rows < 0):
            raise ValueError(f"fit_node: {C} weights >= 0 expected")
        n_used = int(np.count_nonzero(w_rows > 0))
    if n_used < npar + 1:
        return _failed_fit(STATUS_TOO_FEW, n_used)
    R_node = np.ascontiguousarray(init.R, dtype=np.float64)
    p_node = np.ascontiguousarray(init.t_mm, dtype=np.float64)
    params = np.zeros(24 if model == "jerk" else 18)
    if init_twist is not None and model != "static":
        twist = np.asarray(init_twist, float).reshape(-1)
        k = min(len(twist), npar - 6)
        params[6 : 6 + k] = twist[:k]
    use_sweep = sweep_gcs is not None
    if use_sweep:
        sweep = np.ascontiguousarray(sweep_gcs, dtype=np.float64).reshape(-1, 3)
        offset = np.ascontiguousarray(sweep_offset_mm, dtype=np.float64).reshape(-1)
    else:
        sweep, offset = _NO_SWEEP, _NO_OFFSET
    cov = np.empty((6, 6))
    R, p, par, cost, it, converged, rms = node_fit_weighted_kernel(
        x_b, planes, dt, sweep, offset, use_sweep, w_rows, R_node, p_node, params, npar,
        int(max_iter), cov, model == "screw", model == "jerk",
    )  # fmt: skip
    dof = max(n_used - npar, 1)
    cov_6x6 = cov * (cost / dof)
    std_tangent = np.sqrt(np.clip(np.diag(cov_6x6), 0, None))
    status = STATUS_OK if converged else STATUS_NOT_CONVERGED
    return NodeFit(
        Pose(R, p),
        par[6:9],
        par[9:12],
        par[12:15],
        par[15:18],
        float(rms),
        n_used,
        std_tangent,
        status,
        int(it),
        cov_6x6,
        par[18:21].copy() if npar > 18 else np.zeros(3),
        par[21:24].copy() if npar > 18 else np.zeros(3),
    )


_NO_SWEEP = np.zeros((0, 3))
_NO_OFFSET = np.zeros(0)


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


def fresh_fit(x_all, x_b, planes, dt, rx, tx, pl, model, wkw, acceptable) -> NodeFit:
    """Fit a node without a prior: point-fix and linear starts, then a multi-start scan.

    ``acceptable(fit) -> bool`` says whether a fit is good enough to stop (the
    caller's chi-square gate); ``wkw`` are :func:`fit_node`'s weighting keywords.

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
    if acceptable(best):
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
