"""ROI prediction (paper 001 eq. 6-11): centres, sizes, clipping, outside marking."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.grid import A2A_home_from_P2A, table3_grid
from dockpose.vision.mechanism import Mechanism, Petal, default_active, default_passive
from dockpose.vision.roi import (
    DEFAULT_MARGIN_MM,
    camera_poses_from_commanded,
    petal_centre_mm,
    petal_extent_mm,
    predict_rois,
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
