"""Single-receiver location (dockpose.wmps.locate) and the point Cramér-Rao bound."""

from __future__ import annotations

import numpy as np

from dockpose.geometry.transforms import Pose
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.bounds import point_crb
from dockpose.wmps.locate import locate_point, locate_points
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD
from dockpose.wmps.solve import EpochConstraints
from dockpose.wmps.synthetic import (
    random_body,
    random_network,
    random_pose,
    static_events,
    static_hits,
)

SIG = DEFAULT_ANGLE_SIGMA_RAD


def _receiver_cons(net, body, pose, m, rng=None, sigma=0.0, visible=None):
    hits = static_hits(net, body, pose, rng, angle_sigma_rad=sigma, visible=visible)
    c = EpochConstraints.from_hits(hits, net, None)
    return c.select(c.receiver_index == m)


def test_noise_free_points_are_exact(rng):
    for _ in range(5):
        net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
        x_true = pose.apply(body.positions_bcs_mm)
        for m in range(len(body)):
            sol = locate_point(_receiver_cons(net, body, pose, m))
            assert sol.status == "ok"
            np.testing.assert_allclose(sol.x_gcs_mm, x_true[m], atol=1e-6)
            assert sol.rms_mm < 1e-6 and sol.n_transmitters == len(net)


def test_two_transmitters_are_enough_one_is_not(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    vis = np.zeros((len(body), len(net)), bool)
    vis[:, :2] = True
    sol = locate_point(_receiver_cons(net, body, pose, 0, visible=vis))
    assert sol.status == "ok" and sol.n_planes == 4
    np.testing.assert_allclose(sol.x_gcs_mm, pose.apply(body.positions_bcs_mm[0]), atol=1e-6)
    vis[:, 1] = False
    one = locate_point(_receiver_cons(net, body, pose, 0, visible=vis))
    assert one.status == "too_few_constraints" and one.x_gcs_mm is None
    assert np.all(
        np.isinf(point_crb(net, pose.apply(body.positions_bcs_mm[0]), SIG, vis[0], False))
    )


def test_noisy_points_reach_the_crb(rng):
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    x_true = pose.apply(body.positions_bcs_mm)[2]
    errs, sds = [], []
    for _ in range(300):
        sol = locate_point(_receiver_cons(net, body, pose, 2, rng, SIG), SIG)
        errs.append(sol.x_gcs_mm - x_true)
        sds.append(np.sqrt(np.diag(sol.cov_mm2)))
    rmse = np.sqrt(np.mean(np.square(errs), axis=0))
    crb = np.sqrt(np.diag(point_crb(net, x_true, SIG, use_coverage=False)))
    assert np.all(rmse <= 1.12 * crb) and np.all(rmse >= 0.85 * crb), rmse / crb
    np.testing.assert_allclose(np.mean(sds, axis=0), crb, rtol=0.02)


def test_point_crb_is_vectorised(rng):
    net = random_network(rng)
    pts = rng.uniform(-1000, 1000, size=(7, 3)) + [0, 0, 1500]
    many = point_crb(net, pts, SIG, use_coverage=False)
    assert many.shape == (7, 3, 3)
    for p, c in zip(pts, many, strict=True):
        np.testing.assert_allclose(point_crb(net, p, SIG, use_coverage=False), c, rtol=1e-12)


def test_locate_points_over_nodes(rng):
    net, body = random_network(rng, n_transmitters=4), random_body(rng)
    pose = random_pose(rng)
    events, _ = static_events(net, body, pose, 1.0, rng, angle_sigma_rad=SIG)
    hits = hits_from_events(events, net)
    nodes = np.array([-1.0, 0.3, 0.6, 0.9])
    pts = locate_points(hits, net, nodes, SIG)
    assert pts.x_gcs_mm.shape == (4, len(body), 3)
    assert np.all(pts.status[0] == "no_data") and np.all(np.isnan(pts.x_gcs_mm[0]))
    assert np.all(pts.ok[1:])
    x_true = pose.apply(body.positions_bcs_mm)
    err = pts.x_gcs_mm[1:] - x_true
    assert np.all(np.abs(err) < 6 * pts.std_mm()[1:])
    assert np.all(pts.n_transmitters[1:] == 4) and np.all(pts.n_planes[1:] == 8)
    assert isinstance(Pose.identity(), Pose)
