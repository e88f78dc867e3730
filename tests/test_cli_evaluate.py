"""``dockpose evaluate`` run for real on small files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dockpose.io.poses_csv import write_poses, write_truth
from tests.conftest import run_cli


@pytest.fixture
def files(tmp_path):
    times = np.linspace(0.0, 2.0, 41)
    rows = np.column_stack(
        [100 * times, 50 * times, 3000 + 0 * times, 1 + times, 2 - times, 90 + 3 * times]
    )
    write_truth(tmp_path / "truth.csv", times, rows)
    est = rows[::2].copy()
    est[:, 1] += 0.5  # +0.5 mm in y
    est[:, 5] -= 0.01  # -0.01 deg in rz
    status = ["ok"] * len(est)
    est[3] = np.nan
    status[3] = "too_few_constraints"
    write_poses(tmp_path / "poses.csv", times[::2], est, status, {"rms_mm": np.full(len(est), 0.1)})
    return tmp_path


def test_evaluate_prints_table_and_json(files, capsys):
    code, out, err = run_cli(
        [
            "evaluate",
            "--truth", str(files / "truth.csv"),
            "--poses", str(files / "poses.csv"),
            "--json", str(files / "s.json"),
            "--errors", str(files / "err.csv"),
        ],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    y_line = next(ln for ln in out.splitlines() if ln.startswith("Position in Y (mm)"))
    assert y_line.split()[-5:] == ["0.5000", "0.5000", "0.5000", "0.5000", "0.0000"]
    rz_line = next(ln for ln in out.splitlines() if ln.startswith("Orientation in Z (deg)"))
    assert rz_line.split()[-5:] == ["-0.0100", "-0.0100", "-0.0100", "0.0100", "0.0000"]
    assert "Total position RMSE (mm): 0.5000" in out
    assert "evaluated: 20" in out and "unsolved: 1" in out
    data = json.loads((files / "s.json").read_text())
    assert data["n_evaluated"] == 20 and data["n_unsolved"] == 1
    assert data["axes"]["y"]["mean"] == pytest.approx(0.5, abs=1e-9)
    assert data["axes"]["rz"]["mean"] == pytest.approx(-0.01, abs=1e-9)
    assert data["position_rmse_mm"] == pytest.approx(0.5, abs=1e-9)
    err = (files / "err.csv").read_text().splitlines()
    assert err[0] == "time_s,dx_mm,dy_mm,dz_mm,drx_deg,dry_deg,drz_deg"
    assert len(err) == 1 + 20
    vals = np.array([[float(v) for v in ln.split(",")] for ln in err[1:]])
    np.testing.assert_allclose(vals[:, 1:], [[0, 0.5, 0, 0, 0, -0.01]] * 20, atol=1e-9)


def test_evaluate_bad_poses_file_one_line_exit_1(files, capsys):
    bad = files / "bad.csv"
    bad.write_text(
        "time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg\n0.0,1,2,3,4,5,6\n0.1,1,2,oops,4,5,6\n"
    )
    code, out, err = run_cli(
        ["evaluate", "--truth", str(files / "truth.csv"), "--poses", str(bad)], capsys
    )
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: ") and str(bad) in lines[0] and "line 3" in lines[0]


def test_evaluate_missing_truth_file(files, capsys):
    code, _, err = run_cli(
        ["evaluate", "--truth", str(files / "nope.csv"), "--poses", str(files / "poses.csv")],
        capsys,
    )
    assert code == 1 and "nope.csv" in err and err.startswith("error:")


def test_evaluate_nothing_inside_truth_span(files, capsys):
    write_poses(files / "late.csv", [10.0, 11.0], np.zeros((2, 6)), "ok")
    code, _, err = run_cli(
        ["evaluate", "--truth", str(files / "truth.csv"), "--poses", str(files / "late.csv")],
        capsys,
    )
    assert code == 1 and "outside the truth's time span" in err


def test_evaluate_subprocess(files):
    exe = Path(sys.executable).parent / "dockpose"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "dockpose"]
    res = subprocess.run(
        [
            *cmd,
            "evaluate",
            "--truth",
            str(files / "truth.csv"),
            "--poses",
            str(files / "poses.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "Total position RMSE (mm): 0.5000" in res.stdout


def test_evaluate_vision_style_files_with_frame_column(tmp_path, capsys):
    (tmp_path / "t.csv").write_text(
        "frame,time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,ax_mm\n"
        "0,0.0,0,0,300,0,0,0,1\n1,0.5,0,0,250,0,0,0,1\n2,1.0,0,0,200,0,0,0,1\n"
    )
    (tmp_path / "p.csv").write_text(
        "frame,time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg,status,rms_px\n"
        "0,0.0,0.1,0,300,0,0,0,ok,0.2\n1,0.5,,,,,,,no_vertices,\n2,1.0,-0.1,0,200,0,0,0,ok,0.3\n"
    )
    code, out, err = run_cli(
        ["evaluate", "--truth", str(tmp_path / "t.csv"), "--poses", str(tmp_path / "p.csv")],
        capsys,
    )
    assert code == 0, err
    x_line = next(ln for ln in out.splitlines() if ln.startswith("Position in X (mm)"))
    assert x_line.split()[-5:] == ["0.1000", "-0.1000", "0.0000", "0.1000", "0.1000"]
    assert "evaluated: 2" in out and "unsolved: 1" in out


def test_evaluate_unwritable_outputs(files, capsys):
    base = ["evaluate", "--truth", str(files / "truth.csv"), "--poses", str(files / "poses.csv")]
    for opt in ("--json", "--errors"):
        # missing folders are created (the rule for every output) ...
        code, _, err = run_cli([*base, opt, str(files / "new_dir" / "x.out")], capsys)
        assert code == 0 and (files / "new_dir" / "x.out").is_file(), err
        # ... but a file in the way of a folder is named, in one line
        code, _, err = run_cli([*base, opt, str(files / "truth.csv" / "x.out")], capsys)
        assert code == 1 and err.startswith("error:") and "x.out" in err
        assert len(err.strip().splitlines()) == 1
