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
from functools import lru_cache

import cv2
import numpy as np
from scipy.linalg import lapack

from dockpose.geometry.transforms import Pose

__all__ = ["STATUSES", "PnPResult", "reprojection_residuals", "solve_pnp"]

STATUSES = ("ok", "too_few_points", "degenerate", "not_converged")

_MIN_POINTS = 4
_MAX_ITER = 30
_COLLINEAR_TOL = 1e-9  # relative off-line spread below which points count as collinear
_NEAR_REAL = 0.05  # |Im| / |Re| up to which a root of F' is still taken as a candidate
_AMBIGUITY_RATIO = 4.0  # also refine a runner-up whose closed-form cost is within this factor
_F_PRUNE = 1e4  # keep minima of F up to this multiple of the least one
_RTOL_DECREASE = 1e-8  # stop when a Gauss-Newton step would lower the error by less
_RTOL_LAST_STEP = 1e-4  # a step predicted to lower it by less is the last one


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

    def std_6(self) -> np.ndarray | None:
        """Standard deviations ``(dtheta_rad[3], dt_mm[3])`` from ``cov_6x6``, or None."""
        if self.cov_6x6 is None:
            return None
        return np.sqrt(np.clip(np.diag(self.cov_6x6), 0.0, None))


def _fail(status: str, n: int) -> PnPResult:
    return PnPResult(status, None, None, None, None, n, 0)


def _quartics(cLR, cLk, cRk, K1, K2):
    """Quartics ``f_k(x)``, ``x = t_R / t_L``, of the triples ``{L, R, k}`` (eq. 17).

    With unit rays ``v_i``, depths ``t_i`` along them, ``c_ij = v_i . v_j``,
    ``D = x^2 - 2 cLR x + 1`` (so ``t_L^2 D = d_LR^2``) and ``y = t_k / t_L``:
    ``1 + y^2 - 2 y cLk = K1 D`` and ``x^2 + y^2 - 2 x y cRk = K2 D`` with
    ``K1 = d_Lk^2 / d_LR^2``, ``K2 = d_Rk^2 / d_LR^2``.  Their difference is
    linear in y: ``y M = N`` with ``M = 2 (cRk x - cLk)`` and
    ``N = x^2 - 1 + (K1 - K2) D``; substituted into the first,
    ``N^2 - 2 cLk N M + (1 - K1 D) M^2 = 0``.

    Plain Python floats (K is at most a handful).  Returns a list of 5-lists,
    highest power first, each scaled to unit norm so that every triple weighs
    the same in ``F``.
    """
    out = []
    for lk, rk, k1, k2 in zip(cLk, cRk, K1, K2, strict=True):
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
            out.append([a4 / nrm, a3 / nrm, a2 / nrm, a1 / nrm, a0 / nrm])
    return out


def _F_poly(quartics) -> list:
    """Coefficients (highest first, degree 8) of ``F = sum_k f_k^2``."""
    F = [0.0] * 9
    for f0, f1, f2, f3, f4 in quartics:
        F[0] += f0 * f0
        F[1] += 2.0 * f0 * f1
        F[2] += 2.0 * f0 * f2 + f1 * f1
        F[3] += 2.0 * (f0 * f3 + f1 * f2)
        F[4] += 2.0 * (f0 * f4 + f1 * f3) + f2 * f2
        F[5] += 2.0 * (f1 * f4 + f2 * f3)
        F[6] += 2.0 * f2 * f4 + f3 * f3
        F[7] += 2.0 * f3 * f4
        F[8] += f4 * f4
    return F


def _derivatives_at(quartics, x: float) -> tuple[float, float]:
    """``(sum_k f_k f_k', sum_k (f_k'^2 + f_k f_k''))`` at x: half of F' and of F''."""
    d1 = d2 = 0.0
    for a4, a3, a2, a1, a0 in quartics:
        f = (((a4 * x + a3) * x + a2) * x + a1) * x + a0
        f1 = ((4.0 * a4 * x + 3.0 * a3) * x + 2.0 * a2) * x + a1
        f2 = (12.0 * a4 * x + 6.0 * a3) * x + 2.0 * a2
        d1 += f * f1
        d2 += f1 * f1 + f * f2
    return d1, d2


