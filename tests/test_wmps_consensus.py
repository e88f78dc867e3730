"""Cold-start consensus: a transmitter whose every hit is off is outvoted by the others."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.configs import config_path
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps import faults
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.pipeline import MeasureSettings, measure_poses
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.sync import node_times
from dockpose.wmps.trajectory import StaticTrajectory


@pytest.fixture(scope="module")
def field():
    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    return net, body


@pytest.mark.parametrize("seed", [0, 2, 5])
def test_a_biased_transmitter_is_outvoted_from_a_cold_start(field, seed):
    # 5 mrad on every receiver's hits of one transmitter of four: the all-rows cold start
    # is pulled so far that the rejection alone cannot tell which rows are bad
    net, body = field
    rng = np.random.default_rng(seed)
    xyz = [rng.uniform(2500, 5500), rng.uniform(2500, 5500), rng.uniform(200, 900)]
    pose = Pose.from_xyz_euler_deg(xyz + [1.0, -1.0, rng.uniform(-180, 180)])
    events = simulate_events(net, body, StaticTrajectory(pose), 0.0, 1.5, rng=rng).events
    tx = int(rng.integers(len(net)))
    events = faults.bias_transmitter(events, net, tx, 5e-3).events
    hits = hits_from_events(events, net)
    nodes = node_times(0.5, 1.0, 20.0)
    for mode in ("none", "lagrange1", "motion"):
        est = measure_poses(hits, net, body, nodes, MeasureSettings(mode=mode))
        assert est.ok.mean() >= 0.9, (mode, est.status_counts())
        ok = est.ok
        sd = est.std_xyz_mm_euler_rad()[ok, :3]
        assert np.all(np.abs(est.t_mm[ok] - pose.t_mm) <= 5 * sd), mode
        # the biased transmitter's constraints are the rejected ones
        rej = est.pairs.rows_rejected
        assert rej[:, tx].sum() > 0.9 * rej.sum(), mode
        assert est.pairs.rows_used[:, tx].sum() < 0.05 * est.pairs.rows_used.sum(), mode


def _counting_solves(monkeypatch):
    from dockpose.wmps import pipeline

    calls = [0]
    orig = pipeline._StaticProblem.solve

    def counted(self, use, start):
        calls[0] += 1
        return orig(self, use, start)

    monkeypatch.setattr(pipeline._StaticProblem, "solve", counted)
    return calls


def test_none_on_a_moving_body_is_refused_without_rejection_rounds(field, monkeypatch):
    # the latest hits of the four transmitters are up to a revolution apart: on a body
    # moving at 0.3 m/s every node fails the gate by the lag the mode predicts itself, so
    # it is refused after one solve, not after the rejection rounds and the consensus
    from dockpose.wmps.trajectory import CircularTrajectory

    net, body = field
    traj = CircularTrajectory((4000.0, 4000.0), 2500.0, 300.0)
    rng = np.random.default_rng(4)
    hits = hits_from_events(simulate_events(net, body, traj, 0.0, 1.5, rng=rng).events, net)
    nodes = node_times(0.5, 1.0, 20.0)
    calls = _counting_solves(monkeypatch)
    est = measure_poses(hits, net, body, nodes, MeasureSettings(mode="none"))
    assert not est.ok.any()
    assert all("a moving body, not gross errors" in m for m in est.message), est.message[:2]
    assert calls[0] <= len(nodes) + 1, calls[0]


def test_a_biased_transmitter_still_gets_the_consensus_in_none(field, monkeypatch):
    # a parked body predicts no lag: the early refusal does not apply and the consensus
    # outvotes the biased transmitter as before
    net, body = field
    rng = np.random.default_rng(2)
    pose = Pose.from_xyz_euler_deg([3000.0, 4500.0, 400.0, 1.0, -1.0, 30.0])
    events = simulate_events(net, body, StaticTrajectory(pose), 0.0, 1.5, rng=rng).events
    hits = hits_from_events(faults.bias_transmitter(events, net, 1, 5e-3).events, net)
    nodes = node_times(0.5, 1.0, 20.0)
    calls = _counting_solves(monkeypatch)
    est = measure_poses(hits, net, body, nodes, MeasureSettings(mode="none"))
    assert est.ok.mean() >= 0.9, est.status_counts()
    # the first node's cold start ran its rejection rounds and the subsets (the later ones
    # start from the track, whose inliers leave the biased rows out)
    assert calls[0] >= len(nodes) + 4, calls[0]


def test_none_on_a_moving_body_with_reflections_is_refused_cheaply(field, monkeypatch):
    # 10 % spurious hits on top of the lag: the typical row is still off by its predicted
    # lag, so most nodes are refused after one solve; none is reported ok
    from dockpose.wmps.trajectory import CircularTrajectory

    net, body = field
    traj = CircularTrajectory((4000.0, 4000.0), 2500.0, 300.0)
    rng = np.random.default_rng(8)
    events = simulate_events(net, body, traj, 0.0, 1.5, rng=rng).events
    hits = hits_from_events(faults.add_spurious_hits(events, net, 0.1, rng).events, net)
    nodes = node_times(0.5, 1.0, 20.0)
    calls = _counting_solves(monkeypatch)
    est = measure_poses(hits, net, body, nodes, MeasureSettings(mode="none"))
    assert not est.ok.any()
    early = sum("a moving body, not gross errors" in m for m in est.message)
    assert early >= 0.7 * len(nodes), est.message
    assert calls[0] <= 4 * len(nodes), calls[0]


def test_none_on_a_moving_body_with_a_biased_transmitter_is_refused_cheaply(field, monkeypatch):
    # 5 mrad on every hit of one transmitter of four pulls the first solve so far that its
    # lag no longer accounts for the misfit; without that transmitter it does: refused
    # after a few solves without one transmitter each, not after the rejection rounds
    from dockpose.wmps.trajectory import CircularTrajectory

    net, body = field
    traj = CircularTrajectory((4000.0, 4000.0), 2500.0, 300.0)
    rng = np.random.default_rng(4)
    events = simulate_events(net, body, traj, 0.0, 1.5, rng=rng).events
    hits = hits_from_events(faults.bias_transmitter(events, net, 1, 5e-3).events, net)
    nodes = node_times(0.5, 1.0, 20.0)
    calls = _counting_solves(monkeypatch)
    est = measure_poses(hits, net, body, nodes, MeasureSettings(mode="none"))
    assert not est.ok.any()
    early = sum("a moving body, not gross errors" in m for m in est.message)
    assert early >= 0.9 * len(nodes), est.message
    assert calls[0] <= 4 * len(nodes), calls[0]
