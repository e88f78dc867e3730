"""The static sync modes on a moving body: the lag / re-timing error is predicted, right or silent.

``none`` takes the latest hits as simultaneous and ``lagrange1/2`` re-time
them with a polynomial; on a moving body both leave a systematic error that
one motion puts on every row, so with few rows it looks consistent to the
chi-square test.  The constraint builders predict that error from the angle
series themselves (:attr:`dockpose.wmps.sync.Constraints.model_error_rad`),
the solver propagates it to the pose (:func:`dockpose.wmps.solve.systematic_shift`)
and the gate refuses the node (``dynamic_error``) or widens its covariance.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dockpose.evaluate import pose_errors
from dockpose.geometry.series import PoseSeries
from dockpose.status import Status
from dockpose.wmps import faults
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD, NoiseModel
from dockpose.wmps.pipeline import MeasureSettings, measure_poses
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.solve import EpochConstraints, solve_pose, systematic_shift
from dockpose.wmps.sync import constraints_lagrange, constraints_latest, node_times
from dockpose.wmps.synthetic import random_body, random_network, random_pose, static_hits
from dockpose.wmps.trajectory import CircularTrajectory

STATIC_MODES = ("none", "lagrange1", "lagrange2")


def _case(seed: int, speed_mm_s: float, keep: float):
    """A seeded network, body and circle; events over 1.6 s, revolutions kept with ``keep``."""
    rng = np.random.default_rng(seed)
    net = random_network(rng, n_transmitters=int(rng.integers(3, 6)), radius_mm=(4000, 6000))
    body = random_body(rng, n_receivers=int(rng.integers(4, 7)), half_extent_mm=(400, 400, 150))
    traj = CircularTrajectory(
        centre_xy_mm=rng.uniform(-500, 500, 2),
        radius_mm=float(rng.uniform(1500, 2500)),
        speed_mm_s=speed_mm_s,
        z_mm=float(rng.uniform(300, 900)),
        phase0_rad=float(rng.uniform(0, 2 * np.pi)),
    )
    sim = simulate_events(net, body, traj, 0.0, 1.6, rng=rng)
    events = sim.events
    if keep < 1.0:
        events = faults.sparse_revolutions(events, net, keep, rng).events
    return net, body, traj, hits_from_events(events, net)


def _z(est, traj):
    """|error| / sd per ok node and axis, shape (n_ok, 6)."""
    t = est.times_s
    R, p = traj.pose_at(t)
    truth = PoseSeries(t, p, R)
    ok = est.ok
    err = pose_errors(t, est.xyz_euler_deg(), ok, truth)
    e = np.concatenate([err.d_xyz_mm, err.d_rxryrz_deg], axis=1)
    sd = est.std_xyz_mm_euler_rad()[err.index]
    sd[:, 3:] = np.rad2deg(sd[:, 3:])  # the errors are in degrees
    return np.abs(e) / sd


@pytest.mark.parametrize(
    "seed, speed_mm_s, keep",
    [
        (1, 3000.0, 1.0),
        (2, 1000.0, 0.4),
        (3, 300.0, 0.4),
        (4, 2000.0, 0.6),
        (5, 50.0, 1.0),
    ],
)
def test_no_confident_wrong_pose_on_a_moving_body(seed, speed_mm_s, keep):
    net, body, traj, hits = _case(seed, speed_mm_s, keep)
    nodes = node_times(0.5, 1.1, 20.0)
    for mode in STATIC_MODES:
        est = measure_poses(hits, net, body, nodes, MeasureSettings(mode=mode))
        if not est.ok.any():
            continue
        z = _z(est, traj)
        assert np.all(z <= 5.0), (mode, z.max(axis=1), est.status_counts())


def test_a_static_body_is_not_refused_for_motion():
    net, body, traj, hits = _case(6, 0.0, 1.0)
    nodes = node_times(0.2, 1.4, 20.0)
    for mode in STATIC_MODES:
        est = measure_poses(hits, net, body, nodes, MeasureSettings(mode=mode))
        counts = est.status_counts()
        assert counts.get(Status.DYNAMIC_ERROR, 0) == 0, (mode, counts)
        assert est.ok.mean() >= 0.9, (mode, counts)


def test_none_on_a_moving_body_is_refused_as_dynamic_error():
    net, body, traj, hits = _case(7, 1000.0, 1.0)
    nodes = node_times(0.5, 1.1, 20.0)
    est = measure_poses(hits, net, body, nodes, MeasureSettings(mode="none"))
    assert not est.ok.any(), est.status_counts()
    # the rows of a node with one transmitter fit a lagged pose: only the prediction catches it
    cons = constraints_latest(hits, net, nodes)
    assert np.any(np.abs(cons.model_error_rad) > 1e-4)


def test_predicted_errors_match_the_true_ones():
    # noise-free circle: the predicted lag / remainder is the true angle error to first order
    net, body, traj, _ = _case(8, 1500.0, 1.0)
    sim = simulate_events(net, body, traj, 0.0, 1.6, NoiseModel.none(), np.random.default_rng(0))
    hits = hits_from_events(sim.events, net)
    nodes = node_times(0.5, 1.1, 20.0)
    for cons in (
        constraints_latest(hits, net, nodes),
        constraints_lagrange(hits, net, nodes, order=1),
    ):
        # exact angles at the node time: the constraint plane through the true receiver point
        R, p = traj.pose_at(nodes[cons.node_index])
        x = np.einsum("cij,cj->ci", R, body.positions_bcs_mm[cons.receiver_index]) + p
        dist = np.einsum("ci,ci->c", cons.plane_gcs[:, :3], x) + cons.plane_gcs[:, 3]
        sweep = np.cross(cons.axis_gcs, cons.plane_gcs[:, :3])
        rate = np.einsum("ci,ci->c", sweep, x - cons.centre_gcs_mm)
        true_err = dist / rate  # angle used minus the angle at the node, to first order
        big = np.abs(true_err) > 20 * 1e-6
        assert big.sum() > 20
        rel = np.abs(cons.model_error_rad[big] - true_err[big]) / np.abs(true_err[big])
        assert np.median(rel) < 0.1, cons.mode


def test_systematic_shift_is_the_solved_pose_difference(rng):
    # planes moved by a known angle error: the solve moves by the predicted shift
    net, body, pose = random_network(rng), random_body(rng), random_pose(rng)
    hits = static_hits(net, body, pose, rng, 0.0)
    err = rng.normal(0, 20e-6, len(hits.theta_rad))
    cons0 = EpochConstraints.from_hits(hits, net, body)
    moved = dataclasses.replace(hits, theta_rad=hits.theta_rad + err)
    cons1 = EpochConstraints.from_hits(moved, net, body)
    a, b = solve_pose(cons0), solve_pose(cons1)
    sig = cons0.sigma_mm(a.pose.R, a.pose.t_mm, DEFAULT_ANGLE_SIGMA_RAD)
    delta, m2 = systematic_shift(cons0, a.pose, a.cov_tangent, err, sig)
    dphi = Rotation.from_matrix(b.pose.R @ a.pose.R.T).as_rotvec()
    got = np.concatenate([dphi, b.pose.t_mm - a.pose.t_mm])
    np.testing.assert_allclose(got, delta, rtol=0.02, atol=1e-9)
    assert m2 > 0
