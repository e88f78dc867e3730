"""``dockpose vision render`` and ``dockpose vision calibrate`` run end to end."""

from __future__ import annotations

import numpy as np

from dockpose.geometry.transforms import Pose, pose_error
from dockpose.io import vision_files as vf
from dockpose.io.poses_csv import read_truth, write_poses
from dockpose.vision.calibrate import synthetic_views
from dockpose.vision.camera import Camera
from tests.conftest import run_cli


def test_render_grid_two_frames(tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = run_cli(
        [
            "vision",
            "render",
            "--grid",
            "table3",
            "--groups",
            "8",
            "--limit",
            "2",
            "--seed",
            "3",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    for name in ("frames.csv", "truth.csv", "camera.yaml", "active.yaml", "passive.yaml"):
        assert (out / name).is_file()
    frames = vf.read_frames(out / "frames.csv")  # checks the images exist
    truth = read_truth(out / "truth.csv")
    assert list(frames.frames) == [0, 1] == list(truth.frames)
    img, bits = vf.read_image(frames.images[0], return_bits=True)
    assert img.shape == (2048, 2048) and bits == 8
    # commanded = Table 3 group 8 first rows; truth differs by the stated platform error
    np.testing.assert_allclose(frames.P2A_rows[0], [-10, -10, 40, -2, -2, -2])
    # 0.5 mm per axis and 0.1 deg per angle: within the 99.9 % chi(3) quantile (4.03 sigma)
    for k in range(2):
        dt, dang = pose_error(truth.pose(k), frames.P2A[k])
        assert 0 < dt < 4.03 * 0.5 and 0 < np.rad2deg(dang) < 4.03 * 0.1 * 1.01
    # true pose chain is consistent
    cam = vf.read_camera(out / "camera.yaml")
    for A2C, P2C, P2A in zip(
        _poses(truth, "a2c_"), _poses(truth, "p2c_"), truth.poses(), strict=True
    ):
        np.testing.assert_allclose((A2C.inverse() @ P2C).matrix4(), P2A.matrix4(), atol=1e-9)
    assert cam.width == 2048


def test_render_from_poses_file_16bit_no_noise(tmp_path, capsys):
    poses = tmp_path / "cmd.csv"
    write_poses(poses, [0.5], np.array([[3.0, -2.0, 75.0, 0.5, -0.5, 1.0]]), "ok", frames=[7])
    cam_path = tmp_path / "cam.yaml"
    cam = Camera.paper_default()
    vf.write_camera(
        cam_path, Camera(1024, 1024, cam.K * [[0.5], [0.5], [1]], cam.dist, cam.A_home2C)
    )
    out = tmp_path / "run"
    code, _, err = run_cli(
        [
            "vision",
            "render",
            "--camera",
            str(cam_path),
            "--poses",
            str(poses),
            "--noise",
            "none",
            "--bits",
            "16",
            "--platform-error-mm",
            "0",
            "--platform-error-deg",
            "0",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    frames = vf.read_frames(out / "frames.csv")
    truth = read_truth(out / "truth.csv")
    assert list(frames.frames) == [7] and frames.times_s[0] == 0.5
    np.testing.assert_allclose(truth.xyz_euler_deg[0], [3.0, -2.0, 75.0, 0.5, -0.5, 1.0], atol=1e-9)
    img, bits = vf.read_image(frames.images[0], return_bits=True)
    assert bits == 16 and img.shape == (1024, 1024)
    assert (out / "camera.yaml").read_bytes() == cam_path.read_bytes()


def test_render_bad_input(tmp_path, capsys):
    code, _, err = run_cli(["vision", "render", "--out", str(tmp_path / "o")], capsys)
    assert code != 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("id: x\n")
    code, _, err = run_cli(
        [
            "vision",
            "render",
            "--grid",
            "table3",
            "--limit",
            "1",
            "--active",
            str(bad),
            "--out",
            str(tmp_path / "o"),
        ],
        capsys,
    )
    assert code == 1 and err.startswith("error: ") and "bad.yaml" in err and "petals" in err


def test_calibrate_cli(tmp_path, capsys, rng):
    cam = Camera(
        800, 600, [[620.0, 0, 398.0], [0, 618.0, 303.0], [0, 0, 1]], [-0.06, 0.01, 0, 0, 0]
    )
    images, _ = synthetic_views(cam, (9, 6), 20.0, 8, rng, distance_mm=300.0)
    for i, im in enumerate(images):
        vf.write_image(tmp_path / "cb" / f"v{i}.png", im)
    out = tmp_path / "cal.yaml"
    code, stdout, err = run_cli(
        [
            "vision",
            "calibrate",
            "--images",
            str(tmp_path / "cb" / "*.png"),
            "--pattern",
            "9x6",
            "--square-mm",
            "20",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    got = vf.read_camera(out)
    np.testing.assert_allclose(got.K[[0, 1, 0, 1], [0, 1, 2, 2]], [620, 618, 398, 303], atol=1.0)
    assert "RMS" in stdout
    # no images / no board found: one-line errors
    code, _, err = run_cli(
        [
            "vision",
            "calibrate",
            "--images",
            str(tmp_path / "none" / "*.png"),
            "--square-mm",
            "20",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 1 and "no image files match" in err
    vf.write_image(tmp_path / "blank" / "b.png", np.zeros((60, 80), np.uint8))
    code, _, err = run_cli(
        [
            "vision",
            "calibrate",
            "--images",
            str(tmp_path / "blank" / "*.png"),
            "--square-mm",
            "20",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 1 and "found in 0 of 1" in err and err.count("\n") == 1


def _poses(table, prefix):
    return [Pose.from_xyz_euler_deg(r) for r in table.columns6(prefix)]


def test_platform_error_matches_its_model(tmp_path):
    """The truth differs from the frames by the stated error: per-axis sd within 20 % (n = 243)."""
    from dockpose.experiments.render_dataset import plan_from_grid, render_dataset
    from dockpose.vision.mechanism import default_active, default_passive
    from dockpose.vision.render import RenderParams

    cam = Camera(32, 32, [[22.7, 0, 15.5], [0, 22.7, 15.5], [0, 0, 1]], [0] * 5)
    plan = plan_from_grid([3], dt_s=0.1)
    inputs = {}
    render_dataset(
        tmp_path, plan, cam, default_active(), default_passive(), RenderParams(noise=False),
        0.5, 0.1, seed=4, inputs=inputs,
    )  # fmt: skip
    frames = vf.read_frames(tmp_path / "frames.csv")
    truth = read_truth(tmp_path / "truth.csv")
    d = np.array(
        [(c.inverse() @ t).xyz_euler_deg() for c, t in zip(frames.P2A, truth.poses(), strict=True)]
    )
    sd = d.std(axis=0, ddof=1)
    np.testing.assert_allclose(sd, [0.5] * 3 + [0.1] * 3, rtol=0.2)
    assert np.all(np.abs(d.mean(axis=0)) < 4 * sd / np.sqrt(len(d)))


def test_chessboard_then_calibrate_recovers_the_camera(tmp_path, capsys, rng):
    cam = Camera(640, 480, [[500.0, 0, 321.0], [0, 502.0, 238.0], [0, 0, 1]], [0] * 5)
    vf.write_camera(tmp_path / "cam.yaml", cam)
    args = ["vision", "chessboard", "--camera", str(tmp_path / "cam.yaml"), "--views", "6",
            "--square-mm", "20", "--distance-mm", "300", "--out", str(tmp_path / "cb")]  # fmt: skip
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    assert len(list((tmp_path / "cb").glob("view_*.png"))) == 6 and "vision calibrate" in out
    # a noise image among them: skipped with its reason, the rest calibrates
    vf.write_image(tmp_path / "cb" / "noise.png", rng.integers(0, 255, (480, 640), np.uint8))
    args = ["vision", "calibrate", "--images", str(tmp_path / "cb" / "*.png"), "--square-mm",
            "20", "--out", str(tmp_path / "got.yaml")]  # fmt: skip
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    assert "noise.png: no 9x6 chessboard found" in out and "used 6, no board 1" in out
    got = vf.read_camera(tmp_path / "got.yaml")
    np.testing.assert_allclose(got.K[[0, 1, 0, 1], [0, 1, 2, 2]], [500, 502, 321, 238], atol=1.0)
