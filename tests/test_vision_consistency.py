"""The vertex noise model and the chi-square consistency test (dockpose.vision.consistency).

Each model is checked against a Monte Carlo of the noise it claims to describe:
edge points -> TLS lines -> centre lines -> vertices, and vertex noise -> GLS
PnP -> chi-square statistic and pose covariance.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from dockpose.geometry import Pose, R_from_euler_zyx, rotvec_from_R
from dockpose.vision.consistency import (
    chi2_quantile,
    chi2_test,
    edge_line_covariances,
    frame_test,
    information_matrix,
    mechanism_gls_lines_kernel,
    mechanism_variance_factors,
    obs_covs_of_full_petals,
    petal_vertex_covariances,
    pool_few_point_edges,
    variance_factor,
    vertex_cov_from_sigma,
    vertex_covs_of_full_petals,
)
from dockpose.vision.lines import fit_lines_tls
from dockpose.vision.pnp import refine_pnp_gls, solve_pnp
from dockpose.vision.vertices import centre_line, intersect

F_PX = 1454.545
K = np.array([[F_PX, 0.0, 1023.5], [0.0, F_PX, 1023.5], [0.0, 0.0, 1.0]])

# a petal in the image (px): base corner, tip vertex, tip vertex, base corner;
# bars 8 px wide, 30 edge points over the middle 60 % of each side
OUTLINE_PX = np.array([[600.0, 900.0], [690.0, 620.0], [790.0, 610.0], [900.0, 880.0]])
HALF_WIDTH_PX = 4.0


def _edge_points(rng, sigma_px, rho=0.0):
    """Noisy points of the six edges (rows 2 k, 2 k + 1: side k), shape (6, K, 2).

    The noise across each edge is AR(1) along it with lag-1 correlation ``rho``.
    """
    out = []
    for k in range(3):
        a, b = OUTLINE_PX[k], OUTLINE_PX[k + 1]
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([-d[1], d[0]])
        length = np.linalg.norm(b - a)
        t = np.linspace(0.2 * length, 0.8 * length, 30)
        for s in (-1.0, 1.0):
            e = rng.normal(0.0, sigma_px, len(t))
            for i in range(1, len(t)):
                e[i] = rho * e[i - 1] + np.sqrt(1.0 - rho**2) * e[i]
            out.append(a + t[:, None] * d + (s * HALF_WIDTH_PX + e)[:, None] * n)
    return np.array(out)


def _petal_from_points(pts, origin):
    """Lines, centre lines and vertices of one noisy petal."""
    normal, offset, _ = fit_lines_tls(pts, np.ones(pts.shape[:2]))
    theta = np.arctan2(normal[:, 1], normal[:, 0])
    cl = [
        centre_line((theta[2 * k], offset[2 * k]), (theta[2 * k + 1], offset[2 * k + 1]), origin)
        for k in range(3)
    ]
    v = np.r_[intersect(cl[0], cl[1]), intersect(cl[1], cl[2])]
    return normal, offset, v


@pytest.mark.parametrize("rho, lo, hi", [(0.0, 1.0, 1.3), (0.6, 0.8, 1.3)])
def test_edge_line_covariance_matches_monte_carlo(rng, rho, lo, hi):
    """Independent noise: the model, up to the AR(1) factor's scatter (about 10 %
    conservative: (1 + rho) / (1 - rho) is convex in the estimate); noise correlated
    along the edge: the inflation follows it."""
    sigma = 0.3
    lines, preds = [], []
    for _ in range(3000):
        pts = _edge_points(rng, sigma, rho)[:1]
        normal, offset, _ = fit_lines_tls(pts, np.ones(pts.shape[:2]))
        if normal[0, 1] < 0:
            normal, offset = -normal, -offset
        lines.append([np.arctan2(normal[0, 1], normal[0, 0]), offset[0]])
        preds.append(edge_line_covariances(pts, normal)[0])
    mc = np.cov(np.array(lines).T)
    var_t, cov_tr, var_r = np.mean(preds, axis=0)
    assert lo < var_t / mc[0, 0] < hi
    assert lo < var_r / mc[1, 1] < hi
    assert lo < cov_tr / mc[0, 1] < hi


def test_edge_line_covariance_needs_three_points():
    pts = np.array([[[0.0, 0.0], [1.0, 0.0], [np.nan, np.nan]]])
    assert np.isnan(edge_line_covariances(pts, [[0.0, 1.0]])).all()


def test_correlated_vertex_covariance_matches_monte_carlo(rng):
    """The 4x4 covariance of a petal's two vertices against line noise, correlations too."""
    sigma = 0.25
    origin = OUTLINE_PX.mean(axis=0)
    vs, preds = [], []
    for _ in range(3000):
        pts = _edge_points(rng, sigma)
        normal, offset, v = _petal_from_points(pts, origin)
        lc = edge_line_covariances(pts, normal)
        preds.append(petal_vertex_covariances(normal, offset, lc, [[True] * 3], origin)[0])
        vs.append(v)
    mc = np.cov(np.array(vs).T)
    pred = np.mean(preds, axis=0)
    sd_mc, sd_pred = np.sqrt(np.diag(mc)), np.sqrt(np.diag(pred))
    # (a few % conservative by the AR(1) factor's scatter)
    assert np.all((sd_pred / sd_mc > 0.97) & (sd_pred / sd_mc < 1.15)), sd_pred / sd_mc
    corr_mc = mc / np.outer(sd_mc, sd_mc)
    corr_pred = pred / np.outer(sd_pred, sd_pred)
    np.testing.assert_allclose(corr_pred, corr_mc, atol=0.06)
    # the two vertices share side 2's centre line: their errors are correlated
    assert np.abs(corr_mc[:2, 2:]).max() > 0.3
    # the vertices lie beyond the sampled ranges: several times the offset error
    # at the centroids (what the scalar estimate rms / sqrt(n) gives)
    assert sd_mc.min() > 2.0 * sigma / np.sqrt(30)


