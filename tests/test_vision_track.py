"""Tracking of the petal bars near their predicted lines (:mod:`dockpose.vision.track`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from dockpose.geometry.transforms import Pose
from dockpose.vision.correspond import mechanism_geometry, predict_petals, wrap_half_pi
from dockpose.vision.measure import MeasureParams, petal_edges_from_lines
from dockpose.vision.mechanism import default_active, default_passive
from dockpose.vision.render import RenderParams, render_frame, scene_poses
from dockpose.vision.roi import camera_poses_from_commanded, predict_rois
from dockpose.vision.track import (
    _wrap_half_pi,
    track_bar_lines,
    track_petal_edges,
    tracked_petal_edges,
)

from .conftest import half_paper_camera, table3_case

CAM = half_paper_camera()
ACT, PAS = default_active(), default_passive()


def _bar_image(theta, offset, half_width, bright=True, shape=(300, 400), blur=1.0):
    """A straight bar ``|n . p - offset| <= half_width`` (anti-aliased, Gaussian blur), float32."""
    v, u = np.mgrid[: shape[0], : shape[1]].astype(float)
    d = np.abs(np.cos(theta) * u + np.sin(theta) * v - offset)
    bar = np.clip(half_width + 0.5 - d, 0.0, 1.0)
    img = 60.0 + (140.0 if bright else -50.0) * ndimage.gaussian_filter(bar, blur)
    return img.astype(np.float32)


def _ends_on(theta, offset, t0, t1):
    """End points of the line ``(cos, sin)(theta) . p = offset`` at ``t0``, ``t1`` along it."""
    n = np.array([np.cos(theta), np.sin(theta)])
    d = np.array([-n[1], n[0]])
    return np.array([offset * n + t0 * d, offset * n + t1 * d])


@pytest.mark.parametrize("bright", [True, False])
def test_track_bar_lines_finds_a_bar_off_its_prediction(bright):
    theta, offset, hw = 0.4, 200.0, 6.0
    img = _bar_image(theta, offset, hw, bright)
    # predicted 9 px off and 2 deg rotated; margin 15 px
    ends = _ends_on(theta + np.deg2rad(2.0), offset + 9.0, -80.0, 80.0)[None]
    th, c, ok = track_bar_lines(img, ends, [hw], [theta + np.deg2rad(2.0)], [15.0])
    assert ok[0]
    assert abs(wrap_half_pi(th[0] - theta)) < 2e-3
    # the line at the profiles' centre within a few hundredths of a px
    mid = ends[0].mean(axis=0)
    n = np.array([np.cos(th[0]), np.sin(th[0])])
    n0 = np.array([np.cos(theta), np.sin(theta)])
    foot = mid + (c[0] - n @ mid) * n
    assert abs(n0 @ foot - offset) < 0.05
    # a bar well beyond the margin is not found; nor one on a blank image
    far = _ends_on(theta, offset + 60.0, -80.0, 80.0)[None]
    _, _, ok = track_bar_lines(img, far, [hw], [theta], [15.0])
    assert not ok[0]
    _, _, ok = track_bar_lines(np.full_like(img, 80.0), ends, [hw], [theta], [15.0])
    assert not ok[0]
    # a bar much more tilted than the angular tolerance is rejected
    ends_t = _ends_on(theta + 0.3, offset, -80.0, 80.0)[None]
    _, _, ok = track_bar_lines(img, ends_t, [hw], [theta + 0.3], [15.0], angle_tol_rad=0.1)
    assert not ok[0]


def test_track_bar_lines_is_the_same_for_every_image_dtype():
    img = _bar_image(1.2, 150.0, 5.0, blur=1.5)
    ends = _ends_on(1.2, 153.0, -100.0, 100.0)[None]
    ref = track_bar_lines(img, ends, [5.0], [1.2], [10.0])
    assert ref[2][0]
    for im in (np.round(img).astype(np.uint8), np.round(img * 256).astype(np.uint16)):
        th, c, ok = track_bar_lines(im, ends, [5.0], [1.2], [10.0])
        assert ok[0] and abs(th[0] - ref[0][0]) < 1e-3 and abs(c[0] - ref[1][0]) < 0.05
    th, c, ok = track_bar_lines(img.astype(np.float64), ends, [5.0], [1.2], [10.0])
    np.testing.assert_allclose((th, c), ref[:2], atol=1e-9)


def test_track_bar_lines_with_profiles_off_the_image_or_nan_ends():
    # the prefetch of each next profile clamps to the image and skips NaN ends:
    # a side partly off the frame is still found, NaN and far-off sides are not
    img = _bar_image(1.2, 150.0, 5.0, blur=1.5)
    ends = np.array([_ends_on(1.2, 153.0, -100.0, 100.0), _ends_on(1.2, 153.0, -100.0, 100.0)])
    ends[1, 0] = np.nan
    far = _ends_on(1.2, 153.0, -1e5, 1e5)[None]
    th, c, ok = track_bar_lines(img, np.concatenate([ends, far]), [5.0] * 3, [1.2] * 3, [10.0] * 3)
    assert ok[0] and abs(c[0] - 150.0) < 0.2
    assert not ok[1] and not ok[2]


def test_wrap_kernel_equals_the_numpy_form(rng):
    a = rng.uniform(-10, 10, 200)
    np.testing.assert_allclose([_wrap_half_pi(x) for x in a], wrap_half_pi(a), atol=1e-12)


def test_track_petal_edges_seeds_near_true_edges(rng):
    A2A, P2A = table3_case(3, 40)
    img = render_frame(CAM, ACT, PAS, A2A, P2A, RenderParams(), rng)
    # commanded pose 3 mm off: the seeds must still land on the true edges
    A2A_cmd = Pose(A2A.R, A2A.t_mm + np.array([3.0, -2.0, 2.0]))
    A2C_cmd, _ = camera_poses_from_commanded(CAM.A_home2C, A2A_cmd, P2A)
    A2C, _ = scene_poses(CAM, A2A, P2A)
    geom = mechanism_geometry(ACT)
    rois = predict_rois(CAM, ACT, A2C_cmd)
    preds = predict_petals(CAM.K, geom, A2C_cmd)
    true = predict_petals(CAM.K, geom, A2C)
    seeds = track_petal_edges(img, CAM, rois, preds, MeasureParams())
    assert all(s is not None for s in seeds)
    for pe, tp in zip(seeds, true, strict=True):
        for j, k in enumerate(pe.sides):
            # distance of each true edge's end points from the two seed lines
            d = np.array(
                [
                    [
                        np.abs(
                            tp.edge_ends_px[k, e] @ pe.normal[2 * j + q] - pe.offset_px[2 * j + q]
                        )
                        for q in range(2)
                    ]
                    for e in range(2)
                ]
            ).max(axis=2)  # [true edge, seed]
            assert min(d[0, 0] + d[1, 1], d[0, 1] + d[1, 0]) < 2.0
            assert d.min(axis=1).max() < 1.2
    blank = np.full_like(img, 100)
    assert all(s is None for s in track_petal_edges(blank, CAM, rois, preds, MeasureParams()))


def test_tracked_petal_edges_follow_the_predicted_edges():
    from dockpose.vision.correspond import lines_through

    A2A, P2A = table3_case(2, 11)
    A2C, _ = scene_poses(CAM, A2A, P2A)
    geom = mechanism_geometry(ACT)
    rois = predict_rois(CAM, ACT, A2C)
    preds = predict_petals(CAM.K, geom, A2C)
    prm = MeasureParams()
    margin = np.array([10.0, 20.0, 30.0])
    # tracked centre lines on the predicted ones: the seeds are the predicted
    # edges (not parallel to the centre line under perspective)
    th0 = np.stack([p.theta_rad for p in preds])
    cc0 = np.stack([p.rho_px for p in preds])
    for pe, pred in zip(tracked_petal_edges(th0, cc0, preds, margin, prm), preds, strict=True):
        t_e, r_e = lines_through(pred.edge_ends_px[:, :, 0], pred.edge_ends_px[:, :, 1])
        n_e = np.stack([np.cos(t_e), np.sin(t_e)], axis=-1).reshape(6, 2)
        # the same lines (each side's two edges in either order)
        for k in range(3):
            got = [(pe.normal[2 * k + e], pe.offset_px[2 * k + e]) for e in range(2)]
            want = [(n_e[2 * k + e], r_e[k, e]) for e in range(2)]
            if abs(got[0][1] * (got[0][0] @ want[0][0]) - want[0][1]) > 1e-6:
                want = want[::-1]
            for (gn, go), (wn, wo) in zip(got, want, strict=True):
                sg = np.sign(gn @ wn)
                np.testing.assert_allclose(gn, sg * wn, atol=1e-9)
                assert go == pytest.approx(sg * wo, abs=1e-6)
        assert pe.tracked
    # centre lines a little off the predicted ones: the seeds move with them, and
    # their ranges agree with the per-petal path from the same edge lines
    th = th0 + np.array([0.01, -0.02, 0.015])
    cc = cc0 + np.array([1.5, -0.7, 0.3])
    batch = tracked_petal_edges(th, cc, preds, margin, prm)
    for i, (pe, pred, roi) in enumerate(zip(batch, preds, rois, strict=True)):
        ang = np.arctan2(pe.normal[:, 1], pe.normal[:, 0])
        np.testing.assert_allclose(wrap_half_pi(ang - np.repeat(th[i], 2)), 0.0, atol=0.01)
        # the - and + edges of each side lie about the half width behind and ahead of the
        # tracked centre line at the side's midpoint
        mid = pred.centre_ends_px.mean(axis=1)  # (3, 2)
        n_c = np.stack([np.cos(th[i]), np.sin(th[i])], axis=1)
        foot = mid + (cc[i] - (n_c * mid).sum(axis=1))[:, None] * n_c
        dist = (pe.normal.reshape(3, 2, 2) * foot[:, None]).sum(axis=2) - pe.offset_px.reshape(3, 2)
        # (the bar's centre is not halfway between its edges in the image)
        np.testing.assert_allclose(dist[:, 0], pred.half_width_px, atol=0.5)
        np.testing.assert_allclose(-dist[:, 1], pred.half_width_px, atol=0.5)
        sel = np.stack([ang, pe.offset_px], axis=1)
        ref = petal_edges_from_lines([0, 1, 2], sel, roi, pred, prm, margin[i], 1.0)
        assert pe.sides == ref.sides
        for name in ("normal", "offset_px", "half_window_px", "max_half_window_px"):
            np.testing.assert_allclose(getattr(pe, name), getattr(ref, name), atol=1e-9)
        np.testing.assert_allclose(pe.t_range_px, ref.t_range_px, atol=0.5)


@pytest.mark.parametrize("tilt_deg", [0.0, 50.0, 65.0])
def test_sampled_ranges_stay_clear_of_each_edges_own_base_end(tilt_deg):
    """Each edge stops a profile half length short of *its own* square base end.

    Seen obliquely, the two edges of a bar end up to a bar width apart along the
    side; a range taken from the other edge's ends ran the profiles off the bar's
    end (a 0.26 px point at the end of a 20 px edge, a 3-petal mechanism 5 sd off).
    Both the tracking path and the per-petal path from the same lines.
    """
    A2A, P2A = table3_case(2, 11)
    A2C, _ = scene_poses(CAM, A2A, P2A)
    tilt = Pose.from_euler_deg(np.zeros(3), [tilt_deg, 0.0, 0.0])
    c = A2C.apply(np.zeros((1, 3)))[0]
    # tilt the mechanism about its own centre (the camera sees its petals foreshortened)
    A2C = Pose(np.eye(3), c) @ tilt @ Pose(np.eye(3), -c) @ A2C
    geom = mechanism_geometry(ACT)
    rois = predict_rois(CAM, ACT, A2C)
    preds = predict_petals(CAM.K, geom, A2C)
    prm = MeasureParams()
    margin = np.full(len(preds), 10.0)
    th0 = np.stack([p.theta_rad for p in preds])
    cc0 = np.stack([p.rho_px for p in preds])
    worst_apart = 0.0
    for i, pe in enumerate(tracked_petal_edges(th0, cc0, preds, margin, prm)):
        pred = preds[i]
        ang = np.arctan2(pe.normal[:, 1], pe.normal[:, 0])
        ref = petal_edges_from_lines(
            [0, 1, 2], np.stack([ang, pe.offset_px], 1), rois[i], pred, prm, margin[i], 1.0
        )
        for got in (pe, ref):
            for row in range(6):
                k = row // 2
                n = got.normal[row]
                d = np.array([-n[1], n[0]])
                # the row's own predicted edge: the one on its line
                own = min(
                    range(2), key=lambda e: abs(n @ pred.edge_ends_px[k, e, 0] - got.offset_px[row])
                )
                assert own == row % 2  # edge 0 is the -normal one, as the rows
                for base_end, side in ((0, 0), (1, 2)):
                    if k != side:
                        continue
                    t_base = d @ pred.edge_ends_px[k, own, base_end]
                    t_tip = d @ pred.edge_ends_px[k, own, 1 - base_end]
                    lo, hi = got.t_range_px[row]
                    near = lo if abs(lo - t_base) < abs(hi - t_base) else hi
                    assert (near - t_base) * np.sign(t_tip - t_base) >= got.half_window_px[row]
                    other = d @ pred.edge_ends_px[k, 1 - own, base_end]
                    worst_apart = max(worst_apart, abs(other - t_base))
    if tilt_deg >= 50.0:
        assert worst_apart > 3.0  # the case that matters was drawn
