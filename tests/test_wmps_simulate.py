"""wMPS simulator: exact moving-receiver hits, sync rows, coverage, noise terms, CLI."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.configs import config_path
from dockpose.geometry.transforms import Pose
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps.noise import ARCSEC_RAD, NoiseModel, Occlusion
from dockpose.wmps.observations import KIND_PLANE1, KIND_PLANE2, KIND_SYNC
from dockpose.wmps.simulate import simulate_events
from dockpose.wmps.trajectory import ApproachTrajectory, CurvilinearTrajectory, StaticTrajectory
from dockpose.wmps.transmitter import TWO_PI
from tests.conftest import run_cli

EXACT = NoiseModel.none()
# deterministic but realistic head timing: speeds wander between revolutions
EXACT_WANDER = NoiseModel(angle_sigma_arcsec=0, sync_sigma_s=0, hit_dropout_prob=0)


@pytest.fixture(scope="module")
def field():
    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_body.yaml"))
    return net, body


@pytest.fixture(scope="module")
def roof():
    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/agv_body.yaml"))
    return net, body


def static_agv(x=4000.0, y=3500.0, yaw_deg=30.0):
    return StaticTrajectory(Pose.from_euler_deg([x, y, 1000.0], [0.0, 0.0, yaw_deg]))


def moving_agv():
    """10x the paper's AGV speed, with sway and attitude wobble, inside the 8 m field."""
    return ApproachTrajectory(
        start_mm=[6500.0, 2000.0, 1000.0],
        direction=[-1.0, 0.6, 0.02],
        legs=[(1500.0, 2000.0), (1500.0, 1000.0)],
        accel_mm_s2=4000.0,
        wobble_amp_rad=np.deg2rad([2.0, 3.0, 10.0]),
        wobble_period_s=[0.7, 0.9, 1.3],
        sway_mm=150.0,
        sway_period_s=0.8,
    )


def spec_angles(events, n_rcv, n_tx):
    """The spec's rule, written out independently: (rows, theta) for hits with s0 and s1."""
    rows_out, th_out = [], []
    for m in range(n_rcv):
        for k in range(n_tx):
            sel = np.flatnonzero((events.receiver_index == m) & (events.transmitter_index == k))
            kind = events.kind[sel]
            s = events.times_s[sel[kind == KIND_SYNC]]
            h = sel[kind != KIND_SYNC]
            if len(s) < 2 or len(h) == 0:
                continue
            t = events.times_s[h]
            j = np.searchsorted(s, t, side="right") - 1
            ok = (j >= 0) & (j < len(s) - 1)
            j = j[ok]
            rows_out.append(h[ok])
            th_out.append(TWO_PI * (t[ok] - s[j]) / (s[j + 1] - s[j]))
    return np.concatenate(rows_out), np.concatenate(th_out)


def angle_errors(events, net, body, traj, rows, theta, at_times=None):
    """|wrapped difference| between theta and the fan angle through each receiver."""
    err = np.empty(len(rows))
    t = events.times_s[rows] if at_times is None else at_times
    for k, tx in enumerate(net):
        for plane, code in ((0, KIND_PLANE1), (1, KIND_PLANE2)):
            sel = (events.transmitter_index[rows] == k) & (events.kind[rows] == code)
            x_b = body.positions_bcs_mm[events.receiver_index[rows[sel]]]
            x_l = tx.lcs_from_gcs(traj.positions_gcs(t[sel], x_b))
            th = tx.head_angle_of_point_lcs(plane, x_l)
            err[sel] = np.abs(np.mod(th - theta[sel] + np.pi, TWO_PI) - np.pi)
    return err


