"""``dockpose export tum``: truth at the pose times, so evo pairs what ``evaluate`` pairs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from dockpose.geometry.series import PoseSeries
from dockpose.io.poses_csv import write_poses, write_truth
from dockpose.io.tum import read_tum
from tests.conftest import run_cli


def _files(tmp_path, rng):
    """A 100 Hz truth and 20 Hz estimates off by 0.05 mm noise, with one unsolved row."""
    t = np.linspace(0.0, 4.0, 401)
    rows = np.column_stack(
        [
            1000 + 150 * t,
            -400 + 60 * np.sin(t),
            2000 + 5 * t,
            2 * np.sin(0.5 * t),
            1 - 0.3 * t,
            30 + 10 * t,
        ]
    )
    write_truth(tmp_path / "truth.csv", t, rows)
    nodes = np.linspace(0.013, 3.99, 80)
    ref = PoseSeries.from_xyz_euler_deg(t, rows).interpolate(nodes).xyz_euler_deg()
    est = ref + np.concatenate([rng.normal(0, 0.05, (80, 3)), rng.normal(0, 1e-3, (80, 3))], 1)
    status = ["ok"] * 80
    est[7] = np.nan
    status[7] = "too_few_constraints"
    write_poses(tmp_path / "poses.csv", nodes, est, status)
    return tmp_path / "truth.csv", tmp_path / "poses.csv"


def _evaluate_rmse(truth, poses, tmp_path, capsys) -> float:
    code, out, err = run_cli(
        [
            "evaluate",
            "--truth",
            str(truth),
            "--poses",
            str(poses),
            "--json",
            str(tmp_path / "e.json"),
        ],
        capsys,
    )
    assert code == 0, err
    return json.loads((tmp_path / "e.json").read_text())["position_rmse_mm"]


def test_export_tum_pairs_the_pose_times(tmp_path, rng, capsys):
    truth, poses = _files(tmp_path, rng)
    code, out, err = run_cli(
        ["export", "tum", "--truth", str(truth), "--poses", str(poses), "--out-dir", str(tmp_path)],
        capsys,
    )
    assert code == 0, err
    assert "79 of 80 poses" in out
    t_est, p_est, q_est = read_tum(tmp_path / "poses.tum")
    t_ref, p_ref, q_ref = read_tum(tmp_path / "truth.tum")
    np.testing.assert_array_equal(t_est, t_ref)
    assert len(t_est) == 79
    # the pairs are the evaluate pairs: same translation RMSE (TUM keeps 0.1 um)
    rmse = float(np.sqrt(np.mean(np.sum((p_est - p_ref) ** 2, axis=1))))
    assert rmse == pytest.approx(_evaluate_rmse(truth, poses, tmp_path, capsys), rel=1e-4)
    # quaternions are unit, scalar first in memory
    np.testing.assert_allclose(np.linalg.norm(q_ref, axis=1), 1.0, atol=1e-9)


def test_export_tum_one_file_and_bad_input(tmp_path, rng, capsys):
    truth, poses = _files(tmp_path, rng)
    code, out, _ = run_cli(
        ["export", "tum", "--truth", str(truth), "--out-dir", str(tmp_path / "t")], capsys
    )
    assert code == 0 and "401 truth poses" in out
    code, _, err = run_cli(["export", "tum", "--out-dir", str(tmp_path)], capsys)
    assert code != 0 and "--poses" in err
    late = tmp_path / "late.csv"
    write_poses(late, [10.0, 11.0], np.zeros((2, 6)), "ok")
    code, _, err = run_cli(
        ["export", "tum", "--truth", str(truth), "--poses", str(late), "--out-dir", str(tmp_path)],
        capsys,
    )
    assert code == 1 and "late.csv" in err and "time span" in err
    assert len(err.strip().splitlines()) == 1


def _evo_ape() -> str | None:
    beside = Path(sys.executable).parent / "evo_ape"
    return str(beside) if beside.is_file() else shutil.which("evo_ape")


@pytest.mark.skipif(_evo_ape() is None, reason="evo not installed (extra 'evo')")
def test_evo_ape_reproduces_evaluate(tmp_path, rng, capsys):
    truth, poses = _files(tmp_path, rng)
    code, _, err = run_cli(
        ["export", "tum", "--truth", str(truth), "--poses", str(poses), "--out-dir", str(tmp_path)],
        capsys,
    )
    assert code == 0, err
    res = tmp_path / "ape.zip"
    subprocess.run(
        [_evo_ape(), "tum", str(tmp_path / "truth.tum"), str(tmp_path / "poses.tum"),
         "--save_results", str(res), "--no_warnings"],
        check=True,
        capture_output=True,
        timeout=120,
    )  # fmt: skip
    with zipfile.ZipFile(res) as z:
        stats = json.loads(z.read("stats.json"))
    evo_mm = stats["rmse"] * 1000.0
    assert evo_mm == pytest.approx(_evaluate_rmse(truth, poses, tmp_path, capsys), rel=1e-4)