def test_missing_side_gives_nan_for_its_vertex(rng):
    pts = _edge_points(rng, 0.2)
    origin = OUTLINE_PX.mean(axis=0)
    normal, offset, _ = _petal_from_points(pts, origin)
    lc = edge_line_covariances(pts, normal)
    c = petal_vertex_covariances(normal, offset, lc, [[True, True, False]], origin)[0]
    assert np.isfinite(c[:2, :2]).all() and np.isnan(c[2:]).all() and np.isnan(c[:, 2:]).all()
    ref = petal_vertex_covariances(normal, offset, lc, [[True] * 3], origin)[0]
    np.testing.assert_allclose(c[:2, :2], ref[:2, :2], rtol=1e-12)


# --------------------------------------------------------------------------- the test


def _mechanism_points():
    """Six vertices of three petals (mm), not coplanar (the petals lean)."""
    pts = []
    for c in (90.0, 210.0, 330.0):
        for s in (-1.0, 1.0):
            a = np.deg2rad(c + 9.0 * s)
            pts.append([150.0 * np.cos(a), 150.0 * np.sin(a), -40.0])
    return np.array(pts)


def _random_cov4(rng, n_petals, sigma_px):
    """Per-petal 4x4 covariances with strong correlations, px^2."""
    out = []
    for _ in range(n_petals):
        B = rng.normal(size=(4, 4))
        C = B @ B.T + 0.3 * np.eye(4)
        out.append(C / np.mean(np.diag(C)) * sigma_px**2)
    return np.array(out)


def _noisy_solve(rng, P, truth, cov4, noise_scale=1.0, gross=None):
    q = truth.apply(P)
    uv = (q[:, :2] / q[:, 2:3]) * F_PX + K[:2, 2]
    for m in range(len(cov4)):
        L = np.linalg.cholesky(cov4[m])
        uv[2 * m : 2 * m + 2] += (noise_scale * L @ rng.normal(size=4)).reshape(2, 2)
    if gross is not None:
        uv[gross] += [6.0, -4.0]
    xy = (uv - K[:2, 2]) / F_PX
    start = solve_pnp(P, xy, refine="gn")
    W = information_matrix(cov4, np.ones(len(P), bool), K)
    return refine_pnp_gls(P, xy, W, start.pose_obj2C)


