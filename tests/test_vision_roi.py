"""ROI prediction (paper 001 eq. 6-11): centres, sizes, clipping, outside marking."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.correspond import mechanism_geometry, predict_petals
from dockpose.vision.grid import A2A_home_from_P2A, table3_grid
from dockpose.vision.mechanism import Mechanism, Petal, default_active, default_passive
from dockpose.vision.roi import (
    DEFAULT_MARGIN_MM,
    MIN_SIDE_PX,
    camera_poses_from_commanded,
    petal_centre_mm,
    petal_extent_mm,
    predict_rois,
    predict_rois_and_petals,
)

CAM = Camera.paper_default()


def _poses(P2A):
    return camera_poses_from_commanded(CAM.A_home2C, A2A_home_from_P2A(P2A), P2A)


def test_pose_chain():
    P2A = Pose.from_euler_deg([3, -4, 90], [1, 2, -3])
    A2A = A2A_home_from_P2A(P2A)
    A2C, P2C = camera_poses_from_commanded(CAM.A_home2C, A2A, P2A)
    x = np.array([10.0, -20.0, 30.0])
    np.testing.assert_allclose(P2C.apply(x), CAM.A_home2C.apply(A2A.apply(P2A.apply(x))))
    np.testing.assert_allclose(A2C.apply(x), CAM.A_home2C.apply(A2A.apply(x)))


def test_centre_is_projected_petal_centre_and_side_follows_eq11():
    P2A = table3_grid([1])[100][1]
    A2C, P2C = _poses(P2A)
    for mech, M2C in ((default_active(), A2C), (default_passive(), P2C)):
        rois = predict_rois(CAM, mech, M2C)
        assert len(rois) == 3
        for petal, roi in zip(mech.petals, rois, strict=True):
            c = M2C.apply(petal_centre_mm(petal.outline_mm))
            np.testing.assert_allclose(roi.centre_uv_px, CAM.project(c[None])[0], atol=1e-9)
            z_near = min(M2C.apply(petal.outline_mm)[:, 2].min(), c[2])
            L = petal_extent_mm(petal.outline_mm) + petal.bar_width_mm + 2 * DEFAULT_MARGIN_MM
            assert roi.side_px == pytest.approx(L * CAM.focal_px / z_near)
            assert roi.inside and not roi.clipped
            x0, y0, x1, y1 = roi.box
            assert x1 - x0 == pytest.approx(roi.side_px, abs=2)
            # every outline point lies inside the ROI
            uv = CAM.project(M2C.apply(petal.outline_mm))
            assert np.all((uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1))
            assert roi.petal_id == petal.id


def test_margin_grows_the_roi():
    A2C, _ = _poses(table3_grid([2])[0][1])
    small = predict_rois(CAM, default_active(), A2C, margin_mm=0.0)
    big = predict_rois(CAM, default_active(), A2C, margin_mm=20.0)
    for s, b in zip(small, big, strict=True):
        assert b.side_px > s.side_px
        np.testing.assert_allclose(s.centre_uv_px, b.centre_uv_px)


def test_clipping_and_outside():
    mech = default_active()
    # shift the mechanism sideways so petal A1 (azimuth -30 deg) leaves the image
    A2C = CAM.A_home2C @ Pose(np.eye(3), [450.0, -200.0, 0.0])
    rois = predict_rois(CAM, mech, A2C)
    assert any(not r.inside for r in rois)
    for r in rois:
        x0, y0, x1, y1 = r.box
        assert 0 <= x0 <= x1 <= CAM.width and 0 <= y0 <= y1 <= CAM.height
        if not r.inside:
            assert r.box == (0, 0, 0, 0)
    # partly out: clipped, still inside
    A2C = CAM.A_home2C @ Pose(np.eye(3), [260.0, 0.0, 0.0])
    rois = predict_rois(CAM, mech, A2C)
    assert any(r.clipped and r.inside for r in rois)


def test_behind_camera_is_outside():
    A2C = Pose(np.eye(3), [0.0, 0.0, -1000.0])
    rois = predict_rois(CAM, default_active(), A2C)
    assert all(not r.inside for r in rois)


def test_any_mechanism_file():
    # a single square-ish petal of another design: the ROI follows its geometry
    outline = np.array([[-30.0, 0, 0], [-10, 0, 40], [10, 0, 40], [30, 0, 0]])
    mech = Mechanism("other", [Petal("Q", outline, 3.0)])
    rois = predict_rois(CAM, mech, Pose(np.eye(3), [0, 0, 300.0]), margin_mm=5.0)
    assert len(rois) == 1 and rois[0].inside
    L = np.hypot(60, 0) + 3.0 + 10.0  # extent = base width 60 mm
    assert rois[0].side_px == pytest.approx(L * CAM.focal_px / 300.0)
    crop = rois[0].crop(np.zeros((CAM.height, CAM.width)))
    assert crop.shape == (rois[0].box[3] - rois[0].box[1], rois[0].box[2] - rois[0].box[0])


def test_small_far_petal_gets_the_minimum_side():
    outline = np.array([[-3.0, 0, 0], [-1, 0, 4], [1, 0, 4], [3, 0, 0]])
    mech = Mechanism("tiny", [Petal("t", outline, 0.5)])
    (roi,) = predict_rois(CAM, mech, Pose(np.eye(3), [0, 0, 5000.0]), margin_mm=0.0)
    assert roi.side_px == MIN_SIDE_PX and roi.inside
    x0, y0, x1, y1 = roi.box  # centred on the principal point, 16 px plus the end pixel
    assert (x0, y0, x1, y1) == (1016, 1016, 1033, 1033)
    assert roi.depth_mm == pytest.approx(5000.0)


DISTORTED = Camera(2048, 2048, CAM.K, dist=[-0.05, 0.01, 1e-4, -2e-4, 0.0])


@pytest.mark.parametrize("camera", [CAM, DISTORTED], ids=["ideal", "distorted"])
def test_rois_and_petals_from_one_projection_equal_the_separate_calls(camera):
    A2C, P2C = _poses(table3_grid([1])[37][1])
    cases = [(default_active(), A2C), (default_passive(), P2C)]
    # partly outside the image, and one petal behind the camera
    cases.append((default_active(), CAM.A_home2C @ Pose(np.eye(3), [450.0, -200.0, 0.0])))
    cases.append((default_active(), Pose.from_euler_deg([0, 100, 50], [90, 0, 0])))
    for mech, M2C in cases:
        rois, preds = predict_rois_and_petals(camera, mech, M2C, 7.0, "m")
        ref_rois = predict_rois(camera, mech, M2C, 7.0, "m")
        proj = camera.project if camera.has_distortion else None
        ref_preds = predict_petals(camera.K, mechanism_geometry(mech), M2C, proj)
        assert len(rois) == len(preds) == mech.n_petals
        for a, b in zip(rois, ref_rois, strict=True):
            assert (a.mechanism_id, a.petal_index, a.petal_id) == ("m", b.petal_index, b.petal_id)
            assert (a.box, a.inside, a.clipped) == (b.box, b.inside, b.clipped)
            np.testing.assert_allclose(a.centre_uv_px, b.centre_uv_px, atol=1e-9)
            np.testing.assert_allclose([a.side_px, a.depth_mm], [b.side_px, b.depth_mm])
        for a, b in zip(preds, ref_preds, strict=True):
            for f in ("centre_ends_px", "edge_ends_px", "theta_rad", "rho_px", "vertices_px"):
                np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-9)
            np.testing.assert_allclose(a.half_width_px, b.half_width_px, atol=1e-9)
            np.testing.assert_allclose(a.length_px, b.length_px, atol=1e-9)
    assert any(not r.inside for r in rois) and any(r.inside for r in rois)
    assert predict_rois_and_petals(camera, Mechanism("none", []), A2C) == ([], [])
