"""PnP with the paper-001 intermediate frame: exactness, ambiguity, statuses, covariance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.geometry import Pose, R_from_euler_zyx, R_from_rotvec, rotvec_from_R
from dockpose.geometry.transforms import pose_error
from dockpose.vision.pnp import STATUSES, reprojection_residuals, solve_pnp
from tests.conftest import assert_pose_close

F_PX = 1454.545


def petal_vertices(n: int, radius_mm: float = 150.0, half_angle_deg: float = 9.0) -> np.ndarray:
    """Two tip vertices per petal, three petals 120 deg apart, in the plane z = 0; first n."""
    pts = []
    for centre in (90.0, 210.0, 330.0):
        for side in (-1.0, 1.0):
            a = np.deg2rad(centre + side * half_angle_deg)
            pts.append([radius_mm * np.cos(a), radius_mm * np.sin(a), 0.0])
    return np.array(pts)[:n]


def project(pose: Pose, pts: np.ndarray) -> np.ndarray:
    q = pose.apply(pts)
    assert np.all(q[:, 2] > 0)
    return q[:, :2] / q[:, 2:3]


def random_pose(rng, max_angle_rad=0.6, z_range=(350.0, 700.0)) -> Pose:
    R = R_from_euler_zyx(*rng.uniform(-max_angle_rad, max_angle_rad, 3))
    t = np.array([*rng.uniform(-60.0, 60.0, 2), rng.uniform(*z_range)])
    return Pose(R, t)


def docking_pose(rng) -> Pose:
    """Poses like the docking range: 400-550 mm away, a few degrees and tens of mm."""
    ang = np.deg2rad(rng.uniform(-5.0, 5.0, 3))
    t = np.array([*rng.uniform(-25.0, 25.0, 2), rng.uniform(400.0, 550.0)])
    return Pose(R_from_euler_zyx(*ang), t)


def object_points(rng, n: int, coplanar: bool) -> np.ndarray:
    pts = rng.uniform(-150.0, 150.0, (n, 3))
    if coplanar:
        pts[:, 2] = 0.0
    return pts


@pytest.mark.parametrize("n", [4, 5, 6, 8])
@pytest.mark.parametrize("coplanar", [True, False])
@pytest.mark.parametrize("refine", ["lm", "gn"])
def test_noise_free_exact_random(rng, n, coplanar, refine):
    for trial in range(40):
        truth = random_pose(rng)
        pts = object_points(rng, n, coplanar)
        res = solve_pnp(pts, project(truth, pts), refine=refine, focal_px=F_PX)
        assert res.status == "ok", (trial, res.status)
        assert res.n_points == n
        assert_pose_close(res.pose_obj2C, truth, atol_mm=1e-9, atol_deg=np.rad2deg(1e-10))
        assert res.rms_px < 1e-9


@pytest.mark.parametrize("n", [4, 5, 6])
def test_noise_free_exact_petal_layout(rng, n):
    pts = petal_vertices(n)
    for _ in range(60):
        truth = docking_pose(rng)
        res = solve_pnp(pts, project(truth, pts))
        assert res.ok
        assert_pose_close(res.pose_obj2C, truth, atol_mm=1e-9, atol_deg=np.rad2deg(1e-10))


@pytest.mark.parametrize("n", [4, 5, 6])
@pytest.mark.parametrize("coplanar", [True, False])
def test_closed_form_alone_is_exact_without_noise(rng, n, coplanar):
    """The intermediate-frame solution (eq. 17-20) is exact on its own, before refinement."""
    for _ in range(30):
        truth = random_pose(rng)
        pts = object_points(rng, n, coplanar)
        res = solve_pnp(pts, project(truth, pts), refine=None)
        assert res.ok and res.iterations == 0
        assert_pose_close(res.pose_obj2C, truth, atol_mm=1e-6, atol_deg=1e-7)


@settings(max_examples=60, deadline=None)
@given(
    angles=st.lists(st.floats(-0.7, 0.7), min_size=3, max_size=3),
    txy=st.lists(st.floats(-80.0, 80.0), min_size=2, max_size=2),
    tz=st.floats(300.0, 900.0),
    n=st.integers(4, 7),
    coplanar=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_property_exact_round_trip(angles, txy, tz, n, coplanar, seed):
    rng = np.random.default_rng(seed)
    pts = object_points(rng, n, coplanar)
    # keep the points well spread (no three nearly collinear by accident)
    if coplanar:
        pts = petal_vertices(6)[:n] if n <= 6 else pts
    truth = Pose(R_from_euler_zyx(*angles), [*txy, tz])
    res = solve_pnp(pts, project(truth, pts))
    assert res.ok
    assert_pose_close(res.pose_obj2C, truth, atol_mm=1e-8, atol_deg=1e-8)


def _near_frontal_square(rng, half_mm):
    pts = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    tilt = np.deg2rad(rng.uniform(-3.0, 3.0, 2))
    truth = Pose(
        R_from_euler_zyx(tilt[0], tilt[1], rng.uniform(-np.pi, np.pi)),
        [*rng.uniform(-20, 20, 2), rng.uniform(400, 550)],
    )
    return pts * half_mm, truth


@pytest.mark.parametrize("half_mm, max_flip_rate", [(100.0, 0.02), (30.0, 0.25)])
def test_planar_four_points_near_frontal_ambiguity(rng, half_mm, max_flip_rate):
    """Coplanar 4 points seen almost face on: exact without noise; with noise, the
    global reprojection minimum (never a worse-fitting mirror) and few flips.

    A near-frontal planar target has a second, mirrored reprojection minimum about
    twice the tilt away.  The solver refines the runner-up candidate too and keeps
    the better fit; when noise makes the mirror fit better than the truth a flip
    is unavoidable for any reprojection-error solver, so the small target allows more.
    """
    flips = 0
    trials = 300
    for _ in range(trials):
        pts, truth = _near_frontal_square(rng, half_mm)
        xy = project(truth, pts)
        exact = solve_pnp(pts, xy)
        assert exact.ok
        assert_pose_close(exact.pose_obj2C, truth, atol_mm=1e-9, atol_deg=1e-8)
        xy_noisy = xy + rng.normal(0.0, 0.1 / F_PX, xy.shape)
        noisy = solve_pnp(pts, xy_noisy, focal_px=F_PX)
        assert noisy.ok
        truth_cost = float(np.sum(reprojection_residuals(truth.R, truth.t_mm, pts, xy_noisy) ** 2))
        assert noisy.rms_normalized**2 * 4 <= truth_cost * (1 + 1e-9)
        if np.rad2deg(pose_error(noisy.pose_obj2C, truth)[1]) > 1.0:
            flips += 1
    assert flips <= max_flip_rate * trials, flips


def test_best_fit_is_at_least_as_good_as_truth(rng):
    """Under noise the returned pose fits the image no worse than the true pose."""
    pts = petal_vertices(4)
    for _ in range(200):
        truth = docking_pose(rng)
        xy = project(truth, pts) + rng.normal(0.0, 0.1 / F_PX, (4, 2))
        res = solve_pnp(pts, xy, focal_px=F_PX)
        assert res.ok
        r_truth = reprojection_residuals(truth.R, truth.t_mm, pts, xy)
        cost_truth = float(np.sum(r_truth**2))
        assert res.rms_normalized**2 * 4 <= cost_truth * (1 + 1e-9) + 1e-30


def test_too_few_points():
    pts = petal_vertices(3)
    xy = project(Pose(np.eye(3), [0, 0, 500.0]), pts)
    res = solve_pnp(pts, xy)
    assert res.status == "too_few_points"
    assert res.pose_obj2C is None and res.cov_6x6 is None
    assert solve_pnp(np.zeros((0, 3)), np.zeros((0, 2))).status == "too_few_points"


def test_collinear_object_points_are_degenerate():
    pts = np.array([[0.0, 0, 0], [50, 10, 0], [100, 20, 0], [200, 40, 0], [-30, -6, 0]])
    pose = Pose(R_from_euler_zyx(0.1, 0.2, 0.3), [10, 5, 500.0])
    res = solve_pnp(pts, project(pose, pts))
    assert res.status == "degenerate" and res.pose_obj2C is None


def test_collinear_image_points_are_degenerate():
    # a plane seen edge-on (it contains the optical centre): all images on one line
    pts = np.array([[0.0, 0, 0], [100, 0, 0], [0, 100, 0], [100, 100, 0], [50, 30, 0]])
    pose = Pose(R_from_euler_zyx(np.pi / 2, 0.0, 0.0), [0.0, 0.0, 500.0])
    q = pose.apply(pts)
    assert np.allclose(q[:, 1], 0.0)
    res = solve_pnp(pts, q[:, :2] / q[:, 2:3])
    assert res.status == "degenerate"


def test_coincident_points_are_degenerate():
    pts = np.array([[10.0, 20, 30]] * 5)
    res = solve_pnp(pts, np.full((5, 2), 0.01))
    assert res.status == "degenerate"


def test_statuses_are_the_documented_ones(rng):
    pts = petal_vertices(6)
    xy = project(docking_pose(rng), pts)
    assert solve_pnp(pts, xy).status in STATUSES


@pytest.mark.parametrize(
    "pts, xy",
    [
        (np.zeros((4, 2)), np.zeros((4, 2))),
        (np.zeros((4, 3)), np.zeros((5, 2))),
        (np.zeros((4, 3)), np.zeros((4, 3))),
        (np.full((4, 3), np.nan), np.zeros((4, 2))),
    ],
)
def test_bad_shapes_raise(pts, xy):
    with pytest.raises(ValueError):
        solve_pnp(pts, xy)


def test_bad_refine_option_raises():
    with pytest.raises(ValueError, match="refine"):
        solve_pnp(petal_vertices(4), np.zeros((4, 2)), refine="newton")


def _monte_carlo(rng, pts, truth, sigma_px, trials):
    xy0 = project(truth, pts)
    xis = []
    preds = []
    for _ in range(trials):
        xy = xy0 + rng.normal(0.0, sigma_px / F_PX, xy0.shape)
        res = solve_pnp(pts, xy, sigma_px=sigma_px, focal_px=F_PX)
        assert res.ok
        est = res.pose_obj2C
        # left perturbation truth = exp(dtheta) est  ->  dtheta = log(R_truth R_est^T)
        xis.append(np.r_[rotvec_from_R(truth.R @ est.R.T), truth.t_mm - est.t_mm])
        preds.append(res)
    return np.array(xis), preds


@pytest.mark.parametrize("n", [4, 6])
def test_covariance_matches_monte_carlo(rng, n):
    pts = petal_vertices(n)
    truth = Pose(R_from_euler_zyx(*np.deg2rad([2.0, -3.0, 10.0])), [12.0, -8.0, 480.0])
    xis, results = _monte_carlo(rng, pts, truth, 0.1, 1500)
    std_mc = xis.std(axis=0)
    std_pred = results[0].std_tangent()
    ratio = std_mc / std_pred
    assert np.all(np.abs(ratio - 1.0) < 0.15), ratio
    # the a-posteriori variance (no sigma given) agrees on average
    xy0 = project(truth, pts)
    var_ratio = []
    for _ in range(400):
        xy = xy0 + rng.normal(0.0, 0.1 / F_PX, xy0.shape)
        r = solve_pnp(pts, xy)
        var_ratio.append(np.diag(r.cov_6x6) / np.diag(results[0].cov_6x6))
    assert np.all(np.abs(np.mean(var_ratio, axis=0) - 1.0) < 0.15)


def test_rms_px_reflects_the_noise(rng):
    pts = petal_vertices(6)
    truth = docking_pose(rng)
    xy0 = project(truth, pts)
    ms = []
    for _ in range(300):
        res = solve_pnp(pts, xy0 + rng.normal(0.0, 0.1 / F_PX, xy0.shape), focal_px=F_PX)
        ms.append(res.rms_px**2)
    # E[sum r^2] = (2N - 6) sigma^2, rms^2 = sum r^2 / N
    expected = (2 * 6 - 6) * 0.1**2 / 6
    assert abs(np.mean(ms) / expected - 1.0) < 0.15


def test_refinement_improves_on_the_closed_form(rng):
    pts = petal_vertices(6)
    errs_closed, errs_lm = [], []
    for _ in range(200):
        truth = docking_pose(rng)
        xy = project(truth, pts) + rng.normal(0.0, 0.3 / F_PX, (6, 2))
        closed = solve_pnp(pts, xy, refine=None, focal_px=F_PX)
        lm = solve_pnp(pts, xy, refine="lm", focal_px=F_PX)
        assert lm.rms_px <= closed.rms_px + 1e-12
        errs_closed.append(pose_error(closed.pose_obj2C, truth)[0])
        errs_lm.append(pose_error(lm.pose_obj2C, truth)[0])
    assert np.median(errs_lm) <= np.median(errs_closed)


def test_gn_and_lm_reach_the_same_minimum(rng):
    pts = petal_vertices(5)
    for _ in range(50):
        truth = docking_pose(rng)
        xy = project(truth, pts) + rng.normal(0.0, 0.1 / F_PX, (5, 2))
        gn = solve_pnp(pts, xy, refine="gn")
        lm = solve_pnp(pts, xy, refine="lm")
        assert gn.ok and lm.ok
        assert_pose_close(gn.pose_obj2C, lm.pose_obj2C, atol_mm=1e-4, atol_deg=1e-5)


def test_iteration_limit_gives_not_converged(rng, monkeypatch):
    import dockpose.vision.pnp as pnp

    monkeypatch.setattr(pnp, "_MAX_ITER", 0)
    pts = petal_vertices(6)
    truth = docking_pose(rng)
    xy = project(truth, pts) + rng.normal(0.0, 0.1 / F_PX, (6, 2))
    res = pnp.solve_pnp(pts, xy)
    assert res.status == "not_converged" and not res.ok
    assert res.pose_obj2C is not None  # the last iterate, flagged


def test_warm_start_agrees_with_cold_solve(rng):
    pts = petal_vertices(6)
    for _ in range(60):
        truth = docking_pose(rng)
        xy = project(truth, pts) + rng.normal(0.0, 0.1 / F_PX, (6, 2))
        cold = solve_pnp(pts, xy, sigma_px=0.1, focal_px=F_PX)
        # a start a few tenths of a degree and a few mm off, like the previous frame
        start = Pose(
            R_from_rotvec(rng.normal(0.0, 0.005, 3)) @ truth.R, truth.t_mm + rng.normal(0, 2, 3)
        )
        warm = solve_pnp(pts, xy, sigma_px=0.1, focal_px=F_PX, initial_pose_obj2C=start)
        assert warm.ok
        assert_pose_close(warm.pose_obj2C, cold.pose_obj2C, atol_mm=1e-4, atol_deg=1e-5)
        assert np.allclose(warm.std_tangent(), cold.std_tangent(), rtol=1e-3)


def test_bad_warm_start_falls_back_to_the_full_solve(rng):
    pts = petal_vertices(6)
    truth = docking_pose(rng)
    xy = project(truth, pts) + rng.normal(0.0, 0.1 / F_PX, (6, 2))
    # a start behind the camera cannot be refined; the closed form takes over
    behind = Pose(truth.R, truth.t_mm * [1, 1, -1])
    res = solve_pnp(pts, xy, sigma_px=0.1, focal_px=F_PX, initial_pose_obj2C=behind)
    cold = solve_pnp(pts, xy, sigma_px=0.1, focal_px=F_PX)
    assert res.ok
    # the same minimum as the cold solve, rotation and translation ...
    assert_pose_close(res.pose_obj2C, cold.pose_obj2C, atol_mm=1e-6, atol_deg=1e-7)
    np.testing.assert_allclose(res.cov_6x6, cold.cov_6x6, rtol=1e-6)
    # ... and within 4 of its reported sds of the truth on every tangent axis
    est = res.pose_obj2C
    xi = np.r_[rotvec_from_R(truth.R @ est.R.T), truth.t_mm - est.t_mm]
    assert np.all(np.abs(xi) <= 4.0 * res.std_tangent()), xi / res.std_tangent()


def test_warm_start_does_not_hide_degenerate_points():
    pts = np.array([[0.0, 0, 0], [50, 10, 0], [100, 20, 0], [200, 40, 0], [-30, -6, 0]])
    pose = Pose(R_from_euler_zyx(0.1, 0.2, 0.3), [10, 5, 500.0])
    res = solve_pnp(pts, project(pose, pts), sigma_px=0.1, focal_px=F_PX, initial_pose_obj2C=pose)
    assert res.status == "degenerate"