@pytest.mark.parametrize("noise", [EXACT, EXACT_WANDER], ids=["nominal", "wander"])
def test_noise_free_static_angles_exact(field, noise):
    net, body = field
    traj = static_agv()
    res = simulate_events(net, body, traj, 0.0, 1.0, noise, np.random.default_rng(3))
    rows, theta = spec_angles(res.events, len(body), len(net))
    assert len(rows) > 1000
    assert angle_errors(res.events, net, body, traj, rows, theta).max() < 1e-9
    # every receiver sees every floor transmitter here: one hit per plane per revolution
    ev = res.events
    for k, timing in enumerate(res.timings):
        b = timing.sync_times_s
        n_full = np.count_nonzero((b[:-1] >= 0.0) & (b[1:] <= 1.0))
        for m in range(len(body)):
            for code in (KIND_PLANE1, KIND_PLANE2):
                t = ev.times_s[
                    (ev.receiver_index == m) & (ev.transmitter_index == k) & (ev.kind == code)
                ]
                rev = np.searchsorted(b, t, side="right") - 1
                assert len(np.unique(rev)) == len(rev)  # never two hits in a revolution
                full = rev[(b[rev] >= 0.0) & (b[rev + 1] <= 1.0)]
                assert len(full) == n_full


@pytest.mark.parametrize("noise", [EXACT, EXACT_WANDER], ids=["nominal", "wander"])
def test_noise_free_moving_angles_exact(field, noise):
    net, body = field
    traj = moving_agv()
    res = simulate_events(net, body, traj, 0.0, 1.5, noise, np.random.default_rng(4))
    rows, theta = spec_angles(res.events, len(body), len(net))
    assert len(rows) > 1500
    assert angle_errors(res.events, net, body, traj, rows, theta).max() < 1e-9
    # the motion matters: with the receiver frozen at its revolution's sync the
    # angles would be off by far more than the tolerance
    s0 = res.events.times_s[rows] - theta / TWO_PI / 36.0  # approximate sync time
    frozen = angle_errors(res.events, net, body, traj, rows, theta, at_times=s0)
    assert np.median(frozen) > 1e-6


def test_moving_through_roof_network_is_exact(roof):
    """Roof network (paper Table 1), body crossing coverage edges during the run."""
    net, body = roof
    traj = CurvilinearTrajectory(
        [[9000, 10000], [20000, 9000], [30000, 14000], [21000, 20000]],
        speed_mm_s=3000.0,
        z_mm=1200.0,
    )
    res = simulate_events(net, body, traj, 0.0, 1.0, EXACT_WANDER, np.random.default_rng(5))
    rows, theta = spec_angles(res.events, len(body), len(net))
    assert len(rows) > 500
    assert angle_errors(res.events, net, body, traj, rows, theta).max() < 1e-9
    assert res.stats.unconverged == 0
    assert res.stats.out_of_coverage_hits > 0


def test_events_in_time_order_and_window(field):
    net, body = field
    res = simulate_events(net, body, moving_agv(), 0.2, 1.2, NoiseModel(), np.random.default_rng(6))
    ev = res.events
    assert np.all(np.diff(ev.times_s) >= 0)
    assert ev.times_s.min() >= 0.2 and ev.times_s.max() <= 1.2
    assert set(np.unique(ev.kind)) == {KIND_SYNC, KIND_PLANE1, KIND_PLANE2}
    assert ev.receiver_ids == body.receiver_ids and ev.transmitter_ids == tuple(net.ids)


def test_one_sync_row_per_receiver_per_pulse(field):
    net, body = field
    res = simulate_events(net, body, moving_agv(), 0.0, 1.0, EXACT_WANDER, np.random.default_rng(7))
    ev = res.events
    for k, timing in enumerate(res.timings):
        pulses = timing.sync_times_s[(timing.sync_times_s >= 0) & (timing.sync_times_s <= 1.0)]
        for m in range(len(body)):
            s = ev.times_s[
                (ev.receiver_index == m) & (ev.transmitter_index == k) & (ev.kind == KIND_SYNC)
            ]
            # every receiver is inside the floor coverage all the time here
            np.testing.assert_array_equal(s, pulses)
    # the transmitters are not synchronised with each other
    firsts = [
        np.mod(t.sync_times_s[0], 1.0 / tx.speed_rev_s) * tx.speed_rev_s
        for t, tx in zip(res.timings, net, strict=True)
    ]
    assert np.ptp(firsts) > 0.01


