"""Evaluation against a position-only reference (a marker) with a lever arm, given or fitted."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dockpose.errors import InputError
from dockpose.evaluate import point_errors, summarize
from dockpose.geometry.rotations import euler_zyx_from_R
from dockpose.io.poses_csv import read_reference, write_poses
from tests.conftest import run_cli


def _track(rng, n=60, turn=True):
    """Poses of a body that turns about all axes (or not), and their [x, y, z, rx, ry, rz]."""
    times = np.linspace(0.0, 3.0, n)
    rv = np.column_stack([0.3 * np.sin(times), 0.2 * np.cos(1.3 * times), 0.8 * times])
    if not turn:
        rv[:] = rv[0]
    R = Rotation.from_rotvec(rv).as_matrix()
    t = np.column_stack([1000 * times, 300 * np.sin(times), 1500 + 0 * times])
    rows = np.column_stack([t, np.rad2deg(euler_zyx_from_R(R)).reshape(-1, 3)])
    return times, R, t, rows


def _write_reference(path, times, xyz, euler=None):
    lines = ["time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg"]
    for k, (tk, p) in enumerate(zip(times, xyz, strict=True)):
        ang = "," * 2 if euler is None else ",".join(f"{a:.12f}" for a in euler[k])
        lines.append(f"{tk:.9f},{p[0]:.9f},{p[1]:.9f},{p[2]:.9f},{ang}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("seed", range(4))
def test_given_lever_gives_the_point_error(seed):
    rng = np.random.default_rng(seed)
    times, R, t, rows = _track(rng)
    lever = rng.uniform(-800, 800, 3)
    marker = t + R @ lever
    bias = np.array([0.3, -0.2, 0.1])
    errors, arm = point_errors(times, rows, np.ones(len(times), bool), times, marker - bias, lever)
    np.testing.assert_allclose(errors.d_xyz_mm, np.tile(bias, (len(times), 1)), atol=1e-6)
    assert not arm.estimated and np.all(np.isnan(errors.d_rxryrz_deg))
    s = summarize(errors)
    assert s.position_rmse_mm == pytest.approx(np.linalg.norm(bias), rel=1e-6)
    assert np.isnan(s.orientation_rmse_deg)
    # ignoring the lever would be wrong by about its length
    e0, _ = point_errors(times, rows, np.ones(len(times), bool), times, marker)
    assert np.sqrt(np.mean(np.sum(e0.d_xyz_mm**2, 1))) > 0.5 * np.linalg.norm(lever)


@pytest.mark.parametrize("seed", range(4))
def test_lever_and_offset_fitted_with_honest_sds(seed):
    rng = np.random.default_rng(10 + seed)
    times, R, t, rows = _track(rng, n=200)
    lever = rng.uniform(-800, 800, 3)
    offset = rng.uniform(-50, 50, 3)
    noise = 0.2
    marker = t + R @ lever + offset + rng.normal(0, noise, (len(times), 3))
    ok = np.ones(len(times), bool)
    ok[5] = False
    rows[5] = np.nan
    errors, arm = point_errors(times, rows, ok, times, marker, estimate_lever=True)
    assert arm.estimated and errors.n_evaluated == len(times) - 1
    z_l = (arm.lever_bcs_mm - lever) / arm.sd_lever_mm
    z_o = (arm.offset_gcs_mm - offset) / arm.sd_offset_mm
    assert np.all(np.abs(np.concatenate([z_l, z_o])) < 4.5)
    assert np.all(arm.sd_lever_mm < 0.2)
    assert arm.rms_mm == pytest.approx(noise * np.sqrt(3), rel=0.15)
    # offset only, with the true lever
    _, arm2 = point_errors(times, rows, ok, times, marker, lever, estimate_offset=True)
    np.testing.assert_allclose(arm2.offset_gcs_mm, offset, atol=5 * noise / np.sqrt(len(times)))
    np.testing.assert_allclose(arm2.lever_bcs_mm, lever)


def test_lever_not_identifiable_without_turns(rng):
    times, R, t, rows = _track(rng, turn=False)
    with pytest.raises(ValueError, match="not identifiable"):
        point_errors(times, rows, np.ones(len(times), bool), times, t, estimate_lever=True)


def test_reference_reader_position_only_and_mixed_rows(tmp_path, rng):
    times, R, t, rows = _track(rng, n=5)
    p = _write_reference(tmp_path / "m.csv", times, t)
    rt, xyz, euler = read_reference(p)
    assert euler is None
    np.testing.assert_allclose(xyz, t, atol=1e-9)
    np.testing.assert_allclose(rt, times, atol=1e-9)
    full = _write_reference(tmp_path / "f.csv", times, t, rows[:, 3:])
    assert read_reference(full)[2] is not None
    lines = p.read_text().splitlines()
    lines[3] = lines[3].rstrip(",") + ",1.0,2.0,3.0"  # line 4: attitude in one row only
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_reference(p)
    assert "line 4" in str(e.value) and "position-only" in str(e.value)


def test_cli_position_only_reference_with_lever(tmp_path, rng, capsys):
    times, R, t, rows = _track(rng, n=80)
    lever = np.array([250.0, -120.0, 400.0])
    marker = t + R @ lever
    ref = _write_reference(tmp_path / "marker.csv", times, marker + [0.0, 0.5, 0.0])
    poses = tmp_path / "poses.csv"
    write_poses(poses, times, rows, ["ok"] * len(times))
    args = ["evaluate", "--truth", str(ref), "--poses", str(poses)]
    code, out, err = run_cli(args + ["--lever-mm", "250", "-120", "400"], capsys)
    assert code == 0, err
    assert "position-only reference" in out and "orientation not evaluated" in out
    y_line = next(ln for ln in out.splitlines() if ln.startswith("Position in Y (mm)"))
    assert y_line.split()[-2] == "0.5000"  # RMSE of the -0.5 mm point error
    code, out, err = run_cli(
        args + ["--estimate-lever", "--json", str(tmp_path / "s.json")], capsys
    )
    assert code == 0, err
    data = json.loads((tmp_path / "s.json").read_text())["lever_arm"]
    np.testing.assert_allclose(data["lever_bcs_mm"], lever, atol=1e-3)
    np.testing.assert_allclose(data["offset_gcs_mm"], [0.0, 0.5, 0.0], atol=1e-3)
    assert data["estimated"] is True
    # not identifiable: a one-line error, exit 1
    still = np.tile(rows[0], (len(times), 1))
    write_poses(poses, times, still, ["ok"] * len(times))
    code, out, err = run_cli(args + ["--estimate-lever"], capsys)
    assert code == 1 and "not identifiable" in err and len(err.strip().splitlines()) == 1