def _F_at(quartics, x: float) -> float:
    """``F(x) = sum_k f_k(x)^2`` from the quartics (no cancellation, never negative)."""
    total = 0.0
    for a4, a3, a2, a1, a0 in quartics:
        f = (((a4 * x + a3) * x + a2) * x + a1) * x + a0
        total += f * f
    return total


def _horner(c, x: float) -> float:
    v = 0.0
    for ci in c:
        v = v * x + ci
    return v


def _candidate_ratios(quartics) -> list:
    """Candidate depth ratios x: positive real roots of F' that are minima of F.

    ``F = sum f_k^2`` (degree 8); ``F' = 2 sum f_k f_k'`` (degree 7).  All roots
    of F' come from its companion matrix (LAPACK ``dgeev``).  Near-real complex
    pairs (|Im| <= 5 % |Re|) are kept by their real part: image noise can turn
    the shallow minimum of a near-ambiguous pose into such a pair.  Minima whose
    F exceeds ``_F_PRUNE`` times the least one are dropped (on the benchmark
    poses the finally chosen candidate never had more than ~400 times the least
    F); the surviving real roots are polished by two Newton steps on F'.
    """
    Fc = _F_poly(quartics)
    g = [(8 - i) * Fc[i] for i in range(8)]  # F'
    dg = [(7 - i) * g[i] for i in range(7)]  # F''
    scale = max(abs(c) for c in g)
    if scale == 0.0:
        return []
    lead = 0
    while abs(g[lead]) <= 1e-13 * scale:
        lead += 1
    gl = g[lead:]
    deg = len(gl) - 1
    if deg < 1:
        return []
    comp = np.zeros((deg, deg))
    comp[0, :] = [-c / gl[0] for c in gl[1:]]
    for i in range(1, deg):
        comp[i, i - 1] = 1.0
    wr, wi = lapack.dgeev(comp, compute_vl=0, compute_vr=0)[:2]
    cands = []
    for re, im in zip(wr.tolist(), wi.tolist(), strict=True):
        if re <= 0.0:
            continue
        if im == 0.0:
            if _horner(dg, re) >= 0.0:  # a minimum of F
                cands.append((_F_at(quartics, re), re, True))
        elif im > 0.0 and im <= _NEAR_REAL * re:  # one of each conjugate pair
            cands.append((_F_at(quartics, re), re, False))
    if not cands:
        return []
    F_min = min(c[0] for c in cands)
    xs = []
    for F, x, real in cands:
        if F > _F_PRUNE * F_min + 1e-20:
            continue
        if real:
            # derivatives from the quartics themselves: the expanded F' cancels badly
            # where F is flat
            for _ in range(2):
                d1, d2 = _derivatives_at(quartics, x)
                if d2 <= 0.0:
                    break
                x_new = x - d1 / d2
                if not x_new > 0.0:
                    break
                x = x_new
        xs.append(x)
    return xs


def _mat3_T_vec(R, v):
    """``R^T v`` for a row-major 3x3 tuple R and a 3-sequence v."""
    return (
        R[0] * v[0] + R[3] * v[1] + R[6] * v[2],
        R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
        R[2] * v[0] + R[5] * v[1] + R[8] * v[2],
    )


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