def test_coverage_respected(roof):
    net, body = roof
    # along the platform edge: only some transmitters reach, some only part of the time
    traj = ApproachTrajectory(
        [34000.0, 6000.0, 1200.0], [-1.0, 0.0, 0.0], legs=[(6000.0, 4000.0)], accel_mm_s2=1e4
    )
    res = simulate_events(net, body, traj, 0.0, 1.5, EXACT, np.random.default_rng(8))
    ev = res.events
    covered = np.zeros(len(ev), dtype=bool)
    for k, tx in enumerate(net):
        sel = ev.transmitter_index == k
        x = traj.positions_gcs(ev.times_s[sel], body.positions_bcs_mm[ev.receiver_index[sel]])
        covered[sel] = tx.coverage.reaches_lcs(tx.lcs_from_gcs(x))
    assert covered.all()
    seen = res.stats.hits.sum(0) > 0
    assert seen.any() and not seen.all()  # some transmitters never reach the body
    assert res.stats.out_of_coverage_hits > 0


def test_dropouts_counted(field):
    net, body = field
    fixed = dict(angle_sigma_arcsec=0, sync_sigma_s=0, speed_wander_rpm=0, random_phase=False)
    a = simulate_events(
        net,
        body,
        static_agv(),
        0,
        1,
        NoiseModel(hit_dropout_prob=0, **fixed),
        np.random.default_rng(9),
    )
    b = simulate_events(
        net,
        body,
        static_agv(),
        0,
        1,
        NoiseModel(hit_dropout_prob=0.2, **fixed),
        np.random.default_rng(9),
    )
    n_a, n_b = int(a.stats.hits.sum()), int(b.stats.hits.sum())
    assert a.stats.hits_dropped == 0
    assert n_b + b.stats.hits_dropped == n_a
    p = b.stats.hits_dropped / n_a
    assert abs(p - 0.2) < 4 * np.sqrt(0.2 * 0.8 / n_a)

    # what is left is a subset of the complete data; syncs are untouched
    def key(r):
        ev = r.events
        return set(zip(ev.times_s, ev.receiver_index, ev.transmitter_index, ev.kind, strict=True))

    assert key(b) <= key(a)
    np.testing.assert_array_equal(a.stats.syncs, b.stats.syncs)


def test_sync_dropout_and_occlusion(field):
    net, body = field
    occ = Occlusion("R2", 0.3, 0.6, transmitter="T3")
    noise = NoiseModel(sync_dropout_prob=0.1, occlusions=(occ,))
    res = simulate_events(net, body, static_agv(), 0, 1, noise, np.random.default_rng(10))
    ev = res.events
    m, k = body.index_of("R2"), net.index_of("T3")
    pair = (ev.receiver_index == m) & (ev.transmitter_index == k)
    inside = (ev.times_s >= 0.3) & (ev.times_s < 0.6)
    assert not np.any(pair & inside)
    assert np.any(pair & ~inside)
    assert np.any(~pair & inside & (ev.receiver_index == m))  # other transmitters still seen
    assert res.stats.occluded > 0 and res.stats.syncs_dropped > 0


def test_hit_jitter_is_two_arcsec(field):
    net, body = field
    noise = NoiseModel(sync_sigma_s=0, speed_wander_rpm=0, hit_dropout_prob=0)
    traj = static_agv()
    res = simulate_events(net, body, traj, 0, 3, noise, np.random.default_rng(11))
    rows, theta = spec_angles(res.events, len(body), len(net))
    err = angle_errors(res.events, net, body, traj, rows, theta) / ARCSEC_RAD
    rms = np.sqrt(np.mean(err**2))
    assert 1.9 < rms < 2.1, rms


def test_speed_wander_bounded_and_constant_per_revolution(field, rng):
    net, _ = field
    tx = net[0]
    from dockpose.wmps.simulate import revolution_timing

    for kind in ("walk", "uniform"):
        noise = NoiseModel(speed_wander_kind=kind)
        timing = revolution_timing(tx, 0.0, 20.0, noise, rng)
        dv_rpm = (timing.speed_rev_s - tx.speed_rev_s) * 60.0
        assert np.abs(dv_rpm).max() <= 1.0 + 1e-9
        assert np.std(dv_rpm) > 0.05
        np.testing.assert_allclose(np.diff(timing.sync_times_s), 1.0 / timing.speed_rev_s)
        assert timing.sync_times_s[0] <= 0.0 < timing.sync_times_s[1]
        assert timing.sync_times_s[-2] <= 20.0 < timing.sync_times_s[-1]


