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


def test_project_from_pose_matches_opencv_and_gives_depths(rng):
    from dockpose.geometry.transforms import Pose
    from dockpose.vision.camera import project_points_px

    cam = Camera(2048, 2048, Camera.paper_default().K, dist=[-0.05, 0.01, 1e-4, -2e-4, 1e-3])
    X2C = Pose.from_euler_deg([20.0, -15.0, 420.0], [8.0, -5.0, 30.0])
    x = rng.uniform(-150, 150, (40, 3))
    rvec, _ = cv2.Rodrigues(X2C.R)
    ref, _ = cv2.projectPoints(x, rvec, X2C.t_mm, cam.K, cam.dist)
    np.testing.assert_allclose(cam.project_from(X2C, x), ref.reshape(-1, 2), atol=1e-9)
    uv, z = project_points_px(x, X2C, cam.K, cam.dist)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-9)
    np.testing.assert_allclose(z, X2C.apply(x)[:, 2], atol=1e-12)
    # ideal pixels: the pinhole K @ (x/z, y/z, 1), also (mirrored) behind the camera
    x_C = np.array([[10.0, -20.0, 300.0], [10.0, -20.0, -300.0], [1.0, 1.0, 0.0]])
    uv, _ = project_points_px(x_C, None, cam.K, None, nan_behind=False)
    h = x_C[:2] @ cam.K.T
    np.testing.assert_allclose(uv[:2], h[:, :2] / h[:, 2:], atol=1e-9)
    assert np.isnan(uv[2]).all()
    uv, _ = project_points_px(x_C, None, cam.K)
    assert np.isfinite(uv[0]).all() and np.isnan(uv[1:]).all()


def test_has_distortion():
    assert not Camera.paper_default().has_distortion
    assert Camera(2048, 2048, Camera.paper_default().K, dist=[0, 0, 0, 1e-5]).has_distortion


def test_normalized_from_pixels_inverts_the_distortion_exactly():
    # the Newton inversion against the forward model, up to the image corners of
    # strong lenses (cv2.undistortPoints' fixed-point loop stops 1e-4 short there)
    from dockpose.vision.camera import Camera

    rng = np.random.default_rng(5)
    K = np.array([[1454.5, 0.3, 1032.8], [0.0, 1450.0, 1018.4], [0.0, 0.0, 1.0]])
    for dist in ([-0.1, 0.02, 1e-3, -1e-3, 0.0], [0.1, -0.03, -1e-3, 1e-3, 0.005]):
        cam = Camera(2048, 2048, K, dist)
        xy = rng.uniform(-0.7, 0.7, (2000, 2))
        uv = cam.project(np.column_stack([xy, np.ones(len(xy))]))
        np.testing.assert_allclose(cam.normalized_from_pixels(uv), xy, atol=1e-12)
