"""The motion mode's sds on a parked body, over independent windows (issue 10, item 4).

Nodes 20 Hz apart share most of a 0.5 s window, so one run of 81 nodes has
about 8 independent errors per axis: its sd ratio scatters by about 25 %.  Here the
nodes are a window apart and the seeds many, so the ratio is measured to about 8 %.
"""

from __future__ import annotations

import numpy as np

from dockpose.configs import config_path
from dockpose.evaluate import pose_errors
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.pipeline import MeasureSettings, measure_poses
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.sync import node_times
from dockpose.wmps.trajectory import StaticTrajectory


def test_parked_body_sds_are_honest_on_every_axis():
    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    pose = Pose.from_xyz_euler_deg([6500.0, 4000.0, 0.0, 0.0, 0.0, 90.0])
    z = []
    for seed in range(8):
        rng = np.random.default_rng([100, seed])
        sim = simulate_events(net, body, StaticTrajectory(pose), 0.0, 4.0, rng=rng)
        hits = hits_from_events(sim.events, net)
        nodes = node_times(0.5, 3.5, 2.0)  # one window apart: independent errors
        est = measure_poses(hits, net, body, nodes, MeasureSettings())
        assert est.ok.all(), est.status_counts()
        err = pose_errors(est.times_s, est.xyz_euler_deg(), est.ok, sim.truth)
        e = np.concatenate([err.d_xyz_mm, err.d_rxryrz_deg], axis=1)
        sd = est.std_xyz_mm_euler_rad()[err.index].copy()
        sd[:, 3:] = np.rad2deg(sd[:, 3:])
        z.append(e / sd)
    z = np.concatenate(z)
    assert len(z) == 56
    rms = np.sqrt(np.mean(z**2, axis=0))
    # 56 independent errors per axis: the RMS of z has a standard error of about 0.1
    assert np.all((rms > 0.7) & (rms < 1.3)), rms
    assert np.abs(z).max() < 4.5
