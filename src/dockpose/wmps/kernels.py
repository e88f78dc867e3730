"""Compiled inner loops of the wMPS solvers: the single-epoch LM and the motion node fit.

Both are the real-time path (one call per node, thousands per second), so they
are numba kernels (rules: docs/DEVELOPING.md).  They are the only
implementation; :func:`dockpose.wmps.solve.solve_pose` and
:func:`dockpose.wmps.motion.fit_node` wrap them and document the models.

Epoch problem (:mod:`dockpose.wmps.solve`): constraint ``k`` says receiver
``x_b[k]`` (BCS, mm) lies on the GCS plane ``(n_k, d_k)`` (unit normal); its
distance ``e_k = n_k . (R x_b[k] + t) + d_k`` (mm) is divided by its noise
``sigma_k = sigma_theta[k] * max(|sweep_k . x_g - offset_k|, 1 mm/rad)``
evaluated at the starting pose, and multiplied by ``weights[k]`` (0 removes
the constraint).  With the receivers' centroid ``c_b`` and ``t0 = R0 c_b +
t0`` the weighted distance is linear in ``X = [vec R, t', 1]`` (``t' = R c_b
+ t - t0``): ``A X`` with ``A`` (K x 13) built once, so every LM iteration
works on the 13 x 13 Gram matrix ``N = A^T A``.  The rotation increment is
applied on the left, ``R <- Exp(dphi) R`` (GCS axes), about the centroid.

Node problem (:mod:`dockpose.wmps.motion`): parameters ``[dphi, p, omega, v,
alpha, a]`` (6, 12 or 18 of them), residual ``n . (Exp(u) R x_b + p + v dt +
a dt^2 / 2) + d`` with ``u = omega dt + alpha dt^2 / 2``, each row multiplied
by its weight.  :func:`node_fit_poly_kernel` (the ``jerk`` model): the same
polynomials one order higher, ``[..., zeta, j]`` (24), without the screw option.

The 6 x 6 and 18 x 18 Cholesky solves use the shared compiled factor and
solve of :mod:`dockpose.geometry.linalg_kernels` (numba's LAPACK wrappers
would cost compile time and a call each); the inverse from a factor is here.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dockpose.geometry.linalg_kernels import cholesky_kernel, cholesky_solve_kernel
from dockpose.geometry.so3 import (
    matrix_from_rotvec_kernel,
    rodrigues_coefficients_kernel,
    rotate_by_rotvec_kernel,
)

MIN_RATE_MM_PER_RAD = 1.0


# --------------------------------------------------------------------------- linear algebra


@njit(cache=True, nogil=True)
def cholesky_inverse_kernel(L, out):
    """``(L L^T)^-1`` into ``out`` (n x n)."""
    n = L.shape[0]
    e = np.zeros(n)
    col = np.empty(n)
    for j in range(n):
        for i in range(n):
            e[i] = 0.0
        e[j] = 1.0
        cholesky_solve_kernel(L, e, col)
        for i in range(n):
            out[i, j] = col[i]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _matmul_kernel(A, B, out, n, m, k, b_transposed):
    """``out[:n, :m] = A[:n, :k] @ B[:k, :m]`` (or ``@ B[:m, :k].T`` when ``b_transposed``)."""
    for i in range(n):
        for j in range(m):
            s = 0.0
            for q in range(k):
                s += A[i, q] * (B[j, q] if b_transposed else B[q, j])
            out[i, j] = s


# --------------------------------------------------------------------------- epoch problem


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _epoch_gram_kernel(planes, xb, w, R, t, A, N, c_b, t0):
    """Fill ``A`` (K x 13, weighted rows), ``N = A^T A``, the centroid and ``t0``."""
    K = xb.shape[0]
    for j in range(3):
        s = 0.0
        for k in range(K):
            s += xb[k, j]
        c_b[j] = s / K
    for i in range(3):
        t0[i] = t[i] + R[i, 0] * c_b[0] + R[i, 1] * c_b[1] + R[i, 2] * c_b[2]
    for k in range(K):
        wk = w[k]
        u0, u1, u2 = xb[k, 0] - c_b[0], xb[k, 1] - c_b[1], xb[k, 2] - c_b[2]
        nt = 0.0
        for i in range(3):
            ni = planes[k, i] * wk
            A[k, 3 * i] = ni * u0
            A[k, 3 * i + 1] = ni * u1
            A[k, 3 * i + 2] = ni * u2
            A[k, 9 + i] = ni
            nt += planes[k, i] * t0[i]
        A[k, 12] = (planes[k, 3] + nt) * wk
    # N = A^T A, row by row (each row of A stays in cache), upper triangle then mirrored
    for a in range(13):
        for b in range(a, 13):
            N[a, b] = 0.0
    for k in range(K):
        for a in range(13):
            ra = A[k, a]
            for b in range(a, 13):
                N[a, b] += ra * A[k, b]
    for a in range(13):
        for b in range(a + 1, 13):
            N[b, a] = N[a, b]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _noise_weights_kernel(planes, xb, sweep, offset, sigma_rows, sigma_rad, R, t, w_noise):
    """``1 / sigma_k`` of every constraint at pose ``(R, t)`` (module docstring).

    The head-angle sd is ``sigma_rows[k]``, or ``sigma_rad`` when ``sigma_rows`` is empty.
    """
    own = len(sigma_rows) > 0
    for k in range(xb.shape[0]):
        rate = -offset[k]
        for i in range(3):
            xg = t[i] + R[i, 0] * xb[k, 0] + R[i, 1] * xb[k, 1] + R[i, 2] * xb[k, 2]
            rate += sweep[k, i] * xg
        rate = abs(rate)
        if rate < MIN_RATE_MM_PER_RAD:
            rate = MIN_RATE_MM_PER_RAD
        w_noise[k] = 1.0 / ((sigma_rows[k] if own else sigma_rad) * rate)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _epoch_hessian_kernel(N, R, NX, H, g):
    """Gauss-Newton ``H`` (6 x 6) and gradient ``g`` in ``(dphi, dt')`` at ``R``."""
    # D[j] = d vec(R) / d dphi_j = vec([e_j]x R)
    D = np.empty((3, 9))
    for c in range(3):
        r0, r1, r2 = R[0, c], R[1, c], R[2, c]
        # [e_0]x R: rows (0, -R2, R1); [e_1]x R: (R2, 0, -R0); [e_2]x R: (-R1, R0, 0)
        D[0, c], D[0, 3 + c], D[0, 6 + c] = 0.0, -r2, r1
        D[1, c], D[1, 3 + c], D[1, 6 + c] = r2, 0.0, -r0
        D[2, c], D[2, 3 + c], D[2, 6 + c] = -r1, r0, 0.0
    ND = np.empty((12, 3))
    _matmul_kernel(N, D, ND, 12, 3, 9, True)  # N[:12, :9] D^T
    DND = np.empty((3, 3))
    _matmul_kernel(D, ND, DND, 3, 3, 9, False)  # D N[:9, :9] D^T
    for a in range(3):
        for b in range(3):
            H[a, b] = DND[a, b]
        for b in range(3):
            H[a, 3 + b] = ND[9 + b, a]
            H[3 + b, a] = ND[9 + b, a]
        s = 0.0
        for m in range(9):
            s += D[a, m] * NX[m]
        g[a] = s
    for a in range(3):
        for b in range(3):
            H[3 + a, 3 + b] = N[9 + a, 9 + b]
        g[3 + a] = NX[9 + a]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _epoch_lever_kernel(R, c_b, M):
    """``M`` with ``[dphi, dt] = M [dphi, dt']`` (``dt = dt' + [R c_b]x dphi``)."""
    for i in range(6):
        for j in range(6):
            M[i, j] = 1.0 if i == j else 0.0
    c0 = R[0, 0] * c_b[0] + R[0, 1] * c_b[1] + R[0, 2] * c_b[2]
    c1 = R[1, 0] * c_b[0] + R[1, 1] * c_b[1] + R[1, 2] * c_b[2]
    c2 = R[2, 0] * c_b[0] + R[2, 1] * c_b[1] + R[2, 2] * c_b[2]
    M[3, 1], M[3, 2] = -c2, c1
    M[4, 0], M[4, 2] = c2, -c0
    M[5, 0], M[5, 1] = -c1, c0


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _epoch_origin_kernel(X, t0, R, c_b, t_out):
    """Body origin ``t = t' + t0 - R c_b``."""
    for i in range(3):
        t_out[i] = X[9 + i] + t0[i]
        for j in range(3):
            t_out[i] -= R[i, j] * c_b[j]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _unknowns_at_kernel(R):
    """``X = [vec R, t' = 0, 1]``: the 13 homogeneous unknowns at rotation ``R``."""
    X = np.zeros(13)
    for i in range(3):
        for j in range(3):
            X[3 * i + j] = R[i, j]
    X[12] = 1.0
    return X


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _matvec13_kernel(N, X, NX):
    cost = 0.0
    for a in range(13):
        s = 0.0
        for b in range(13):
            s += N[a, b] * X[b]
        NX[a] = s
        cost += X[a] * s
    return cost


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _epoch_setup_kernel(planes, xb, sweep, offset, sigma_rows, sigma_rad, weights, R, t):
    K = xb.shape[0]
    w_noise = np.empty(K)
    _noise_weights_kernel(planes, xb, sweep, offset, sigma_rows, sigma_rad, R, t, w_noise)
    w = np.empty(K)
    weighted = len(weights) > 0
    for k in range(K):
        w[k] = w_noise[k] * weights[k] if weighted else w_noise[k]
    A = np.empty((K, 13))
    N = np.empty((13, 13))
    c_b = np.empty(3)
    t0 = np.empty(3)
    _epoch_gram_kernel(planes, xb, w, R, t, A, N, c_b, t0)
    return w_noise, A, N, c_b, t0


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _epoch_outputs_kernel(A, N, X, NX, R, c_b, H, M, rw):
    g = np.empty(6)
    _epoch_hessian_kernel(N, R, NX, H, g)
    _epoch_lever_kernel(R, c_b, M)
    for k in range(A.shape[0]):
        s = 0.0
        for a in range(13):
            s += A[k, a] * X[a]
        rw[k] = s


@njit(cache=True, nogil=True)
def epoch_normal_kernel(
    planes, xb, sweep, offset, sigma_rows, sigma_rad, weights, R, t, H, M, rw, w_noise
):
    """Normal matrix ``H`` (6 x 6, ``(dphi, dt')``), lever map ``M``, weighted residuals at a pose.

    Outputs are written into ``H``, ``M`` (6 x 6), ``rw`` and ``w_noise`` (K,).
    """
    wn, A, N, c_b, _ = _epoch_setup_kernel(
        planes, xb, sweep, offset, sigma_rows, sigma_rad, weights, R, t
    )
    X = _unknowns_at_kernel(R)
    NX = np.empty(13)
    _matvec13_kernel(N, X, NX)
    _epoch_outputs_kernel(A, N, X, NX, R, c_b, H, M, rw)
    for k in range(len(wn)):
        w_noise[k] = wn[k]


@njit(cache=True, nogil=True)
def epoch_lm_kernel(
    planes,
    xb,
    sweep,
    offset,
    sigma_rows,
    sigma_rad,
    weights,
    R0,
    t0_in,
    max_iter,
    xtol_mm,
    H,
    M,
    rw,
    w_noise,
):
    """Levenberg-Marquardt on ``(dphi, t')`` from ``(R0, t0_in)`` on the 13 x 13 Gram matrix.

    Parameters
    ----------
    planes : (K, 4) GCS planes, unit normals; xb : (K, 3) BCS points, mm
    sweep : (K, 3); offset : (K,)  -- distance per rad of head angle (module docstring)
    sigma_rows : (K,) head-angle sd of each row, rad, or empty: ``sigma_rad`` for all
    sigma_rad : float; weights : (K,) >= 0, or empty (all 1)
    R0 : (3, 3); t0_in : (3,) starting pose; max_iter : int; xtol_mm : float
    H, M : (6, 6) outputs; rw : (K,) output (weighted residuals); w_noise : (K,) output

    Returns
    -------
    R : (3, 3); t : (3,); iterations : int; converged : bool
        ``H``, ``M``, ``rw``, ``w_noise`` hold the solution's normal matrix in
        ``(dphi, dt')``, the map to ``(dphi, dt)``, the weighted residuals and
        ``1 / sigma_k`` only when converged.
    """
    wn, A, N, c_b, t0 = _epoch_setup_kernel(
        planes, xb, sweep, offset, sigma_rows, sigma_rad, weights, R0, t0_in
    )
    for k in range(len(wn)):
        w_noise[k] = wn[k]
    K = xb.shape[0]
    scale = 0.0
    for k in range(K):
        for j in range(3):
            v = abs(xb[k, j] - c_b[j])
            if v > scale:
                scale = v
    scale += 1.0
    R = np.empty((3, 3))
    R_new = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = R0[i, j]
    X = _unknowns_at_kernel(R)
    NX = np.empty(13)
    cost = _matvec13_kernel(N, X, NX)
    X_new = np.empty(13)
    NX_new = np.empty(13)
    Hk = np.empty((6, 6))
    Hd = np.empty((6, 6))
    L = np.empty((6, 6))
    g = np.empty(6)
    delta = np.empty(6)
    dphi = np.empty(3)
    t_out = np.empty(3)
    mu = 1e-6
    it = 0
    failed = False
    while it < max_iter and not failed:
        it += 1
        _epoch_hessian_kernel(N, R, NX, Hk, g)
        while True:
            for a in range(6):
                for b in range(6):
                    Hd[a, b] = Hk[a, b]
                Hd[a, a] += mu * Hk[a, a]
            if not cholesky_kernel(Hd, L):  # not positive definite: rank-deficient geometry
                failed = True
                break
            cholesky_solve_kernel(L, g, delta)
            amax_t = 0.0
            amax_r = 0.0
            for a in range(3):
                delta[a] = -delta[a]
                delta[3 + a] = -delta[3 + a]
                amax_r = max(amax_r, abs(delta[a]))
                amax_t = max(amax_t, abs(delta[3 + a]))
                dphi[a] = delta[a]
            step = max(amax_t, amax_r * scale)
            E = matrix_from_rotvec_kernel(dphi)
            _matmul_kernel(E, R, R_new, 3, 3, 3, False)
            for i in range(3):
                for j in range(3):
                    X_new[3 * i + j] = R_new[i, j]
                X_new[9 + i] = X[9 + i] + delta[3 + i]
            X_new[12] = 1.0
            cost_new = _matvec13_kernel(N, X_new, NX_new)
            if cost_new <= cost or step < xtol_mm:
                accepted = cost_new <= cost
                if accepted:
                    for i in range(3):
                        for j in range(3):
                            R[i, j] = R_new[i, j]
                    for a in range(13):
                        X[a] = X_new[a]
                        NX[a] = NX_new[a]
                    cost = cost_new
                    mu = max(mu * 0.1, 1e-12)
                # Converged: the step is below xtol, or it was an (almost undamped)
                # Gauss-Newton step whose nonlinear remainder, of the order of
                # |dphi|^2 * body size / 2, is below xtol / 2 (linear in t').
                quad = accepted and mu < 1e-4 and amax_r * amax_r * scale < xtol_mm
                if step < xtol_mm or quad:
                    _epoch_outputs_kernel(A, N, X, NX, R, c_b, H, M, rw)
                    _epoch_origin_kernel(X, t0, R, c_b, t_out)
                    return R, t_out, it, True
                break
            mu *= 10.0
            if mu > 1e10:
                failed = True
                break
    _epoch_origin_kernel(X, t0, R, c_b, t_out)
    return R, t_out, it, False


# --------------------------------------------------------------------------- node problem


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def left_jacobian_coefficients_kernel(th2):
    """``((1 - cos th) / th^2, (th - sin th) / th^3)`` for ``th2 = th^2``: the SO(3) left
    Jacobian ``J(phi) v = v + c1 (phi x v) + c2 (phi x (phi x v))``."""
    a, b = rodrigues_coefficients_kernel(th2)
    if th2 < 1e-8:
        return b, 1.0 / 6.0 - th2 / 120.0
    return b, (1.0 - a) / th2


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _node_residuals_kernel(R_node, p_node, params, npar, screw, x_b, n_g, d_g, dt, r, y, nb, y0):
    """Residuals ``r`` (C,), ``y = Exp(u) R x_b``, ``nb = Exp(u)^T n``, ``y0 = R x_b``; cost.

    ``screw``: the velocity turns with the body, ``p += dt J(omega dt) v``
    (``J`` the SO(3) left Jacobian; exact for a constant twist, e.g. a vehicle
    on a circle), instead of ``p += v dt``.
    """
    u = np.empty(3)
    cost = 0.0
    for c in range(len(dt)):
        h = dt[c]
        q = 0.5 * h * h
        for i in range(3):
            y0[c, i] = (
                R_node[i, 0] * x_b[c, 0] + R_node[i, 1] * x_b[c, 1] + R_node[i, 2] * x_b[c, 2]
            )
        p0, p1, p2 = p_node[0], p_node[1], p_node[2]
        if npar == 6:
            for i in range(3):
                y[c, i] = y0[c, i]
                nb[c, i] = n_g[c, i]
        else:
            for i in range(3):
                u[i] = params[6 + i] * h
            if screw:
                c1, c2 = left_jacobian_coefficients_kernel(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
                jx, jy, jz = rotate_by_rotvec_kernel(
                    c1, c2, u[0], u[1], u[2], params[9], params[10], params[11]
                )
                p0 += jx * h
                p1 += jy * h
                p2 += jz * h
            else:
                p0 += params[9] * h
                p1 += params[10] * h
                p2 += params[11] * h
            if npar == 18:
                for i in range(3):
                    u[i] += 0.5 * params[12 + i] * h * h
                p0 += params[15] * q
                p1 += params[16] * q
                p2 += params[17] * q
            ca, cb = rodrigues_coefficients_kernel(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
            y[c, 0], y[c, 1], y[c, 2] = rotate_by_rotvec_kernel(
                ca, cb, u[0], u[1], u[2], y0[c, 0], y0[c, 1], y0[c, 2]
            )
            nb[c, 0], nb[c, 1], nb[c, 2] = rotate_by_rotvec_kernel(
                ca, cb, -u[0], -u[1], -u[2], n_g[c, 0], n_g[c, 1], n_g[c, 2]
            )
        rc = n_g[c, 0] * (y[c, 0] + p0) + n_g[c, 1] * (y[c, 1] + p1) + n_g[c, 2] * (y[c, 2] + p2)
        rc += d_g[c]
        r[c] = rc
        cost += rc * rc
    return cost


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _gram_kernel(J, npar, JtJ):
    """``JtJ = J[:, :npar]^T J[:, :npar]``, each entry summed over the rows in their order.

    Row by row, ``JtJ[a, b] += J[c, a] J[c, b]`` in order of ``c``, the upper
    triangle only, mirrored at the end (``ja jb == jb ja``: exactly symmetric, and
    each entry the same sum as a loop over the whole matrix row by row).  Four rows
    per pass over the triangle: one load and store of an entry per four products,
    and a loop over ``b`` the compiler vectorises (four times faster than one row
    per pass).
    """
    C = J.shape[0]
    acc = np.zeros((npar, npar))  # not JtJ itself: a local array the compiler sees unaliased
    c = 0
    while c + 4 <= C:
        for a in range(npar):
            j0, j1, j2, j3 = J[c, a], J[c + 1, a], J[c + 2, a], J[c + 3, a]
            for b in range(a, npar):
                s = acc[a, b]
                s += j0 * J[c, b]
                s += j1 * J[c + 1, b]
                s += j2 * J[c + 2, b]
                s += j3 * J[c + 3, b]
                acc[a, b] = s
        c += 4
    while c < C:
        for a in range(npar):
            ja = J[c, a]
            for b in range(a, npar):
                acc[a, b] += ja * J[c, b]
        c += 1
    for a in range(npar):
        for b in range(a, npar):
            JtJ[a, b] = acc[a, b]
            JtJ[b, a] = acc[a, b]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _node_normal_kernel(y, nb, y0, n_g, dt, r, npar, params, screw, JtJ, g, J):
    """``J^T J`` and ``J^T r``; columns: node rotation (exact), position, twist (first order).

    ``J`` (C, >= npar): work space, gets the Jacobian.  Returns the squared
    Frobenius norm of ``J``.
    """
    for a in range(npar):
        g[a] = 0.0
    fro = 0.0
    for c in range(len(dt)):
        jrow = J[c]
        # y0 x nb, n
        jrow[0] = y0[c, 1] * nb[c, 2] - y0[c, 2] * nb[c, 1]
        jrow[1] = y0[c, 2] * nb[c, 0] - y0[c, 0] * nb[c, 2]
        jrow[2] = y0[c, 0] * nb[c, 1] - y0[c, 1] * nb[c, 0]
        jrow[3], jrow[4], jrow[5] = n_g[c, 0], n_g[c, 1], n_g[c, 2]
        if npar > 6:
            h = dt[c]
            yx0 = y[c, 1] * n_g[c, 2] - y[c, 2] * n_g[c, 1]
            yx1 = y[c, 2] * n_g[c, 0] - y[c, 0] * n_g[c, 2]
            yx2 = y[c, 0] * n_g[c, 1] - y[c, 1] * n_g[c, 0]
            jrow[6], jrow[7], jrow[8] = yx0 * h, yx1 * h, yx2 * h
            if screw:
                # d/dv: h J(omega h)^T n; d/domega of the turning velocity, first order:
                # (h^2 / 2) v x n
                wx, wy, wz = params[6] * h, params[7] * h, params[8] * h
                c1, c2 = left_jacobian_coefficients_kernel(wx * wx + wy * wy + wz * wz)
                jx, jy, jz = rotate_by_rotvec_kernel(
                    c1, c2, -wx, -wy, -wz, n_g[c, 0], n_g[c, 1], n_g[c, 2]
                )
                jrow[9], jrow[10], jrow[11] = jx * h, jy * h, jz * h
                q2 = 0.5 * h * h
                vx, vy, vz = params[9], params[10], params[11]
                jrow[6] += q2 * (vy * n_g[c, 2] - vz * n_g[c, 1])
                jrow[7] += q2 * (vz * n_g[c, 0] - vx * n_g[c, 2])
                jrow[8] += q2 * (vx * n_g[c, 1] - vy * n_g[c, 0])
            else:
                jrow[9], jrow[10], jrow[11] = n_g[c, 0] * h, n_g[c, 1] * h, n_g[c, 2] * h
            if npar > 12:
                q = 0.5 * h * h
                jrow[12], jrow[13], jrow[14] = yx0 * q, yx1 * q, yx2 * q
                jrow[15], jrow[16], jrow[17] = n_g[c, 0] * q, n_g[c, 1] * q, n_g[c, 2] * q
        rc = r[c]
        for a in range(npar):
            ja = jrow[a]
            g[a] += ja * rc
            fro += ja * ja
    _gram_kernel(J, npar, JtJ)
    return fro


@njit(cache=True, nogil=True)
def node_fit_kernel(x_b, n_g, d_g, dt, R0, p0, params0, npar, max_iter, cov6, screw=False):
    """Gauss-Newton with Levenberg damping for one node (module docstring).

    Parameters
    ----------
    x_b : (C, 3) receivers, BCS, mm; n_g : (C, 3), d_g : (C,) weighted planes
    dt : (C,) row time minus node time, s
    R0 : (3, 3), p0 : (3,) initial node pose; params0 : (18,) initial parameters
        (entries 6.. are the twist and its rate)
    npar : int, 6 (static), 12 (velocity) or 18 (accel)
    max_iter : int
    cov6 : (6, 6) output: ``inv(J^T J)[:6, :6]`` (unscaled), NaN if singular
    screw : bool
        The velocity turns with the body (``_node_residuals_kernel``).

    Returns
    -------
    R : (3, 3); p : (3,); params : (18,); r : (C,) weighted residuals at the solution
    cost : float; iterations : int; converged : bool
    """
    return _node_lm_kernel(x_b, n_g, d_g, dt, R0, p0, params0, npar, max_iter, cov6, screw, False)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _node_lm_kernel(x_b, n_g, d_g, dt, R0, p0, params0, npar, max_iter, cov6, screw, jerk):
    """The Levenberg-Marquardt loop of :func:`node_fit_kernel` and
    :func:`node_fit_poly_kernel`: the residuals and normal equations of the
    accel/screw model (``_node_residuals_kernel``) or, with ``jerk``, of the
    cubic one (``_poly_residuals_kernel``); ``params0`` of length 18 or 24.
    """
    C = len(dt)
    r = np.empty(C)
    y = np.empty((C, 3))
    nb = np.empty((C, 3))
    y0 = np.empty((C, 3))
    r_try = np.empty(C)
    y_try = np.empty((C, 3))
    nb_try = np.empty((C, 3))
    y0_try = np.empty((C, 3))
    R = np.empty((3, 3))
    R_try = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = R0[i, j]
    p = np.empty(3)
    p_try = np.empty(3)
    for i in range(3):
        p[i] = p0[i]
    NP = len(params0)  # 18, or 24 for the jerk model
    par = np.empty(NP)
    par_try = np.empty(NP)
    for i in range(NP):
        par[i] = params0[i]
    JtJ = np.empty((npar, npar))
    Hd = np.empty((npar, npar))
    L = np.empty((npar, npar))
    g = np.empty(npar)
    step = np.empty(npar)
    diag = np.empty(npar)
    w3 = np.empty(3)
    Jw = np.empty((C, 18))  # the Jacobian (_node_normal_kernel's work space)
    if jerk:
        cost = _poly_residuals_kernel(R, p, par, npar, x_b, n_g, d_g, dt, r, y, nb, y0)
    else:
        cost = _node_residuals_kernel(R, p, par, npar, screw, x_b, n_g, d_g, dt, r, y, nb, y0)
    mu = 1e-9
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        if jerk:
            _poly_normal_kernel(y, nb, y0, n_g, dt, r, npar, JtJ, g)
        else:
            _node_normal_kernel(y, nb, y0, n_g, dt, r, npar, par, screw, JtJ, g, Jw)
        for a in range(npar):
            diag[a] = JtJ[a, a] if JtJ[a, a] > 0 else 1.0
        accepted = False
        cost_try = cost
        for _ in range(12):
            for a in range(npar):
                for b in range(npar):
                    Hd[a, b] = JtJ[a, b]
                Hd[a, a] += mu * diag[a]
            if not cholesky_kernel(Hd, L):
                mu *= 100.0
                continue
            cholesky_solve_kernel(L, g, step)
            for a in range(npar):
                step[a] = -step[a]
            for i in range(3):
                w3[i] = step[i]
            E = matrix_from_rotvec_kernel(w3)
            _matmul_kernel(E, R, R_try, 3, 3, 3, False)
            for i in range(3):
                p_try[i] = p[i] + step[3 + i]
            for i in range(NP):
                par_try[i] = par[i]
            for a in range(6, npar):
                par_try[a] += step[a]
            if jerk:
                cost_try = _poly_residuals_kernel(
                    R_try, p_try, par_try, npar, x_b, n_g, d_g, dt, r_try, y_try, nb_try, y0_try
                )
            else:
                cost_try = _node_residuals_kernel(
                    R_try, p_try, par_try, npar, screw, x_b, n_g, d_g, dt, r_try, y_try, nb_try,
                    y0_try,
                )  # fmt: skip
            if cost_try <= cost * (1 + 1e-12) or cost < 1e-18:
                accepted = True
                break
            sp = (step[3] ** 2 + step[4] ** 2 + step[5] ** 2) ** 0.5
            if cost_try <= cost * (1 + 1e-9) and sp < 1e-5:
                # no decrease left at the optimum (the twist Jacobian is first order)
                converged = True
                break
            mu = max(mu * 10.0, 1e-6)
        if not accepted:
            break
        for i in range(3):
            p[i] = p_try[i]
            for j in range(3):
                R[i, j] = R_try[i, j]
        for i in range(NP):
            par[i] = par_try[i]
        gain = cost - cost_try
        # the trial's rows become the current ones (buffers swapped, not copied)
        r, r_try = r_try, r
        y, y_try = y_try, y
        nb, nb_try = nb_try, nb
        y0, y0_try = y0_try, y0
        cost = cost_try
        mu = max(mu / 10.0, 1e-12)
        sr = (step[0] ** 2 + step[1] ** 2 + step[2] ** 2) ** 0.5
        sp = (step[3] ** 2 + step[4] ** 2 + step[5] ** 2) ** 0.5
        if (sr < 1e-10 and sp < 1e-7) or gain <= 1e-10 * cost:
            converged = True
            break
    if jerk:
        fro = _poly_normal_kernel(y, nb, y0, n_g, dt, r, npar, JtJ, g)
    else:
        fro = _node_normal_kernel(y, nb, y0, n_g, dt, r, npar, par, screw, JtJ, g, Jw)
    if not converged:
        # a stalled step at the exact optimum is convergence too
        gn = 0.0
        for a in range(npar):
            gn += g[a] * g[a]
        converged = gn**0.5 <= 1e-9 * max(1.0, fro)
    if cholesky_kernel(JtJ, L):
        inv = np.empty((npar, npar))
        cholesky_inverse_kernel(L, inv)
        for a in range(6):
            for b in range(6):
                cov6[a, b] = inv[a, b]
    else:
        for a in range(6):
            for b in range(6):
                cov6[a, b] = np.nan
    return R, p, par, r, cost, it, converged


# --------------------------------------------------------------------------- node problem, jerk


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _poly_residuals_kernel(R_node, p_node, params, npar, x_b, n_g, d_g, dt, r, y, nb, y0):
    """:func:`node_fit_poly_kernel`'s residuals ``r``, ``y = Exp(u) R x_b``,
    ``nb = Exp(u)^T n``, ``y0 = R x_b``; returns the cost."""
    u = np.empty(3)
    cost = 0.0
    for c in range(len(dt)):
        h = dt[c]
        b1, b2, b3 = h, 0.5 * h * h, h * h * h / 6.0
        for i in range(3):
            y0[c, i] = (
                R_node[i, 0] * x_b[c, 0] + R_node[i, 1] * x_b[c, 1] + R_node[i, 2] * x_b[c, 2]
            )
        p0, p1, p2 = p_node[0], p_node[1], p_node[2]
        for i in range(3):
            u[i] = 0.0
        if npar > 6:
            for i in range(3):
                u[i] += params[6 + i] * b1
            p0 += params[9] * b1
            p1 += params[10] * b1
            p2 += params[11] * b1
        if npar > 12:
            for i in range(3):
                u[i] += params[12 + i] * b2
            p0 += params[15] * b2
            p1 += params[16] * b2
            p2 += params[17] * b2
        if npar > 18:
            for i in range(3):
                u[i] += params[18 + i] * b3
            p0 += params[21] * b3
            p1 += params[22] * b3
            p2 += params[23] * b3
        ca, cb = rodrigues_coefficients_kernel(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        y[c, 0], y[c, 1], y[c, 2] = rotate_by_rotvec_kernel(
            ca, cb, u[0], u[1], u[2], y0[c, 0], y0[c, 1], y0[c, 2]
        )
        nb[c, 0], nb[c, 1], nb[c, 2] = rotate_by_rotvec_kernel(
            ca, cb, -u[0], -u[1], -u[2], n_g[c, 0], n_g[c, 1], n_g[c, 2]
        )
        rc = n_g[c, 0] * (y[c, 0] + p0) + n_g[c, 1] * (y[c, 1] + p1) + n_g[c, 2] * (y[c, 2] + p2)
        rc += d_g[c]
        r[c] = rc
        cost += rc * rc
    return cost


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _poly_normal_kernel(y, nb, y0, n_g, dt, r, npar, JtJ, g):
    """``J^T J`` and ``J^T r`` of :func:`node_fit_poly_kernel`; returns ``|J|_F^2``."""
    jrow = np.empty(24)
    for a in range(npar):
        g[a] = 0.0
        for b in range(npar):
            JtJ[a, b] = 0.0
    fro = 0.0
    for c in range(len(dt)):
        jrow[0] = y0[c, 1] * nb[c, 2] - y0[c, 2] * nb[c, 1]
        jrow[1] = y0[c, 2] * nb[c, 0] - y0[c, 0] * nb[c, 2]
        jrow[2] = y0[c, 0] * nb[c, 1] - y0[c, 1] * nb[c, 0]
        jrow[3], jrow[4], jrow[5] = n_g[c, 0], n_g[c, 1], n_g[c, 2]
        h = dt[c]
        yx0 = y[c, 1] * n_g[c, 2] - y[c, 2] * n_g[c, 1]
        yx1 = y[c, 2] * n_g[c, 0] - y[c, 0] * n_g[c, 2]
        yx2 = y[c, 0] * n_g[c, 1] - y[c, 1] * n_g[c, 0]
        b = h
        for k in range(6, npar, 6):
            jrow[k], jrow[k + 1], jrow[k + 2] = yx0 * b, yx1 * b, yx2 * b
            jrow[k + 3], jrow[k + 4], jrow[k + 5] = n_g[c, 0] * b, n_g[c, 1] * b, n_g[c, 2] * b
            b *= h / (k // 6 + 1)
        rc = r[c]
        for a in range(npar):
            ja = jrow[a]
            g[a] += ja * rc
            fro += ja * ja
            for bb in range(a + 1):
                JtJ[a, bb] += ja * jrow[bb]
    for a in range(npar):
        for bb in range(a):
            JtJ[bb, a] = JtJ[a, bb]
    return fro


@njit(cache=True, nogil=True)
def node_fit_poly_kernel(x_b, n_g, d_g, dt, R0, p0, params0, npar, max_iter, cov6):
    """Gauss-Newton with Levenberg damping for one node, polynomial motion up to jerk.

    The model of :func:`node_fit_kernel` without the screw option, one order
    higher: ``u = omega dt + alpha dt^2 / 2 + zeta dt^3 / 6`` and ``p += v dt
    + a dt^2 / 2 + j dt^3 / 6`` (``npar`` 24; 6, 12 and 18 are the static,
    velocity and accel models, equal to :func:`node_fit_kernel`'s). The same
    Levenberg-Marquardt loop as :func:`node_fit_kernel` (``_node_lm_kernel``),
    with this model's residuals and normal equations.

    Parameters and returns as :func:`node_fit_kernel`, with ``params0`` and the
    returned ``params`` of length 24 (entries 18..23: ``zeta``, ``j``).
    """
    return _node_lm_kernel(x_b, n_g, d_g, dt, R0, p0, params0, npar, max_iter, cov6, False, True)


@njit(cache=True, nogil=True)
def node_fit_weighted_kernel(
    x_b, planes, dt, sweep, offset, use_sweep, weights, R0, p0, params0, npar, max_iter, cov6,
    screw, jerk,
):  # fmt: skip
    """:func:`node_fit_kernel` on unweighted planes, with the row weights of ``fit_node``.

    Each row's weight is ``1 / max(|sweep . (R0 x_b + p0) - offset|, 1)`` (with
    ``use_sweep``; else 1), scaled to an RMS of 1 over the active rows
    (``weights > 0``), times ``weights``.

    Parameters
    ----------
    x_b : (C, 3); planes : (C, 4) unit normals; dt : (C,)
    sweep : (C, 3), offset : (C,) (read only with ``use_sweep``)
    weights : (C,) >= 0 (0 removes the row)
    R0, p0, params0, npar, max_iter, cov6, screw : as :func:`node_fit_kernel`
    jerk : bool
        The cubic model of :func:`node_fit_poly_kernel` (``params0`` of length 24).

    Returns
    -------
    R : (3, 3); p : (3,); params : (18,) or (24,); cost : float; iterations : int;
    converged : bool; rms : float, the RMS of the unweighted distances of the
    active rows, mm
    """
    C = len(dt)
    w = np.empty(C)
    n_act = 0
    ss = 0.0
    for c in range(C):
        if use_sweep:
            yx = R0[0, 0] * x_b[c, 0] + R0[0, 1] * x_b[c, 1] + R0[0, 2] * x_b[c, 2] + p0[0]
            yy = R0[1, 0] * x_b[c, 0] + R0[1, 1] * x_b[c, 1] + R0[1, 2] * x_b[c, 2] + p0[1]
            yz = R0[2, 0] * x_b[c, 0] + R0[2, 1] * x_b[c, 1] + R0[2, 2] * x_b[c, 2] + p0[2]
            lever = abs(sweep[c, 0] * yx + sweep[c, 1] * yy + sweep[c, 2] * yz - offset[c])
            w[c] = 1.0 / max(lever, 1.0)
        else:
            w[c] = 1.0
        if weights[c] > 0:
            n_act += 1
            ss += w[c] * w[c]
    scale = 1.0 / (ss / max(n_act, 1)) ** 0.5 if use_sweep and ss > 0 else 1.0
    n_g = np.empty((C, 3))
    d_g = np.empty(C)
    for c in range(C):
        w[c] = w[c] * scale * weights[c]
        for i in range(3):
            n_g[c, i] = planes[c, i] * w[c]
        d_g[c] = planes[c, 3] * w[c]
    R, p, par, r, cost, it, converged = _node_lm_kernel(
        x_b, n_g, d_g, dt, R0, p0, params0, npar, max_iter, cov6, screw, jerk
    )
    s2 = 0.0
    for c in range(C):
        if weights[c] > 0:
            e = r[c] / w[c]
            s2 += e * e
    rms = (s2 / n_act) ** 0.5 if n_act > 0 else np.nan
    return R, p, par, cost, it, converged, rms


@njit(cache=True, nogil=True)
def epoch_covariance_kernel(H, M, cov):
    """Rank check and covariance of a solved epoch from its normal matrix.

    ``H`` (6 x 6) in ``(dphi, dt')`` is scaled to unit diagonal, ``Hs = D^-1 H
    D^-1``; its reciprocal 1-norm condition number ``1 / (|Hs|_1 |Hs^-1|_1)``
    is returned (0 when ``Hs`` is not positive definite, has a zero or
    non-finite diagonal) and, when it is positive, ``cov = M D^-1 Hs^-1 D^-1
    M^T`` (the covariance of ``(dphi, dt)``) is written into ``cov``.
    """
    d = np.empty(6)
    for i in range(6):
        v = H[i, i]
        if not (v > 0.0 and v < np.inf):
            return 0.0
        d[i] = v**0.5
    Hs = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            Hs[i, j] = H[i, j] / (d[i] * d[j])
            if not np.isfinite(Hs[i, j]):
                return 0.0
    L = np.empty((6, 6))
    if not cholesky_kernel(Hs, L):
        return 0.0
    Ci = np.empty((6, 6))
    cholesky_inverse_kernel(L, Ci)
    n1 = 0.0
    n2 = 0.0
    for j in range(6):
        s1 = 0.0
        s2 = 0.0
        for i in range(6):
            s1 += abs(Hs[i, j])
            s2 += abs(Ci[i, j])
        n1 = max(n1, s1)
        n2 = max(n2, s2)
    for i in range(6):
        for j in range(6):
            Ci[i, j] /= d[i] * d[j]
    tmp = np.empty((6, 6))
    _matmul_kernel(M, Ci, tmp, 6, 6, 6, False)
    _matmul_kernel(tmp, M, cov, 6, 6, 6, True)  # M Ci M^T
    return 1.0 / (n1 * n2)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _distinct_kernel(index, out):
    """The distinct values of ``index`` (ints >= 0), ascending, into ``out``; their count."""
    top = -1
    for v in index:
        top = max(top, v)
    seen = np.zeros(top + 1, np.bool_)
    for v in index:
        seen[v] = True
    n = 0
    for v in range(top + 1):
        if seen[v]:
            out[n] = v
            n += 1
    return n


@njit(cache=True, nogil=True)
def epoch_solve_kernel(
    planes,
    xb,
    sweep,
    offset,
    sigma_rows,
    sigma_rad,
    weights,
    R0,
    t0_in,
    max_iter,
    xtol_mm,
    rx_index,
    tx_index,
):
    """One refinement of :func:`epoch_lm_kernel` with everything a solved epoch reports.

    Inputs as :func:`epoch_lm_kernel`, plus the rows' receiver and transmitter
    indices (K,).  The normal matrix behind the covariance is the solution's
    when converged, else the one at the last pose.

    Returns
    -------
    R : (3, 3); t : (3,)
        The refined pose.
    cov : (6, 6)
        Covariance of ``(dphi, dt)`` (as :func:`epoch_covariance_kernel`; not
        written when ``rcond`` is 0).
    rx_used, tx_used : (n,) int
        The distinct receivers and transmitters, ascending.
    iterations : int; converged : bool
    cost : float
        ``sum r_w^2``.
    ssq : float
        ``sum e^2`` of the unweighted distances, mm^2.
    rcond : float
        Reciprocal condition of the scaled normal matrix (0: rank-deficient).
    """
    K = xb.shape[0]
    H = np.empty((6, 6))
    M = np.empty((6, 6))
    rw = np.empty(K)
    w = np.empty(K)
    R, t, it, ok = epoch_lm_kernel(
        planes, xb, sweep, offset, sigma_rows, sigma_rad, weights, R0, t0_in, max_iter,
        xtol_mm, H, M, rw, w,
    )  # fmt: skip
    if not ok:
        epoch_normal_kernel(
            planes, xb, sweep, offset, sigma_rows, sigma_rad, weights, R, t, H, M, rw, w
        )
    cost = 0.0
    ssq = 0.0
    for k in range(K):
        cost += rw[k] * rw[k]
        e = rw[k] / w[k]
        ssq += e * e
    cov = np.empty((6, 6))
    rcond = epoch_covariance_kernel(H, M, cov)
    rx_used = np.empty(K, np.int64)
    tx_used = np.empty(K, np.int64)
    n_rx = _distinct_kernel(rx_index, rx_used)
    n_tx = _distinct_kernel(tx_index, tx_used)
    return R, t, cov, rx_used[:n_rx], tx_used[:n_tx], it, ok, cost, ssq, rcond
