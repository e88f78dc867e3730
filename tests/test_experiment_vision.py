"""Paper 001's Table 3 experiment: frames, errors, tables, figures and the CLI (small runs)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dockpose.experiments.vision_experiment import (
    AXES,
    PAPER_RANGES,
    VisionExperimentConfig,
    experiment_frames,
    noise_sweep,
    pose_errors,
    run_vision_experiment,
)
from dockpose.geometry.transforms import Pose
from dockpose.vision.grid import P_FIXED2A_HOME, A2A_home_from_P2A, table3_grid

from .conftest import assert_pose_close


def test_frames_follow_table3_with_platform_errors():
    cfg = VisionExperimentConfig(groups=(2, 5), limit=4, seed=3)
    frames = experiment_frames(cfg)
    assert [f.group for f in frames] == [2] * 4 + [5] * 4
    assert [f.frame for f in frames] == list(range(8))
    grid = table3_grid([2])
    assert [f.index for f in frames[:4]] == [0, 81, 161, 242]
    for f in frames:
        assert_pose_close(f.A2A_home_cmd, A2A_home_from_P2A(f.P2A_cmd))
        # the passive mechanism is fixed: the true chain closes on it
        assert_pose_close(f.A2A_home_true @ f.P2A_true, P_FIXED2A_HOME, atol_mm=1e-9)
        dt = np.linalg.norm(f.P2A_true.t_mm - f.P2A_cmd.t_mm)
        assert 0 < dt < 10
    assert_pose_close(frames[0].P2A_cmd, grid[0][1])
    again = experiment_frames(cfg)
    assert_pose_close(again[5].P2A_true, frames[5].P2A_true, atol_mm=0, atol_deg=0)
    other = experiment_frames(VisionExperimentConfig(groups=(2, 5), limit=4, seed=4))
    assert not np.allclose(other[5].P2A_true.t_mm, frames[5].P2A_true.t_mm)
    # no limit: the whole group
    assert len(experiment_frames(VisionExperimentConfig(groups=(8,)))) == 243


def test_pose_errors_wrap_angles():
    a = Pose.from_euler_deg([1, 2, 3], [0, 0, 179.9])
    b = Pose.from_euler_deg([0, 2, 3], [0, 0, -179.9])
    e = pose_errors(a, b)
    assert e[0] == pytest.approx(1.0) and e[5] == pytest.approx(-0.2, abs=1e-6)
    assert np.all(np.isnan(pose_errors(None, b)))


def test_small_run_meets_the_bars():
    cfg = VisionExperimentConfig(groups=(1, 8), limit=2, seed=1)
    res = run_vision_experiment(cfg)
    assert res.ok.all() and res.errors.shape == (4, 6)
    assert np.all(np.abs(res.errors[:, :3]) < 0.5) and np.all(np.abs(res.errors[:, 3:]) < 0.1)
    table = res.group_table()
    assert [r["group"] for r in table] == [1, 8, "all"]
    assert table[-1]["measured"] == 4
    for a in AXES:
        assert table[-1][a]["min"] <= table[0][a]["min"] + 1e-12
        assert table[-1][a]["max"] >= table[1][a]["max"] - 1e-12
    assert set(PAPER_RANGES) == set(AXES)


def test_noise_sweep_grows_with_noise():
    cfg = VisionExperimentConfig(groups=(7,), seed=2)
    levels = (("low", 10.0, 10000.0, 0.8), ("high", 600.0, 10000.0, 0.8))
    rows = noise_sweep(cfg, n_frames=3, levels=levels)
    assert [r.label for r in rows] == ["low", "high"]
    assert all(r.frames == 3 for r in rows)
    assert rows[1].measured == 3
    assert rows[1].rms[:3].sum() > rows[0].rms[:3].sum()


def test_cli_limit_3(tmp_path, capsys):
    from dockpose.cli.main import main
    from dockpose.io.poses_csv import read_poses, read_truth

    out = tmp_path / "exp"
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "vision", "--out", str(out), "--groups", "3", "--limit", "3",
              "--sweep-frames", "1", "--seed", "5"])  # fmt: skip
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "3/3 frames measured" in text and "paper" in text and "noise sweep" in text
    for name in ("poses.csv", "truth.csv", "summary.json", "fig11_errors.png", "noise_sweep.png"):
        assert (out / name).is_file()
    poses = read_poses(out / "poses.csv")
    truth = read_truth(out / "truth.csv")
    assert poses.status == ["ok"] * 3 and len(truth.frames) == 3
    err = poses.xyz_euler_deg - truth.xyz_euler_deg
    assert np.all(np.abs(err[:, :3]) < 0.5)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 3 and summary["measured"] == 3
    assert summary["groups"][-1]["group"] == "all" and len(summary["noise_sweep"]) == 8


def test_cli_bad_groups(capsys):
    from dockpose.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["experiment", "vision", "--groups", "0-9", "--limit", "1"])
    assert exc.value.code != 0
    assert "groups" in capsys.readouterr().err