def test_seeded_repeatability(field):
    net, body = field
    runs = [
        simulate_events(net, body, moving_agv(), 0, 0.5, NoiseModel(), np.random.default_rng(s))
        for s in (12, 12, 13)
    ]
    for name in ("times_s", "receiver_index", "transmitter_index", "kind"):
        np.testing.assert_array_equal(getattr(runs[0].events, name), getattr(runs[1].events, name))
    assert len(runs[0].events) != len(runs[2].events) or not np.array_equal(
        runs[0].events.times_s, runs[2].events.times_s
    )


def test_truth_sampling(field):
    net, body = field
    traj = moving_agv()
    res = simulate_events(net, body, traj, 0.1, 0.6, EXACT, np.random.default_rng(14))
    np.testing.assert_allclose(res.truth.times_s, 0.1 + np.arange(51) / 100.0, atol=1e-12)
    R, t = traj.pose_at(res.truth.times_s)
    np.testing.assert_allclose(res.truth.t_mm, t)
    np.testing.assert_allclose(res.truth.R, R)
    res2 = simulate_events(net, body, traj, 0.1, 0.6, EXACT, np.random.default_rng(14), None)
    np.testing.assert_array_equal(res2.truth.times_s, np.unique(res2.events.times_s))


def test_trajectory_must_cover_window(field):
    from dockpose.geometry.series import PoseSeries
    from dockpose.wmps.trajectory import SeriesTrajectory

    net, body = field
    series = PoseSeries.static(Pose.from_euler_deg([4000, 4000, 1000], [0, 0, 0]), [0.0, 1.0])
    with pytest.raises(ValueError, match="covers"):
        simulate_events(net, body, SeriesTrajectory(series), 0.0, 2.0, EXACT)


def test_file_round_trip_keeps_angles_exact(field, tmp_path):
    """Through the events CSV and the project's angle rule (dockpose.wmps.angles)."""
    from dockpose.io.wmps_files import read_events, write_events
    from dockpose.wmps.angles import hits_from_events

    net, body = field
    traj = moving_agv()
    res = simulate_events(net, body, traj, 0.0, 0.5, EXACT_WANDER, np.random.default_rng(15))
    write_events(tmp_path / "events.csv", res.events)
    events, _ = read_events(tmp_path / "events.csv", net, body)
    hits = hits_from_events(events, net)
    assert len(hits) > 500
    worst = 0.0
    for k, tx in enumerate(net):
        for plane in (0, 1):
            sel = (hits.transmitter_index == k) & (hits.plane_index == plane)
            # hits after the last sync use the previous period (spec): exact only without wander
            sel &= hits.times_s < res.timings[k].sync_times_s[-2]
            x_b = body.positions_bcs_mm[hits.receiver_index[sel]]
            x_l = tx.lcs_from_gcs(traj.positions_gcs(hits.times_s[sel], x_b))
            th = tx.head_angle_of_point_lcs(plane, x_l)
            d = np.abs(np.mod(th - hits.theta_rad[sel] + np.pi, TWO_PI) - np.pi)
            worst = max(worst, d.max())
    assert worst < 1e-9


