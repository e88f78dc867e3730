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
   Every real positive root (and every near-real one, which noise can make of a
   shallow double minimum) is a candidate.
4. For each candidate the axis ``X_med`` in C follows from the two recovered
   points; ``R_M2C = R0 rot_x(alpha)`` where ``R0`` is any rotation whose
   *first* column is that axis (the paper's eq. 18 writes the axis as the third
   column while rotating about X; we use the consistent first-column form).
   The linear system of eq. 20 in ``[c, s, tx, ty, tz, 1]`` is solved by SVD,
   ``(c, s)`` is normalised to a rotation, and ``t`` is re-solved by linear least
   squares with that rotation fixed.  ``M2C`` composed with ``O2M`` gives ``O2C``;
   the candidate with the least reprojection error is kept.
5. Refinement (``refine="gn"`` or ``"lm"``) minimises the reprojection error in
   normalised coordinates over a minimal 6-parameter update on SO(3) x R^3.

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


def _orthonormal_completion(a) -> np.ndarray:
    """Rotation matrix (3, 3) whose first column is the unit vector ``a`` (3,)."""
    ax, ay, az = (float(c) for c in a)
    # start from the coordinate axis least aligned with a
    if abs(ax) <= abs(ay) and abs(ax) <= abs(az):
        bx, by, bz = 1.0 - ax * ax, -ax * ay, -ax * az
    elif abs(ay) <= abs(az):
        bx, by, bz = -ay * ax, 1.0 - ay * ay, -ay * az
    else:
        bx, by, bz = -az * ax, -az * ay, 1.0 - az * az
    nb = (bx * bx + by * by + bz * bz) ** 0.5
    bx, by, bz = bx / nb, by / nb, bz / nb
    gx, gy, gz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    return np.array([[ax, bx, gx], [ay, by, gy], [az, bz, gz]])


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


def _derivative_poly(quartics) -> list:
    """Coefficients (highest first, degree 7) of ``F'/2 = sum_k f_k f_k'``."""
    g = [0.0] * 8
    for f in quartics:
        d = (4.0 * f[0], 3.0 * f[1], 2.0 * f[2], f[3])
        for i in range(5):
            fi = f[i]
            for j in range(4):
                g[i + j] += fi * d[j]
    return g


def _second_derivative_at(quartics, x: float) -> float:
    """``sum_k (f_k'^2 + f_k f_k'')`` at x (half of F'')."""
    total = 0.0
    for a4, a3, a2, a1, a0 in quartics:
        f = (((a4 * x + a3) * x + a2) * x + a1) * x + a0
        f1 = ((4.0 * a4 * x + 3.0 * a3) * x + 2.0 * a2) * x + a1
        f2 = (12.0 * a4 * x + 6.0 * a3) * x + 2.0 * a2
        total += f1 * f1 + f * f2
    return total


def _candidate_ratios(quartics) -> list:
    """Candidate depth ratios x: positive real roots of F' that are minima of F.

    All roots come from the companion matrix (LAPACK ``dgeev``).  Near-real
    complex pairs (|Im| <= 5 % |Re|) are kept by their real part: image noise can
    turn the shallow minimum of a near-ambiguous pose into such a pair.
    """
    g = _derivative_poly(quartics)
    scale = max(abs(c) for c in g)
    if scale == 0.0:
        return []
    while g and abs(g[0]) <= 1e-13 * scale:
        g = g[1:]
    deg = len(g) - 1
    if deg < 1:
        return []
    comp = np.zeros((deg, deg))
    comp[0, :] = [-c / g[0] for c in g[1:]]
    for i in range(1, deg):
        comp[i, i - 1] = 1.0
    wr, wi = lapack.dgeev(comp, compute_vl=0, compute_vr=0)[:2]
    xs = []
    for re, im in zip(wr.tolist(), wi.tolist(), strict=True):
        if re <= 0.0:
            continue
        if im == 0.0:
            if _second_derivative_at(quartics, re) >= 0.0:
                xs.append(re)
        elif im > 0.0 and im <= _NEAR_REAL * re:  # one of each conjugate pair
            xs.append(re)
    return xs