def test_chi2_follows_its_distribution_and_rejects_0_1_percent(rng):
    P = _mechanism_points()
    truth = Pose(R_from_euler_zyx(*np.deg2rad([2.0, -1.0, 5.0])), [10.0, -5.0, 480.0])
    cov4 = _random_cov4(rng, 3, 0.05)
    chi2 = np.array([_noisy_solve(rng, P, truth, cov4).chi2 for _ in range(4000)])
    assert stats.kstest(chi2, stats.chi2(6).cdf).pvalue > 0.01
    rejected = np.mean([not chi2_test(c, 6) for c in chi2])
    assert rejected < 0.004  # 0.1 % expected (4 of 4000)


def test_gls_covariance_matches_monte_carlo(rng):
    P = _mechanism_points()
    truth = Pose(R_from_euler_zyx(*np.deg2rad([1.0, 3.0, -20.0])), [-15.0, 8.0, 450.0])
    cov4 = _random_cov4(rng, 3, 0.05)
    xis, sds = [], None
    for _ in range(2000):
        r = _noisy_solve(rng, P, truth, cov4)
        assert r.ok and r.dof == 6
        est = r.pose_obj2C
        xis.append(np.r_[rotvec_from_R(truth.R @ est.R.T), truth.t_mm - est.t_mm])
        sds = np.sqrt(np.diag(r.cov_6x6))
    ratio = np.std(xis, axis=0) / sds
    assert np.all(np.abs(ratio - 1.0) < 0.1), ratio


def test_gross_vertex_error_fails_the_test(rng):
    P = _mechanism_points()
    truth = Pose(R_from_euler_zyx(0.01, -0.02, 0.3), [5.0, 5.0, 500.0])
    cov4 = _random_cov4(rng, 3, 0.05)
    for g in range(6):
        r = _noisy_solve(rng, P, truth, cov4, gross=g)
        assert not chi2_test(r.chi2, r.dof)


def test_noise_four_times_the_model_is_refused_or_scaled_never_overconfident(rng):
    """Noise 4x the modelled on both mechanisms of a frame: refused; what passes carries
    the variance factor and is not off by 5 of its sds."""
    P = _mechanism_points()
    truth = Pose(R_from_euler_zyx(*np.deg2rad([-2.0, 1.0, 40.0])), [0.0, 12.0, 520.0])
    cov4 = _random_cov4(rng, 3, 0.05)
    one, passed, worst = 0, 0, 0.0
    for _ in range(1000):
        fits = [_noisy_solve(rng, P, truth, cov4, noise_scale=4.0) for _ in range(2)]
        chi2s, dofs = [r.chi2 for r in fits], [r.dof for r in fits]
        one += chi2_test(chi2s[0], dofs[0])
        if not frame_test(chi2s, dofs):
            continue
        passed += 1
        f = variance_factor(chi2s, dofs)
        for r in fits:
            est = r.pose_obj2C
            xi = np.r_[rotvec_from_R(truth.R @ est.R.T), truth.t_mm - est.t_mm]
            worst = max(worst, np.max(np.abs(xi) / np.sqrt(f * np.diag(r.cov_6x6))))
    assert 0.01 * 1000 < one < 0.06 * 1000  # one mechanism alone: P(chi2_6 < 22.5 / 16) = 3.5 %
    assert passed <= 0.005 * 1000  # pooled: P(chi2_12 < 32.9 / 16) = 0.1 %
    assert worst < 5.0


def test_variance_factor_and_quantiles():
    assert chi2_quantile(6) == pytest.approx(22.4577, abs=1e-3)
    assert variance_factor([3.0, 4.0], [6, 6]) == 1.0  # never below the floor
    assert variance_factor([30.0, 6.0], [6, 6]) == pytest.approx(3.0)
    assert variance_factor([1.0], [6], floor=0.0) == pytest.approx(1 / 6)
    assert not chi2_test(0.0, 0) and not chi2_test(np.nan, 6) and chi2_test(5.0, 6)
    # each mechanism: its own factor where it exceeds the pooled one (a passive at
    # 1.8 beside an active at 0.54 pooled to 1.05 and hid its own excess)
    fa, fp = mechanism_variance_factors([9.8, 21.6], [18, 12])
    assert fa == pytest.approx(31.4 / 30) and fp == pytest.approx(1.8)
    assert mechanism_variance_factors([3.0, 4.0], [12, 12]) == (1.0, 1.0)
    assert mechanism_variance_factors([30.0, 6.0], [6, 6]) == pytest.approx((5.0, 3.0))
    assert frame_test([20.0, 12.0], [6, 6]) and not frame_test([20.0, 20.0], [6, 6])
    assert not frame_test([30.0, 1.0], [6, 6])


