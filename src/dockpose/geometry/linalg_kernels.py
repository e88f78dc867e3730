"""Small dense linear algebra in compiled kernels: Cholesky, inverses, polynomial roots, SVD.

The solvers of both chains work on matrices of a handful of rows (the PnP's
6x6 normal equations and 12x6 eq. 20 system, a degree-7 polynomial's companion
matrix, a petal's 4x4 vertex covariance, the wMPS epoch and node normal
equations).  numba's LAPACK wrappers would cost
seconds of first-use compile time and a call each, so these are written as
plain loops that other kernels call:

- :func:`cholesky_kernel`, :func:`cholesky_solve_kernel`,
  :func:`scaled_inverse_spd_kernel`: symmetric positive definite systems (a
  pivot below DBL_EPSILON counts as not positive definite, like OpenCV's
  ``DECOMP_CHOLESKY``);
- :func:`inv_sym3_kernel`: the closed-form inverse of a symmetric 3x3;
- :func:`poly_roots_kernel`: polynomial roots as the eigenvalues of the balanced
  companion matrix (:func:`balance_kernel`, then Francis double-shift QR,
  :func:`hessenberg_eigenvalues_kernel`: the algorithm of LAPACK ``dgebal`` +
  ``dhseqr`` for small matrices);
- :func:`jacobi_svd_kernel`: one-sided Jacobi SVD (the method of OpenCV's
  ``SVDecomp``), and from it :func:`null_vector_kernel` and the minimum-norm
  least-squares solve :func:`pinv_solve_kernel`;
- :func:`stable_order_kernel`: an insertion-sort argsort (ties in index order).

Each is tested against numpy / scipy (``tests/test_vision_linalg_kernels.py``).
The compile-time rules of ``docs/DEVELOPING.md`` apply: the kernels only other
kernels call have no Python wrapper (``no_cpython_wrapper=True,
no_cfunc_wrapper=True``); the ones tests call directly keep theirs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "balance_kernel",
    "cholesky_kernel",
    "cholesky_solve_kernel",
    "hessenberg_eigenvalues_kernel",
    "inv_sym3_kernel",
    "jacobi_svd_kernel",
    "null_vector_kernel",
    "pinv_solve_kernel",
    "poly_roots_kernel",
    "scaled_inverse_spd_kernel",
    "stable_order_kernel",
]

_CHOL_PIVOT_MIN = 2.220446049250313e-16  # DBL_EPSILON: a smaller Cholesky pivot is singular


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def cholesky_kernel(A, L):
    """Lower Cholesky factor of the symmetric (m, m) ``A`` into ``L``; False if not SPD.

    Like OpenCV's ``DECOMP_CHOLESKY`` (which this module used before), a pivot
    below DBL_EPSILON counts as a failure.
    """
    m = A.shape[0]
    for i in range(m):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s >= _CHOL_PIVOT_MIN:
                    return False
                L[i, i] = s**0.5
            else:
                L[i, j] = s / L[j, j]
    return True


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def cholesky_solve_kernel(L, b, x):
    """Solve ``L L^T x = b`` in place of ``x``."""
    m = L.shape[0]
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, m):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def scaled_inverse_spd_kernel(H, var):
    """``var * H^-1`` of the symmetric (m, m) ``H`` by Cholesky; all ``inf`` if H is not SPD."""
    m = H.shape[0]
    L = np.zeros((m, m))
    cov = np.empty((m, m))
    if not cholesky_kernel(H, L):
        cov[:] = np.inf
        return cov
    e = np.zeros(m)
    col = np.empty(m)
    for j in range(m):
        e[:] = 0.0
        e[j] = 1.0
        cholesky_solve_kernel(L, e, col)
        for i in range(m):
            cov[i, j] = var * col[i]
    return cov


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def inv_sym3_kernel(a, b, c, d, e, f):
    """Inverse of the symmetric ``[[a, b, c], [b, d, e], [c, e, f]]``, row-major, shape (9,)."""
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    det = a * A + b * B + c * C
    out = np.empty(9)
    out[0], out[1], out[2] = A / det, B / det, C / det
    out[3], out[4], out[5] = B / det, D / det, E / det
    out[6], out[7], out[8] = C / det, E / det, F / det
    return out


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def stable_order_kernel(values):
    """Indices that sort ``values`` (1-D) ascending, ties in index order (insertion sort)."""
    n = values.shape[0]
    order = np.empty(n, np.int64)
    for k in range(n):
        j = k
        v = values[k]
        while j > 0 and values[order[j - 1]] > v:
            order[j] = order[j - 1]
            j -= 1
        order[j] = k
    return order


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def balance_kernel(a):
    """Balance the square matrix ``a`` in place by powers of 2 (a diagonal similarity).

    Equal row and column norms make the eigenvalues of a companion matrix with
    widely scaled coefficients accurate (LAPACK ``dgebal``'s scaling step,
    after Parlett & Reinsch 1969 as in Numerical Recipes' ``balanc``).
    """
    n = a.shape[0]
    done = False
    while not done:
        done = True
        for i in range(n):
            c = r = 0.0
            for j in range(n):
                if j != i:
                    c += abs(a[j, i])
                    r += abs(a[i, j])
            if c != 0.0 and r != 0.0:
                g = r / 2.0
                f = 1.0
                s = c + r
                while c < g:
                    f *= 2.0
                    c *= 4.0
                g = r * 2.0
                while c > g:
                    f /= 2.0
                    c /= 4.0
                if (c + r) / f < 0.95 * s:
                    done = False
                    g = 1.0 / f
                    for j in range(n):
                        a[i, j] *= g
                    for j in range(n):
                        a[j, i] *= f


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def hessenberg_eigenvalues_kernel(a):
    """Eigenvalues ``(wr, wi)`` of the upper Hessenberg ``a`` (destroyed); ok flag.

    Francis double-shift QR (Wilkinson & Reinsch's ``hqr``, as in Numerical
    Recipes), the algorithm of LAPACK ``dhseqr`` for small matrices: a real root
    comes out with ``wi == 0`` exactly, a complex pair as ``(re, -im), (re, +im)``.
    ok is False when 100 iterations did not split off an eigenvalue.
    """
    n = a.shape[0]
    wr = np.zeros(n)
    wi = np.zeros(n)
    anorm = 0.0
    for i in range(n):
        for j in range(max(i - 1, 0), n):
            anorm += abs(a[i, j])
    nn = n - 1
    t = 0.0
    x = y = z = w = p = q = r = s = 0.0
    while nn >= 0:
        its = 0
        while True:
            # look for a single small subdiagonal element
            l = nn
            while l >= 1:
                s = abs(a[l - 1, l - 1]) + abs(a[l, l])
                if s == 0.0:
                    s = anorm
                if abs(a[l, l - 1]) + s == s:
                    a[l, l - 1] = 0.0
                    break
                l -= 1
            x = a[nn, nn]
            if l == nn:  # one root
                wr[nn] = x + t
                wi[nn] = 0.0
                nn -= 1
                break
            y = a[nn - 1, nn - 1]
            w = a[nn, nn - 1] * a[nn - 1, nn]
            if l == nn - 1:  # two roots
                p = 0.5 * (y - x)
                q = p * p + w
                z = abs(q) ** 0.5
                x += t
                if q >= 0.0:
                    z = p + (z if p >= 0.0 else -z)
                    wr[nn - 1] = wr[nn] = x + z
                    if z != 0.0:
                        wr[nn] = x - w / z
                    wi[nn - 1] = wi[nn] = 0.0
                else:
                    wr[nn - 1] = wr[nn] = x + p
                    wi[nn - 1] = -z
                    wi[nn] = z
                nn -= 2
                break
            if its == 100:
                return wr, wi, False
            if its % 10 == 0 and its > 0:  # exceptional shift
                t += x
                for i in range(nn + 1):
                    a[i, i] -= x
                s = abs(a[nn, nn - 1]) + abs(a[nn - 1, nn - 2])
                x = y = 0.75 * s
                w = -0.4375 * s * s
            its += 1
            # two consecutive small subdiagonal elements
            m = nn - 2
            while m >= l:
                z = a[m, m]
                r = x - z
                s = y - z
                p = (r * s - w) / a[m + 1, m] + a[m, m + 1]
                q = a[m + 1, m + 1] - z - r - s
                r = a[m + 2, m + 1]
                s = abs(p) + abs(q) + abs(r)
                p /= s
                q /= s
                r /= s
                if m == l:
                    break
                u = abs(a[m, m - 1]) * (abs(q) + abs(r))
                v = abs(p) * (abs(a[m - 1, m - 1]) + abs(z) + abs(a[m + 1, m + 1]))
                if u + v == v:
                    break
                m -= 1
            for i in range(m + 2, nn + 1):
                a[i, i - 2] = 0.0
                if i != m + 2:
                    a[i, i - 3] = 0.0
            # double QR step on rows l..nn and columns m..nn
            for k in range(m, nn):
                if k != m:
                    p = a[k, k - 1]
                    q = a[k + 1, k - 1]
                    r = 0.0
                    if k != nn - 1:
                        r = a[k + 2, k - 1]
                    x = abs(p) + abs(q) + abs(r)
                    if x != 0.0:
                        p /= x
                        q /= x
                        r /= x
                s = (p * p + q * q + r * r) ** 0.5
                if p < 0.0:
                    s = -s
                if s != 0.0:
                    if k == m:
                        if l != m:
                            a[k, k - 1] = -a[k, k - 1]
                    else:
                        a[k, k - 1] = -s * x
                    p += s
                    x = p / s
                    y = q / s
                    z = r / s
                    q /= p
                    r /= p
                    for j in range(k, nn + 1):
                        p = a[k, j] + q * a[k + 1, j]
                        if k != nn - 1:
                            p += r * a[k + 2, j]
                            a[k + 2, j] -= p * z
                        a[k + 1, j] -= p * y
                        a[k, j] -= p * x
                    mmin = nn if nn < k + 3 else k + 3
                    for i in range(l, mmin + 1):
                        p = x * a[i, k] + y * a[i, k + 1]
                        if k != nn - 1:
                            p += z * a[i, k + 2]
                            a[i, k + 2] -= p * r
                        a[i, k + 1] -= p * q
                        a[i, k] -= p
            if l >= nn - 1:
                break
    return wr, wi, True


@njit(cache=True, nogil=True)
def poly_roots_kernel(g):
    """Roots ``(wr, wi)`` of the polynomial ``g`` (highest power first); ok flag.

    Eigenvalues of the balanced companion matrix, after dropping negligible
    leading coefficients (``<= 1e-13`` of the largest); none (ok) for a constant.
    """
    scale = 0.0
    for c in g:
        scale = max(scale, abs(c))
    if scale == 0.0:
        return np.zeros(0), np.zeros(0), True
    lead = 0
    while abs(g[lead]) <= 1e-13 * scale:
        lead += 1
    deg = g.shape[0] - 1 - lead
    comp = np.zeros((deg, deg))
    for j in range(deg):
        comp[0, j] = -g[lead + 1 + j] / g[lead]
    for i in range(1, deg):
        comp[i, i - 1] = 1.0
    balance_kernel(comp)
    return hessenberg_eigenvalues_kernel(comp)


@njit(cache=True, nogil=True, no_cpython_wrapper=True, no_cfunc_wrapper=True)
def jacobi_svd_kernel(A):
    """One-sided Jacobi SVD of ``A`` (m, k), m >= k: ``(W, V)`` with ``A V = W``.

    Hestenes' method (that of OpenCV's ``SVDecomp``, which this module used
    before): column pairs of ``A V`` are rotated until mutually orthogonal to
    rounding.  The columns of ``W`` are then ``sigma_j u_j``: their norms are the
    singular values, ``V`` (k, k) holds the right singular vectors as columns.
    """
    m, k = A.shape
    W = A.copy()
    V = np.zeros((k, k))  # the identity (np.eye compiles a helper of its own)
    for j in range(k):
        V[j, j] = 1.0
    for _ in range(60):
        rotated = False
        for p in range(k - 1):
            for q in range(p + 1, k):
                alpha = beta = gamma = 0.0
                for i in range(m):
                    alpha += W[i, p] * W[i, p]
                    beta += W[i, q] * W[i, q]
                    gamma += W[i, p] * W[i, q]
                if abs(gamma) <= 1e-15 * (alpha * beta) ** 0.5 or gamma == 0.0:
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                tt = 1.0 / (abs(zeta) + (1.0 + zeta * zeta) ** 0.5)
                if zeta < 0.0:
                    tt = -tt
                c = 1.0 / (1.0 + tt * tt) ** 0.5
                s = c * tt
                for i in range(m):
                    wp, wq = W[i, p], W[i, q]
                    W[i, p] = c * wp - s * wq
                    W[i, q] = s * wp + c * wq
                for i in range(k):
                    vp, vq = V[i, p], V[i, q]
                    V[i, p] = c * vp - s * vq
                    V[i, q] = s * vp + c * vq
        if not rotated:
            break
    return W, V


@njit(cache=True, nogil=True)
def null_vector_kernel(A):
    """Right singular vector of the least singular value of ``A`` (m, k), m >= k.

    From :func:`jacobi_svd_kernel`: the column of ``V`` under the shortest
    column of ``A V`` (sign arbitrary).
    """
    W, V = jacobi_svd_kernel(A)
    m, k = A.shape
    best = 0
    best_norm = np.inf
    for j in range(k):
        nrm = 0.0
        for i in range(m):
            nrm += W[i, j] * W[i, j]
        if nrm < best_norm:
            best, best_norm = j, nrm
    return V[:, best].copy()


@njit(cache=True, nogil=True)
def pinv_solve_kernel(A, b, x):
    """Least-squares minimum-norm solution of ``A x = b`` (square A) into ``x``.

    Pseudo-inverse by :func:`jacobi_svd_kernel`; singular values below
    ``k * DBL_EPSILON`` times the largest count as zero.
    """
    W, V = jacobi_svd_kernel(A)
    m, k = A.shape
    sv = np.empty(k)
    for j in range(k):
        nrm = 0.0
        for i in range(m):
            nrm += W[i, j] * W[i, j]
        sv[j] = nrm**0.5
    sv_max = 0.0
    for j in range(k):
        sv_max = max(sv_max, sv[j])
    cut = k * 2.220446049250313e-16 * sv_max
    x[:] = 0.0
    for j in range(k):
        if not sv[j] > cut:
            continue
        # x += v_j (u_j . b) / sigma_j, with u_j = W[:, j] / sigma_j
        ub = 0.0
        for i in range(m):
            ub += W[i, j] * b[i]
        f = ub / (sv[j] * sv[j])
        for i in range(k):
            x[i] += V[i, j] * f
