"""Body-frame construction from tracker data, network calibration with a scale bar."""

import numpy as np
import pytest

from dockpose.cli.main import main
from dockpose.configs import config_path
from dockpose.errors import InputError
from dockpose.io.layout_files import read_tracker_csv, write_tracker_csv
from dockpose.io.wmps_files import read_body, read_network, write_body
from dockpose.wmps import body_calibration as BC
from dockpose.wmps import network_calibration as NC
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.body import Body
from dockpose.wmps.noise import ARCSEC_RAD

CORE_AREA = (8000.0, 34000.0, 6000.0, 26000.0)  # under the Table 1 transmitters


@pytest.fixture(scope="module")
def table3():
    return read_body(config_path("wmps/table3_body.yaml"))


@pytest.fixture(scope="module")
def table1():
    return read_network(config_path("wmps/table1_roof_network.yaml"))


BAR = Body(["B1", "B2"], [[-1000.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])


# ------------------------------------------------------------------------- body


def test_body_noise_free_round_trip(table3, rng):
    poses = BC.default_station_poses(4, rng)
    data = BC.simulate_tracker(table3, poses, add_noise=False)
    cal = BC.calibrate_body(data)
    np.testing.assert_allclose(cal.body.positions_bcs_mm, table3.positions_bcs_mm, atol=1e-9)
    assert cal.chi2_per_dof < 1e-12
    for est, true in zip(cal.station_poses, poses, strict=True):
        np.testing.assert_allclose(est.R, true.R, atol=1e-12)
        np.testing.assert_allclose(est.t_mm, true.t_mm, atol=1e-9)


def test_body_reproduces_truth_within_predicted_uncertainty(table3, rng):
    poses = BC.default_station_poses(4, rng)
    chi2 = []
    for _ in range(25):
        cal = BC.calibrate_body(BC.simulate_tracker(table3, poses, rng=rng))
        e = (cal.body.positions_bcs_mm - table3.positions_bcs_mm).ravel()
        assert np.all(np.abs(e) < 5.0 * cal.body.sigma_bcs_mm.ravel())
        chi2.append(e @ np.linalg.solve(cal.covariance_mm2, e))
    # 18 coordinates: the mean Mahalanobis distance is 18 if the covariance is right
    assert 14.0 < np.mean(chi2) < 22.0
    # tracker noise 15 um + 6 um/m: the body is known to ~10-20 um
    assert 0.005 < cal.body.sigma_bcs_mm.max() < 0.03
    assert cal.body.sigma_bcs_mm.shape == (6, 3)


def test_body_more_stations_shrink_the_uncertainty(table3, rng):
    s4 = BC.calibrate_body(BC.simulate_tracker(table3, BC.default_station_poses(4, rng), rng=rng))
    s2 = BC.calibrate_body(BC.simulate_tracker(table3, BC.default_station_poses(2, rng), rng=rng))
    assert np.median(s4.body.sigma_bcs_mm) < np.median(s2.body.sigma_bcs_mm)


def test_body_triad_datum(table3, rng):
    data = BC.simulate_tracker(table3, BC.default_station_poses(4, rng), rng=rng)
    cal = BC.calibrate_body(data, datum="triad:R1,R2,R3")
    b = cal.body.positions_bcs_mm
    np.testing.assert_allclose(b[0], 0.0, atol=1e-9)
    assert abs(b[1, 1]) < 1e-9 and abs(b[1, 2]) < 1e-9 and b[1, 0] > 0
    assert abs(b[2, 2]) < 1e-9 and b[2, 1] > 0
    assert np.all(cal.body.sigma_bcs_mm[0] < 1e-6)
    # distances are datum-free: they agree with the truth within their uncertainty
    d_est = np.linalg.norm(b[3] - b[5])
    d_true = np.linalg.norm(table3.positions_bcs_mm[3] - table3.positions_bcs_mm[5])
    assert abs(d_est - d_true) < 0.1


def test_tracker_file_round_trip_and_sigma_column(tmp_path, table3, rng):
    data = BC.simulate_tracker(table3, BC.default_station_poses(4, rng), rng=rng, write_sigma=True)
    path = tmp_path / "tracker.csv"
    write_tracker_csv(path, data)
    back = read_tracker_csv(path)
    assert back.station_ids == ("S1", "S2", "S3", "S4")
    assert back.receiver_ids == table3.receiver_ids
    np.testing.assert_allclose(back.points_tracker_mm, data.points_tracker_mm, atol=1e-6)
    np.testing.assert_allclose(back.sigma_mm, data.sigma_mm, atol=1e-6)
    cal = BC.calibrate_body(back)
    assert np.all(np.abs(cal.body.positions_bcs_mm - table3.positions_bcs_mm) < 0.1)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("station,receiver,x_mm,y_mm\nS1,R1,1,2\n", "missing column 'z_mm'"),
        ("station,receiver,x_mm,y_mm,z_mm\nS1,R1,1,2,x\n", "line 2"),
        ("station,receiver,x_mm,y_mm,z_mm\nS1,R1,1,2,3\nS1,R1,1,2,3\n", "measured twice"),
        ("station,receiver,x_mm,y_mm,z_mm,sigma_mm\nS1,R1,1,2,3,0\n", "must be > 0"),
        ("", "empty file"),
    ],
)
def test_tracker_bad_input_names_file_and_line(tmp_path, text, needle):
    path = tmp_path / "t.csv"
    path.write_text(text)
    with pytest.raises(InputError) as exc:
        read_tracker_csv(path)
    assert needle in str(exc.value) and str(path) in str(exc.value)