def _candidates_for_pair(Pl, xyl, rays, iL, iR, BtB_inv):
    """Closed-form candidate poses ``O2C`` with the axis pair (L, R).

    Plain Python floats for the per-point arithmetic (N is a handful: numpy's
    per-call overhead would dominate); LAPACK/OpenCV for the eigen- and SVD steps.

    Returns a list of ``(cost, R (3, 3) ndarray, t (3,) ndarray)``; cost is the
    sum of squared normalised residuals, ``inf`` if a point falls behind the camera.
    """
    n = len(Pl)
    PL, PR = Pl[iL], Pl[iR]
    vL, vR = rays[iL], rays[iR]
    cLR = vL[0] * vR[0] + vL[1] * vR[1] + vL[2] * vR[2]
    dx, dy, dz = PR[0] - PL[0], PR[1] - PL[1], PR[2] - PL[2]
    dLR2 = dx * dx + dy * dy + dz * dz
    cLk, cRk, K1, K2 = [], [], [], []
    for k in range(n):
        if k == iL or k == iR:
            continue
        vk, Pk = rays[k], Pl[k]
        cLk.append(vL[0] * vk[0] + vL[1] * vk[1] + vL[2] * vk[2])
        cRk.append(vR[0] * vk[0] + vR[1] * vk[1] + vR[2] * vk[2])
        K1.append(((Pk[0] - PL[0]) ** 2 + (Pk[1] - PL[1]) ** 2 + (Pk[2] - PL[2]) ** 2) / dLR2)
        K2.append(((Pk[0] - PR[0]) ** 2 + (Pk[1] - PR[1]) ** 2 + (Pk[2] - PR[2]) ** 2) / dLR2)
    xs = _candidate_ratios(_quartics(cLR, cLk, cRk, K1, K2))
    if not xs:
        return []
    # intermediate frame M: origin at the midpoint of L R, X_med along L -> R
    d = dLR2**0.5
    ea, eb, eg = _completion(dx / d, dy / d, dz / d)  # columns of R_M2O
    R_M2O = (ea[0], eb[0], eg[0], ea[1], eb[1], eg[1], ea[2], eb[2], eg[2])
    mx, my, mz = 0.5 * (PL[0] + PR[0]), 0.5 * (PL[1] + PR[1]), 0.5 * (PL[2] + PR[2])
    Pm = [_mat3_T_vec(R_M2O, (p[0] - mx, p[1] - my, p[2] - mz)) for p in Pl]
    out = []
    for x in xs:
        tL = (dLR2 / (x * x - 2.0 * cLR * x + 1.0)) ** 0.5
        tR = x * tL
        ax, ay, az = tR * vR[0] - tL * vL[0], tR * vR[1] - tL * vL[1], tR * vR[2] - tL * vL[2]
        na = (ax * ax + ay * ay + az * az) ** 0.5
        a, b, g = _completion(ax / na, ay / na, az / na)  # columns of R0 (eq. 18)
        # eq. 19-20: R_M2C X = X a + c (Y b + Z g) + s (Y g - Z b);
        # rows u p_z - p_x = 0 and v p_z - p_y = 0 in [c, s, tx, ty, tz, 1]
        rows = []
        a0, a1, a2 = a
        b0, b1, b2 = b
        g0, g1, g2 = g
        for (X, Y, Z), (u, w) in zip(Pm, xyl, strict=True):
            # rho . v = u v_z - v_x (x row) and w v_z - v_y (y row)
            rb, rg = u * b2 - b0, u * g2 - g0
            rows.append([Y * rb + Z * rg, Y * rg - Z * rb, -1.0, 0.0, u, X * (u * a2 - a0)])
            rb, rg = w * b2 - b1, w * g2 - g1
            rows.append([Y * rb + Z * rg, Y * rg - Z * rb, 0.0, -1.0, w, X * (w * a2 - a1)])
        vt = cv2.SVDecomp(np.array(rows), flags=cv2.SVD_MODIFY_A)[2]
        c, s, last = float(vt[5, 0]), float(vt[5, 1]), float(vt[5, 5])
        if last < 0.0:
            c, s = -c, -s
        ncs = (c * c + s * s) ** 0.5
        if ncs == 0.0:
            continue
        c, s = c / ncs, s / ncs
        # R_M2C columns, then R_O2C = R_M2C R_M2O^T
        c1 = (c * b[0] + s * g[0], c * b[1] + s * g[1], c * b[2] + s * g[2])
        c2 = (c * g[0] - s * b[0], c * g[1] - s * b[1], c * g[2] - s * b[2])
        # R[i][j] = a_i M[j][0] + c1_i M[j][1] + c2_i M[j][2] with M = R_M2O
        R = [
            a[i] * R_M2O[3 * j] + c1[i] * R_M2O[3 * j + 1] + c2[i] * R_M2O[3 * j + 2]
            for i in range(3)
            for j in range(3)
        ]
        # translation by linear least squares with the rotation fixed:
        # -tx + u tz = q_x - u q_z ;  -ty + w tz = q_y - w q_z
        q = []
        bx = by = bz = 0.0
        for (X, Y, Z), (u, w) in zip(Pl, xyl, strict=True):
            qx = R[0] * X + R[1] * Y + R[2] * Z
            qy = R[3] * X + R[4] * Y + R[5] * Z
            qz = R[6] * X + R[7] * Y + R[8] * Z
            q.append((qx, qy, qz))
            ex, ey = qx - u * qz, qy - w * qz
            bx -= ex
            by -= ey
            bz += u * ex + w * ey
        Bi = BtB_inv
        tx = Bi[0] * bx + Bi[1] * by + Bi[2] * bz
        ty = Bi[3] * bx + Bi[4] * by + Bi[5] * bz
        tz = Bi[6] * bx + Bi[7] * by + Bi[8] * bz
        cost = 0.0
        for (qx, qy, qz), (u, w) in zip(q, xyl, strict=True):
            z = qz + tz
            if z <= 0.0:
                cost = np.inf
                break
            ex, ey = (qx + tx) / z - u, (qy + ty) / z - w
            cost += ex * ex + ey * ey
        out.append((cost, np.array(R).reshape(3, 3), np.array([tx, ty, tz])))
    return out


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


