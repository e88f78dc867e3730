"""Network design: hit-angle gradients, information matrices, maps, optimiser."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.configs import config_path
from dockpose.geometry import R_from_euler_zyx
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps import bounds as B
from dockpose.wmps import layout as L
from dockpose.wmps.noise import ARCSEC_RAD


@pytest.fixture(scope="module")
def table1():
    return read_network(config_path("wmps/table1_roof_network.yaml"))


@pytest.fixture(scope="module")
def body():
    return read_body(config_path("wmps/table3_body.yaml"))


def _hit_angles(tx, x):
    x_l = tx.lcs_from_gcs(x)
    return np.stack([tx.head_angle_of_point_lcs(i, x_l) for i in (0, 1)])


def test_angle_gradient_matches_finite_differences(table1, rng):
    tx = table1[0]
    x = tx.p_lcs_in_gcs_mm + np.column_stack(
        [rng.uniform(-7000, 7000, 300), rng.uniform(-7000, 7000, 300), np.full(300, -7500.0)]
    )
    grads, hit = B.angle_gradients_gcs(tx, x)
    assert hit.mean() > 0.3
    h = 1e-3
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (_hit_angles(tx, x + e) - _hit_angles(tx, x - e)) / (2 * h)
        ok = hit & np.isfinite(fd)
        np.testing.assert_allclose(grads[..., j][ok], fd[ok], rtol=1e-4, atol=1e-12)
    # no gradient where there is no hit
    assert np.all(grads[~hit] == 0.0)


def test_coverage_count_follows_the_coverage_model(table1):
    tx = table1["T9"]
    below = tx.p_lcs_in_gcs_mm - [0.0, 0.0, 7500.0]  # on the axis: blind cone
    assert not L.reach_mask(table1, below[None])[table1.index_of("T9"), 0]
    far = np.array([[-30000.0, -30000.0, 1500.0]])
    assert L.coverage_count(table1, far)[0] == 0
    x = np.array([[15000.0, 13000.0, 1500.0]])
    expect = sum(bool(t.coverage.reaches_lcs(t.lcs_from_gcs(x[0]))) for t in table1)
    assert L.coverage_count(table1, x)[0] == expect >= 3


def test_point_information_is_sum_of_gradient_outer_products(table1):
    x = np.array([[14000.0, 12000.0, 1500.0]])
    sig = 2.0 * ARCSEC_RAD
    info = B.point_information(table1, x, sig)[0]
    J = []
    for tx in table1:
        g, hit = B.angle_gradients_gcs(tx, x)
        J += [g[i, 0] for i in (0, 1) if hit[i, 0]]
    J = np.array(J)
    np.testing.assert_allclose(info, J.T @ J / sig**2, rtol=1e-12)


def test_point_sigma_agrees_with_monte_carlo(table1, rng):
    x = np.array([14000.0, 12000.0, 1500.0])
    amap = L.accuracy_map(table1, x[None])
    assert amap.n_tx[0] >= 3
    mc = L.monte_carlo_point_sigma(table1, x, n_trials=300, rng=rng)
    assert mc == pytest.approx(amap.point_sigma_mm[0], rel=0.15)


def test_two_transmitters_fix_a_point_as_predicted(table1, rng):
    # the V-shaped plane pair: a point reached by only two transmitters is determined
    x = np.array([20000.0, 2000.0, 1500.0])
    amap = L.accuracy_map(table1, x[None])
    assert amap.n_tx[0] == 2
    assert np.isfinite(amap.point_sigma_mm[0]) and amap.point_sigma_mm[0] < 0.25
    mc = L.monte_carlo_point_sigma(table1, x, n_trials=300, rng=rng)
    assert mc == pytest.approx(amap.point_sigma_mm[0], rel=0.15)


def test_pose_information_matches_numeric_jacobian(table1, body, rng):
    from scipy.spatial.transform import Rotation

    R = R_from_euler_zyx(0.1, -0.2, 0.7)
    t = np.array([17000.0, 14000.0, 1500.0])
    sig = 2.0 * ARCSEC_RAD
    info, counts = B.pose_information(table1, body, R, t[None], sig)

    def angles(p):  # tangent (dphi, dt), rotation first
        Rp = Rotation.from_rotvec(p[:3]).as_matrix() @ R
        xs = body.positions_bcs_mm @ Rp.T + t + p[3:]
        return np.concatenate([_hit_angles(tx, xs).ravel() for tx in table1])

    a0 = angles(np.zeros(6))
    # keep only constraints that the coverage model admits
    used = np.concatenate(
        [B.angle_gradients_gcs(tx, body.positions_bcs_mm @ R.T + t)[1].ravel() for tx in table1]
    )
    J = np.zeros((len(a0), 6))
    for j, h in enumerate([1e-7] * 3 + [1e-3] * 3):
        e = np.zeros(6)
        e[j] = h
        J[:, j] = (angles(e) - angles(-e)) / (2 * h)
    J = J[used]
    num = J.T @ J / sig**2
    np.testing.assert_allclose(info[0], num, rtol=1e-4, atol=1e-6 * np.abs(num).max())
    assert counts.shape == (1, len(body))


def test_singular_information_is_flagged_not_inverted():
    info = np.zeros((3, 3, 3))
    info[0] = np.diag([1.0, 2.0, 4.0])
    info[1] = np.diag([1.0, 1.0, 0.0])
    cov, ok = B.covariance_from_information(info)
    assert ok.tolist() == [True, False, False]
    np.testing.assert_allclose(cov[0], np.diag([1.0, 0.5, 0.25]))
    assert np.all(np.isinf(B.rss_sigma(cov)[1:]))


def test_table1_map_reproduces_paper_figure_4_centre(table1, body):
    # coarse version of the paper's fig. 4 run: 1 m grid over the 40 m x 30 m platform
    pts, axes = L.grid_points_gcs((1000, 41000, 1000, 31000), 1000, [1500.0])
    assert pts.shape == (41 * 31, 3)
    amap = L.accuracy_map(table1, pts, axes, body=body)
    s = L.summarise_map(amap)
    assert s.share_covered[1] >= s.share_covered[2] >= s.share_covered[3] >= s.share_covered[4]
    # paper: better than 0.15 mm in most of the region, worst under 0.25 mm.  With the
    # V-shaped plane pair two transmitters fix a receiver: it is determined exactly where
    # >= 2 reach, mostly below 0.15 mm, almost everywhere below 0.25 mm, and >= 3
    # transmitters are all below 0.15 mm
    two, three = amap.n_tx >= 2, amap.n_tx >= 3
    np.testing.assert_array_equal(np.isfinite(amap.point_sigma_mm), two)
    assert s.share_point_determined == pytest.approx(s.share_covered[2])
    assert np.mean(amap.point_sigma_mm[two] < 0.15) > 0.6
    assert np.mean(amap.point_sigma_mm[two] < 0.25) > 0.98
    assert s.point_worst_mm < 0.3
    assert np.max(amap.point_sigma_mm[three]) < 0.15
    assert 0.05 < s.point_median_mm < 0.15
    assert s.pose_pos_median_mm < 0.1


def test_grid_points_order_and_extent():
    pts, (xs, ys, zs) = L.grid_points_gcs((0, 1000, 0, 500), 250, [0.0, 100.0])
    assert len(xs) == 5 and len(ys) == 3 and len(zs) == 2
    assert pts.shape == (30, 3)
    np.testing.assert_array_equal(pts[1], [250.0, 0.0, 0.0])
    np.testing.assert_array_equal(pts[-1], [1000.0, 500.0, 100.0])
    with pytest.raises(ValueError):
        L.grid_points_gcs((0, -1, 0, 1), 10, [0.0])


def test_optimiser_improves_on_its_start_and_is_seeded(table1):
    planes = np.stack([t.planes_lcs for t in table1])
    prob = L.LayoutProblem(
        area_mm=(0.0, 12000.0, 0.0, 8000.0),
        heights_mm=(1500.0,),
        n=4,
        planes_lcs=planes,
        bounds_mm=(-4000.0, 16000.0, -4000.0, 12000.0),
    )
    # a poor start: all four in one corner
    start = np.array([[0.0, 0.0], [1000.0, 0.0], [0.0, 1000.0], [1000.0, 1000.0]]) - 3000.0
    kw = dict(grid_spacing_mm=2000.0, de_maxiter=2, de_popsize=2, compass_rounds=2)
    r1 = L.optimise_layout(prob, seed=3, initial_params=start, **kw)
    r2 = L.optimise_layout(prob, seed=3, initial_params=start, **kw)
    assert r1.cost_mm < r1.start_cost_mm
    np.testing.assert_array_equal(r1.params, r2.params)
    assert len(r1.network) == 4
    for tx in r1.network:  # roof heads look down
        np.testing.assert_allclose(tx.R_lcs2gcs[:, 2], [0.0, 0.0, -1.0])
        assert tx.p_lcs_in_gcs_mm[2] == 9000.0
    pts, _ = L.grid_points_gcs(prob.area_mm, 2000.0, prob.heights_mm)
    assert L.layout_cost(r1.network, pts) == pytest.approx(r1.cost_mm)


def test_keep_out_is_respected(table1):
    prob = L.LayoutProblem(
        area_mm=(0.0, 12000.0, 0.0, 8000.0),
        heights_mm=(1500.0,),
        n=3,
        keep_out_mm=((3000.0, 9000.0, 2000.0, 6000.0),),
    )
    r = L.optimise_layout(
        prob, grid_spacing_mm=3000.0, de_maxiter=3, de_popsize=2, compass_rounds=2, seed=1
    )
    for tx in r.network:
        x, y = tx.p_lcs_in_gcs_mm[:2]
        assert not (3000.0 < x < 9000.0 and 2000.0 < y < 6000.0)


def test_point_and_pose_bounds_are_the_inverted_information(table1, body):
    from dockpose.geometry import Pose
    from dockpose.wmps.bounds import point_crb, pose_crb

    sig = 2.0 * ARCSEC_RAD
    pts = np.array([[14000.0, 12000.0, 1500.0], [25000.0, 20000.0, 500.0]])
    cov, _ = B.covariance_from_information(B.point_information(table1, pts, sig))
    np.testing.assert_allclose(cov, point_crb(table1, pts, sig), rtol=1e-12)
    t = np.array([17000.0, 14000.0, 1500.0])
    info, _ = B.pose_information(table1, body, np.eye(3), t[None], sig)
    mine, _ = B.covariance_from_information(info)
    theirs = pose_crb(table1, body, Pose(np.eye(3), t), sig)
    # at R = I the Euler increments are the small rotation vector; user order is t first
    perm = [3, 4, 5, 0, 1, 2]
    scale = np.r_[np.ones(3), np.full(3, 180.0 / np.pi)]
    expect = mine[0][np.ix_(perm, perm)] * np.outer(scale, scale)
    np.testing.assert_allclose(expect, theirs, rtol=1e-9, atol=1e-15)
    # per-transmitter noise: doubling one transmitter's sigma quarters its information
    sig_k = np.full(len(table1), sig)
    sig_k[0] *= 2.0
    g, hit = B.angle_gradients_gcs(table1[0], pts)
    own = np.einsum("ipa,ipb->pab", g, g) / sig**2
    np.testing.assert_allclose(
        B.point_information(table1, pts, sig_k),
        B.point_information(table1, pts, sig) - 0.75 * own,
        rtol=1e-9,
    )


def test_pose_sigma_agrees_with_simulator_and_solver(table1, body, rng):
    from dockpose.geometry import Pose
    from dockpose.wmps.solve import EpochConstraints, solve_pose
    from dockpose.wmps.sync import planes_gcs_from_angles
    from dockpose.wmps.synthetic import static_hits

    sig = 2.0 * ARCSEC_RAD
    R = R_from_euler_zyx(np.pi / 2, 0.0, 0.3)
    t = np.array([15000.0, 12000.0, 1500.0])
    truth = Pose(R, t)
    amap = L.accuracy_map(table1, t[None], body=body, R_body2gcs=R, angle_sigma_rad=sig)
    vis = L.reach_mask(table1, truth.apply(body.positions_bcs_mm)).T
    err2 = []
    for _ in range(150):
        h = static_hits(table1, body, truth, rng, sig, visible=vis)
        planes = planes_gcs_from_angles(table1, h.transmitter_index, h.plane_index, h.theta_rad)
        cons = EpochConstraints.from_planes(
            table1, body, planes, h.receiver_index, h.transmitter_index
        )
        sol = solve_pose(cons, prior=truth, angle_sigma_rad=sig)
        assert sol.status == "ok"
        err2.append(np.sum((sol.pose.t_mm - t) ** 2))
    assert np.sqrt(np.mean(err2)) == pytest.approx(amap.pose_pos_sigma_mm[0], rel=0.15)


def _moved_network(net, R, t):
    from dockpose.wmps.network import Network
    from dockpose.wmps.transmitter import Transmitter

    return Network(
        [
            Transmitter(
                tx.id,
                tx.speed_rev_s,
                tx.planes_lcs,
                R @ tx.R_lcs2gcs,
                R @ tx.p_lcs_in_gcs_mm + t,
                tx.kind,
                tx.coverage,
            )
            for tx in net
        ]
    )


@settings(max_examples=15, deadline=None)
@given(
    yaw=st.floats(-np.pi, np.pi),
    tx_=st.floats(-5e4, 5e4),
    ty=st.floats(-5e4, 5e4),
    tz=st.floats(-3e3, 3e3),
)
def test_predicted_sigma_is_invariant_to_moving_the_whole_field(yaw, tx_, ty, tz):
    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/table3_body.yaml"))
    R = R_from_euler_zyx(0.0, 0.0, yaw)
    t = np.array([tx_, ty, tz])
    pts = np.array([[14000.0, 12000.0, 1500.0], [25000.0, 20000.0, 800.0]])
    a = L.accuracy_map(net, pts, body=body)
    moved = _moved_network(net, R, t)
    b = L.accuracy_map(moved, pts @ R.T + t, body=body, R_body2gcs=R)
    np.testing.assert_array_equal(a.n_tx, b.n_tx)
    np.testing.assert_allclose(b.point_sigma_mm, a.point_sigma_mm, rtol=1e-6)
    np.testing.assert_allclose(b.pose_pos_sigma_mm, a.pose_pos_sigma_mm, rtol=1e-6)
    np.testing.assert_allclose(b.pose_rot_sigma_rad, a.pose_rot_sigma_rad, rtol=1e-6)
