"""Paper 000 experiments through the real CLI, on tiny cases (figures written, tables printed)."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.experiments.docking import R_MOUNT, approach_legs, docking_trajectory
from tests.conftest import run_cli


def test_accuracy_cli_tiny_run_writes_pngs(tmp_path, capsys):
    code, out, err = run_cli(
        ["experiment", "accuracy", "--out", str(tmp_path), "--duration", "3", "--no-sweep"],
        capsys,
    )
    assert code == 0, err
    assert "Table 2" in out and "Total position (mm)" in out and "0.650" in out
    for name in ("fig10_errors.png", "fig10_errors_truth.png", "accuracy_report.txt"):
        p = tmp_path / name
        assert p.is_file() and p.stat().st_size > 1000
    assert (tmp_path / "fig10_errors.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the table reports every mode and its latency
    for mode in ("none", "lagrange1", "lagrange2", "motion", "motion-causal"):
        assert mode in out


def test_accuracy_cli_bad_duration(capsys):
    code, _, err = run_cli(["experiment", "accuracy", "--duration", "0.5"], capsys)
    assert code == 1 and err.startswith("error:") and "--duration" in err


def test_docking_cli_short_approach(tmp_path, capsys):
    code, out, err = run_cli(
        ["experiment", "docking", "--out", str(tmp_path), "--start-distance", "1.2"], capsys
    )
    assert code == 0, err
    assert "docking command at t =" in out
    assert (tmp_path / "fig12_docking.png").is_file() and (tmp_path / "coverage.png").is_file()
    rows = np.loadtxt(tmp_path / "relative_poses.csv", delimiter=",", skiprows=1)
    assert rows.shape[1] == 8 and rows[:, 7].mean() > 0.95
    # at the hall edge each receiver sees only two roof transmitters; the V-shaped
    # heads still locate every receiver, so the causal path is sub-0.2 mm there
    # (it was ~1 mm with same-leaning planes) and its predicted sd agrees
    lines = out.splitlines()
    k = next(i for i, L in enumerate(lines) if L.startswith("[motion-causal]"))
    row = next(L for L in lines[k:] if L.strip().startswith("< 10 m")).split()
    total_mm, pred_sd_mm = float(row[9]), float(row[-1])
    assert total_mm < 0.2 and 0.5 < total_mm / pred_sd_mm < 2.0
    dock = next(L for L in lines if L.startswith("docking command at t ="))
    meas, true = (float(x.split()[0]) for x in dock.split("distance ")[1:3])
    assert abs(meas - true) < 1.0 and meas <= 450.0


def test_docking_geometry():
    # body Y (up in the Table 3 frame) maps to GCS Z
    np.testing.assert_allclose(R_MOUNT @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    legs = approach_legs(39500.0)
    assert [v for _, v in legs] == [200.0, 100.0, 30.0]
    assert sum(L for L, _ in legs) == pytest.approx(39500.0 - 200.0)
    traj, target = docking_trajectory(39500.0)
    R, t = traj.pose_at([0.0, traj.base.t_end_s + 1.0])
    d = np.linalg.norm(t - target.t_mm, axis=1)
    assert d[0] == pytest.approx(39500.0, abs=50.0) and d[1] == pytest.approx(200.0, abs=50.0)


@pytest.mark.parametrize("latency", [None, "0"])
def test_wmps_solve_sync_motion(tmp_path, capsys, latency):
    from dockpose.configs import config_path
    from dockpose.experiments.accuracy import agv_trajectory
    from dockpose.io.wmps_files import read_body, read_network, write_events
    from dockpose.wmps.simulate import simulate_events

    net_p = config_path("wmps/accuracy_8x8_network.yaml")
    body_p = config_path("wmps/agv_accuracy_body.yaml")
    net, body = read_network(net_p), read_body(body_p)
    traj = agv_trajectory(200.0)
    sim = simulate_events(net, body, traj, 0.0, 2.0, rng=np.random.default_rng(5))
    ev = tmp_path / "events.csv"
    write_events(ev, sim.events)
    out = tmp_path / "poses.csv"
    argv = ["wmps", "solve", "--network", str(net_p), "--body", str(body_p)]
    argv += ["--events", str(ev), "--sync", "motion", "--out", str(out)]
    argv += ["--tum", str(tmp_path / "poses.tum")]
    if latency is not None:
        argv += ["--latency", latency]
    code, text, err = run_cli(argv, capsys)
    assert code == 0, err
    assert ("causal" in text) == (latency is not None)
    rows = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")
    ok = rows["status"] == "ok"
    assert ok.sum() >= len(rows) - 3
    R, t = traj.pose_at(rows["time_s"][ok])
    xyz = np.column_stack([rows["x_mm"][ok], rows["y_mm"][ok], rows["z_mm"][ok]])
    assert np.sqrt(np.mean(np.sum((xyz - t) ** 2, axis=1))) < 0.5  # mm, moving at 0.2 m/s
    assert len((tmp_path / "poses.tum").read_text().splitlines()) >= ok.sum()


def test_speed_sweep_tiny_and_figure(tmp_path):
    from dockpose.configs import config_path
    from dockpose.experiments.accuracy import speed_sweep
    from dockpose.io.wmps_files import read_body, read_network
    from dockpose.plots.wmps_figures import speed_sweep_figure
    from dockpose.wmps.pipeline import MeasureSettings

    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    settings = {
        "none": MeasureSettings(mode="none", noise_scale="run"),
        "motion": MeasureSettings.default(),
    }
    sw = speed_sweep(net, body, [200.0, 1000.0], settings, seed=3, n_segments=1, segment_s=1.0)
    assert sw.position_rmse_mm.shape == (2, 2) and np.all(np.isfinite(sw.position_rmse_mm))
    # the dynamic error of 'none' grows with speed; motion stays near its static value
    assert sw.position_rmse_mm[1, 0] > 3 * sw.position_rmse_mm[0, 0]
    assert sw.position_rmse_mm[1, 1] < 3 * sw.static_position_rmse_mm[1]
    p = speed_sweep_figure(
        tmp_path / "s.png",
        sw.speeds_mm_s,
        sw.labels,
        sw.position_rmse_mm,
        sw.orientation_rmse_deg,
        sw.static_position_rmse_mm,
    )
    assert p.read_bytes()[:4] == b"\x89PNG"
