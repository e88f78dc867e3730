"""Compiled epoch LM and motion node fit: the recorded Python results, and per-row weights.

``tests/data/wmps_kernel_cases.npz`` holds inputs and outputs of the numpy
implementations these kernels replaced (revision ce1f046): 16 epoch problems
(random 6 x 6 networks cold and warm, simulator epochs of a 1 m/s AGV) and 4
motion nodes (accel, velocity and static models, 0.5 s windows of simulated
hits).  The kernels must give the same poses to the solvers' own tolerance
(``xtol`` 1e-6 mm: rounding can move the last accept/stop decision).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dockpose.geometry.transforms import Pose
from dockpose.wmps.kernels import cholesky_inverse_kernel
from dockpose.wmps.motion import fit_node
from dockpose.wmps.solve import EpochConstraints, _lm_manifold, normal_matrix, solve_pose
from dockpose.wmps.synthetic import random_body, random_network, random_pose, static_hits

DATA = np.load(Path(__file__).parent / "data" / "wmps_kernel_cases.npz")
SIG = np.deg2rad(2.0 / 3600.0)


def _epoch(i):
    p = f"e{i}_"
    cons = EpochConstraints(
        DATA[p + "planes"],
        DATA[p + "xb"],
        DATA[p + "sweep"],
        DATA[p + "offset"],
        DATA[p + "rx"],
        DATA[p + "tx"],
    )
    return cons, p


@pytest.mark.parametrize("i", range(int(DATA["n_epoch"])))
def test_epoch_lm_equals_recorded_python(i):
    cons, p = _epoch(i)
    sig, max_iter, xtol = DATA[p + "args"]
    R, t, it, conv, extras = _lm_manifold(
        cons, DATA[p + "R0"], DATA[p + "t0"], sig, int(max_iter), xtol
    )
    assert conv == bool(DATA[p + "it_conv"][1])
    scale = np.abs(cons.points_bcs_mm - cons.points_bcs_mm.mean(0)).max()
    t_ref = DATA[p + "t"]
    assert np.abs(t - t_ref).max() <= max(1e-9 * np.abs(t_ref).max(), xtol)
    assert np.abs(R - DATA[p + "R"]).max() <= 2 * xtol / scale
    H, _, rw, w = extras
    np.testing.assert_allclose(H, DATA[p + "H"], rtol=1e-6, atol=1e-9 * np.abs(H).max())
    np.testing.assert_allclose(w, DATA[p + "w"], rtol=1e-9)
    np.testing.assert_allclose(rw @ rw, DATA[p + "rw"] @ DATA[p + "rw"], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("j", range(int(DATA["n_node"])))
def test_node_fit_equals_recorded_python(j):
    p = f"n{j}_"
    kw = {}
    if p + "sweep" in DATA.files:
        kw = {"sweep_gcs": DATA[p + "sweep"], "sweep_offset_mm": DATA[p + "offset"]}
    twist = DATA[p + "twist"]
    fit = fit_node(
        DATA["body"][DATA[p + "rx"]],
        DATA[p + "plane"],
        DATA[p + "dt"],
        Pose(DATA[p + "R0"], DATA[p + "t0"]),
        str(DATA[p + "model"]),
        init_twist=None if np.isnan(twist).any() else twist,
        max_iter=int(DATA[p + "max_iter"]),
        **kw,
    )
    assert fit.status == str(DATA[p + "status"])
    assert np.abs(fit.pose.t_mm - DATA[p + "t"]).max() <= 1e-9 * np.abs(DATA[p + "t"]).max()
    np.testing.assert_allclose(fit.pose.R, DATA[p + "R"], atol=1e-11)
    par = np.concatenate([fit.omega_rad_s, fit.v_mm_s, fit.alpha_rad_s2, fit.a_mm_s2])
    ref = DATA[p + "params"]
    np.testing.assert_allclose(par, ref, rtol=1e-7, atol=1e-9 * max(np.abs(ref).max(), 1.0))
    np.testing.assert_allclose(fit.residual_rms_mm, DATA[p + "rms"], rtol=1e-9)
    np.testing.assert_allclose(fit.cov_6x6, DATA[p + "cov6"], rtol=1e-7, atol=1e-12)


@pytest.fixture
def problem(rng):
    net = random_network(rng, 6)
    body = random_body(rng, 6)
    pose = random_pose(rng)
    cons = EpochConstraints.from_hits(static_hits(net, body, pose, rng, SIG), net, body)
    return cons, pose


def _cov(extras):
    H, M = extras[0], extras[1]
    return M @ np.linalg.inv(H) @ M.T


def test_epoch_zero_weight_equals_removing_rows(problem, rng):
    cons, pose = problem
    keep = rng.random(len(cons)) > 0.3
    start = Pose(pose.R, pose.t_mm + 2.0)
    a = _lm_manifold(cons, start.R, start.t_mm, SIG, 50, 1e-6, weights=keep.astype(float))
    b = _lm_manifold(cons.select(keep), start.R, start.t_mm, SIG, 50, 1e-6)
    assert a[3] and b[3]
    np.testing.assert_allclose(a[1], b[1], atol=1e-6)
    np.testing.assert_allclose(a[0], b[0], atol=1e-9)
    # H is about the centroid of the rows given: compare covariances of (dphi, dt)
    np.testing.assert_allclose(_cov(a[4]), _cov(b[4]), rtol=1e-6, atol=1e-9 * _cov(b[4]).max())
    np.testing.assert_allclose(a[4][2][keep], b[4][2], atol=1e-4)  # solutions agree to xtol
    assert np.all(a[4][2][~keep] == 0.0)
    ea = normal_matrix(cons, Pose(a[0], a[1]), SIG, weights=keep.astype(float))
    eb = normal_matrix(cons.select(keep), Pose(a[0], a[1]), SIG)
    np.testing.assert_allclose(_cov(ea), _cov(eb), rtol=1e-8, atol=1e-12 * _cov(eb).max())
    np.testing.assert_allclose(ea[2][keep], eb[2], rtol=1e-9, atol=1e-12)


def test_epoch_weights_scale_the_normal_matrix(problem):
    cons, pose = problem
    H1, _, rw1, w1 = normal_matrix(cons, pose, SIG)
    H2, _, rw2, w2 = normal_matrix(cons, pose, SIG, weights=np.full(len(cons), 0.5))
    np.testing.assert_allclose(H2, 0.25 * H1, rtol=1e-12, atol=1e-12 * np.abs(H1).max())
    np.testing.assert_allclose(rw2, 0.5 * rw1, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(w2, w1)  # the noise weights, without the row weights
    with pytest.raises(ValueError):
        normal_matrix(cons, pose, SIG, weights=-np.ones(len(cons)))


def test_solve_pose_unchanged_and_scipy_weights(problem, rng):
    cons, pose = problem
    sol = solve_pose(cons)
    ref = solve_pose(cons, method="scipy")
    assert sol.ok and ref.ok
    np.testing.assert_allclose(sol.pose.t_mm, ref.pose.t_mm, atol=1e-5)
    from dockpose.wmps.solve import _scipy_manifold

    keep = rng.random(len(cons)) > 0.3
    a = _scipy_manifold(cons, pose.R, pose.t_mm, SIG, 50, 1e-6, weights=keep.astype(float))
    b = _lm_manifold(cons.select(keep), pose.R, pose.t_mm, SIG, 50, 1e-6)
    np.testing.assert_allclose(a[1], b[1], atol=1e-5)


def test_node_zero_weight_equals_removing_rows(rng):
    j = 0
    p = f"n{j}_"
    x_b = DATA["body"][DATA[p + "rx"]]
    planes, dt = DATA[p + "plane"], DATA[p + "dt"]
    sweep, off = DATA[p + "sweep"], DATA[p + "offset"]
    init = Pose(DATA[p + "R0"], DATA[p + "t0"])
    keep = rng.random(len(dt)) > 0.25
    a = fit_node(x_b, planes, dt, init, "accel", sweep_gcs=sweep, sweep_offset_mm=off,
                 weights=keep.astype(float))  # fmt: skip
    b = fit_node(x_b[keep], planes[keep], dt[keep], init, "accel", sweep_gcs=sweep[keep],
                 sweep_offset_mm=off[keep])  # fmt: skip
    assert a.status == b.status == "ok"
    assert a.n_constraints == b.n_constraints == keep.sum()
    np.testing.assert_allclose(a.pose.t_mm, b.pose.t_mm, atol=1e-7)
    np.testing.assert_allclose(a.residual_rms_mm, b.residual_rms_mm, rtol=1e-9)
    np.testing.assert_allclose(a.cov_6x6, b.cov_6x6, rtol=1e-6, atol=1e-15)
    few = np.zeros(len(dt))
    few[:10] = 1.0
    assert fit_node(x_b, planes, dt, init, "accel", weights=few).status == "too_few_constraints"


def test_cholesky_inverse_kernel_against_numpy(rng):
    """The inverse from a factor; the factor and solve are the shared kernels of
    dockpose.geometry.linalg_kernels (tested in tests/test_geometry_linalg_kernels.py)."""
    for n in (6, 12, 18):
        B = rng.normal(size=(n + 3, n))
        A = B.T @ B
        inv = np.empty((n, n))
        cholesky_inverse_kernel(np.linalg.cholesky(A), inv)
        np.testing.assert_allclose(inv, np.linalg.inv(A), rtol=1e-8, atol=1e-12)


def test_epoch_covariance_kernel_matches_lapack(problem):
    from scipy.linalg.lapack import dpocon, dpotrf, dpotri

    from dockpose.wmps.kernels import epoch_covariance_kernel

    cons, pose = problem
    sol = solve_pose(cons)
    H, M, _, _ = normal_matrix(cons, sol.pose, SIG)
    cov = np.empty((6, 6))
    rcond = epoch_covariance_kernel(H, M, cov)
    dH = np.sqrt(np.diag(H))
    Hs = H / np.outer(dH, dH)
    L, _ = dpotrf(Hs)
    est = dpocon(L, float(np.abs(Hs).sum(axis=0).max()))[0]
    Ci = dpotri(L)[0]
    Ci = np.triu(Ci) + np.triu(Ci, 1).T
    ref = M @ (Ci / np.outer(dH, dH)) @ M.T
    np.testing.assert_allclose(cov, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    # solve_pose weighs at its start pose, normal_matrix at the solution: close, not equal
    np.testing.assert_allclose(cov, sol.cov_tangent, rtol=1e-3, atol=1e-9 * np.abs(ref).max())
    assert est / 3 <= rcond <= est * 1.0000001  # LAPACK's is an estimate of the same number
    H[5, :] = H[:, 5] = 0.0
    assert epoch_covariance_kernel(H, M, cov) == 0.0


def test_row_sigmas_equal_the_scalar_and_scale_the_weights(problem):
    import dataclasses

    cons, pose = problem
    H1, _, rw1, w1 = normal_matrix(cons, pose, SIG)
    same = dataclasses.replace(cons, angle_sigma_rad=np.full(len(cons), SIG))
    H2, _, rw2, w2 = normal_matrix(same, pose, 5 * SIG)  # the rows' own sds win
    np.testing.assert_allclose(H2, H1, rtol=1e-12, atol=1e-12 * np.abs(H1).max())
    np.testing.assert_allclose(w2, w1, rtol=1e-14)
    sig = np.full(len(cons), SIG)
    sig[::2] = 2 * SIG
    mixed = dataclasses.replace(cons, angle_sigma_rad=sig)
    _, _, rw3, w3 = normal_matrix(mixed, pose, SIG)
    np.testing.assert_allclose(w3, w1 * SIG / sig, rtol=1e-14)
    np.testing.assert_allclose(rw3, rw1 * SIG / sig, rtol=1e-12, atol=1e-15)


def test_gram_kernel_sums_each_entry_row_by_row(rng):
    """The normal matrix of four rows per pass: every entry the row-ordered sum of its
    products (what one row per pass gave, to the bit), exactly symmetric, J^T J."""
    from numba import njit

    from dockpose.wmps.kernels import _gram_kernel

    @njit
    def gram(J, npar, out):
        _gram_kernel(J, npar, out)

    for C, npar in ((1, 6), (7, 12), (37, 18), (130, 18)):
        J = rng.normal(size=(C, 18)) * 10.0 ** rng.uniform(-3, 3, size=(C, 18))
        out = np.full((npar, npar), np.nan)
        gram(J, npar, out)
        ref = np.zeros((npar, npar))
        for c in range(C):
            for a in range(npar):
                for b in range(npar):
                    ref[a, b] += J[c, a] * J[c, b]
        assert np.array_equal(out, ref)
        assert np.array_equal(out, out.T)
        Jn = J[:, :npar]
        np.testing.assert_allclose(out, Jn.T @ Jn, rtol=1e-12, atol=1e-12 * np.abs(out).max())


def test_pairwise_sum_kernel_is_numpys_sum(rng):
    """The gate's chi-square from a kernel equals np.sum's to the bit (numpy's pairwise
    order), for lengths around each of its block sizes."""
    from dockpose.wmps.pipeline import pairwise_sum_kernel

    for n in [*range(0, 140), 255, 256, 257, 496, 1000, 2049, 5003]:
        x = rng.normal(size=n) ** 2 * 10.0 ** rng.uniform(-4, 4, size=n)
        assert pairwise_sum_kernel(x) == np.sum(x)


def test_node_median_kernel_is_numpys_median(rng):
    """The gate's medians inside kernels (selection, or the sort with a NaN) are
    np.median's values, ties and odd and even counts alike."""
    from dockpose.wmps.pipeline import _sorted_median_kernel

    for n in range(1, 300):
        x = np.round(rng.normal(size=n), 1 if n % 3 == 0 else 12)  # ties for every 3rd n
        assert _sorted_median_kernel(x) == np.median(x)
