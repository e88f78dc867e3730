"""Transmitter model: eq. 2.2 rotation, LCS->GCS planes, fan hit angle, coverage."""

import numpy as np
import pytest

from dockpose.geometry import R_from_euler_zyx
from dockpose.wmps.transmitter import CoverageModel, Transmitter


def make_tx(kind="floor"):
    R = R_from_euler_zyx(0.1, -0.05, 0.8)
    return Transmitter(
        id="T1",
        speed_rev_s=30.0,
        planes_lcs=[[0.0, -0.866025, 0.5, 0.0], [0.433013, 0.75, 0.5, 0.12]],
        R_lcs2gcs=R,
        p_lcs_in_gcs_mm=[9000.0, 13000.0, 1500.0],
        kind=kind,
    )


def test_hit_angle_puts_point_on_plane(rng):
    tx = make_tx()
    x_g = tx.p_lcs_in_gcs_mm + rng.uniform(-5000, 5000, size=(200, 3)) * [1, 1, 0.2]
    x_l = tx.lcs_from_gcs(x_g)
    for i in (0, 1):
        th_all = tx.head_angle_of_point_lcs(i, x_l)
        # a tilted plane never reaches points close to its axis: NaN there, nowhere else
        n = tx.planes_lcs[i]
        rho = np.hypot(*x_l[:, :2].T) * np.hypot(n[0], n[1])
        reachable = np.abs(n[2] * x_l[:, 2] + n[3]) <= rho
        np.testing.assert_array_equal(np.isfinite(th_all), reachable)
        assert reachable.mean() > 0.8
        th, x_g_i, x_l_i = th_all[reachable], x_g[reachable], x_l[reachable]
        assert np.all((th >= 0) & (th < 2 * np.pi))
        planes_g = tx.plane_gcs_at(i, th)
        dist = np.einsum("nk,nk->n", planes_g[:, :3], x_g_i) + planes_g[:, 3]
        assert np.abs(dist).max() < 1e-8
        # the lit half: in head coordinates the point lies along the fan direction
        e = tx.fan_direction_lcs(i)
        c, s = np.cos(th), np.sin(th)
        xh = c * x_l_i[:, 0] + s * x_l_i[:, 1]
        yh = -s * x_l_i[:, 0] + c * x_l_i[:, 1]
        assert np.all(xh * e[0] + yh * e[1] > 0)


def test_plane1_fan_points_along_x():
    tx = make_tx()
    np.testing.assert_allclose(tx.fan_direction_lcs(0), [1.0, 0.0, 0.0], atol=1e-6)
    # a point on the +X axis at the origin's height is hit at head angle 0
    assert np.isclose(tx.head_angle_of_point_lcs(0, [1000.0, 0.0, 0.0]) % (2 * np.pi), 0.0)


def test_coverage_roof_cone_and_blind_cone():
    cov = CoverageModel.default_for("roof")
    depth = 8000.0
    for off_deg, expect in [(5.0, False), (20.0, True), (50.0, True), (60.0, False)]:
        r = depth * np.tan(np.deg2rad(off_deg))
        assert cov.reaches_lcs([r, 0.0, depth]) == expect, off_deg
    assert not cov.reaches_lcs([0.0, 1000.0, 3000.0])  # closer than 5 m


def test_coverage_floor_band():
    cov = CoverageModel.default_for("floor")
    assert cov.reaches_lcs([5000.0, 0.0, 1000.0])
    assert not cov.reaches_lcs([5000.0, 0.0, 3000.0])


def test_horizontal_plane_is_rejected():
    tx = Transmitter("T", 30.0, [[0, 0, 1, 0], [0, 1, 0, 0]], np.eye(3), [0, 0, 0])
    with pytest.raises(ValueError, match="horizontal"):
        tx.fan_direction_lcs(0)