# ------------------------------------------------------------------------- CLI


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_cli_writes_all_four_files(tmp_path, capsys, fmt):
    from dockpose.io.poses_csv import read_truth
    from dockpose.io.wmps_files import read_events

    out = tmp_path / "sim"
    code, stdout, err = run_cli(
        [
            "wmps",
            "simulate",
            "--pose",
            "4000,3500,1000,0,0,30",
            "--duration",
            "0.3",
            "--seed",
            "2",
            "--format",
            fmt,
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    for name in (f"events.{fmt}", "truth.csv", "network.yaml", "body.yaml"):
        assert (out / name).is_file(), name
    net, body = read_network(out / "network.yaml"), read_body(out / "body.yaml")
    events, _ = read_events(out / f"events.{fmt}", net, body)
    truth = read_truth(out / "truth.csv")
    assert len(truth) == 31 and len(events) > 500
    assert len(stdout.strip().splitlines()) == 1
    assert f"{len(events)} events" in stdout and "R1=" in stdout and "T4=" in stdout


def test_cli_path_input_and_no_noise(tmp_path, capsys):
    from dockpose.io.poses_csv import write_truth
    from dockpose.io.wmps_files import read_events

    traj = moving_agv()
    series = traj.pose_series(np.linspace(0.0, 1.0, 101))
    write_truth(tmp_path / "path.csv", series.times_s, series)
    out = tmp_path / "sim"
    code, _, err = run_cli(
        [
            "wmps",
            "simulate",
            "--path",
            str(tmp_path / "path.csv"),
            "--duration",
            "0.5",
            "--start",
            "0.2",
            "--no-noise",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    events, _ = read_events(
        out / "events.csv", read_network(out / "network.yaml"), read_body(out / "body.yaml")
    )
    assert events.times_s.min() >= 0.2 and events.times_s.max() <= 0.7


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--network", "/no/such/net.yaml", "--pose", "0,0,0,0,0,0"], "/no/such/net.yaml"),
        (["--body", "/no/such/body.yaml", "--pose", "0,0,0,0,0,0"], "/no/such/body.yaml"),
        (["--pose", "4000,4000,1000,0,0"], "--pose"),
        (["--pose", "4000,4000,1000,0,0,abc"], "--pose"),
        ([], "--pose"),
        (["--pose", "0,0,0,0,0,0", "--path", "x.csv"], "--pose"),
        (["--path", "/no/such/path.csv"], "/no/such/path.csv"),
    ],
)
def test_cli_bad_input_one_line_exit_1(tmp_path, capsys, args, needle):
    code, _, err = run_cli(["wmps", "simulate", *args, "--out", str(tmp_path / "o")], capsys)
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0]


def test_cli_path_too_short(tmp_path, capsys):
    from dockpose.io.poses_csv import write_truth

    series = static_agv().pose_series([0.0, 0.5, 1.0])
    write_truth(tmp_path / "p.csv", series.times_s, series)
    code, _, err = run_cli(
        [
            "wmps",
            "simulate",
            "--path",
            str(tmp_path / "p.csv"),
            "--duration",
            "3",
            "--out",
            str(tmp_path / "o"),
        ],
        capsys,
    )
    assert code == 1 and "p.csv" in err and "covers" in err


def test_crossings_complete_against_brute_force():
    """A receiver swaying fast across the sync direction: 0, 1 or 2 crossings per revolution.

    Every sign change of wrap(theta(t) - theta*(x(t))) on a dense grid is a hit and
    every hit is such a sign change (no missed, no duplicated crossings).
    """
    from dockpose.wmps.body import Body
    from dockpose.wmps.network import Network
    from dockpose.wmps.transmitter import Transmitter

    tx = Transmitter(
        "T1", 30.0, [[0.0, -0.866025, 0.5, 0.0], [0.433013, 0.75, 0.5, 0.12]], np.eye(3), [0, 0, 0]
    )
    body = Body(["R1"], [[0.0, 0.0, 0.0]])
    traj = ApproachTrajectory(
        [1500.0, 0.0, 100.0],
        [1.0, 0.0, 0.0],
        legs=[(100.0, 10.0)],
        sway_mm=400.0,
        sway_period_s=0.37,
    )
    res = simulate_events(
        Network([tx]), body, traj, 0.0, 1.0, EXACT_WANDER, np.random.default_rng(16)
    )
    b = res.timings[0].sync_times_s
    t = np.arange(0.0, 1.0, 4e-6)
    r = np.searchsorted(b, t, side="right") - 1
    head = TWO_PI * (t - b[r]) / (b[r + 1] - b[r])
    x_l = tx.lcs_from_gcs(traj.positions_gcs(t, [0.0, 0.0, 0.0]))
    ev = res.events
    for plane, code in ((0, KIND_PLANE1), (1, KIND_PLANE2)):
        g = np.mod(head - tx.head_angle_of_point_lcs(plane, x_l) + np.pi, TWO_PI) - np.pi
        up = np.flatnonzero((g[:-1] < 0) & (g[1:] >= 0))
        hits = ev.times_s[ev.kind == code]
        assert len(hits) == len(up) > 25
        np.testing.assert_array_less(np.abs(hits - t[up]), 4.1e-6)
        per_rev = np.bincount(np.searchsorted(b, hits, side="right") - 1, minlength=len(b) - 1)
        full = per_rev[1:-1]
        if plane == 0:  # its bearing sways across head angle 0 (-17 to +13 deg)
            assert (full == 0).any() and (full == 2).any()
        else:  # plane 2's stays near 200 deg: one crossing every revolution
            assert (full == 1).all()


def test_cli_truth_at_events(tmp_path, capsys):
    from dockpose.io.poses_csv import read_truth
    from dockpose.io.wmps_files import read_events

    out = tmp_path / "sim"
    code, _, err = run_cli(
        [
            "wmps",
            "simulate",
            "--pose",
            "4000,3500,1000,0,0,30",
            "--duration",
            "0.1",
            "--truth-at-events",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    events, _ = read_events(
        out / "events.csv", read_network(out / "network.yaml"), read_body(out / "body.yaml")
    )
    truth = read_truth(out / "truth.csv")
    np.testing.assert_allclose(truth.times_s, np.unique(events.times_s), atol=1e-11)


@settings(max_examples=12, deadline=None)
@given(
    xy=st.tuples(st.floats(1000, 7000), st.floats(1000, 7000)),
    heading=st.floats(-np.pi, np.pi),
    speed=st.floats(10.0, 5000.0),
    yaw_deg=st.floats(-180, 180),
    wobble_deg=st.floats(0.0, 20.0),
    seed=st.integers(0, 2**31),
)
def test_property_spec_angles_exact_for_random_motions(
    xy, heading, speed, yaw_deg, wobble_deg, seed
):
    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_body.yaml"))
    traj = ApproachTrajectory(
        [xy[0], xy[1], 1000.0],
        [np.cos(heading), np.sin(heading), 0.0],
        legs=[(speed * 0.3, speed)],
        accel_mm_s2=1e5,
        stop_at_end=False,
        yaw_offset_rad=np.deg2rad(yaw_deg),
        wobble_amp_rad=np.deg2rad([wobble_deg, wobble_deg, 2 * wobble_deg]),
        wobble_period_s=[0.31, 0.43, 0.57],
    )
    res = simulate_events(net, body, traj, 0.0, 0.25, EXACT_WANDER, np.random.default_rng(seed))
    rows, theta = spec_angles(res.events, len(body), len(net))
    assert len(rows) > 100
    assert angle_errors(res.events, net, body, traj, rows, theta).max() < 1e-9
    assert res.stats.unconverged == 0


def test_coverage_prefilter_loses_nothing(roof, monkeypatch):
    """Solving every revolution (no pre-filter) gives exactly the same events."""
    import dockpose.wmps.simulate as sim

    net, body = roof
    traj = ApproachTrajectory(
        [34000.0, 6000.0, 1200.0],
        [-1.0, 0.3, 0.0],
        legs=[(8000.0, 3000.0)],
        accel_mm_s2=1e4,
        wobble_amp_rad=np.deg2rad([5.0, 5.0, 20.0]),
    )
    a = simulate_events(net, body, traj, 0.0, 1.5, EXACT, np.random.default_rng(17))
    monkeypatch.setattr(sim, "COVERAGE_MARGIN_RAD", np.pi)
    monkeypatch.setattr(sim, "COVERAGE_MARGIN_MM", np.inf)
    b = simulate_events(net, body, traj, 0.0, 1.5, EXACT, np.random.default_rng(17))
    assert b.stats.out_of_coverage_hits == a.stats.out_of_coverage_hits
    for name in ("times_s", "receiver_index", "transmitter_index", "kind"):
        np.testing.assert_array_equal(getattr(a.events, name), getattr(b.events, name))