def test_vertex_cov_from_sigma_is_diagonal_with_nan_for_missing():
    c = vertex_cov_from_sigma([0.1, 0.2, np.nan, 0.3])
    np.testing.assert_allclose(np.diag(c[0]), [0.01, 0.01, 0.04, 0.04])
    assert c[0][~np.eye(4, dtype=bool)].max() == 0.0
    assert np.isnan(c[1][:2]).all() and np.isfinite(c[1][2:, 2:]).all()


def test_information_matrix_is_the_inverse_of_the_normalised_covariance(rng):
    cov4 = _random_cov4(rng, 2, 0.1)
    found = np.array([True, True, False, True])
    W = information_matrix(cov4, found, K, floor_var_px=0.0)
    # petal 0 whole, petal 1 only its second vertex
    C = np.zeros((6, 6))
    C[:4, :4] = cov4[0] / F_PX**2
    C[4:, 4:] = cov4[1][2:, 2:] / F_PX**2
    np.testing.assert_allclose(W, np.linalg.inv(C), rtol=1e-9)
    assert information_matrix(np.full((2, 4, 4), np.nan), found, K) is None


def test_full_petals_take_the_sides_from_the_vertices_found(rng):
    pts = _edge_points(rng, 0.2)
    origin = OUTLINE_PX.mean(axis=0)
    normal, offset, v = _petal_from_points(pts, origin)
    lc = edge_line_covariances(pts, normal)
    both = vertex_covs_of_full_petals([normal], [offset], [lc], v.reshape(1, 2, 2), [origin])
    ref = petal_vertex_covariances(normal, offset, lc, [[True] * 3], origin)
    np.testing.assert_array_equal(both, ref)
    v2 = v.reshape(1, 2, 2).copy()
    v2[0, 1] = np.nan
    one = vertex_covs_of_full_petals([normal], [offset], [lc], v2, [origin])
    ref = petal_vertex_covariances(normal, offset, lc, [[True, True, False]], origin)
    np.testing.assert_array_equal(one, ref)


# --------------------------------------------------------------------------- side lines


def test_side_line_distances_covariance_matches_monte_carlo(rng):
    """The 6x6 covariance of the two vertices and the side-0/2 distances at the base ends."""
    sigma = 0.25
    origin = OUTLINE_PX.mean(axis=0)
    base = OUTLINE_PX[[0, 3]] + [[4.0, -3.0], [-2.0, 5.0]]  # near the base ends
    obs, preds = [], []
    for _ in range(3000):
        pts = _edge_points(rng, sigma)
        normal, offset, v = _petal_from_points(pts, origin)
        lc = edge_line_covariances(pts, normal)
        theta = np.arctan2(normal[:, 1], normal[:, 0])
        d = []
        for k, B in ((0, base[0]), (2, base[1])):
            th, rho = centre_line(
                (theta[2 * k], offset[2 * k]), (theta[2 * k + 1], offset[2 * k + 1]), origin
            )
            d.append(np.cos(th) * B[0] + np.sin(th) * B[1] - rho)
        obs.append(np.r_[v, d])
        c6 = obs_covs_of_full_petals([normal], [offset], [lc], v.reshape(1, 2, 2), [origin], [base])
        preds.append(c6[0])
    mc = np.cov(np.array(obs).T)
    pred = np.mean(preds, axis=0)
    sd_mc, sd_pred = np.sqrt(np.diag(mc)), np.sqrt(np.diag(pred))
    assert np.all((sd_pred / sd_mc > 0.95) & (sd_pred / sd_mc < 1.15)), sd_pred / sd_mc
    corr_mc = mc / np.outer(sd_mc, sd_mc)
    np.testing.assert_allclose(pred / np.outer(sd_pred, sd_pred), corr_mc, atol=0.06)
    # a side's distance is strongly tied to the vertex it bounds
    assert abs(corr_mc[4, :2]).max() > 0.3 and abs(corr_mc[5, 2:4]).max() > 0.3
    # the vertex block is the vertices' own covariance
    ref = petal_vertex_covariances(normal, offset, lc, [[True] * 3], origin)[0]
    np.testing.assert_allclose(preds[-1][:4, :4], ref, rtol=1e-12)


