"""Correspondence of lines to petal sides by predicted angular ranges (paper 001 sec. 4.2.1)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.correspond import (
    bar_edges_mm,
    line_through,
    lines_through,
    match_side_edges,
    mechanism_geometry,
    petal_plane_normal,
    predict_petal,
    predict_petals,
    signed_offset_px,
    wrap_half_pi,
)
from dockpose.vision.grid import A2A_home_from_P2A, table3_grid
from dockpose.vision.mechanism import default_active, default_passive

CAM = Camera.paper_default()


def _A2C(i=7):
    return CAM.A_home2C @ A2A_home_from_P2A(table3_grid([1])[i][1])


def test_bar_edges_lie_in_the_petal_plane_at_half_width():
    petal = default_active().petals[0]
    e = bar_edges_mm(petal.outline_mm, petal.bar_width_mm)
    n = petal_plane_normal(petal.outline_mm)
    o = petal.outline_mm
    for k in range(3):
        d = (o[k + 1] - o[k]) / np.linalg.norm(o[k + 1] - o[k])
        for j, s in enumerate((-0.5, 0.5)):
            for end in range(2):
                off = e[k, j, end] - o[k + end]
                assert abs(off @ n) < 1e-9 and abs(off @ d) < 1e-9
                assert np.linalg.norm(off) == pytest.approx(0.5 * petal.bar_width_mm)
            assert np.sign(np.cross(n, d) @ (e[k, j, 0] - o[k])) == np.sign(s)


def test_predicted_sides_match_projections():
    mech = default_active()
    A2C = _A2C()
    preds = predict_petals(CAM.K, mechanism_geometry(mech), A2C)
    assert mechanism_geometry(mech) is mechanism_geometry(mech)  # cached
    for petal, pred in zip(mech.petals, preds, strict=True):
        uv = CAM.project(A2C.apply(petal.outline_mm))
        np.testing.assert_allclose(pred.vertices_px, uv[1:3], atol=1e-9)
        for k in range(3):
            t, r = line_through(uv[k], uv[k + 1])
            assert pred.theta_rad[k] == pytest.approx(t) and pred.rho_px[k] == pytest.approx(r)
            assert 0 <= pred.theta_rad[k] < np.pi
            # bar width in the image: f * w / z, roughly
            z = A2C.apply(0.5 * (petal.outline_mm[k] + petal.outline_mm[k + 1]))[2]
            assert pred.half_width_px[k] == pytest.approx(
                0.5 * CAM.focal_px * petal.bar_width_mm / z, rel=0.5
            )
        one = predict_petal(CAM.K, petal, A2C)
        np.testing.assert_allclose(one.edge_ends_px, pred.edge_ends_px)


def _lines_of_pred(pred, k, shift_px=0.0, dtheta=0.0):
    """The two edges of side k as (theta, rho), shifted/rotated a little."""
    out = []
    for e in range(2):
        t, r = line_through(*pred.edge_ends_px[k, e])
        out.append((t + dtheta, r + shift_px))
    return out


def test_match_picks_the_edge_pair_among_distractors():
    pred = predict_petals(
        CAM.K, mechanism_geometry(default_passive()), _A2C() @ Pose(np.eye(3), [0, 0, 110.0])
    )[1]
    lines = []
    truth = {}
    for k in range(3):
        e = _lines_of_pred(pred, k, shift_px=1.5, dtheta=0.01)
        truth[k] = (len(lines), len(lines) + 1)
        lines += e
    t0 = pred.theta_rad[0]
    mid = pred.centre_ends_px[0].mean(axis=0)
    r0 = np.cos(t0) * mid[0] + np.sin(t0) * mid[1]
    lines += [(t0 + 0.3, r0), (t0, r0 + 200.0), (t0 + 0.02, r0 + 3.0)]  # off angle/offset/width
    arr = np.array(lines)
    pairs = match_side_edges(arr, pred, offset_tol_px=60.0)
    for k in range(3):
        i_minus, i_plus = pairs[k]
        assert {i_minus, i_plus} == set(truth[k])
        # i_minus lies on the -normal side of the centre line
        m = pred.centre_ends_px[k].mean(axis=0)
        o = signed_offset_px(
            arr[[i_minus, i_plus], 0], arr[[i_minus, i_plus], 1], pred.theta_rad[k], m
        )
        assert o[0] < o[1]


def test_missing_side_and_per_side_lists():
    pred = predict_petals(CAM.K, mechanism_geometry(default_active()), _A2C())[2]
    per = [np.array(_lines_of_pred(pred, k)) for k in range(3)]
    per[1] = per[1][:1]  # one edge of the tip side hidden
    pairs = match_side_edges(per, pred)
    assert pairs[0] == (0, 1) or pairs[0] == (1, 0)
    assert pairs[1] is None and pairs[2] is not None
    assert match_side_edges(np.zeros((0, 2)), pred) == [None, None, None]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 242), st.integers(0, 2), st.floats(-2.0, 2.0), st.floats(-0.5, 0.5))
def test_ranges_follow_the_commanded_pose(i, p, ddeg, dmm):
    """Lines from a slightly different true pose still land on the right sides."""
    mech = default_active()
    A2C_cmd = CAM.A_home2C @ A2A_home_from_P2A(table3_grid([1])[i][1])
    A2C_true = A2C_cmd @ Pose.from_euler_deg([dmm, -dmm, dmm], [ddeg, -ddeg, 0.5 * ddeg])
    geom = mechanism_geometry(mech)
    cmd = predict_petals(CAM.K, geom, A2C_cmd)[p]
    true = predict_petals(CAM.K, geom, A2C_true)[p]
    lines = np.array([ln for k in (2, 0, 1) for ln in _lines_of_pred(true, k)])
    pairs = match_side_edges(lines, cmd, offset_tol_px=60.0)
    order = {2: {0, 1}, 0: {2, 3}, 1: {4, 5}}
    for k in range(3):
        assert pairs[k] is not None and set(pairs[k]) == order[k]
    assert np.all(np.abs(wrap_half_pi(cmd.theta_rad - true.theta_rad)) < 0.12)


def test_sides_in_the_distorted_image_are_chords_of_the_projected_ends(rng):
    cam = Camera(2048, 2048, CAM.K, dist=[-0.05, 0.01, 1e-4, -2e-4, 0.0])
    mech = default_passive()
    P2C = _A2C(40) @ Pose(np.eye(3), [0, 0, 110.0])
    geom = mechanism_geometry(mech)
    fused = predict_petals(cam.K, geom, P2C, cam.project)
    other = predict_petals(cam.K, geom, P2C, lambda x: cam.project(x))  # any callable
    for petal, a, b in zip(mech.petals, fused, other, strict=True):
        uv = cv2.projectPoints(
            P2C.apply(petal.outline_mm), np.zeros(3), np.zeros(3), cam.K, cam.dist
        )[0].reshape(-1, 2)
        np.testing.assert_allclose(a.vertices_px, uv[1:3], atol=1e-9)
        np.testing.assert_allclose(a.centre_ends_px[:, 0], uv[:3], atol=1e-9)
        np.testing.assert_allclose(a.centre_ends_px[:, 1], uv[1:], atol=1e-9)
        np.testing.assert_allclose(a.length_px, np.linalg.norm(uv[1:] - uv[:3], axis=1))
        for f in ("edge_ends_px", "theta_rad", "rho_px", "half_width_px"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-9)
    # the distortion moves the sides: a distorted and an ideal prediction differ
    ideal = predict_petals(cam.K, geom, P2C)
    assert np.abs(ideal[0].vertices_px - fused[0].vertices_px).max() > 1.0


def test_lines_through_broadcasts_like_line_through(rng):
    a = rng.uniform(0, 2000, (4, 3, 2))
    b = rng.uniform(0, 2000, (4, 3, 2))
    theta, rho = lines_through(a, b)
    assert theta.shape == rho.shape == (4, 3)
    for idx in np.ndindex(4, 3):
        assert (theta[idx], rho[idx]) == pytest.approx(line_through(a[idx], b[idx]), abs=1e-12)
    # the line passes through both points, its normal (cos, sin) perpendicular to b - a
    for p in (a, b):
        np.testing.assert_allclose(
            np.cos(theta) * p[..., 0] + np.sin(theta) * p[..., 1], rho, atol=1e-9
        )
    assert np.all((theta >= 0) & (theta < np.pi))
    t0, r0 = lines_through(a[0, 0], b[0, 0])
    assert np.shape(t0) == () and (float(t0), float(r0)) == pytest.approx(
        line_through(a[0, 0], b[0, 0])
    )


def test_match_prefers_the_pair_whose_weaker_edge_is_stronger():
    pred = predict_petals(CAM.K, mechanism_geometry(default_active()), _A2C())[0]
    (t_a, r_a), (t_b, r_b) = _lines_of_pred(pred, 0)
    d = 2.5 * (2.0 * pred.half_width_px[0])  # no mixed pair has a bar width's spacing
    # two qualifying pairs for side 0: votes (10, 10) and, d further out, (50, 2)
    side0 = np.array(
        [[t_a, r_a + d, 50.0], [t_a, r_a, 10.0], [t_b, r_b, 10.0], [t_b, r_b + d, 2.0]]
    )
    lines = [side0, np.zeros((0, 3)), np.zeros((0, 3))]
    pairs = match_side_edges(lines, pred, offset_tol_px=120.0)
    assert pairs[0] == (1, 2) and pairs[1] is None and pairs[2] is None
    side0[[1, 2], 2] = 1.0  # now the (50, 2) pair is the stronger one
    assert match_side_edges(lines, pred, offset_tol_px=120.0)[0] == (0, 3)
    # beyond the offset tolerance, or off the predicted angle, a pair does not count
    assert match_side_edges(lines, pred, offset_tol_px=30.0)[0] == (1, 2)
    side0[:, 0] += 0.3
    assert match_side_edges(lines, pred, offset_tol_px=120.0)[0] is None
