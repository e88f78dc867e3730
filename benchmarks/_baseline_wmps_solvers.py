"""Frozen baseline for the solver benchmarks: the numpy single-epoch LM and motion node fit.

This is a verbatim copy of ``dockpose.wmps.solve._Gram`` / ``_lm_manifold`` and
``dockpose.wmps.motion._residuals`` / ``_jacobian`` / ``fit_node`` as they were
at revision ce1f046, before they became the compiled kernels of
``dockpose.wmps.kernels``.  It lives here only so that
``bench_wmps_solve.py`` can time the kernels against it in the same process;
nothing in ``src/`` or ``tests/`` imports it.
"""

# ruff: noqa

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dposv as _dposv
from scipy.spatial.transform import Rotation

from dockpose.geometry.so3 import matrix_from_rotvec_kernel
from dockpose.geometry.transforms import Pose
from dockpose.wmps.motion import MODELS, STATUS_NOT_CONVERGED, STATUS_OK, STATUS_TOO_FEW, NodeFit
from dockpose.wmps.solve import MIN_RATE_MM_PER_RAD


def sigma_of_points(cons, x_gcs_mm, sigma_theta_rad):
    rate = np.abs(np.einsum("ij,ij->i", cons.sweep_gcs, x_gcs_mm) - cons.sweep_offset_mm)
    return sigma_theta_rad * np.maximum(rate, MIN_RATE_MM_PER_RAD)


_UPPER6 = np.triu(np.ones((6, 6), bool))
_EYE6 = np.eye(6)
_T_TEMPLATE = np.zeros((12, 6))
_T_TEMPLATE[9:, 3:] = np.eye(3)