def _petal_outlines_mm():
    """Three leaning petals' outlines (base, tip, tip, base), mm."""
    out = []
    for c in (90.0, 210.0, 330.0):
        o = []
        for s, r, z in (
            (-1.0, 170.0, 0.0),
            (-1.0, 130.0, -60.0),
            (1.0, 130.0, -60.0),
            (1.0, 170.0, 0.0),
        ):
            a = np.deg2rad(c + s * (14.0 if z == 0.0 else 8.0))
            o.append([r * np.cos(a), r * np.sin(a), z])
        out.append(o)
    return np.array(out)


def test_gls_with_side_lines_is_consistent_and_more_precise(rng):
    """Noise drawn from the 6x6 model of each petal: chi2 follows its distribution,
    the pose error follows the reported covariance, and the side lines shrink it."""
    outline = _petal_outlines_mm()
    P_all = outline[:, 1:3].reshape(-1, 3)
    B_all = np.ascontiguousarray(outline[:, [0, 3]].reshape(-1, 3))
    truth = Pose(R_from_euler_zyx(*np.deg2rad([3.0, -2.0, 20.0])), [5.0, -8.0, 900.0])
    C6 = []
    for _ in range(3):
        B = rng.normal(size=(6, 6))
        C = B @ B.T + 0.5 * np.eye(6)
        C6.append(C / np.mean(np.diag(C)) * 0.02**2)
    C6 = np.array(C6)

    def px(X):
        q = truth.apply(X)
        return q[:, :2] / q[:, 2:3] * F_PX + K[:2, 2]

    V, Bp = px(P_all), px(B_all)
    # the true side lines' normals at the base ends (image of the 3D side lines)
    n = np.empty((6, 2))
    for m in range(3):
        for j, (a, b) in enumerate(
            ((B_all[2 * m], P_all[2 * m]), (B_all[2 * m + 1], P_all[2 * m + 1]))
        ):
            t = px(np.array([b]))[0] - px(np.array([a]))[0]
            n[2 * m + j] = [-t[1], t[0]]
            n[2 * m + j] /= np.linalg.norm(t)
    found = np.ones(6, dtype=bool)
    chi2s, errs, covs, errs_v, covs_v = [], [], [], [], []
    for _ in range(600):
        uv, foot = V.copy(), Bp.copy()
        for m in range(3):
            e = np.linalg.cholesky(C6[m]) @ rng.normal(size=6)
            uv[2 * m : 2 * m + 2] += e[:4].reshape(2, 2)
            foot[2 * m : 2 * m + 2] -= e[4:, None] * n[2 * m : 2 * m + 2]
        st, R, t, chi2, cov, it, rms, n_obs = mechanism_gls_lines_kernel(
            P_all, B_all, uv, foot, n, found, found, C6, 0.02, 0.0, 1.0, K,
            truth.R.copy(), truth.t_mm.copy(), 10,
        )  # fmt: skip
        assert st == 0 and n_obs == 18
        chi2s.append(chi2)
        errs.append(np.r_[rotvec_from_R(R @ truth.R.T), t - truth.t_mm])
        covs.append(cov)
        st, R, t, chi2, cov, it, rms, n_obs = mechanism_gls_lines_kernel(
            P_all, B_all, uv, foot, n, found, ~found, C6, 0.02, 0.0, 1.0, K,
            truth.R.copy(), truth.t_mm.copy(), 10,
        )  # fmt: skip
        assert n_obs == 12
        errs_v.append(np.r_[rotvec_from_R(R @ truth.R.T), t - truth.t_mm])
        covs_v.append(cov)
    # chi2 with 18 - 6 = 12 degrees of freedom
    assert np.mean(chi2s) == pytest.approx(12.0, rel=0.1)
    assert stats.kstest(chi2s, "chi2", args=(12,)).pvalue > 1e-3
    sd_mc = np.std(errs, axis=0)
    sd_model = np.sqrt(np.mean([np.diag(c) for c in covs], axis=0))
    np.testing.assert_allclose(sd_model / sd_mc, 1.0, atol=0.12)
    # without the side lines the same frames are less precise
    assert np.all(np.std(errs_v, axis=0) >= sd_mc)
    assert np.all(np.sqrt(np.mean([np.diag(c) for c in covs_v], axis=0)) > sd_model)