def test_body_station_sharing_too_few_receivers(table3, rng):
    poses = BC.default_station_poses(3, rng)
    vis = np.ones((3, 6), dtype=bool)
    vis[2, 2:] = False  # station 3 sees only R1, R2
    data = BC.simulate_tracker(table3, poses, rng=rng, visible=vis)
    with pytest.raises(InputError, match="S3"):
        BC.calibrate_body(data)
    with pytest.raises(InputError, match="unknown receiver"):
        BC.calibrate_body(BC.simulate_tracker(table3, poses, rng=rng), datum="triad:R1,R2,R9")


def test_cli_body_simulate_and_calibrate(tmp_path, capsys):
    tracker, out = tmp_path / "tracker.csv", tmp_path / "body.yaml"
    body = str(config_path("wmps/table3_body.yaml"))
    with pytest.raises(SystemExit) as exc:
        main(["body", "simulate", "--body", body, "--stations", "5", "--out", str(tracker)])
    assert exc.value.code == 0
    with pytest.raises(SystemExit) as exc:
        main(["body", "calibrate", "--tracker", str(tracker), "--out", str(out)])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "chi2/dof" in text and "sigma" in text
    cal = read_body(out)
    assert cal.sigma_bcs_mm is not None and cal.sigma_bcs_mm.max() < 0.05
    truth = read_body(body)
    assert np.abs(cal.positions_bcs_mm - truth.positions_bcs_mm).max() < 0.1
    bad = tmp_path / "bad.csv"
    bad.write_text("station,receiver,x_mm\n")
    with pytest.raises(SystemExit) as exc:
        main(["body", "calibrate", "--tracker", str(bad), "--out", str(out)])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(bad) in err


# ---------------------------------------------------------------------- network


def _bar_obs(network, n, rng, sigma_arcsec=2.0):
    poses = NC.random_bar_poses(n, CORE_AREA, (0.0, 3000.0), rng)
    ev = NC.simulate_bar_events(network, BAR, poses, rng, sigma_arcsec * ARCSEC_RAD)
    return NC.bar_observations(hits_from_events(ev, network), ev.times_s), poses


def test_bar_observations_are_exact_without_noise(table1, rng):
    obs, poses = _bar_obs(table1, 6, rng, sigma_arcsec=0.0)
    assert obs.n_stations == 6
    assert obs.n_unused_open_period > 0
    for j in range(len(obs.theta_rad)):
        s, m = obs.station_index[j], obs.receiver_index[j]
        k, i = obs.transmitter_index[j], obs.plane_index[j]
        tx = table1[int(k)]
        x = poses[s].apply(BAR.positions_bcs_mm[m])
        th = tx.head_angle_of_point_lcs(int(i), tx.lcs_from_gcs(x))
        assert abs(np.angle(np.exp(1j * (obs.theta_rad[j] - th)))) < 1e-9


def test_network_jacobian_is_exact(table1, rng):
    true = NC.perturbed_network(table1, rng, keep="T1")
    obs, _ = _bar_obs(true, 40, rng)
    Ja, Jn = NC.calibrate_network(obs, table1, BAR, _check_jacobian=True)
    np.testing.assert_allclose(Ja, Jn, rtol=1e-5, atol=1e-6 * np.abs(Jn).max())


def test_network_noise_free_recovers_the_true_poses(table1, rng):
    true = NC.perturbed_network(table1, rng, 50.0, 0.5, keep="T1")
    obs, _ = _bar_obs(true, 80, rng, sigma_arcsec=0.0)
    cal = NC.calibrate_network(obs, table1, BAR)
    for est, tx in zip(cal.network, true, strict=True):
        np.testing.assert_allclose(est.p_lcs_in_gcs_mm, tx.p_lcs_in_gcs_mm, atol=1e-5)
        np.testing.assert_allclose(est.R_lcs2gcs, tx.R_lcs2gcs, atol=1e-9)
    assert cal.anchor == "T1" and cal.sigmas["T1"]["position_mm"] == [0.0, 0.0, 0.0]
    # stations that cannot be used are reported, never silently dropped
    assert all(isinstance(v, str) for v in cal.skipped_stations.values())
    # two transmitters fix a receiver (V-shaped plane pair): most stations are usable
    assert len(cal.skipped_stations) < 0.25 * obs.n_stations