def _normal_equations(R, t, Pl, xyl):
    """``cost, H = J^T J, g = J^T r`` for the left perturbation ``(dtheta, dt)``.

    ``J`` is the Jacobian of the normalised residuals; ``d proj / d q =
    [[1, 0, -px], [0, 1, -py]] / z`` and ``d q / d(dtheta, dt) = [-[R X]_x, I]``.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R.ravel().tolist()
    tx, ty, tz = t.tolist()
    J = []
    res = []
    cost = 0.0
    for (X, Y, Z), (u, w) in zip(Pl, xyl, strict=True):
        a = r00 * X + r01 * Y + r02 * Z
        b = r10 * X + r11 * Y + r12 * Z
        c = r20 * X + r21 * Y + r22 * Z
        z = c + tz
        if z <= 0.0:
            return np.inf, None, None
        iz = 1.0 / z
        px, py = (a + tx) * iz, (b + ty) * iz
        ex, ey = px - u, py - w
        cost += ex * ex + ey * ey
        a, b, c = a * iz, b * iz, c * iz
        J.append((-px * b, c + px * a, -b, iz, 0.0, -px * iz))
        J.append((-c - py * b, py * a, a, 0.0, iz, -py * iz))
        res.append(ex)
        res.append(ey)
    Jn = np.array(J)
    Jt = Jn.T
    return cost, Jt @ Jn, Jt @ np.array(res)


def _solve6(H, rhs):
    ok, x = cv2.solve(H, rhs.reshape(6, 1), flags=cv2.DECOMP_CHOLESKY)
    if not ok:
        ok, x = cv2.solve(H, rhs.reshape(6, 1), flags=cv2.DECOMP_SVD)
        if not ok:
            return None
    return x.ravel()


def _exp_so3(w: np.ndarray) -> np.ndarray:
    # OpenCV's Rodrigues: a library rotation-vector exponential, ~10x faster than
    # scipy's Rotation for a single 3-vector, which matters in the 200 Hz loop.
    return cv2.Rodrigues(w)[0]


def _refine(R, t, Pl, xyl, method: str):
    """Gauss-Newton (``"gn"``) or Levenberg-Marquardt (``"lm"``) on the reprojection error.

    Stops when the Gauss-Newton step would lower the squared error by less than
    ``_RTOL_DECREASE`` (1e-8) of itself (the pose is then within ~1e-4 of its
    noise standard deviation from the minimum) or the error is nil (noise-free
    data).  A step predicted to lower it by less than ``_RTOL_LAST_STEP``
    (1e-4) is taken as the last one without re-evaluating (the linearisation is
    exact to second order there, leaving ~1e-4 sigma); its cost is the
    predicted one and ``H`` that of the point before.

    Returns ``R, t, cost, H, iterations, converged``; ``H`` is ``J^T J`` at the
    returned pose.
    """
    cost, H, g = _normal_equations(R, t, Pl, xyl)
    if H is None:
        return R, t, cost, H, 0, False
    lam = 0.0
    for it in range(_MAX_ITER + 1):
        if cost < 1e-28:
            return R, t, cost, H, it, True
        Hd = H + lam * np.diag(np.diag(H)) if lam > 0.0 else H
        delta = _solve6(Hd, -g)
        if delta is None:
            return R, t, cost, H, it, False
        predicted = -float(g @ delta)  # decrease of the linearised cost
        if lam == 0.0 and predicted <= _RTOL_DECREASE * cost:
            return R, t, cost, H, it, True
        if it == _MAX_ITER:
            break
        R_new = _exp_so3(delta[:3]) @ R
        t_new = t + delta[3:]
        if lam == 0.0 and predicted <= _RTOL_LAST_STEP * cost:
            # a last, tiny Gauss-Newton step: its linearised outcome is exact to
            # second order, so take it without another evaluation (H from here)
            return R_new, t_new, cost - predicted, H, it + 1, True
        cost_new, H_new, g_new = _normal_equations(R_new, t_new, Pl, xyl)
        if cost_new <= cost or (method == "gn" and H_new is not None):
            # plain Gauss-Newton always takes the step
            R, t, cost, H, g = R_new, t_new, cost_new, H_new, g_new
            lam = lam * 0.1 if lam > 1e-8 else 0.0
            continue
        # Levenberg-Marquardt: reject and damp; a rejected negligible step means we are there
        if predicted <= _RTOL_DECREASE * cost:
            return R, t, cost, H, it, True
        lam = 1e-4 if lam == 0.0 else lam * 10.0
        if lam > 1e8:
            break
    return R, t, cost, H, _MAX_ITER, False


def solve_pnp(
    points_obj_mm,
    xy_normalized,
    *,
    refine: str | None = "lm",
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
    refine : {"lm", "gn", None}
        Non-linear refinement of the reprojection error after the closed-form
        step: Levenberg-Marquardt (default), Gauss-Newton, or none.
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
    P = np.asarray(points_obj_mm, dtype=float)
    xy = np.asarray(xy_normalized, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or xy.ndim != 2 or xy.shape[1] != 2 or len(P) != len(xy):
        raise ValueError(
            f"solve_pnp: need points (N, 3) and xy (N, 2), got {P.shape} and {xy.shape}"
        )
    if refine not in ("lm", "gn", None):
        raise ValueError(f"solve_pnp: refine must be 'lm', 'gn' or None, got {refine!r}")
    if not (np.isfinite(P).all() and np.isfinite(xy).all()):
        raise ValueError("solve_pnp: non-finite point or image coordinate")
    n = len(P)
    if n < _MIN_POINTS:
        return _fail("too_few_points", n)

    Pl = P.tolist()
    xyl = xy.tolist()
    # pairs ordered by projected length, longest first (the paper's choice of axis)
    pairs = []
    for i in range(n):
        ui, wi = xyl[i]
        for j in range(i + 1, n):
            pairs.append(((xyl[j][0] - ui) ** 2 + (xyl[j][1] - wi) ** 2, i, j))
    pairs.sort(key=lambda e: -e[0])
    _, iL, iR = pairs[0]
    # degeneracy: all object points (or all image points) on one line
    if _collinear(Pl, iL, iR) or _collinear(xyl, iL, iR):
        return _fail("degenerate", n)

    warm = None
    if initial_pose_obj2C is not None and refine is not None:
        warm = _refine(initial_pose_obj2C.R, initial_pose_obj2C.t_mm, Pl, xyl, refine)
        if not (warm[5] and warm[3] is not None):
            warm = None  # not converged: only the full solve counts
        elif sigma_px is not None and focal_px is not None:
            sigma_n2 = (float(sigma_px) / float(focal_px)) ** 2
            if warm[2] <= sigma_n2 * _chi2_999(2 * n - 6):
                return _result(warm, n, sigma_px, focal_px)

    rays = []
    su = sw = suw2 = 0.0
    for u, w in xyl:
        h = 1.0 / (u * u + w * w + 1.0) ** 0.5
        rays.append((u * h, w * h, h))
        su += u
        sw += w
        suw2 += u * u + w * w
    # (B^T B)^-1 of the translation columns of eq. 20 (the same for every candidate)
    BtB_inv = _inv_sym3(float(n), 0.0, -su, float(n), -sw, suw2)
    cands = []
    for _, iL, iR in pairs[:3]:
        if Pl[iL] == Pl[iR]:
            continue
        cands = [c for c in _candidates_for_pair(Pl, xyl, rays, iL, iR, BtB_inv) if c[0] < np.inf]
        if cands:
            break
    if not cands:
        return _fail("degenerate", n)
    cands.sort(key=lambda c: c[0])

    iterations = 0
    converged = True
    if refine is None:
        _, R, t = cands[0]
        cost, H, _ = _normal_equations(R, t, Pl, xyl)
    else:
        # refine the best candidate, and a runner-up whose closed-form cost is close
        # (the two-fold ambiguity of near-frontal planar targets)
        c0 = cands[0][0]
        results = [_refine(cands[0][1], cands[0][2], Pl, xyl, refine)]
        for cost_j, R_j, t_j in cands[1:3]:
            if not cost_j <= _AMBIGUITY_RATIO * c0 + 1e-24:
                break
            results.append(_refine(R_j, t_j, Pl, xyl, refine))
        if warm is not None:
            results.append(warm)
        R, t, cost, H, iterations, converged = min(results, key=lambda res: res[2])
    return _result((R, t, cost, H, iterations, converged), n, sigma_px, focal_px)


@lru_cache(maxsize=64)
def _chi2_999(dof: int) -> float:
    """99.9 % quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    from scipy.stats import chi2  # imported on first use: scipy.stats is slow to import

    return float(chi2.ppf(0.999, dof))


