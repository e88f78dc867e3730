"""Evaluation against truth (paper 000 Table 2 statistics) on synthetic data with known errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.evaluate import (
    AXES,
    evaluate_poses,
    format_summary,
    pose_errors,
    summarize,
    wrap_deg,
)
from dockpose.geometry.series import PoseSeries


def truth_series(n=11):
    times = np.linspace(0.0, 1.0, n)
    rows = np.column_stack(
        [
            1000.0 + 200.0 * times,
            -500.0 + 100.0 * times,
            300.0 + 0.0 * times,
            10.0 + 5.0 * times,
            -20.0 + 2.0 * times,
            30.0 - 4.0 * times,
        ]
    )
    return PoseSeries.from_xyz_euler_deg(times, rows), rows


# known errors, one column per axis rx, ry, rz, x, y, z (estimate - truth)
ERR = np.array(
    [
        [0.01, 0.00, -0.02, 1.0, 0.5, -0.25],
        [-0.01, 0.02, 0.02, -1.0, 0.5, 0.25],
        [0.03, -0.02, 0.00, 2.0, -0.5, 0.75],
        [-0.03, 0.00, 0.00, -2.0, -0.5, -0.75],
    ]
)


def test_known_errors_exact():
    truth, rows = truth_series()
    pick = [1, 3, 6, 9]
    est = rows[pick].copy()
    est[:, :3] += ERR[:, 3:]
    est[:, 3:] += ERR[:, :3]
    errors, s = evaluate_poses(truth.times_s[pick], est, np.ones(4, bool), truth)
    np.testing.assert_array_equal(errors.index, [0, 1, 2, 3])
    np.testing.assert_allclose(errors.d_xyz_mm, ERR[:, 3:], atol=1e-9)
    np.testing.assert_allclose(errors.d_rxryrz_deg, ERR[:, :3], atol=1e-9)
    for k, axis in enumerate(AXES):
        a = s.axis(axis)
        e = ERR[:, k]
        assert a.unit == ("deg" if k < 3 else "mm")
        assert a.max == pytest.approx(e.max(), abs=1e-9)
        assert a.min == pytest.approx(e.min(), abs=1e-9)
        assert a.mean == pytest.approx(e.mean(), abs=1e-9)
        assert a.rmse == pytest.approx(np.sqrt(np.mean(e**2)), abs=1e-9)
        assert a.std == pytest.approx(np.std(e), abs=1e-9)
    # hand values: x errors 1, -1, 2, -2 -> rmse sqrt(2.5); y 0.5 each -> 0.5; z -> sqrt(0.3125)
    assert s.axis("x").rmse == pytest.approx(np.sqrt(2.5), abs=1e-9)
    assert s.axis("y").rmse == pytest.approx(0.5, abs=1e-9)
    assert s.axis("x").max == pytest.approx(2.0, abs=1e-9)
    assert s.axis("x").min == pytest.approx(-2.0, abs=1e-9)
    assert s.position_rmse_mm == pytest.approx(np.sqrt(2.5 + 0.25 + 0.3125), abs=1e-9)
    assert s.n_poses == 4 and s.n_evaluated == 4 and s.n_unsolved == 0 and s.n_outside == 0


def test_total_rmse_matches_the_paper_rule():
    # paper 000: per-axis 0.31 / 0.42 / 0.38 mm -> total 0.65 mm = sqrt of the summed MSEs
    e = np.array([0.31, 0.42, 0.38])
    assert np.sqrt(np.sum(e**2)) == pytest.approx(0.65, abs=0.01)


def test_interpolates_truth_between_knots():
    truth, rows = truth_series()
    t = np.array([0.05, 0.42, 0.999])
    est = np.column_stack([1000.0 + 200.0 * t, -500.0 + 100.0 * t, 300.0 + 0 * t])
    # orientation: the truth's rotations come from a spline; compare with the series itself
    ang = truth.interpolate(t).xyz_euler_deg()[:, 3:]
    errors = pose_errors(t, np.column_stack([est, ang]), np.ones(3, bool), truth)
    np.testing.assert_allclose(errors.d_xyz_mm, 0.0, atol=1e-9)  # spline reproduces a line
    np.testing.assert_allclose(errors.d_rxryrz_deg, 0.0, atol=1e-9)


def test_unsolved_and_outside_are_counted_not_evaluated():
    truth, rows = truth_series()
    # times may repeat (equal time nodes); the truth is evaluated once per distinct time
    t = np.array([-0.5, 0.0, 0.3, 0.5, 1.0, 1.0 + 1e-12, 1.2])
    tc, inverse = np.unique(np.clip(t, 0, 1), return_inverse=True)
    est = truth.interpolate(tc).xyz_euler_deg()[inverse]
    ok = np.array([True, True, False, True, True, True, True])
    est[2] = np.nan
    est[3, 0] += 0.5
    errors, s = evaluate_poses(t, est, ok, truth)
    np.testing.assert_array_equal(errors.index, [1, 3, 4, 5])
    assert s.n_poses == 7 and s.n_unsolved == 1 and s.n_outside == 2 and s.n_evaluated == 4
    assert s.axis("x").max == pytest.approx(0.5, abs=1e-9)
    assert s.axis("x").mean == pytest.approx(0.125, abs=1e-9)


def test_nothing_evaluated_gives_nan_stats():
    truth, _ = truth_series()
    s = summarize(pose_errors([5.0], [[0, 0, 0, 0, 0, 0]], [True], truth))
    assert s.n_evaluated == 0 and s.n_outside == 1
    assert np.isnan(s.axis("x").rmse) and np.isnan(s.position_rmse_mm)


def test_orientation_error_is_wrapped():
    truth = PoseSeries.from_xyz_euler_deg([0.0], [[0, 0, 0, 179.9, 0, -179.95]])
    errors = pose_errors([0.0], [[0, 0, 0, -179.9, 0, 179.95]], [True], truth)
    np.testing.assert_allclose(errors.d_rxryrz_deg, [[0.2, 0.0, -0.1]], atol=1e-9)


@given(st.floats(-1e4, 1e4, allow_nan=False))
@settings(max_examples=100, deadline=None)
def test_wrap_deg_range_and_equivalence(a):
    w = float(wrap_deg(a))
    assert -180.0 <= w < 180.0
    assert np.isclose(np.cos(np.deg2rad(w)), np.cos(np.deg2rad(a)), atol=1e-9)
    assert np.isclose(np.sin(np.deg2rad(w)), np.sin(np.deg2rad(a)), atol=1e-9)


def test_ok_row_with_nan_is_rejected():
    truth, _ = truth_series()
    with pytest.raises(ValueError):
        pose_errors([0.5], [[np.nan] * 6], [True], truth)
    with pytest.raises(ValueError):
        pose_errors([0.5, 0.6], [[0.0] * 6], [True], truth)


def test_rmse_std_mean_identity(rng):
    truth, rows = truth_series(101)
    est = rows + rng.normal(
        [0.1, -0.2, 0.0, 0.01, 0.0, -0.01], [0.3, 0.4, 0.2, 0.02, 0.03, 0.01], rows.shape
    )
    _, s = evaluate_poses(truth.times_s, est, np.ones(len(rows), bool), truth)
    for a in s.axes:
        assert a.rmse**2 == pytest.approx(a.mean**2 + a.std**2, rel=1e-9)
        assert a.min <= a.mean <= a.max


def test_format_summary_text():
    truth, rows = truth_series()
    est = rows.copy()
    est[:, 0] += 0.25
    _, s = evaluate_poses(truth.times_s, est, np.ones(len(rows), bool), truth)
    text = format_summary(s)
    lines = text.splitlines()
    assert "Max" in lines[0] and "RMSE" in lines[0]
    x_line = next(ln for ln in lines if ln.startswith("Position in X (mm)"))
    assert x_line.split()[-5:] == ["0.2500", "0.2500", "0.2500", "0.2500", "0.0000"]
    assert "Total position RMSE (mm): 0.2500" in text
    assert "evaluated: 11" in text
    d = s.to_dict()
    assert d["axes"]["x"]["rmse"] == pytest.approx(0.25, abs=1e-9)
    assert d["n_evaluated"] == 11


def test_geodesic_angle_error():
    # a pure rz error of 0.3 deg: geodesic angle 0.3 deg whatever the attitude
    truth = PoseSeries.from_xyz_euler_deg(
        [0.0, 1.0], [[0, 0, 0, 10, -30, 50], [0, 0, 0, 10, -30, 50]]
    )
    est = np.array([[0, 0, 0, 10, -30, 50.3], [0, 0, 0, 10, -30, 49.6]])
    errors, s = evaluate_poses([0.0, 1.0], est, [True, True], truth)
    np.testing.assert_allclose(errors.d_angle_deg, [0.3, 0.4], atol=1e-9)
    assert s.angle_max_deg == pytest.approx(0.4, abs=1e-9)
    assert s.angle_rmse_deg == pytest.approx(np.sqrt((0.09 + 0.16) / 2), abs=1e-9)
    assert "Rotation error angle (deg): RMSE 0.3536, max 0.4000" in format_summary(s)