def test_network_noisy_within_predicted_uncertainty(table1, rng):
    true = NC.perturbed_network(table1, rng, 50.0, 0.5, keep="T1")
    obs, _ = _bar_obs(true, 80, rng)
    cal = NC.calibrate_network(obs, table1, BAR)
    assert 0.6 < cal.chi2_per_dof < 1.5
    z = []
    for est, tx in zip(cal.network, true, strict=True):
        if tx.id == "T1":
            continue
        e = est.p_lcs_in_gcs_mm - tx.p_lcs_in_gcs_mm
        s = np.array(cal.sigmas[tx.id]["position_mm"])
        assert np.all(s > 0) and np.all(s < 5.0)
        z.append(e / s)
    z = np.concatenate(z)
    assert np.all(np.abs(z) < 4.5)
    assert 0.3 < np.sqrt(np.mean(z**2)) < 2.0


def test_network_bad_arguments(table1, rng):
    obs, _ = _bar_obs(table1, 5, rng)
    with pytest.raises(InputError, match="anchor"):
        NC.calibrate_network(obs, table1, BAR, anchor="T99")
    with pytest.raises(InputError, match="at least 2 receivers"):
        NC.calibrate_network(obs, table1, Body(["B1"], [[0.0, 0.0, 0.0]]))


def test_cli_network_simulate_and_calibrate(tmp_path, capsys):
    net = str(config_path("wmps/table1_roof_network.yaml"))
    bar = tmp_path / "bar.yaml"
    write_body(bar, BAR)
    ev, truth, out = tmp_path / "ev.csv", tmp_path / "true.yaml", tmp_path / "cal.yaml"
    area = ",".join(str(v) for v in CORE_AREA)
    args = ["network", "simulate", "--network", net, "--body", str(bar), "--stations", "70"]
    args += ["--area", area, "--seed", "4", "--truth-out", str(truth), "--out", str(ev)]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 0
    args = ["network", "calibrate", "--events", str(ev), "--network", net, "--body", str(bar)]
    args += ["--bar-length-mm", "2000", "--anchor", "T1", "--out", str(out)]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "bar stations" in text and "chi2/dof" in text
    cal, true = read_network(out), read_network(truth)
    err = [np.linalg.norm(a.p_lcs_in_gcs_mm - b.p_lcs_in_gcs_mm) for a, b in zip(cal, true)]  # noqa: B905
    assert max(err) < 10.0
    # the written file carries per-transmitter sigmas (an extra key readers ignore)
    assert "sigma:" in out.read_text()
    with pytest.raises(SystemExit) as exc:
        main(args[:-2] + ["--anchor", "T42", "--out", str(out)])
    assert exc.value.code == 1
    assert "anchor" in capsys.readouterr().err


def _with_disturbed_planes(net, rng):
    from scipy.spatial.transform import Rotation

    from dockpose.wmps.network import Network
    from dockpose.wmps.transmitter import Transmitter

    txs = []
    for t in net:
        P = t.planes_lcs.copy()
        # plane 1 keeps containing the LCS X axis (the LCS definition): tilt about X only
        P[0, :3] = Rotation.from_rotvec([np.deg2rad(0.05) * rng.normal(), 0, 0]).apply(P[0, :3])
        P[1, :3] = Rotation.from_rotvec(rng.normal(0, np.deg2rad(0.05), 3)).apply(P[1, :3])
        P[1, 3] += rng.normal(0.0, 0.2)
        txs.append(Transmitter(t.id, t.speed_rev_s, P, t.R_lcs2gcs, t.p_lcs_in_gcs_mm, t.kind))
    return Network(txs)


def test_network_refines_plane_coefficients(table1, rng):
    true = _with_disturbed_planes(NC.perturbed_network(table1, rng, 20.0, 0.2, keep="T1"), rng)
    obs, _ = _bar_obs(true, 200, rng, sigma_arcsec=0.0)
    Ja, Jn = NC.calibrate_network(obs, table1, BAR, refine_planes=True, _check_jacobian=True)
    np.testing.assert_allclose(Ja, Jn, rtol=1e-5, atol=1e-6 * np.abs(Jn).max())
    cal = NC.calibrate_network(obs, table1, BAR, refine_planes=True)
    assert cal.chi2_per_dof < 1e-8
    for est, tx in zip(cal.network, true, strict=True):
        np.testing.assert_allclose(est.planes_lcs, tx.planes_lcs, atol=1e-7)
        np.testing.assert_allclose(est.p_lcs_in_gcs_mm, tx.p_lcs_in_gcs_mm, atol=1e-5)
    assert cal.sigmas["T2"]["plane2_d_mm"] > 0
    # with the planes kept at their nominal values the fit cannot match the data
    fixed = NC.calibrate_network(obs, table1, BAR)
    assert fixed.chi2_per_dof > 100.0
