"""The optional rerun viewer: a headless .rrd recording of real commands' poses."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import run_cli
from tests.test_live_vision import _live_args, frames_dir  # noqa: F401 (the fixture)

rr = pytest.importorskip("rerun")


def _entities(rrd: Path) -> dict[str, str]:
    """Entity path -> its data columns, from ``rerun rrd print`` (the SDK's own reader)."""
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    env = dict(os.environ, RERUN_ANALYTICS="0")
    out = subprocess.run(
        [exe, "rrd", "print", str(rrd)], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    got: dict[str, str] = {}
    for line in out.stdout.splitlines():
        if line.startswith("Chunk(") and " - /" in line:
            path, cols = line.split(" - ", 1)[1].split(" - data columns: ", 1)
            got[path] = got.get(path, "") + cols
    return got


def test_ellipsoid_axes_are_the_covariance_eigen_axes():
    from scipy.spatial.transform import Rotation

    from dockpose.viewer import ellipsoid_axes

    rng = np.random.default_rng(4)
    for _ in range(20):
        R = Rotation.random(rng=rng).as_matrix()
        sd = rng.uniform(0.001, 2.0, 3)
        C = R @ np.diag(sd**2) @ R.T
        half, q = ellipsoid_axes(C, n_sd=3.0)
        V = Rotation.from_quat(q).as_matrix()
        np.testing.assert_allclose(V @ np.diag((half / 3.0) ** 2) @ V.T, C, atol=1e-12)


def test_vision_live_logs_each_published_pose(frames_dir, tmp_path, capsys):  # noqa: F811
    rrd = tmp_path / "live.rrd"
    code, out, err = run_cli(
        [*_live_args(frames_dir), "--source", str(frames_dir)]
        + ["--publish", "tcp://127.0.0.1:*", "--rerun", str(rrd)],
        capsys,
    )
    assert code == 0, err
    ent = _entities(rrd)
    assert "Transform3D:translation" in ent["/world/P2A"]
    assert "Ellipsoids3D:half_sizes" in ent["/world/P2A_cov_3sd_x100"]


def test_vision_measure_logs_poses_and_ellipsoids_to_an_rrd_file(frames_dir, tmp_path, capsys):  # noqa: F811
    rrd = tmp_path / "run.rrd"
    args = [*_live_args(frames_dir), "--frames", str(frames_dir / "frames.csv"), "--out"]
    args[1] = "measure"
    args += [str(tmp_path / "poses.csv"), "--rerun", str(rrd)]
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    ent = _entities(rrd)
    assert "Transform3D:translation" in ent["/world/P2A"]
    assert "Points3D:positions" in ent["/world/P2A/points"]
    assert "Ellipsoids3D:half_sizes" in ent["/world/P2A_cov_3sd_x100"]
    assert "Scalars" in ent["/plots/P2A/z_mm"] and "/world/active" in ent


def test_wmps_solve_logs_transmitters_receivers_and_poses(tmp_path, capsys):
    sim = tmp_path / "sim"
    code, _, err = run_cli(
        ["wmps", "simulate", "--duration", "1", "--pose", "1200,-800,600,2,-3,40"]
        + ["--out", str(sim)],
        capsys,
    )
    assert code == 0, err
    rrd = tmp_path / "w.rrd"
    files = ["--network", str(sim / "network.yaml"), "--body", str(sim / "body.yaml")]
    code, _, err = run_cli(
        ["wmps", "solve", *files, "--events", str(sim / "events.csv")]
        + ["--out", str(tmp_path / "p.csv"), "--rerun", str(rrd)],
        capsys,
    )
    assert code == 0, err
    ent = _entities(rrd)
    assert "Points3D:labels" in ent["/world/transmitters"]
    assert "Points3D:positions" in ent["/world/body/points"]
    assert "Transform3D:mat3x3" in ent["/world/body"]
    assert "Ellipsoids3D:half_sizes" in ent["/world/body_cov_3sd_x100"]
    # the recording's own layout: the viewport, a 3-D view and the plot views
    assert "ViewportBlueprint:root_container" in ent["/viewport"]
    views = [p for p in ent if p.startswith("/view/")]
    # scene, log, position and angle plots of the one body, in the active and the
    # default blueprint
    assert len(views) == 8


def test_bad_rerun_target_is_one_line():
    from dockpose.errors import InputError
    from dockpose.viewer import RerunViewer

    with pytest.raises(InputError, match="spawn, a .rrd file"):
        RerunViewer("somewhere")