def _rays(xy: np.ndarray) -> np.ndarray:
    h = np.empty((len(xy), 3))
    h[:, :2] = xy
    h[:, 2] = 1.0
    return h / np.sqrt(np.sum(h * h, axis=1))[:, None]


def _candidates_for_pair(P, xy, v, iL, iR, BtB_inv):
    """Candidate poses ``O2C`` (R (m, 3, 3), t (m, 3)) with the axis pair (L, R), or None."""
    n = len(P)
    others = [k for k in range(n) if k != iL and k != iR]
    vL, vR = v[iL], v[iR]
    vk = v[others]
    cLR = float(vL @ vR)
    dLR2 = float(np.sum((P[iL] - P[iR]) ** 2))
    K1 = (np.sum((P[others] - P[iL]) ** 2, axis=1) / dLR2).tolist()
    K2 = (np.sum((P[others] - P[iR]) ** 2, axis=1) / dLR2).tolist()
    quartics = _quartics(cLR, (vk @ vL).tolist(), (vk @ vR).tolist(), K1, K2)
    xs = _candidate_ratios(quartics)
    if not xs:
        return None
    xs = np.array(xs)
    # intermediate frame M: origin at the midpoint of L R, X_med along L -> R
    d_obj = P[iR] - P[iL]
    R_M2O = _orthonormal_completion(d_obj / np.sqrt(dLR2))
    mid = 0.5 * (P[iL] + P[iR])
    Pm = (P - mid) @ R_M2O
    X, Y, Z = Pm[:, 0], Pm[:, 1], Pm[:, 2]
    u, w = xy[:, 0], xy[:, 1]
    # depths of L and R and the axis X_med in C, one per candidate
    tL = np.sqrt(dLR2 / (xs * xs - 2.0 * cLR * xs + 1.0))
    axes = (xs * tL)[:, None] * vR - tL[:, None] * vL
    axes /= np.sqrt(np.sum(axes * axes, axis=1))[:, None]
    m = len(xs)
    R0s = np.array([_orthonormal_completion(axes[j]) for j in range(m)])
    a, b, g = R0s[:, :, 0], R0s[:, :, 1], R0s[:, :, 2]  # (m, 3) columns of R0
    # R_M2C X = X a + c (Y b + Z g) + s (Y g - Z b)          (eq. 18-19)
    Cc = Y[None, :, None] * b[:, None, :] + Z[None, :, None] * g[:, None, :]  # (m, n, 3)
    Cs = Y[None, :, None] * g[:, None, :] - Z[None, :, None] * b[:, None, :]
    C0 = X[None, :, None] * a[:, None, :]
    # eq. 20: rows u p_z - p_x = 0 and v p_z - p_y = 0 in [c, s, tx, ty, tz, 1]
    A = np.zeros((m, 2 * n, 6))
    A[:, :n, 0] = u * Cc[:, :, 2] - Cc[:, :, 0]
    A[:, n:, 0] = w * Cc[:, :, 2] - Cc[:, :, 1]
    A[:, :n, 1] = u * Cs[:, :, 2] - Cs[:, :, 0]
    A[:, n:, 1] = w * Cs[:, :, 2] - Cs[:, :, 1]
    A[:, :n, 2] = -1.0
    A[:, n:, 3] = -1.0
    A[:, :n, 4] = u
    A[:, n:, 4] = w
    A[:, :n, 5] = u * C0[:, :, 2] - C0[:, :, 0]
    A[:, n:, 5] = w * C0[:, :, 2] - C0[:, :, 1]
    sol = np.linalg.svd(A)[2][:, -1, :]  # (m, 6) right singular vectors
    cs = sol[:, :2] * np.where(sol[:, 5] < 0.0, -1.0, 1.0)[:, None]
    cs /= np.sqrt(np.sum(cs * cs, axis=1))[:, None]
    c, s = cs[:, 0:1], cs[:, 1:2]
    R_M2C = np.empty((m, 3, 3))
    R_M2C[:, :, 0] = a
    R_M2C[:, :, 1] = c * b + s * g
    R_M2C[:, :, 2] = c * g - s * b
    Rs = R_M2C @ R_M2O.T  # O2C
    # translation by linear least squares with the rotation fixed:
    # -tx + u tz = q_x - u q_z ; -ty + w tz = q_y - w q_z
    q = P @ Rs.transpose(0, 2, 1)  # (m, n, 3)
    rx = q[:, :, 0] - u * q[:, :, 2]
    ry = q[:, :, 1] - w * q[:, :, 2]
    Btr = np.stack([-rx.sum(axis=1), -ry.sum(axis=1), rx @ u + ry @ w], axis=1)
    ts = Btr @ BtB_inv.T
    return Rs, ts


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


