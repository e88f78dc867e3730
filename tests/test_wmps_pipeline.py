"""The one wMPS pipeline: every mode through the same path, rejection, the gate, the noise model."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.configs import config_path
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network, write_network
from dockpose.status import Status
from dockpose.wmps import faults
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.noise import ARCSEC_RAD, MeasurementNoise, NoiseModel
from dockpose.wmps.pipeline import MeasureSettings, PoseMeasurer, measure_poses
from dockpose.wmps.robust import GateSettings
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.sync import SyncMode, node_times
from dockpose.wmps.trajectory import StaticTrajectory
from tests.conftest import assert_pose_close

MODES = [m.value for m in SyncMode]


@pytest.fixture(scope="module")
def field():
    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    return net, body


def _static_events(net, body, pose, seconds, seed, noise=None):
    rng = np.random.default_rng(seed)
    sim = simulate_events(net, body, StaticTrajectory(pose), 0.0, seconds, noise=noise, rng=rng)
    return sim.events


def _pose(rng):
    xyz = [rng.uniform(2500, 5500), rng.uniform(2500, 5500), rng.uniform(200, 900)]
    return Pose.from_xyz_euler_deg(xyz + [*rng.uniform(-3, 3, 2), rng.uniform(-180, 180)])


@pytest.mark.parametrize("mode", MODES)
def test_noise_free_round_trip_is_exact_in_every_mode(field, mode):
    net, body = field
    pose = _pose(np.random.default_rng(11))
    events = _static_events(net, body, pose, 1.2, 1, NoiseModel.none())
    hits = hits_from_events(events, net)
    nodes = node_times(0.4, 0.8, 20.0)
    est = measure_poses(hits, net, body, nodes, MeasureSettings(mode=mode))
    assert est.ok.all(), est.message
    for k in range(len(nodes)):
        assert_pose_close(est.pose(k), pose, atol_mm=1e-6, atol_deg=1e-7, msg=mode)
    assert np.all(est.n_rejected == 0) and est.hit_filter.removed["out_of_series"] == 0
    # the same columns whatever the mode: velocities NaN unless estimated
    assert np.isnan(est.v_mm_s).all() == (mode != "motion")


@pytest.mark.parametrize("seed", [2, 3])
def test_spurious_hits_are_removed_and_poses_stay_honest(field, seed):
    net, body = field
    rng = np.random.default_rng(seed)
    pose = _pose(rng)
    events = _static_events(net, body, pose, 2.0, seed)
    bad = faults.add_spurious_hits(events, net, 0.2, rng)
    hits = hits_from_events(bad.events, net)
    nodes = node_times(0.5, 1.5, 20.0)
    for mode in ("none", "lagrange1", "motion"):
        est = measure_poses(hits, net, body, nodes, MeasureSettings(mode=mode))
        assert est.ok.mean() >= 0.95, (mode, est.status_counts())
        assert est.hit_filter.removed["out_of_series"] >= 0.8 * bad.n_added
        ok = est.ok
        err = est.t_mm[ok] - pose.t_mm
        assert np.all(np.abs(err) < 5 * est.std_xyz_mm_euler_rad()[ok, :3]), mode


def test_a_biased_pair_is_rejected_and_named(field):
    net, body = field
    rng = np.random.default_rng(5)
    pose = _pose(rng)
    events = _static_events(net, body, pose, 2.0, 5)
    rx, tx = body.receiver_ids[2], net.ids[1]
    biased = faults.bias_pair(events, net, 2, 1, 5e-3)
    hits = hits_from_events(biased.events, net)
    nodes = node_times(0.5, 1.5, 20.0)
    for mode in ("none", "motion"):
        est = measure_poses(hits, net, body, nodes, MeasureSettings(mode=mode))
        assert est.ok.mean() >= 0.95
        assert est.pairs.suspects()[0][:2] == (rx, tx)
        assert len(est.pairs.suspects()) == 1
        assert f"{rx}-{tx}" in est.summary()
        ok = est.ok
        assert np.all(np.abs(est.t_mm[ok] - pose.t_mm) < 5 * est.std_xyz_mm_euler_rad()[ok, :3])


def test_inconsistent_data_is_not_ok_without_and_with_rejection(field):
    # the same events with a 50x understated angle noise: every node fails the gate
    net, body = field
    pose = _pose(np.random.default_rng(7))
    hits = hits_from_events(_static_events(net, body, pose, 1.5, 7), net)
    nodes = node_times(0.5, 1.0, 20.0)
    tight = MeasurementNoise.from_network(net, angle_sigma_rad=0.04 * ARCSEC_RAD, sync_jitter_s=0.0)
    for reject, status in ((False, Status.BAD_FIT), (True, Status.INCONSISTENT)):
        st = MeasureSettings(mode="none", gate=GateSettings(reject=reject))
        est = measure_poses(hits, net, body, nodes, st, noise=tight)
        assert set(est.status) == {status}
        assert np.all(np.isnan(est.t_mm)) and np.all(np.isnan(est.cov))
    # the run's variance factor makes the same data consistent, with honest sds
    st = MeasureSettings(mode="none", noise_scale="run")
    est = measure_poses(hits, net, body, nodes, st, noise=tight)
    assert est.ok.all()
    assert 1500 < est.variance_factor_run < 4000  # (2 / 0.04)^2 = 2500
    assert np.all(np.abs(est.t_mm - pose.t_mm) < 5 * est.std_xyz_mm_euler_rad()[:, :3])


def test_noise_model_keys_of_the_network_file(field, tmp_path):
    net, body = field
    from dataclasses import replace

    from dockpose.wmps.network import Network

    noisy = Network(
        [
            replace(t, angle_sigma_rad=(k + 1) * ARCSEC_RAD, sync_jitter_s=20e-9)
            for k, t in enumerate(net)
        ]
    )
    write_network(tmp_path / "n.yaml", noisy)
    back = read_network(tmp_path / "n.yaml")
    noise = MeasurementNoise.from_network(back)
    np.testing.assert_allclose(noise.angle_sigma_rad / ARCSEC_RAD, [1, 2, 3, 4])
    np.testing.assert_allclose(noise.sync_jitter_s, 20e-9)
    # overrides replace every transmitter's value
    o = MeasurementNoise.from_network(back, angle_sigma_rad=5 * ARCSEC_RAD, sync_jitter_s=0.0)
    np.testing.assert_allclose(o.angle_sigma_rad / ARCSEC_RAD, 5.0)
    # sync jitter adds through the period: at phase 0 the whole opening sync's jitter
    sig = noise.head_angle_sigma_rad([0], [0.0], [1 / 30.0])
    np.testing.assert_allclose(sig**2, ARCSEC_RAD**2 + (2 * np.pi * 30 * 20e-9) ** 2)


def test_bad_noise_key_is_one_line_input_error(field, tmp_path):
    from dockpose.errors import InputError

    net, _ = field
    write_network(tmp_path / "n.yaml", net)
    text = (
        (tmp_path / "n.yaml")
        .read_text()
        .replace("speed_rev_s:", "angle_sigma_arcsec: -1\n  speed_rev_s:", 1)
    )
    (tmp_path / "n.yaml").write_text(text)
    with pytest.raises(InputError, match="angle_sigma_arcsec"):
        read_network(tmp_path / "n.yaml")


def test_incremental_measurer_equals_the_batch(field):
    net, body = field
    pose = _pose(np.random.default_rng(9))
    hits = hits_from_events(_static_events(net, body, pose, 2.0, 9), net)
    nodes = node_times(0.6, 1.4, 20.0)
    st = MeasureSettings.default(causal=True)
    batch = measure_poses(hits, net, body, nodes, st)
    m = PoseMeasurer(net, body, st)
    for k, t in enumerate(nodes):
        one = m.measure(hits, [t])
        assert one.status[0] == batch.status[k]
        np.testing.assert_allclose(one.t_mm[0], batch.t_mm[k], atol=1e-9)


@pytest.mark.parametrize("fraction", [0.0, 0.1])
def test_compiled_first_round_equals_the_python_loop(field, fraction, monkeypatch):
    """A tracked motion node's inlier test, first fit and residuals in one compiled call
    (_MotionProblem.tracked_first_round) give what the rejection loop's own steps give:
    the same statuses, counts and chi-square (to rounding), the same poses."""
    from dockpose.wmps import pipeline

    net, body = field
    rng = np.random.default_rng(17)
    pose = _pose(rng)
    events = _static_events(net, body, pose, 2.0, 17)
    if fraction:
        events = faults.add_spurious_hits(events, net, fraction, rng).events
    hits = hits_from_events(events, net)
    nodes = node_times(0.5, 1.5, 20.0)
    st = MeasureSettings.default(causal=True)
    quick = measure_poses(hits, net, body, nodes, st)
    monkeypatch.setattr(pipeline._MotionProblem, "tracked_first_round", None)
    loop = measure_poses(hits, net, body, nodes, st)
    assert quick.ok.mean() > 0.9
    assert [str(s) for s in quick.status] == [str(s) for s in loop.status]
    assert np.array_equal(quick.n_used, loop.n_used)
    assert np.array_equal(quick.n_rejected, loop.n_rejected)
    ok = quick.ok
    np.testing.assert_allclose(quick.chi2[ok], loop.chi2[ok], rtol=1e-9)
    np.testing.assert_allclose(quick.t_mm[ok], loop.t_mm[ok], rtol=0, atol=1e-9)
    np.testing.assert_allclose(quick.cov[ok], loop.cov[ok], rtol=1e-9, atol=1e-15)