# Generators of so(3): _SKEW[j] @ R = [e_j]x R
_SKEW = np.array(
    [
        [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
    ]
)


class _Gram:
    """The weighted epoch problem in the 13 homogeneous unknowns, reduced to 13 x 13.

    With the receivers' centroid ``c_b`` (``u = x_b - c_b``) and a reference GCS
    point ``t0`` (the centroid's position at the starting pose), the distance is
    linear: ``e = [n (x) u, n, d + n . t0] . [vec R, t', 1]`` with
    ``t' = R c_b + t - t0``.  ``A_w`` (K x 13, rows divided by the distance
    sigmas) is built once; the cost of any ``(R, t')`` is ``X^T N X`` with
    ``N = A_w^T A_w``, so LM iterations cost O(13^2), not O(K).  Centring keeps
    ``N`` well scaled.  The rotation increment is applied on the left with
    ``t'`` fixed, i.e. about the receivers' centroid.
    """

    __slots__ = ("A", "N", "N12", "T", "c_b", "t0", "w")

    def __init__(self, cons: EpochConstraints, R, t, w):
        xb = cons.points_bcs_mm
        n = cons.planes_gcs[:, :3]
        K = len(xb)
        self.w = w
        self.c_b = xb.sum(axis=0) / K
        self.t0 = R @ self.c_b + t
        nw = n * w[:, None]
        A = np.empty((K, 13))
        np.multiply(nw[:, :, None], (xb - self.c_b)[:, None, :], out=A[:, :9].reshape(K, 3, 3))
        A[:, 9:12] = nw
        A[:, 12] = (cons.planes_gcs[:, 3] + n @ self.t0) * w
        self.A = A
        self.N = A.T @ A
        self.N12 = self.N[:12, :12]
        self.T = _T_TEMPLATE.copy()  # d [vec R, t'] / d [dphi, dt']

    def pose(self, R, tp) -> Pose:
        return Pose(R, tp + self.t0 - R @ self.c_b)

    def hessian_gradient(self, R, NX):
        """Gauss-Newton ``H`` (6 x 6) and gradient ``g`` (6) in ``(dphi, dt')``."""
        T = self.T
        T[:9, :3] = (_SKEW @ R).reshape(3, 9).T  # d vec(R) / d dphi
        return T.T @ (self.N12 @ T), T.T @ NX[:12]

    def lever(self, R) -> np.ndarray:
        """``M`` with ``[dphi, dt] = M [dphi, dt']`` (``dt = dt' + [R c_b]x dphi``)."""
        M = _EYE6.copy()
        c0, c1, c2 = R @ self.c_b
        M[3, 1], M[3, 2] = -c2, c1
        M[4, 0], M[4, 2] = c2, -c0
        M[5, 0], M[5, 1] = -c1, c0
        return M


def _lm_manifold(cons, R, t, sigma_theta_rad, max_iter, xtol_mm):
    """Lean LM on ``(dphi, t')`` with the analytic Jacobian, on the 13 x 13 Gram matrix.

    Returns ``(R, t, iterations, converged, extras)``; ``extras`` is
    ``(H, M, r_w, w)`` at the solution: normal matrix in ``(dphi, dt')``, the map
    ``M`` to ``(dphi, dt)``, weighted residuals and weights (None unless converged).
    """
    w = 1.0 / sigma_of_points(cons, cons.points_bcs_mm @ R.T + t, sigma_theta_rad)
    gram = _Gram(cons, R, t, w)
    N = gram.N
    scale = float(np.abs(cons.points_bcs_mm - gram.c_b).max()) + 1.0
    X = np.empty(13)
    X[:9] = R.ravel()
    X[9:12] = 0.0
    X[12] = 1.0
    NX = N @ X
    cost = X @ NX
    tp = np.zeros(3)
    mu = 1e-6
    it = 0
    while it < max_iter:
        it += 1
        H, g = gram.hessian_gradient(R, NX)
        dH = H.diagonal().copy()
        while True:
            Hd = H.copy()
            Hd.flat[::7] += mu * dH
            _, delta, info = _dposv(Hd, g)
            if info != 0:  # not positive definite: rank-deficient geometry
                return R, gram.pose(R, tp).t_mm, it, False, None
            delta = -delta
            ad = np.abs(delta)
            step = max(ad[3:].max(), ad[:3].max() * scale)
            R_new = matrix_from_rotvec_kernel(np.ascontiguousarray(delta[:3])) @ R
            X_new = X.copy()
            X_new[:9] = R_new.ravel()
            X_new[9:12] = tp + delta[3:]
            NX_new = N @ X_new
            cost_new = X_new @ NX_new
            if cost_new <= cost or step < xtol_mm:
                accepted = cost_new <= cost
                if accepted:
                    R, X, NX, cost = R_new, X_new, NX_new, cost_new
                    tp = X[9:12].copy()
                    mu = max(mu * 0.1, 1e-12)
                # Converged: the step is below xtol, or it was an (almost undamped)
                # Gauss-Newton step whose nonlinear remainder, of the order of
                # |dphi|^2 * body size / 2, is below xtol / 2 (linear in t').
                quad = accepted and mu < 1e-4 and ad[:3].max() ** 2 * scale < xtol_mm
                if step < xtol_mm or quad:
                    pose = gram.pose(R, tp)
                    H, _ = gram.hessian_gradient(R, NX)
                    rw = gram.A @ X
                    return pose.R, pose.t_mm, it, True, (H, gram.lever(R), rw, w)
                break
            mu *= 10.0
            if mu > 1e10:
                return R, gram.pose(R, tp).t_mm, it, False, None
    return R, gram.pose(R, tp).t_mm, it, False, None


def _residuals(R_node, p_node, params, x_b, n_g, d_g, dt, model):
    """Residuals (C,), rotated body vectors ``y = R(dt) x_b`` (C, 3), ``Exp(u)^T n`` (C, 3)."""
    p = np.broadcast_to(p_node, (len(dt), 3)).copy()
    y0 = x_b @ R_node.T
    if model == "static":
        r = np.einsum("ci,ci->c", n_g, y0 + p) + d_g
        return r, y0, n_g, y0
    u = params[6:9] * dt[:, None]
    p += params[9:12] * dt[:, None]
    if model == "accel":
        u += 0.5 * params[12:15] * dt[:, None] ** 2
        p += 0.5 * params[15:18] * dt[:, None] ** 2
    rot = Rotation.from_rotvec(u)
    y = rot.apply(y0)
    r = np.einsum("ci,ci->c", n_g, y + p) + d_g
    return r, y, rot.apply(n_g, inverse=True), y0


def _jacobian(y, nb, y0, n_g, dt, model):
    """Columns: node rotation (exact), node position, then twist (first order in u)."""
    cols = [np.cross(y0, nb), n_g]
    if model != "static":
        yxn = np.cross(y, n_g)
        cols += [yxn * dt[:, None], n_g * dt[:, None]]
    if model == "accel":
        h = 0.5 * dt[:, None] ** 2
        cols += [yxn * h, n_g * h]
    return np.concatenate(cols, axis=1)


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
) -> NodeFit:
    """Fit pose (and twist) at one node to its plane constraints.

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
    sweep_gcs, sweep_offset_mm : ndarray, shapes (C, 3) and (C,), optional
        ``axis x n`` and ``(axis x n) . centre`` of each row: when given, each
        row is weighted by ``1 / |sweep . x_g - offset|`` (its distance noise
        per rad of head-angle noise at the initial pose), the maximum-likelihood
        weighting for equal angle noise on every hit.

    Returns
    -------
    NodeFit
    """
    npar = MODELS[model]
    x_b = np.asarray(x_b_mm, float)
    n_g = np.asarray(plane_gcs, float)[:, :3]
    d_g = np.asarray(plane_gcs, float)[:, 3]
    dt = np.asarray(dt_s, float)
    zeros = np.zeros(3)
    if len(dt) < npar + 1:
        return NodeFit(
            None, zeros, zeros, zeros, zeros, np.nan, len(dt), np.full(6, np.nan), STATUS_TOO_FEW
        )
    R_node = init.R.copy()
    p_node = init.t_mm.copy()
    params = np.zeros(npar)
    if init_twist is not None and model != "static":
        params[6:12] = np.asarray(init_twist, float)
    if sweep_gcs is not None:
        xg0 = x_b @ R_node.T + p_node
        lever = np.abs(np.einsum("ci,ci->c", sweep_gcs, xg0) - sweep_offset_mm)
        w = 1.0 / np.maximum(lever, 1.0)
        w = w / np.sqrt(np.mean(w**2))  # keep the residual scale in mm on average
        n_g = n_g * w[:, None]
        d_g = d_g * w
    else:
        w = np.ones(len(dt))
    r, y, nb, y0 = _residuals(R_node, p_node, params, x_b, n_g, d_g, dt, model)
    cost = float(r @ r)
    mu = 1e-9
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        J = _jacobian(y, nb, y0, n_g, dt, model)
        JtJ = J.T @ J
        g = J.T @ r
        diag = np.diag(JtJ).copy()
        diag[diag <= 0] = 1.0
        accepted = False
        for _ in range(12):
            try:
                step = -np.linalg.solve(JtJ + mu * np.diag(diag), g)
            except np.linalg.LinAlgError:
                mu *= 100.0
                continue
            R_try = Rotation.from_rotvec(step[0:3]).as_matrix() @ R_node
            p_try = p_node + step[3:6]
            par_try = params.copy()
            par_try[6:] += step[6:]
            r_try, y_try, nb_try, y0_try = _residuals(
                R_try, p_try, par_try, x_b, n_g, d_g, dt, model
            )
            cost_try = float(r_try @ r_try)
            if cost_try <= cost * (1 + 1e-12) or cost < 1e-18:
                accepted = True
                break
            if cost_try <= cost * (1 + 1e-9) and np.linalg.norm(step[3:6]) < 1e-5:
                # no decrease left at the optimum (the twist Jacobian is first order)
                converged = True
                break
            mu = max(mu * 10.0, 1e-6)
        if not accepted:
            break
        R_node, p_node, params = R_try, p_try, par_try
        gain = cost - cost_try
        r, y, nb, y0, cost = r_try, y_try, nb_try, y0_try, cost_try
        mu = max(mu / 10.0, 1e-12)
        small = np.linalg.norm(step[0:3]) < 1e-10 and np.linalg.norm(step[3:6]) < 1e-7
        if small or gain <= 1e-10 * cost:
            converged = True
            break
    # a stalled step at the exact optimum is convergence too
    J = _jacobian(y, nb, y0, n_g, dt, model)
    if not converged:
        converged = bool(np.linalg.norm(J.T @ r) <= 1e-9 * max(1.0, np.linalg.norm(J) ** 2))
    dof = max(len(r) - npar, 1)
    sigma2 = cost / dof
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
        cov6 = cov[:6, :6].copy()
        std6 = np.sqrt(np.clip(np.diag(cov6), 0, None))
    except np.linalg.LinAlgError:
        cov6 = np.full((6, 6), np.nan)
        std6 = np.full(6, np.nan)
    full = np.zeros(18)
    full[:npar] = params
    rms = float(np.sqrt(np.mean((r / w) ** 2)))  # unweighted, mm
    status = STATUS_OK if converged else STATUS_NOT_CONVERGED
    return NodeFit(
        Pose(R_node, p_node),
        full[6:9].copy(),
        full[9:12].copy(),
        full[12:15].copy(),
        full[15:18].copy(),
        rms,
        len(r),
        std6,
        status,
        it,
        cov6,
    )
