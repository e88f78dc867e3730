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