def _costs(Rs, ts, P, xy) -> np.ndarray:
    """Sum of squared normalised residuals of each candidate (m,); inf if behind the camera."""
    q = P @ Rs.transpose(0, 2, 1) + ts[:, None, :]
    z = q[:, :, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = q[:, :, :2] / z[:, :, None] - xy
    cost = np.sum(r * r, axis=(1, 2))
    cost[np.any(z <= 0.0, axis=1) | ~np.isfinite(cost)] = np.inf
    return cost


def _normal_equations(R, t, P, xy, zeros):
    """``cost, H = J^T J, g = J^T r`` for the left perturbation ``(dtheta, dt)``."""
    RX = P @ R.T
    q = RX + t
    iz = 1.0 / q[:, 2]
    px = q[:, 0] * iz
    py = q[:, 1] * iz
    rx = px - xy[:, 0]
    ry = py - xy[:, 1]
    a, b, c = RX[:, 0] * iz, RX[:, 1] * iz, RX[:, 2] * iz
    # d proj / d q = iz [[1, 0, -px], [0, 1, -py]];  d q / d(dtheta, dt) = [-[RX]_x, I]
    Jx = np.array([-px * b, c + px * a, -b, iz, zeros, -px * iz])
    Jy = np.array([-c - py * b, py * a, a, zeros, iz, -py * iz])
    H = Jx @ Jx.T + Jy @ Jy.T
    g = Jx @ rx + Jy @ ry
    cost = float(rx @ rx + ry @ ry)
    if not (q[:, 2] > 0.0).all():
        cost = np.inf
    return cost, H, g


def _solve6(H, rhs):
    rhs = rhs.reshape(6, 1)
    ok, x = cv2.solve(H, rhs, flags=cv2.DECOMP_CHOLESKY)
    if not ok:
        ok, x = cv2.solve(H, rhs, flags=cv2.DECOMP_SVD)
        if not ok:
            return None
    return x.ravel()


def _exp_so3(w: np.ndarray) -> np.ndarray:
    # OpenCV's Rodrigues: a library rotation-vector exponential, ~10x faster than
    # scipy's Rotation for a single 3-vector, which matters in the 200 Hz loop.
    return cv2.Rodrigues(w)[0]


def _refine(R, t, P, xy, method: str):
    """Gauss-Newton (``"gn"``) or Levenberg-Marquardt (``"lm"``) on the reprojection error.

    Returns ``R, t, cost, H, iterations, converged``; ``H`` is ``J^T J`` at the
    returned pose.
    """
    zeros = np.zeros(len(P))
    cost, H, g = _normal_equations(R, t, P, xy, zeros)
    lam = 0.0
    tscale = 1.0 + float(np.max(np.abs(t)))
    for it in range(1, _MAX_ITER + 1):
        Hd = H + lam * np.diag(np.diag(H)) if lam > 0.0 else H
        delta = _solve6(Hd, -g)
        if delta is None:
            return R, t, cost, H, it, False
        R_new = _exp_so3(delta[:3]) @ R
        t_new = t + delta[3:]
        cost_new, H_new, g_new = _normal_equations(R_new, t_new, P, xy, zeros)
        step = max(float(np.max(np.abs(delta[:3]))), float(np.max(np.abs(delta[3:]))) / tscale)
        if method == "lm" and not cost_new <= cost:
            # reject and damp; a rejected step that is already tiny means we are there
            if step < 1e-12:
                return R, t, cost, H, it, True
            lam = 1e-4 if lam == 0.0 else lam * 10.0
            if lam > 1e8:
                return R, t, cost, H, it, False
            continue
        if not np.isfinite(cost_new):
            return R, t, cost, H, it, False
        decrease = cost - cost_new
        R, t, cost, H, g = R_new, t_new, cost_new, H_new, g_new
        lam = lam * 0.1 if lam > 1e-10 else 0.0
        # converged when the error no longer falls (relative 1e-10: the pose is then
        # within ~1e-5 of its noise standard deviation of the minimum), or is nil
        if step < 1e-12 or decrease <= 1e-10 * cost or cost < 1e-30:
            return R, t, cost, H, it, True
    return R, t, cost, H, _MAX_ITER, False


def solve_pnp(
    points_obj_mm,
    xy_normalized,
    *,
    refine: str | None = "lm",
    sigma_px: float | None = None,
    focal_px: float | None = None,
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

    # pairs ordered by projected length, longest first (the paper's choice of axis)
    diff = xy[:, None, :] - xy[None, :, :]
    d2 = np.sum(diff * diff, axis=2)
    iu, ju = np.triu_indices(n, 1)
    order = np.argsort(-d2[iu, ju], kind="stable")
    iL, iR = int(iu[order[0]]), int(ju[order[0]])
    # degeneracy: all object points (or all image points) on one line
    if _collinear(P, iL, iR) or _collinear(xy, iL, iR):
        return _fail("degenerate", n)

    v = _rays(xy)
    su, sw = float(xy[:, 0].sum()), float(xy[:, 1].sum())
    BtB = np.array([[n, 0.0, -su], [0.0, n, -sw], [-su, -sw, float(np.sum(xy * xy))]])
    BtB_inv = np.linalg.inv(BtB)
    best = None
    for idx in order[:3]:
        iL, iR = int(iu[idx]), int(ju[idx])
        if np.sum((P[iL] - P[iR]) ** 2) == 0.0:
            continue
        cands = _candidates_for_pair(P, xy, v, iL, iR, BtB_inv)
        if cands is None:
            continue
        Rs, ts = cands
        costs = _costs(Rs, ts, P, xy)
        if np.isfinite(costs).any():
            best = (Rs, ts, costs)
            break
    if best is None:
        return _fail("degenerate", n)
    Rs, ts, costs = best
    order_c = np.argsort(costs, kind="stable")
    zeros = np.zeros(n)

    iterations = 0
    converged = True
    if refine is None:
        j = int(order_c[0])
        R, t = Rs[j], ts[j]
        cost, H, _ = _normal_equations(R, t, P, xy, zeros)
    else:
        # refine the best candidate, and a runner-up whose closed-form cost is close
        # (the two-fold ambiguity of near-frontal planar targets)
        c0 = costs[order_c[0]]
        results = [_refine(Rs[order_c[0]], ts[order_c[0]], P, xy, refine)]
        for j in order_c[1:3]:
            if not costs[j] <= _AMBIGUITY_RATIO * c0 + 1e-24:
                break
            results.append(_refine(Rs[j], ts[j], P, xy, refine))
        k = min(range(len(results)), key=lambda i: results[i][2])
        R, t, cost, H, iterations, converged = results[k]
    if not np.isfinite(cost):
        return _fail("degenerate", n)
    status = "ok" if converged else "not_converged"
    if sigma_px is not None and focal_px is not None:
        var = (float(sigma_px) / float(focal_px)) ** 2
    else:
        var = cost / (2 * n - 6)
    ok, Hinv = cv2.invert(H, flags=cv2.DECOMP_CHOLESKY)
    cov = var * Hinv if ok else np.full((6, 6), np.inf)
    rms_n = float(np.sqrt(cost / n))
    rms_px = rms_n * float(focal_px) if focal_px is not None else None
    return PnPResult(status, Pose(R, t), cov, rms_px, rms_n, n, iterations)


def _collinear(pts: np.ndarray, iL: int, iR: int) -> bool:
    """Whether every point lies within a relative tolerance of the line through pts[iL], pts[iR]."""
    d = pts[iR] - pts[iL]
    dd = float(d @ d)
    if dd == 0.0:
        return True
    rel = pts - pts[iL]
    along = rel @ d / dd
    off = rel - along[:, None] * d
    return float(np.max(np.sum(off * off, axis=1))) <= (_COLLINEAR_TOL**2) * dd
