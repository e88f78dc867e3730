"""Camera model: projection matches OpenCV, undistortion inverts distortion."""

import cv2
import numpy as np

from dockpose.vision.camera import Camera


def test_paper_default_fov():
    cam = Camera.paper_default()
    fov_deg = 2 * np.degrees(np.arctan(1024 / cam.K[0, 0]))
    assert 70.0 < fov_deg < 70.6


def test_projection_matches_opencv(rng):
    cam = Camera(2048, 2048, Camera.paper_default().K, dist=[-0.05, 0.01, 1e-4, -2e-4, 0.0])
    x = np.column_stack(
        [rng.uniform(-200, 200, 50), rng.uniform(-200, 200, 50), 450 + 0 * rng.uniform(size=50)]
    )
    uv = cam.project(x)
    ref, _ = cv2.projectPoints(x, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-9)
    np.testing.assert_allclose(cam.normalized_from_pixels(uv), x[:, :2] / x[:, 2:], atol=1e-10)


def test_behind_camera_is_nan():
    cam = Camera.paper_default()
    uv = cam.project([[0.0, 0.0, -5.0], [1.0, 1.0, 100.0]])
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()
    assert list(cam.in_image(uv)) == [False, True]
