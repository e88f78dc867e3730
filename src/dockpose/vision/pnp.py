"""Perspective-n-point with the intermediate coordinate system of paper 001 (sec. 4.2.2).

Given ``N >= 4`` object points (mm, object frame O, e.g. a docking mechanism's
frame) and their projections in normalised image coordinates ``(x/z, y/z)`` of
the camera frame C, :func:`solve_pnp` returns the pose ``O2C``
(``x_C = R x_O + t``).  Coplanar and non-coplanar point sets are both handled.

Method (paper 001 eq. 17-20, after RPnP, Li, Xu & Xie 2012; derived here):

1. The two points whose projections are farthest apart, ``P_L`` and ``P_R``,
   define the rotation axis.  The intermediate frame M has its origin at the
   midpoint of ``P_L P_R`` and ``X_med`` along ``P_L -> P_R``.
2. With unit viewing rays ``v_i`` and depths ``t_i`` along them, put
   ``x = t_R / t_L``.  Each triple ``{P_L, P_R, P_k}`` gives, by the law of
   cosines and elimination of ``t_k / t_L``, one quartic ``f_k(x) = 0``
   (eq. 17).  ``x`` is common to all triples.
3. ``F(x) = sum f_k^2`` (each ``f_k`` scaled to unit coefficient norm) is
   minimised through ``F'(x) = sum f_k f_k' = 0``, a degree-7 polynomial.
   All its roots are found (companion matrix); every real positive root that is
   a minimum of F (and every near-real one, which noise can make of a shallow
   double minimum) is a candidate, except minima whose F exceeds 1e4 times the
   least one.  Real roots are polished by Newton's method.
   If the pair (L, R) yields no usable candidate, the next-longest pairs are
   tried (up to three pairs).
4. For each candidate the axis ``X_med`` in C follows from the two recovered
   points; ``R_M2C = R0 rot_x(alpha)`` where ``R0`` is any rotation whose
   *first* column is that axis (the paper's eq. 18 writes the axis as the third
   column while rotating about X; we use the consistent first-column form).
   The linear system of eq. 20 in ``[c, s, tx, ty, tz, 1]`` is solved by SVD,
   ``(c, s)`` is normalised to a rotation, and ``t`` is re-solved by linear least
   squares with that rotation fixed.  ``M2C`` composed with ``O2M`` gives ``O2C``;
   the candidate with the least reprojection error is kept.
5. Refinement (``refine="gn"`` or ``"lm"``) minimises the reprojection error in
   normalised coordinates over a minimal 6-parameter update on SO(3) x R^3
   (left perturbation).  A runner-up candidate whose closed-form error is
   within 4x of the best is refined too and the better fit kept: this resolves
   the two-fold ambiguity of near-frontal planar targets.

Implementation: everything after the input checks is one compiled numba kernel
(:func:`_solve_pnp_kernel`; N is a handful of points, so numpy's per-call
overhead would dominate vectorised code).  Its dense linear algebra comes from
:mod:`dockpose.geometry.linalg_kernels`: the roots of ``F'`` are the eigenvalues of
its balanced companion matrix by Francis double-shift QR, the null vector of
eq. 20 comes from a one-sided Jacobi SVD, the refinement's steps and the
covariance from Cholesky; the rotation step is Rodrigues' formula
(:mod:`dockpose.geometry.so3`).  A warm-started
solve of 6 points takes some tens of microseconds, a full one under a hundred.

Covariance convention
---------------------
``cov_6x6`` is the covariance of ``xi = (dtheta_rad[3], dt_mm[3])`` defined by
a LEFT perturbation in the camera frame::

    R_true = exp([dtheta]_x) @ R_est,     t_true = t_est + dt

It is ``sigma_n^2 (J^T J)^-1`` with ``J`` the Jacobian of the normalised
reprojection residuals at the returned pose.  ``sigma_n = sigma_px / focal_px``
when both are given (known pixel noise); otherwise the a-posteriori residual
variance ``sigma_n^2 = sum r^2 / (2N - 6)`` is used.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from functools import lru_cache

import numpy as np
from numba import njit

from dockpose.choices import member_of
from dockpose.geometry.linalg_kernels import (
    cholesky_kernel,
    cholesky_solve_kernel,
    inv_sym3_kernel,
    null_vector_kernel,
    pinv_solve_kernel,
    poly_roots_kernel,
    scaled_inverse_spd_kernel,
    stable_order_kernel,
)
from dockpose.geometry.so3 import matrix_from_rotvec_kernel
from dockpose.geometry.transforms import Pose

__all__ = [
    "STATUSES",
    "GLSResult",
    "PnPRefine",
    "PnPResult",
    "refine_pnp_gls",
    "reprojection_residuals",
    "solve_pnp",
]

STATUSES = ("ok", "too_few_points", "degenerate", "not_converged")

_MIN_POINTS = 4
_MAX_ITER = 30
_COLLINEAR_TOL = 1e-9  # relative off-line spread below which points count as collinear
_NEAR_REAL = 0.05  # |Im| / |Re| up to which a root of F' is still taken as a candidate
_AMBIGUITY_RATIO = 4.0  # also refine a runner-up whose closed-form cost is within this factor
_F_PRUNE = 1e4  # keep minima of F up to this multiple of the least one
_RTOL_DECREASE = 1e-8  # stop when a Gauss-Newton step would lower the error by less
_RTOL_LAST_STEP = 1e-4  # a step predicted to lower it by less is the last one


class PnPRefine(StrEnum):
    """Non-linear refinement after the closed-form PnP step."""

    NONE = "none"  #: keep the closed-form pose
    GN = "gn"  #: Gauss-Newton on the reprojection error
    LM = "lm"  #: Levenberg-Marquardt on the reprojection error


_REFINE_MODES = {PnPRefine.NONE: 0, PnPRefine.GN: 1, PnPRefine.LM: 2}  # codes of _solve_pnp_kernel
_NON_FINITE = "solve_pnp: non-finite point or image coordinate"
_EYE3 = np.eye(3)  # placeholders for an absent warm start
_ZERO3 = np.zeros(3)


@dataclass(frozen=True)
class PnPResult:
    """Outcome of :func:`solve_pnp`.

    Attributes
    ----------
    status : str
        ``"ok"``; ``"too_few_points"`` (fewer than 4 correspondences);
        ``"degenerate"`` (collinear object or image points, or no candidate in
        front of the camera); ``"not_converged"`` (the refinement hit its
        iteration limit or could not reduce the error; the last iterate is in
        ``pose_obj2C`` but is not a measurement).
    pose_obj2C : Pose or None
        Object -> camera pose (mm); None for ``too_few_points`` and ``degenerate``.
    cov_6x6 : ndarray, shape (6, 6), or None
        Covariance of the left camera-frame perturbation ``(dtheta rad, dt mm)``
        (see the module docstring).
    rms_px : float or None
        Reprojection RMS per point, px: ``sqrt(mean_i |xy_i - proj_i|^2) * focal_px``;
        None when ``focal_px`` is not given.
    rms_normalized : float or None
        The same RMS in normalised image units.
    n_points : int
        Number of correspondences given.
    iterations : int
        Refinement iterations performed (0 when ``refine=None``).
    """

    status: str
    pose_obj2C: Pose | None
    cov_6x6: np.ndarray | None
    rms_px: float | None
    rms_normalized: float | None
    n_points: int
    iterations: int

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def std_tangent(self) -> np.ndarray | None:
        """Standard deviations ``(dtheta_rad[3], dt_mm[3])`` from ``cov_6x6``, or None."""
        if self.cov_6x6 is None:
            return None
        return np.sqrt(np.clip(np.diag(self.cov_6x6), 0.0, None))


def _fail(status: str, n: int) -> PnPResult:
    return PnPResult(status, None, None, None, None, n, 0)


# --------------------------------------------------------------------------- closed form
# Compiled kernels (numba): N is a handful of points, so numpy's per-call overhead
# would dominate vectorised code; plain loops over floats compile to a few hundred
# instructions.
#
# First-use compile time (a fresh environment, every CI worker) is kept down by:
# - ``no_cpython_wrapper=True, no_cfunc_wrapper=True`` on the kernels called only
#   from other kernels (no boxing/unboxing wrapper is generated for them; the ones
#   the tests call directly keep theirs);
# - element-wise loops instead of array assignment ``a[i] = b`` (it compiles a
#   broadcast shape check with a formatted error message: ~4 s) and instead of
#   ``arr.max()`` / ``arr.min()`` / ``np.isfinite(arr).all()``;
# - no constant arguments to a kernel where the same kernel is also called with
#   variables: numba compiles a literal-typed specialisation per constant.


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _rays_kernel(xy):
    """Unit viewing rays ``(u, w, 1) / |(u, w, 1)|`` of normalised points, shape (N, 3)."""
    n = xy.shape[0]
    rays = np.empty((n, 3))
    for i in range(n):
        u, w = xy[i, 0], xy[i, 1]
        h = 1.0 / (u * u + w * w + 1.0) ** 0.5
        rays[i, 0], rays[i, 1], rays[i, 2] = u * h, w * h, h
    return rays


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _quartics_kernel(P, rays, iL, iR):
    """Quartics ``f_k(x)``, ``x = t_R / t_L``, of the triples ``{L, R, k}`` (eq. 17).

    With unit rays ``v_i``, depths ``t_i`` along them, ``c_ij = v_i . v_j``,
    ``D = x^2 - 2 cLR x + 1`` (so ``t_L^2 D = d_LR^2``) and ``y = t_k / t_L``:
    ``1 + y^2 - 2 y cLk = K1 D`` and ``x^2 + y^2 - 2 x y cRk = K2 D`` with
    ``K1 = d_Lk^2 / d_LR^2``, ``K2 = d_Rk^2 / d_LR^2``.  Their difference is
    linear in y: ``y M = N`` with ``M = 2 (cRk x - cLk)`` and
    ``N = x^2 - 1 + (K1 - K2) D``; substituted into the first,
    ``N^2 - 2 cLk N M + (1 - K1 D) M^2 = 0``.

    Returns shape (K, 5), highest power first, each row scaled to unit norm so
    that every triple weighs the same in ``F`` (rows of zero norm are dropped).
    """
    n = P.shape[0]
    vL, vR = rays[iL], rays[iR]
    cLR = vL[0] * vR[0] + vL[1] * vR[1] + vL[2] * vR[2]
    dLR2 = (P[iR, 0] - P[iL, 0]) ** 2 + (P[iR, 1] - P[iL, 1]) ** 2 + (P[iR, 2] - P[iL, 2]) ** 2
    out = np.empty((n, 5))
    m = 0
    for k in range(n):
        if k == iL or k == iR:
            continue
        vk = rays[k]
        lk = vL[0] * vk[0] + vL[1] * vk[1] + vL[2] * vk[2]
        rk = vR[0] * vk[0] + vR[1] * vk[1] + vR[2] * vk[2]
        k1 = (
            (P[k, 0] - P[iL, 0]) ** 2 + (P[k, 1] - P[iL, 1]) ** 2 + (P[k, 2] - P[iL, 2]) ** 2
        ) / dLR2
        k2 = (
            (P[k, 0] - P[iR, 0]) ** 2 + (P[k, 1] - P[iR, 1]) ** 2 + (P[k, 2] - P[iR, 2]) ** 2
        ) / dLR2
        dK = k1 - k2
        n2, n1, n0 = 1.0 + dK, -2.0 * dK * cLR, dK - 1.0
        m1, m0 = 2.0 * rk, -2.0 * lk
        q2, q1, q0 = -k1, 2.0 * k1 * cLR, 1.0 - k1
        w = -2.0 * lk
        s2, s1, s0 = m1 * m1, 2.0 * m1 * m0, m0 * m0
        a4 = n2 * n2 + q2 * s2
        a3 = 2.0 * n2 * n1 + w * n2 * m1 + q2 * s1 + q1 * s2
        a2 = n1 * n1 + 2.0 * n2 * n0 + w * (n2 * m0 + n1 * m1) + q2 * s0 + q1 * s1 + q0 * s2
        a1 = 2.0 * n1 * n0 + w * (n1 * m0 + n0 * m1) + q1 * s0 + q0 * s1
        a0 = n0 * n0 + w * n0 * m0 + q0 * s0
        nrm = (a4 * a4 + a3 * a3 + a2 * a2 + a1 * a1 + a0 * a0) ** 0.5
        if nrm > 0.0:
            out[m, 0], out[m, 1], out[m, 2] = a4 / nrm, a3 / nrm, a2 / nrm
            out[m, 3], out[m, 4] = a1 / nrm, a0 / nrm
            m += 1
    return out[:m]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _dF_kernel(Q):
    """``F' = d/dx sum_k f_k^2`` (degree 7, shape (8,)) and ``F''`` (shape (7,)), highest first."""
    F = np.zeros(9)
    for k in range(Q.shape[0]):
        f0, f1, f2, f3, f4 = Q[k, 0], Q[k, 1], Q[k, 2], Q[k, 3], Q[k, 4]
        F[0] += f0 * f0
        F[1] += 2.0 * f0 * f1
        F[2] += 2.0 * f0 * f2 + f1 * f1
        F[3] += 2.0 * (f0 * f3 + f1 * f2)
        F[4] += 2.0 * (f0 * f4 + f1 * f3) + f2 * f2
        F[5] += 2.0 * (f1 * f4 + f2 * f3)
        F[6] += 2.0 * f2 * f4 + f3 * f3
        F[7] += 2.0 * f3 * f4
        F[8] += f4 * f4
    g = np.empty(8)
    for i in range(8):
        g[i] = (8 - i) * F[i]
    dg = np.empty(7)
    for i in range(7):
        dg[i] = (7 - i) * g[i]
    return g, dg


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _F_at(Q, x):
    """``F(x) = sum_k f_k(x)^2`` from the quartics (no cancellation, never negative)."""
    total = 0.0
    for k in range(Q.shape[0]):
        f = (((Q[k, 0] * x + Q[k, 1]) * x + Q[k, 2]) * x + Q[k, 3]) * x + Q[k, 4]
        total += f * f
    return total


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _candidate_ratios_kernel(Q, dg, wr, wi):
    """Candidate depth ratios x: positive real roots of F' that are minima of F.

    ``wr, wi`` are the roots of ``F' = 2 sum f_k f_k'`` (degree 7; eigenvalues of
    its companion matrix), ``dg`` the coefficients of ``F''``.  Near-real
    complex pairs (|Im| <= 5 % |Re|) are kept by their real part: image noise
    can turn the shallow minimum of a near-ambiguous pose into such a pair.
    Minima whose F exceeds ``_F_PRUNE`` times the least one are dropped (on the
    benchmark poses the finally chosen candidate never had more than ~400 times
    the least F); the surviving real
    roots are polished by two Newton steps on F'.
    """
    m = wr.shape[0]
    Fs, xs0, real = np.empty(m), np.empty(m), np.empty(m, np.bool_)
    nc = 0
    for i in range(m):
        re, im = wr[i], wi[i]
        if re <= 0.0:
            continue
        if im == 0.0:
            v = 0.0
            for c in dg:
                v = v * re + c
            if v >= 0.0:  # a minimum of F
                Fs[nc], xs0[nc], real[nc] = _F_at(Q, re), re, True
                nc += 1
        elif im > 0.0 and im <= _NEAR_REAL * re:  # one of each conjugate pair
            Fs[nc], xs0[nc], real[nc] = _F_at(Q, re), re, False
            nc += 1
    xs = np.empty(nc)
    if nc == 0:
        return xs
    F_min = np.inf
    for i in range(nc):
        F_min = min(F_min, Fs[i])
    nx = 0
    for i in range(nc):
        if Fs[i] > _F_PRUNE * F_min + 1e-20:
            continue
        x = xs0[i]
        if real[i]:
            # derivatives from the quartics themselves: the expanded F' cancels badly
            # where F is flat
            for _ in range(2):
                d1 = d2 = 0.0
                for k in range(Q.shape[0]):
                    a4, a3, a2, a1, a0 = Q[k, 0], Q[k, 1], Q[k, 2], Q[k, 3], Q[k, 4]
                    f = (((a4 * x + a3) * x + a2) * x + a1) * x + a0
                    f1 = ((4.0 * a4 * x + 3.0 * a3) * x + 2.0 * a2) * x + a1
                    f2 = (12.0 * a4 * x + 6.0 * a3) * x + 2.0 * a2
                    d1 += f * f1
                    d2 += f1 * f1 + f * f2
                if d2 <= 0.0:
                    break
                x_new = x - d1 / d2
                if not x_new > 0.0:
                    break
                x = x_new
        xs[nx] = x
        nx += 1
    return xs[:nx]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _completion(ax, ay, az):
    """Columns (a, b, g) of a rotation whose first column is the unit vector a."""
    if abs(ax) <= abs(ay) and abs(ax) <= abs(az):
        bx, by, bz = 1.0 - ax * ax, -ax * ay, -ax * az
    elif abs(ay) <= abs(az):
        bx, by, bz = -ay * ax, 1.0 - ay * ay, -ay * az
    else:
        bx, by, bz = -az * ax, -az * ay, 1.0 - az * az
    nb = (bx * bx + by * by + bz * bz) ** 0.5
    bx, by, bz = bx / nb, by / nb, bz / nb
    return (ax, ay, az), (bx, by, bz), (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _pair_candidates_kernel(P, xy, rays, Bi, iL, iR, xs):
    """Closed-form candidate poses ``O2C`` with the axis pair (L, R) (eq. 18-20).

    Parameters
    ----------
    P : ndarray, shape (N, 3), float64
        Object points, mm.
    xy : ndarray, shape (N, 2), float64
        Normalised image points.
    rays : ndarray, shape (N, 3)
        Their unit viewing rays (:func:`_rays_kernel`).
    Bi : ndarray, shape (9,)
        ``(B^T B)^-1`` of the translation columns of eq. 20, row-major.
    iL, iR : int
        The axis pair.
    xs : ndarray, shape (K,)
        Candidate depth ratios ``t_R / t_L`` (:func:`_candidate_ratios_kernel`).

    Returns
    -------
    costs : ndarray, shape (M,)
        Sum of squared normalised residuals of each candidate (all finite:
        candidates with a point at or behind the camera are dropped).
    Rs : ndarray, shape (M, 3, 3)
    ts : ndarray, shape (M, 3), mm
    """
    n = P.shape[0]
    nx = xs.shape[0]
    costs, Rs, ts = np.empty(nx), np.empty((nx, 3, 3)), np.empty((nx, 3))
    if nx == 0:
        return costs, Rs, ts
    vL, vR = rays[iL], rays[iR]
    cLR = vL[0] * vR[0] + vL[1] * vR[1] + vL[2] * vR[2]
    dx, dy, dz = P[iR, 0] - P[iL, 0], P[iR, 1] - P[iL, 1], P[iR, 2] - P[iL, 2]
    dLR2 = dx * dx + dy * dy + dz * dz
    # intermediate frame M: origin at the midpoint of L R, X_med along L -> R
    d = dLR2**0.5
    ea, eb, eg = _completion(dx / d, dy / d, dz / d)  # columns of R_M2O
    M = np.empty((3, 3))  # R_M2O
    for j in range(3):
        M[j, 0], M[j, 1], M[j, 2] = ea[j], eb[j], eg[j]
    Pm = np.empty((n, 3))
    for k in range(n):
        px = P[k, 0] - 0.5 * (P[iL, 0] + P[iR, 0])
        py = P[k, 1] - 0.5 * (P[iL, 1] + P[iR, 1])
        pz = P[k, 2] - 0.5 * (P[iL, 2] + P[iR, 2])
        for j in range(3):
            Pm[k, j] = M[0, j] * px + M[1, j] * py + M[2, j] * pz
    A = np.empty((2 * n, 6))
    q = np.empty((n, 3))
    R = np.empty((3, 3))
    m = 0
    for x in xs:
        tL = (dLR2 / (x * x - 2.0 * cLR * x + 1.0)) ** 0.5
        tR = x * tL
        ax, ay, az = tR * vR[0] - tL * vL[0], tR * vR[1] - tL * vL[1], tR * vR[2] - tL * vL[2]
        na = (ax * ax + ay * ay + az * az) ** 0.5
        a, b, g = _completion(ax / na, ay / na, az / na)  # columns of R0 (eq. 18)
        # eq. 19-20: R_M2C X = X a + c (Y b + Z g) + s (Y g - Z b);
        # rows u p_z - p_x = 0 and v p_z - p_y = 0 in [c, s, tx, ty, tz, 1]
        for k in range(n):
            X, Y, Z = Pm[k, 0], Pm[k, 1], Pm[k, 2]
            u, w = xy[k, 0], xy[k, 1]
            # rho . v = u v_z - v_x (x row) and w v_z - v_y (y row)
            rb, rg = u * b[2] - b[0], u * g[2] - g[0]
            r = A[2 * k]
            r[0], r[1], r[2], r[3], r[4], r[5] = (
                Y * rb + Z * rg,
                Y * rg - Z * rb,
                -1.0,
                0.0,
                u,
                X * (u * a[2] - a[0]),
            )
            rb, rg = w * b[2] - b[1], w * g[2] - g[1]
            r = A[2 * k + 1]
            r[0], r[1], r[2], r[3], r[4], r[5] = (
                Y * rb + Z * rg,
                Y * rg - Z * rb,
                0.0,
                -1.0,
                w,
                X * (w * a[2] - a[1]),
            )
        v = null_vector_kernel(A)
        c, s, last = v[0], v[1], v[5]
        if last < 0.0:
            c, s = -c, -s
        ncs = (c * c + s * s) ** 0.5
        if ncs == 0.0:
            continue
        c, s = c / ncs, s / ncs
        # R_M2C columns (a, c1, c2), then R_O2C = R_M2C R_M2O^T
        for i in range(3):
            c1 = c * b[i] + s * g[i]
            c2 = c * g[i] - s * b[i]
            for j in range(3):
                R[i, j] = a[i] * M[j, 0] + c1 * M[j, 1] + c2 * M[j, 2]
        # translation by linear least squares with the rotation fixed:
        # -tx + u tz = q_x - u q_z ;  -ty + w tz = q_y - w q_z
        bx = by = bz = 0.0
        for k in range(n):
            X, Y, Z = P[k, 0], P[k, 1], P[k, 2]
            u, w = xy[k, 0], xy[k, 1]
            for i in range(3):
                q[k, i] = R[i, 0] * X + R[i, 1] * Y + R[i, 2] * Z
            ex, ey = q[k, 0] - u * q[k, 2], q[k, 1] - w * q[k, 2]
            bx -= ex
            by -= ey
            bz += u * ex + w * ey
        tx = Bi[0] * bx + Bi[1] * by + Bi[2] * bz
        ty = Bi[3] * bx + Bi[4] * by + Bi[5] * bz
        tz = Bi[6] * bx + Bi[7] * by + Bi[8] * bz
        cost = 0.0
        for k in range(n):
            z = q[k, 2] + tz
            if z <= 0.0:
                cost = np.inf
                break
            ex, ey = (q[k, 0] + tx) / z - xy[k, 0], (q[k, 1] + ty) / z - xy[k, 1]
            cost += ex * ex + ey * ey
        if cost < np.inf:
            costs[m] = cost
            for i in range(3):  # (element-wise: an array assignment compiles a shape check)
                for j in range(3):
                    Rs[m, i, j] = R[i, j]
            ts[m, 0], ts[m, 1], ts[m, 2] = tx, ty, tz
            m += 1
    return costs[:m], Rs[:m], ts[:m]


def reprojection_residuals(R, t, points_obj_mm, xy_normalized) -> np.ndarray:
    """Normalised reprojection residuals ``proj(R X + t) - xy``, shape (N, 2).

    Parameters
    ----------
    R : array_like, shape (3, 3)
        Rotation object -> camera.
    t : array_like, shape (3,)
        Translation object -> camera, mm.
    points_obj_mm : array_like, shape (N, 3)
    xy_normalized : array_like, shape (N, 2)

    Returns
    -------
    ndarray, shape (N, 2); ``inf`` for points at or behind the camera.
    """
    q = np.asarray(points_obj_mm, dtype=float) @ np.asarray(R, dtype=float).T + np.asarray(t)
    z = q[:, 2]
    out = np.full((len(q), 2), np.inf)
    front = z > 0
    out[front] = q[front, :2] / z[front, None] - np.asarray(xy_normalized, dtype=float)[front]
    return out


# --------------------------------------------------------------------------- refinement


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _projection_jacobian_kernel(R, t, P, k, jx, jy):
    """Normalised projection ``(px, py)`` of point k and its Jacobian rows into ``jx``, ``jy``.

    ``d proj / d q = [[1, 0, -px], [0, 1, -py]] / z`` and
    ``d q / d(dtheta, dt) = [-[R X]_x, I]`` (left perturbation).  Returns
    ``(front, px, py)``; ``front`` is False (nothing filled) for a point at or
    behind the camera.
    """
    X, Y, Z = P[k, 0], P[k, 1], P[k, 2]
    a = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z
    b = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z
    c = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z
    z = c + t[2]
    if z <= 0.0:
        return False, 0.0, 0.0
    iz = 1.0 / z
    px, py = (a + t[0]) * iz, (b + t[1]) * iz
    a, b, c = a * iz, b * iz, c * iz
    jx[0], jx[1], jx[2], jx[3], jx[4], jx[5] = -px * b, c + px * a, -b, iz, 0.0, -px * iz
    jy[0], jy[1], jy[2], jy[3], jy[4], jy[5] = -c - py * b, py * a, a, 0.0, iz, -py * iz
    return True, px, py


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _normal_equations_kernel(R, t, P, xy, H, g):
    """``cost``; fills ``H = J^T J`` (6, 6) and ``g = J^T r`` (6,) for the left perturbation.

    ``J`` is the Jacobian of the normalised residuals ``(dtheta, dt)``;
    ``d proj / d q = [[1, 0, -px], [0, 1, -py]] / z`` and
    ``d q / d(dtheta, dt) = [-[R X]_x, I]``.  Returns ``inf`` (H, g then
    meaningless) when a point is at or behind the camera.
    """
    H[:] = 0.0
    g[:] = 0.0
    jx = np.empty(6)
    jy = np.empty(6)
    cost = 0.0
    for k in range(P.shape[0]):
        front, px, py = _projection_jacobian_kernel(R, t, P, k, jx, jy)
        if not front:
            return np.inf
        ex, ey = px - xy[k, 0], py - xy[k, 1]
        cost += ex * ex + ey * ey
        for i in range(6):
            g[i] += jx[i] * ex + jy[i] * ey
            for j in range(i + 1):
                H[i, j] += jx[i] * jx[j] + jy[i] * jy[j]
    for i in range(6):
        for j in range(i):
            H[j, i] = H[i, j]
    return cost


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _step_kernel(H, g, lam, L, delta):
    """Gauss-Newton / damped step ``(H + lam diag H) delta = -g``; False if unsolvable.

    Cholesky; a matrix that is not positive definite falls back to the
    least-squares (pseudo-inverse) solution.
    """
    Hd = H.copy()
    neg_g = np.empty(6)
    for i in range(6):
        neg_g[i] = -g[i]
        if lam > 0.0:
            Hd[i, i] += lam * H[i, i]
    if cholesky_kernel(Hd, L):
        cholesky_solve_kernel(L, neg_g, delta)
        return True
    pinv_solve_kernel(Hd, neg_g, delta)
    for i in range(6):
        if not np.isfinite(delta[i]):
            return False
    return True


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _refine_kernel(R0, t0, P, xy, lm, max_iter):
    """Gauss-Newton (``lm=False``) or Levenberg-Marquardt on the reprojection error.

    Stops when the Gauss-Newton step would lower the squared error by less than
    ``_RTOL_DECREASE`` (1e-8) of itself (the pose is then within ~1e-4 of its
    noise standard deviation from the minimum) or the error is nil (noise-free
    data).  A step predicted to lower it by less than ``_RTOL_LAST_STEP``
    (1e-4) is taken as the last one without re-evaluating (the linearisation is
    exact to second order there, leaving ~1e-4 sigma); its cost is the
    predicted one and ``H`` that of the point before.

    Parameters
    ----------
    R0 : ndarray, shape (3, 3); t0 : ndarray, shape (3,), mm
        Starting pose ``O2C``.
    P : ndarray, shape (N, 3), mm; xy : ndarray, shape (N, 2)
        Correspondences (normalised image coordinates).
    lm : bool
    max_iter : int

    Returns
    -------
    R, t, cost, H, iterations, converged, has_H
        ``H`` is ``J^T J`` at the returned pose; ``has_H`` is False (and
        ``cost`` inf) when the start has a point at or behind the camera.
    """
    R, t = R0.copy(), t0.copy()
    H, g = np.empty((6, 6)), np.empty(6)
    H_new, g_new = np.empty((6, 6)), np.empty(6)
    L, delta = np.zeros((6, 6)), np.empty(6)
    cost = _normal_equations_kernel(R, t, P, xy, H, g)
    if not cost < np.inf:
        return R, t, cost, H, 0, False, False
    lam = 0.0
    for it in range(max_iter + 1):
        if cost < 1e-28:
            return R, t, cost, H, it, True, True
        if not _step_kernel(H, g, lam, L, delta):
            return R, t, cost, H, it, False, True
        predicted = 0.0  # decrease of the linearised cost
        for i in range(6):
            predicted -= g[i] * delta[i]
        if lam == 0.0 and predicted <= _RTOL_DECREASE * cost:
            return R, t, cost, H, it, True, True
        if it == max_iter:
            break
        R_new = matrix_from_rotvec_kernel(delta[:3]) @ R
        t_new = np.empty(3)
        for i in range(3):
            t_new[i] = t[i] + delta[3 + i]
        if lam == 0.0 and predicted <= _RTOL_LAST_STEP * cost:
            # a last, tiny Gauss-Newton step: its linearised outcome is exact to
            # second order, so take it without another evaluation (H from here)
            return R_new, t_new, cost - predicted, H, it + 1, True, True
        cost_new = _normal_equations_kernel(R_new, t_new, P, xy, H_new, g_new)
        if cost_new <= cost or (not lm and cost_new < np.inf):
            # plain Gauss-Newton always takes the step
            R, t, cost = R_new, t_new, cost_new
            H, H_new = H_new, H
            g, g_new = g_new, g
            lam = lam * 0.1 if lam > 1e-8 else 0.0
            continue
        # Levenberg-Marquardt: reject and damp; a rejected negligible step means we are there
        if predicted <= _RTOL_DECREASE * cost:
            return R, t, cost, H, it, True, True
        lam = 1e-4 if lam == 0.0 else lam * 10.0
        if lam > 1e8:
            break
    return R, t, cost, H, max_iter, False, True


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _pairs_kernel(P, xy):
    """Point pairs by projected length, longest first, and the degeneracy test.

    Returns ``iL, iR`` (each shape (N (N - 1) / 2,), int64; ties keep index
    order) and whether all object points or all image points lie on the line
    through the longest pair.
    """
    n = P.shape[0]
    m = n * (n - 1) // 2
    neg_d2 = np.empty(m)  # minus the squared projected lengths: ascending = longest first
    ii, jj = np.empty(m, np.int64), np.empty(m, np.int64)
    k = 0
    for i in range(n):
        for j in range(i + 1, n):
            neg_d2[k] = -((xy[j, 0] - xy[i, 0]) ** 2 + (xy[j, 1] - xy[i, 1]) ** 2)
            ii[k], jj[k] = i, j
            k += 1
    order = stable_order_kernel(neg_d2)
    iL, iR = np.empty(m, np.int64), np.empty(m, np.int64)
    for k in range(m):
        iL[k], iR[k] = ii[order[k]], jj[order[k]]
    degenerate = _collinear_kernel(P, iL[0], iR[0]) or _collinear_kernel(xy, iL[0], iR[0])
    return iL, iR, degenerate


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _collinear_kernel(pts, iL, iR):
    """Whether every point (rows of 2 or 3 coordinates) lies on the line through pts[iL], pts[iR].

    "On" means the squared distance is at most ``_COLLINEAR_TOL^2 |pts[iR] - pts[iL]|^2``.
    """
    dim = pts.shape[1]
    A = np.zeros(3)
    D = np.zeros(3)
    for c in range(dim):
        A[c] = pts[iL, c]
        D[c] = pts[iR, c] - pts[iL, c]
    dd = D[0] * D[0] + D[1] * D[1] + D[2] * D[2]
    if dd == 0.0:
        return True
    tol2 = (_COLLINEAR_TOL * _COLLINEAR_TOL) * dd * dd
    r = np.zeros(3)
    for k in range(pts.shape[0]):
        for c in range(dim):
            r[c] = pts[k, c] - A[c]
        # |r x d|^2 = dist^2 |d|^2
        cx = r[1] * D[2] - r[2] * D[1]
        cy = r[2] * D[0] - r[0] * D[2]
        cz = r[0] * D[1] - r[1] * D[0]
        if cx * cx + cy * cy + cz * cz > tol2:
            return False
    return True


# --------------------------------------------------------------------------- driver


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _finish(R, t, cost, H, iterations, converged, n, var):
    """``(status, R, t, cost, cov, iterations)`` of :func:`_solve_pnp_kernel` for a fit.

    ``var < 0`` selects the a-posteriori variance ``cost / (2 n - 6)``.
    """
    if var < 0.0:
        var = cost / (2 * n - 6)
    status = 0 if converged else 1
    return status, R, t, cost, scaled_inverse_spd_kernel(H, var), iterations


@njit(cache=True, nogil=True)
def _solve_pnp_kernel(P, xy, mode, has_warm, R0, t0, max_iter, warm_cost_max, var):
    """The whole of :func:`solve_pnp` after the input checks, in one compiled call.

    Parameters
    ----------
    P : ndarray, shape (N, 3), float64, N >= 4
        Object points, mm.
    xy : ndarray, shape (N, 2), float64
        Normalised image points.
    mode : int
        0 no refinement, 1 Gauss-Newton, 2 Levenberg-Marquardt.
    has_warm : bool
        Start a refinement from ``R0`` (3, 3), ``t0`` (3,) mm first.
    max_iter : int
    warm_cost_max : float
        Accept a converged warm start at once if its cost (sum of squared
        normalised residuals) is at most this; < 0: never at once.
    var : float
        Variance of a normalised image coordinate for the covariance; < 0: the
        a-posteriori ``cost / (2N - 6)``.

    Returns
    -------
    status : int
        0 ok, 1 not converged, 2 degenerate, 3 a non-finite input value.
    R : ndarray (3, 3); t : ndarray (3,), mm
    cost : float
    cov : ndarray (6, 6)
    iterations : int
    """
    n = P.shape[0]
    fail = (2, np.zeros((3, 3)), np.zeros(3), np.inf, np.zeros((6, 6)), 0)  # (R, t unused)
    for i in range(n):
        for c in range(3):
            if not np.isfinite(P[i, c]) or (c < 2 and not np.isfinite(xy[i, c])):
                return (3, np.zeros((3, 3)), np.zeros(3), np.inf, np.zeros((6, 6)), 0)
    # pairs ordered by projected length, longest first (the paper's choice of axis);
    # degeneracy: all object points (or all image points) on one line
    pairs_L, pairs_R, degenerate = _pairs_kernel(P, xy)
    if degenerate:
        return fail
    lm = mode == 2
    have_warm = False
    wR, wt, wcost, wH, wit = np.zeros((3, 3)), np.zeros(3), np.inf, np.zeros((6, 6)), 0
    wconv = False
    if has_warm and mode != 0:
        wR, wt, wcost, wH, wit, wconv, w_has_H = _refine_kernel(R0, t0, P, xy, lm, max_iter)
        have_warm = wconv and w_has_H  # not converged: only the full solve counts
        if have_warm and warm_cost_max >= 0.0 and wcost <= warm_cost_max:
            return _finish(wR, wt, wcost, wH, wit, wconv, n, var)

    rays = _rays_kernel(xy)
    su = sw = suw2 = 0.0
    for i in range(n):
        u, w = xy[i, 0], xy[i, 1]
        su += u
        sw += w
        suw2 += u * u + w * w
    # (B^T B)^-1 of the translation columns of eq. 20 (the same for every candidate)
    Bi = inv_sym3_kernel(float(n), 0.0, -su, float(n), -sw, suw2)
    costs, Rs, ts = np.zeros(0), np.zeros((0, 3, 3)), np.zeros((0, 3))
    for p in range(min(3, pairs_L.shape[0])):
        iL, iR = pairs_L[p], pairs_R[p]
        if P[iL, 0] == P[iR, 0] and P[iL, 1] == P[iR, 1] and P[iL, 2] == P[iR, 2]:
            continue
        # (the depth ratios are found here, not in _pair_candidates_kernel: a kernel's
        # compiled module holds all it calls, so a flat call tree compiles faster)
        Q = _quartics_kernel(P, rays, iL, iR)
        g, dg = _dF_kernel(Q)
        wr, wi, ok = poly_roots_kernel(g)
        xs = _candidate_ratios_kernel(Q, dg, wr, wi) if ok else np.zeros(0)
        costs, Rs, ts = _pair_candidates_kernel(P, xy, rays, Bi, iL, iR, xs)
        if costs.shape[0] > 0:
            break
    if costs.shape[0] == 0:
        return fail
    order = stable_order_kernel(costs)
    b0 = order[0]
    if mode == 0:
        H, g = np.empty((6, 6)), np.empty(6)
        R, t = Rs[b0].copy(), ts[b0].copy()
        cost = _normal_equations_kernel(R, t, P, xy, H, g)  # finite: as the candidate's
        it, conv, has_H = 0, True, True
    else:
        # refine the best candidate, and a runner-up whose closed-form cost is close
        # (the two-fold ambiguity of near-frontal planar targets); keep the best fit
        R, t, cost, H, it, conv, has_H = _refine_kernel(Rs[b0], ts[b0], P, xy, lm, max_iter)
        for j in range(1, min(3, order.shape[0])):
            bj = order[j]
            if not costs[bj] <= _AMBIGUITY_RATIO * costs[b0] + 1e-24:
                break
            R2, t2, cost2, H2, it2, conv2, has_H2 = _refine_kernel(
                Rs[bj], ts[bj], P, xy, lm, max_iter
            )
            if cost2 < cost:
                R, t, cost, H, it, conv, has_H = R2, t2, cost2, H2, it2, conv2, has_H2
        if have_warm and wcost < cost:
            R, t, cost, H, it, conv, has_H = wR, wt, wcost, wH, wit, wconv, True
    if not has_H or not cost < np.inf:
        return fail
    # (one call site with variable arguments: a constant argument would compile a
    # specialisation of its own)
    return _finish(R, t, cost, H, it, conv, n, var)


def solve_pnp(
    points_obj_mm,
    xy_normalized,
    *,
    refine: PnPRefine | str | None = PnPRefine.LM,
    sigma_px: float | None = None,
    focal_px: float | None = None,
    initial_pose_obj2C: Pose | None = None,
) -> PnPResult:
    """Pose of an object from ``N >= 4`` point correspondences (paper 001 sec. 4.2.2).

    Parameters
    ----------
    points_obj_mm : array_like, shape (N, 3)
        Points in the object frame O, mm (coplanar or not; not collinear).
    xy_normalized : array_like, shape (N, 2)
        Their images in normalised camera coordinates ``(x/z, y/z)`` of frame C
        (undistorted; ``K^-1`` applied).
    refine : PnPRefine or {"lm", "gn", "none"} or None
        Non-linear refinement of the reprojection error after the closed-form
        step: Levenberg-Marquardt (default), Gauss-Newton, or none (None too).
    sigma_px : float, optional
        Pixel noise standard deviation per image coordinate, px.  With
        ``focal_px`` it sets the scale of ``cov_6x6``; otherwise the a-posteriori
        residual variance ``sum r^2 / (2N - 6)`` is used.
    focal_px : float, optional
        Focal length, px; gives ``rms_px`` and converts ``sigma_px``.
    initial_pose_obj2C : Pose, optional
        Warm start (e.g. the previous frame's pose, or a first solve before a
        bias correction).  Used only with a refinement method and with
        ``sigma_px`` and ``focal_px`` given: the refinement starts from it, and
        its result is accepted when converged with a residual that passes a
        chi-square test (99.9 %, ``2N - 6`` degrees of freedom); otherwise the
        full closed-form solve runs and the better fit of the two is kept.  A
        warm start stays on the branch of the initial pose (it cannot detect a
        mirrored near-frontal planar pose that fits equally well).

    Returns
    -------
    PnPResult
        ``pose_obj2C`` maps O into C; ``cov_6x6`` is for the left camera-frame
        perturbation ``(dtheta rad, dt mm)``.

    Raises
    ------
    ValueError
        If the arrays are not (N, 3) and (N, 2) with the same N, hold non-finite
        values, or ``refine`` is unknown.
    """
    P = np.ascontiguousarray(points_obj_mm, dtype=float)
    xy = np.ascontiguousarray(xy_normalized, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or xy.ndim != 2 or xy.shape[1] != 2 or len(P) != len(xy):
        raise ValueError(
            f"solve_pnp: need points (N, 3) and xy (N, 2), got {P.shape} and {xy.shape}"
        )
    refine = PnPRefine.NONE if refine is None else member_of(PnPRefine, refine, "solve_pnp: refine")
    n = len(P)
    if n < _MIN_POINTS:  # (for N >= 4 the kernel checks finiteness: status 3)
        if not (np.isfinite(P).all() and np.isfinite(xy).all()):
            raise ValueError(_NON_FINITE)
        return _fail("too_few_points", n)

    known_noise = sigma_px is not None and focal_px is not None
    var = (float(sigma_px) / float(focal_px)) ** 2 if known_noise else -1.0
    has_warm = initial_pose_obj2C is not None and refine is not PnPRefine.NONE
    if has_warm:
        R0 = np.ascontiguousarray(initial_pose_obj2C.R, dtype=float)
        t0 = np.ascontiguousarray(initial_pose_obj2C.t_mm, dtype=float)
    else:
        R0, t0 = _EYE3, _ZERO3
    # a converged warm start passing the chi-square test is accepted at once
    warm_cost_max = var * _chi2_999(2 * n - 6) if has_warm and known_noise else -1.0
    status, R, t, cost, cov, iterations = _solve_pnp_kernel(
        P, xy, _REFINE_MODES[refine], has_warm, R0, t0, _MAX_ITER, warm_cost_max, var
    )
    if status == 3:
        raise ValueError(_NON_FINITE)
    if status == 2:
        return _fail("degenerate", n)
    rms_n = (cost / n) ** 0.5
    rms_px = rms_n * float(focal_px) if focal_px is not None else None
    status_name = "ok" if status == 0 else "not_converged"
    return PnPResult(status_name, Pose(R, t), cov, rms_px, rms_n, n, iterations)


@lru_cache(maxsize=64)
def _chi2_999(dof: int) -> float:
    """99.9 % quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    from scipy.stats import chi2  # imported on first use: scipy.stats is slow to import

    return float(chi2.ppf(0.999, dof))


# --------------------------------------------------------------------------- weighted refinement


@dataclass(frozen=True)
class GLSResult:
    """Outcome of :func:`refine_pnp_gls`.

    Attributes
    ----------
    status : str
        ``"ok"``, ``"not_converged"`` or ``"degenerate"`` (the weighted normal
        matrix is not positive definite, or a point is at or behind the camera).
    pose_obj2C : Pose or None
    cov_6x6 : ndarray, shape (6, 6), or None
        ``(J^T W J)^-1``: the covariance of the left camera-frame perturbation
        ``(dtheta rad, dt mm)`` when ``cov_xy`` is the image points' covariance.
    chi2 : float
        ``r^T W r`` at the returned pose (``W = cov_xy^-1``).
    dof : int
        ``2 N - 6``.
    iterations : int
    rms_px : float
        Reprojection RMS per point, px (NaN when not computed).
    """

    status: str
    pose_obj2C: Pose | None
    cov_6x6: np.ndarray | None
    chi2: float
    dof: int
    iterations: int
    rms_px: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def _gls_normal_equations_kernel(R, t, P, xy, W, H, g):
    """``chi2 = r^T W r``; fills ``H = J^T W J`` and ``g = J^T W r`` (see :func:`_refine_kernel`).

    ``r`` (2 N,) holds ``(x_0, y_0, x_1, ...)`` residuals, ``W`` (2 N, 2 N).  Returns
    ``inf`` when a point is at or behind the camera.
    """
    n = P.shape[0]
    r = np.empty(2 * n)
    J = np.empty((2 * n, 6))
    for k in range(n):
        front, px, py = _projection_jacobian_kernel(R, t, P, k, J[2 * k], J[2 * k + 1])
        if not front:
            return np.inf
        r[2 * k], r[2 * k + 1] = px - xy[k, 0], py - xy[k, 1]
    m = 2 * n
    WJ = np.zeros((m, 6))
    Wr = np.zeros(m)
    for i in range(m):
        for j in range(m):
            wij = W[i, j]
            if wij != 0.0:
                Wr[i] += wij * r[j]
                for c6 in range(6):
                    WJ[i, c6] += wij * J[j, c6]
    chi2 = 0.0
    for i in range(m):
        chi2 += r[i] * Wr[i]
    for p in range(6):
        gp = 0.0
        for i in range(m):
            gp += J[i, p] * Wr[i]
        g[p] = gp
        for q in range(p + 1):
            hpq = 0.0
            for i in range(m):
                hpq += J[i, p] * WJ[i, q]
            H[p, q] = H[q, p] = hpq
    return chi2


@njit(cache=True, nogil=True)
def gls_refine_kernel(R0, t0, P, xy, W, max_iter):
    """Gauss-Newton on ``r^T W r`` from ``(R0, t0)``: ``(status, R, t, chi2, cov, iterations)``.

    status 0 converged, 1 not converged, 2 degenerate.  Stops when a step
    would lower ``chi2`` by less than ``1e-10 (1 + chi2)``.
    """
    R, t = R0.copy(), t0.copy()
    H, g = np.empty((6, 6)), np.empty(6)
    L, delta, neg_g = np.zeros((6, 6)), np.empty(6), np.empty(6)
    chi2 = _gls_normal_equations_kernel(R, t, P, xy, W, H, g)
    if not chi2 < np.inf:
        return 2, R, t, chi2, np.zeros((6, 6)), 0
    for it in range(max_iter + 1):
        if not cholesky_kernel(H, L):
            return 2, R, t, chi2, np.zeros((6, 6)), it
        for i in range(6):
            neg_g[i] = -g[i]
        cholesky_solve_kernel(L, neg_g, delta)
        predicted = 0.0
        for i in range(6):
            predicted -= g[i] * delta[i]
        if predicted <= 1e-10 * (1.0 + chi2) or it == max_iter:
            status = 0 if predicted <= 1e-10 * (1.0 + chi2) else 1
            return status, R, t, chi2, scaled_inverse_spd_kernel(H, 1.0), it
        R_new = matrix_from_rotvec_kernel(delta[:3]) @ R
        t_new = np.empty(3)
        for i in range(3):
            t_new[i] = t[i] + delta[3 + i]
        chi2_new = _gls_normal_equations_kernel(R_new, t_new, P, xy, W, H, g)
        if not chi2_new < np.inf:
            return 2, R, t, chi2, np.zeros((6, 6)), it
        R, t, chi2 = R_new, t_new, chi2_new
    return 1, R, t, chi2, scaled_inverse_spd_kernel(H, 1.0), max_iter


def refine_pnp_gls(
    points_obj_mm, xy_normalized, info_xy, initial_pose_obj2C: Pose, max_iter: int = 10
) -> GLSResult:
    """Generalised least squares PnP: minimise ``r^T W r`` with correlated image-point noise.

    Starting from a solution of :func:`solve_pnp` (near the minimum), Gauss-Newton
    iterations on the whitened reprojection error; its minimum is the
    best linear unbiased pose for image errors of covariance ``W^-1``, and
    ``chi2`` there follows a chi-square distribution with ``2 N - 6`` degrees of
    freedom when that covariance is right.

    Parameters
    ----------
    points_obj_mm : array_like, shape (N, 3)
        Object points, mm.
    xy_normalized : array_like, shape (N, 2)
        Normalised image points.
    info_xy : array_like, shape (2 N, 2 N)
        ``W``: the inverse covariance of ``(x_0, y_0, x_1, y_1, ...)``,
        normalised units^-2 (block-diagonal for independent groups of points).
    initial_pose_obj2C : Pose
        Start, mm.
    max_iter : int

    Returns
    -------
    GLSResult
    """
    P = np.ascontiguousarray(points_obj_mm, dtype=float)
    xy = np.ascontiguousarray(xy_normalized, dtype=float)
    W = np.ascontiguousarray(info_xy, dtype=float)
    n = len(P)
    if xy.shape != (n, 2) or W.shape != (2 * n, 2 * n):
        raise ValueError(
            f"refine_pnp_gls: need points (N, 3), xy (N, 2), info (2N, 2N); "
            f"got {P.shape}, {xy.shape}, {W.shape}"
        )
    status, R, t, chi2, cov, it = gls_refine_kernel(
        np.ascontiguousarray(initial_pose_obj2C.R, dtype=float),
        np.ascontiguousarray(initial_pose_obj2C.t_mm, dtype=float),
        P,
        xy,
        W,
        int(max_iter),
    )
    if status == 2:
        return GLSResult("degenerate", None, None, float(chi2), 2 * n - 6, int(it))
    name = "ok" if status == 0 else "not_converged"
    return GLSResult(name, Pose(R, t), cov, float(chi2), 2 * n - 6, int(it))