def _short_tip_petal(rng, sigma_px, tip_sigma_px, tip_points=4):
    """A petal's six edges as :func:`_edge_points`, its tip bar (side 1) with only
    ``tip_points`` points (the others NaN) of noise ``tip_sigma_px``; with the lines
    fitted to them and their covariances."""
    pts = _edge_points(rng, sigma_px)
    tip = _edge_points(rng, tip_sigma_px)[2:4]
    pts[2:4] = tip
    pts[2:4, tip_points:] = np.nan
    w = np.isfinite(pts).all(axis=2).astype(float)
    normal, offset, _ = fit_lines_tls(np.nan_to_num(pts), w)
    return pts, normal, offset, edge_line_covariances(pts, normal)


def _inflated_scatter(pts, normal, lcov):
    """Each edge's ``s^2`` as its covariance holds it (``var_theta`` times its spread)."""
    out = np.empty(len(pts))
    for e, (p, n) in enumerate(zip(pts, normal, strict=True)):
        q = p[np.isfinite(p).all(axis=1)]
        t = (q - q.mean(axis=0)) @ np.array([-n[1], n[0]])
        out[e] = lcov[e, 0] * (t @ t)
    return out


def test_a_few_point_edge_takes_its_petals_scatter_where_its_own_is_smaller(rng):
    pts, normal, _, lcov = _short_tip_petal(rng, 0.3, 0.01)
    floored = pool_few_point_edges(pts, normal, np.zeros(6, dtype=int), lcov.copy())
    # the long edges are left as they are
    np.testing.assert_array_equal(floored[[0, 1, 4, 5]], lcov[[0, 1, 4, 5]])
    s2 = _inflated_scatter(pts, normal, lcov)
    nu = np.isfinite(pts).all(axis=2).sum(axis=1) - 2.0
    for e in (2, 3):
        others = [i for i in range(6) if i != e]
        pooled = (s2[others] * nu[others]).sum() / nu[others].sum()
        # every entry scaled by one factor, up to the petal's pooled scatter
        np.testing.assert_allclose(floored[e], lcov[e] * pooled / s2[e], rtol=1e-9)
        assert pooled / s2[e] > 100.0
    # not pooled: another petal each, no petal, or more points than the limit
    for groups in ([0, 0, 1, 2, 3, 3], [-1] * 6):
        got = pool_few_point_edges(pts, normal, np.array(groups), lcov.copy())
        np.testing.assert_array_equal(got, lcov)
    got = pool_few_point_edges(pts, normal, np.zeros(6, dtype=int), lcov.copy(), max_dof=1)
    np.testing.assert_array_equal(got, lcov)
    # a few-point edge that scatters more than its petal keeps its own
    pts, normal, _, lcov = _short_tip_petal(rng, 0.05, 1.0)
    got = pool_few_point_edges(pts, normal, np.zeros(6, dtype=int), lcov.copy())
    np.testing.assert_array_equal(got, lcov)


def test_pooled_few_point_edges_get_no_more_weight_than_their_noise_supports(rng):
    """A 4-point edge's own ``s^2`` has 2 degrees of freedom: the weight it gives is
    on average many times the true one (infinite in expectation).  Floored by its
    petal's scatter, the same edge is honest on average (Monte Carlo of its offset)."""
    offsets, own, pooled = [], [], []
    for _ in range(2000):
        pts, normal, offset, lcov = _short_tip_petal(rng, 0.3, 0.3)
        s = 1.0 if normal[2, 1] >= 0 else -1.0
        offsets.append(s * offset[2])
        own.append(lcov[2, 2])
        pooled.append(pool_few_point_edges(pts, normal, np.zeros(6, dtype=int), lcov)[2, 2])
    var_mc = np.var(offsets)
    assert np.mean(var_mc / np.array(own)) > 3.0
    assert 0.7 < np.mean(var_mc / np.array(pooled)) < 1.15
