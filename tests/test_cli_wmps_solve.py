"""``dockpose wmps solve`` / ``dockpose wmps locate`` run end to end on simulated files."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.cli.main import main
from dockpose.geometry.transforms import Pose
from dockpose.io.poses_csv import read_poses, read_truth
from dockpose.io.tum import read_tum
from dockpose.io.wmps_files import read_body, read_network
from tests.conftest import run_cli

POSE = "1200,-800,600,2,-3,40"
POSE_EXTRA = [
    "qw", "qx", "qy", "qz", "rms_mm", "n_constraints", "n_rejected", "n_receivers",
    "n_transmitters", "chi2", "dof", "noise_scale",
    "sd_x_mm", "sd_y_mm", "sd_z_mm", "sd_rx_deg", "sd_ry_deg", "sd_rz_deg",
    "vx_mm_s", "vy_mm_s", "vz_mm_s", "wx_rad_s", "wy_rad_s", "wz_rad_s",
]  # fmt: skip
SD_COLUMNS = ["sd_x_mm", "sd_y_mm", "sd_z_mm", "sd_rx_deg", "sd_ry_deg", "sd_rz_deg"]


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    with pytest.raises(SystemExit) as exc:
        main(
            ["wmps", "simulate", "--duration", "3", "--pose", POSE, "--seed", "7", "--out", str(d)]
        )
    assert exc.value.code == 0
    return d


@pytest.fixture(scope="module")
def exact_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("exact")
    with pytest.raises(SystemExit) as exc:
        main(["wmps", "simulate", "--duration", "1", "--pose", POSE, "--no-noise", "--out", str(d)])
    assert exc.value.code == 0
    return d


def _args(d, cmd="solve"):
    return [
        "wmps",
        cmd,
        "--network",
        str(d / "network.yaml"),
        "--body",
        str(d / "body.yaml"),
        "--events",
        str(d / "events.csv"),
    ]


def test_solve_noise_free_is_exact(exact_dir, tmp_path, capsys):
    out = tmp_path / "poses.csv"
    code, text, err = run_cli(_args(exact_dir) + ["--out", str(out)], capsys)
    assert code == 0, err
    assert text.startswith("solved ")
    table = read_poses(out)
    assert all(s == "ok" for s in table.status)
    truth = Pose.from_xyz_euler_deg([float(v) for v in POSE.split(",")])
    for row in table.xyz_euler_deg:
        est = Pose.from_xyz_euler_deg(row)
        assert np.linalg.norm(est.t_mm - truth.t_mm) < 1e-6
        assert np.rad2deg(np.linalg.norm(est.R @ truth.R.T - np.eye(3))) < 1e-6


@pytest.mark.parametrize("method", ["manifold", "paper"])
def test_solve_noisy_columns_and_accuracy(sim_dir, tmp_path, capsys, method):
    out, tum = tmp_path / "poses.csv", tmp_path / "poses.tum"
    code, text, err = run_cli(
        _args(sim_dir)
        + ["--out", str(out), "--tum", str(tum), "--sync", "none", "--method", method],
        capsys,
    )
    assert code == 0, err
    assert f"method {method}" in text and "bad rows skipped" in text
    header = out.read_text().splitlines()[0].split(",")
    assert header[:8] == ["time_s", "x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg", "status"]
    assert header[8:] == POSE_EXTRA
    table = read_poses(out)
    ok = table.ok
    assert ok.sum() >= len(table) - 1
    truth = read_truth(sim_dir / "truth.csv").xyz_euler_deg[0]
    err_ = table.xyz_euler_deg[ok] - truth
    sd = np.column_stack([table.extra[c] for c in SD_COLUMNS])[ok]
    # the static modes estimate no velocity: those columns are empty
    assert np.all(np.isnan(table.extra["vx_mm_s"]))
    assert np.all(np.abs(err_) < 6 * sd)
    assert np.all(sd[:, :3] < 0.2)  # mm, the 8 m field with four transmitters
    t, xyz_mm, q = read_tum(tum)
    assert len(t) == ok.sum()
    np.testing.assert_allclose(xyz_mm, table.xyz_euler_deg[ok, :3], atol=1e-3)


@pytest.mark.parametrize("latency", [None, "0"])
def test_solve_default_motion_columns_and_honest_sd(sim_dir, tmp_path, capsys, latency):
    out = tmp_path / "poses.csv"
    extra = [] if latency is None else ["--latency", latency]
    code, text, err = run_cli(_args(sim_dir) + ["--out", str(out)] + extra, capsys)
    assert code == 0, err
    assert "sync motion" in text and "bad rows skipped" in text
    assert ("smoothing" in text) == (latency is None)
    header = out.read_text().splitlines()[0].split(",")
    assert header[8:] == POSE_EXTRA  # the same columns in every mode
    table = read_poses(out)
    ok = table.ok
    assert ok.sum() >= len(table) - 2
    truth = read_truth(sim_dir / "truth.csv").xyz_euler_deg[0]
    err_ = table.xyz_euler_deg[ok] - truth
    sd = np.column_stack([table.extra[c] for c in SD_COLUMNS])[ok]
    assert np.all(np.abs(table.extra["vx_mm_s"][ok]) < 10.0)  # mm/s: the body is static
    assert np.all(sd > 0) and np.all(np.abs(err_) < 6 * sd)
    # the reported sd describe the scatter: normalised errors have an RMS near 1
    z = err_ / sd
    assert 0.4 < np.sqrt(np.mean(z**2)) < 2.0
    assert np.all(table.extra["n_transmitters"][ok] == 4)


def test_method_with_motion_is_refused(sim_dir, tmp_path, capsys):
    code, _, err = run_cli(
        _args(sim_dir) + ["--out", str(tmp_path / "p.csv"), "--method", "paper"], capsys
    )
    assert code == 1 and "--method" in err and len(err.strip().splitlines()) == 1


def test_solve_start_end_and_lagrange(sim_dir, tmp_path, capsys):
    out = tmp_path / "p.csv"
    code, text, err = run_cli(
        _args(sim_dir)
        + [
            "--out",
            str(out),
            "--start",
            "1.0",
            "--end",
            "2.0",
            "--rate",
            "10",
            "--sync",
            "lagrange1",
        ],
        capsys,
    )
    assert code == 0, err
    table = read_poses(out)
    np.testing.assert_allclose(table.times_s, 1.0 + np.arange(11) / 10)
    assert "sync lagrange1" in text


def test_locate_writes_points(sim_dir, tmp_path, capsys):
    out = tmp_path / "points.csv"
    code, text, err = run_cli(_args(sim_dir, "locate") + ["--out", str(out), "--rate", "5"], capsys)
    assert code == 0, err
    lines = out.read_text().splitlines()
    assert lines[0].split(",") == [
        "time_s", "receiver", "x_mm", "y_mm", "z_mm", "sd_x_mm", "sd_y_mm", "sd_z_mm",
        "rms_mm", "n_planes", "n_transmitters", "status",
    ]  # fmt: skip
    body = read_body(sim_dir / "body.yaml")
    truth = Pose.from_xyz_euler_deg([float(v) for v in POSE.split(",")])
    x_true = dict(zip(body.receiver_ids, truth.apply(body.positions_bcs_mm), strict=True))
    n_ok = 0
    for line in lines[1:]:
        f = line.split(",")
        if f[-1] != "ok":
            continue
        n_ok += 1
        x, sd = np.array(f[2:5], float), np.array(f[5:8], float)
        assert np.all(np.abs(x - x_true[f[1]]) < 6 * sd)
        assert int(f[10]) >= 2
    assert n_ok >= 0.9 * (len(lines) - 1)
    assert text.startswith("located ")
    assert len(read_network(sim_dir / "network.yaml")) >= 2


def _write_events(path, rows):
    path.write_text("time_s,receiver,transmitter,kind\n" + "".join(r + "\n" for r in rows))


@pytest.mark.parametrize("cmd", ["solve", "locate"])
@pytest.mark.parametrize(
    "rows, needle",
    [
        (["0.0,R9,T1,sync"], "R9"),
        (["0.0,{rx},T99,sync"], "T99"),
        ([], "events"),
        (["0.001,{rx},T1,plane1", "0.002,{rx},T1,plane2", "0.03,{rx},T1,plane1"], "missing sync"),
    ],
)
def test_bad_input_is_one_line_and_exit_1(sim_dir, tmp_path, capsys, cmd, rows, needle):
    rx = read_body(sim_dir / "body.yaml").receiver_ids[0]
    ev = tmp_path / "events.csv"
    _write_events(ev, [r.format(rx=rx) for r in rows])
    args = _args(sim_dir, cmd)
    args[args.index("--events") + 1] = str(ev)
    code, _, err = run_cli(args + ["--out", str(tmp_path / "o.csv")], capsys)
    assert code == 1
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert needle in err and "events.csv" in err


def test_skip_bad_rows_counts_them(sim_dir, tmp_path, capsys):
    lines = (sim_dir / "events.csv").read_text().splitlines()
    bad = lines[:3000] + ["1.0,R1,T1,bogus", "1.0,R1"] + lines[3000:]
    ev = tmp_path / "events.csv"
    ev.write_text("\n".join(bad) + "\n")
    args = _args(sim_dir)
    args[args.index("--events") + 1] = str(ev)
    code, _, err = run_cli(args + ["--out", str(tmp_path / "o.csv")], capsys)
    assert code == 1 and "line 3001" in err
    code, text, err = run_cli(args + ["--out", str(tmp_path / "o.csv"), "--skip-bad-rows"], capsys)
    assert code == 0, err
    assert "2 bad rows skipped" in text
