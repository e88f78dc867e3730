"""Chessboard calibration recovers the intrinsics of a rendered camera."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.errors import InputError
from dockpose.geometry.transforms import pose_error
from dockpose.vision.calibrate import (
    calibrate_chessboard,
    find_corners,
    parse_pattern,
    synthetic_views,
)
from dockpose.vision.camera import Camera
from dockpose.vision.render import chessboard_corners_mm


@pytest.fixture(scope="module")
def views():
    cam = Camera(
        800, 600, [[600.0, 0, 401.3], [0, 602.0, 297.8], [0, 0, 1]], [-0.08, 0.02, 0, 0, 0]
    )
    images, poses = synthetic_views(cam, (9, 6), 20.0, 10, np.random.default_rng(11), 300.0)
    return cam, images, poses


def test_corners_found_where_projected(views):
    cam, images, poses = views
    uv = find_corners(images[0], (9, 6))
    assert uv is not None and uv.shape == (54, 2)
    truth = cam.project_from(poses[0], chessboard_corners_mm((9, 6), 20.0))
    # either order (OpenCV may start from the opposite corner)
    err = min(np.abs(uv - truth).max(), np.abs(uv[::-1] - truth).max())
    assert err < 0.15


def test_calibration_recovers_K_and_distortion(views):
    cam, images, poses = views
    cal = calibrate_chessboard([(f"v{i}", im) for i, im in enumerate(images)], (9, 6), 20.0)
    assert cal.used == [f"v{i}" for i in range(10)] and cal.skipped == []
    assert cal.rms_px < 0.1
    # stated tolerance: focal lengths within 0.1 %, principal point within 1 px
    np.testing.assert_allclose(np.diag(cal.K)[:2], [600.0, 602.0], rtol=1e-3)
    np.testing.assert_allclose(cal.K[:2, 2], [401.3, 297.8], atol=1.0)
    np.testing.assert_allclose(cal.dist[:2], [-0.08, 0.02], atol=0.01)
    dt, _ = pose_error(cal.board2C[0], poses[0])
    assert dt < 2.0
    cam2 = cal.camera()
    assert (cam2.width, cam2.height) == (800, 600)
    np.testing.assert_allclose(cam2.A_home2C.t_mm, [0, 0, 400])


def test_calibration_errors(views):
    _, images, _ = views
    blank = np.zeros((600, 800), np.uint8)
    with pytest.raises(InputError, match="no images"):
        calibrate_chessboard([], (9, 6), 20.0, source="x/*.png")
    with pytest.raises(InputError, match="found in 2 of 3"):
        calibrate_chessboard([("a", images[0]), ("b", images[1]), ("c", blank)], (9, 6), 20.0)
    with pytest.raises(InputError, match="differs"):
        calibrate_chessboard([("a", images[0]), ("b", np.zeros((10, 10), np.uint8))], (9, 6), 20.0)
    assert find_corners(blank, (9, 6)) is None


def test_parse_pattern():
    assert parse_pattern("9x6") == (9, 6)
    for bad in ("9", "1x6", "axb"):
        with pytest.raises(ValueError):
            parse_pattern(bad)