def _result(refined, n, sigma_px, focal_px) -> PnPResult:
    R, t, cost, H, iterations, converged = refined
    if H is None or not cost < np.inf:
        return _fail("degenerate", n)
    status = "ok" if converged else "not_converged"
    if sigma_px is not None and focal_px is not None:
        var = (float(sigma_px) / float(focal_px)) ** 2
    else:
        var = cost / (2 * n - 6)
    ok, Hinv = cv2.invert(H, flags=cv2.DECOMP_CHOLESKY)
    cov = var * Hinv if ok else np.full((6, 6), np.inf)
    rms_n = (cost / n) ** 0.5
    rms_px = rms_n * float(focal_px) if focal_px is not None else None
    return PnPResult(status, Pose(R, t), cov, rms_px, rms_n, n, iterations)


def _inv_sym3(a, b, c, d, e, f):
    """Inverse of the symmetric ``[[a, b, c], [b, d, e], [c, e, f]]`` as a row-major 9-list."""
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    det = a * A + b * B + c * C
    return [A / det, B / det, C / det, B / det, D / det, E / det, C / det, E / det, F / det]


def _collinear(pts: list, iL: int, iR: int) -> bool:
    """Whether every point (2-D or 3-D) lies on the line through pts[iL] and pts[iR].

    "On" means the squared distance is at most ``_COLLINEAR_TOL^2 |pts[iR] - pts[iL]|^2``;
    returns at the first point off the line.
    """
    A, B = pts[iL], pts[iR]
    if len(A) == 2:
        A, B = (A[0], A[1], 0.0), (B[0], B[1], 0.0)
    dx, dy, dz = B[0] - A[0], B[1] - A[1], B[2] - A[2]
    dd = dx * dx + dy * dy + dz * dz
    if dd == 0.0:
        return True
    tol2 = (_COLLINEAR_TOL * _COLLINEAR_TOL) * dd * dd
    for p in pts:
        rx, ry = p[0] - A[0], p[1] - A[1]
        rz = p[2] - A[2] if len(p) == 3 else 0.0
        # |r x d|^2 = dist^2 |d|^2
        cx, cy, cz = ry * dz - rz * dy, rz * dx - rx * dz, rx * dy - ry * dx
        if cx * cx + cy * cy + cz * cz > tol2:
            return False
    return True
