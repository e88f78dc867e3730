"""The vision live service: frames from a folder, the same poses as the batch measurement."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import run_cli


def _live_args(folder):
    """``vision live`` with the camera and mechanism files of a rendered folder."""
    return ["vision", "live"] + [
        a for n in ("camera", "active", "passive") for a in (f"--{n}", str(folder / f"{n}.yaml"))
    ]


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("frames")
    from dockpose.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["vision", "render", "--grid", "table3", "--limit", "3", "--out", str(out)])
    assert exc.value.code == 0
    return out


def test_vision_live_publishes_the_batch_measurement_frame_by_frame(frames_dir):
    from dockpose.io.vision_files import (
        read_camera,
        read_frames,
        read_image,
        read_mechanism,
    )
    from dockpose.stream.sources import frames_from_table
    from dockpose.stream.transport import PosePublisher
    from dockpose.stream.vision_engine import VisionLiveEngine
    from dockpose.stream.vision_live import run_vision_live
    from dockpose.vision.measure import measure_frames

    cam = read_camera(frames_dir / "camera.yaml")
    act = read_mechanism(frames_dir / "active.yaml")
    pas = read_mechanism(frames_dir / "passive.yaml")
    table = read_frames(frames_dir / "frames.csv")
    engine = VisionLiveEngine(cam, act, pas)
    pub = PosePublisher("tcp://127.0.0.1:*")
    got = []
    try:
        summary = run_vision_live(
            engine, frames_from_table(table), read_image, pub, on_message=got.append
        )
    finally:
        pub.close()
    batch = measure_frames(list(frames_from_table(table)), cam, act, pas, read_image)
    poses = [m for m in got if m.kind == "pose"]
    assert [m.seq for m in got] == list(range(len(got))) and got[-1].kind == "end"
    assert len(poses) == len(batch) == summary["frames"] == 3
    for m, (fr, b) in zip(poses, batch, strict=True):
        assert m.t_valid_s == fr.time_s and m.frame == "P2A"
        assert str(m.status) == b.status
        if b.status == "ok":
            assert np.allclose(m.t_mm, b.P2A.t_mm, atol=1e-9)
            assert m.cov is not None and m.quality.residual_unit == "px"
            sd = np.sqrt(np.diag(m.cov_6x6()))  # x, y, z mm, rx, ry, rz deg
            assert np.allclose(sd, b.std_user_or_nan(), rtol=1e-9)
            assert 0 <= m.quality.n_used <= engine.n_vertices_max
        else:
            assert m.t_mm is None
    assert sum(m.ok for m in poses) >= 2


def test_vision_live_cli_runs_and_summarises(frames_dir, capsys):
    code, out, err = run_cli(
        [
            *_live_args(frames_dir),
            "--source",
            str(frames_dir),
            "--publish",
            "tcp://127.0.0.1:*",
        ],
        capsys,
    )
    assert code == 0, err
    assert "frames 3 (" in out and "frames/s" in out


def test_vision_live_cli_refuses_a_folder_without_frames_file(tmp_path, capsys):
    for name in ("camera.yaml", "active.yaml", "passive.yaml"):
        (tmp_path / name).write_text("x: 1\n")
    code, _, err = run_cli(
        [
            *_live_args(tmp_path),
            "--source",
            str(tmp_path),
            "--publish",
            "tcp://127.0.0.1:*",
        ],
        capsys,
    )
    assert code == 1 and "error:" in err


def test_commanded_poses_from_a_stream(frames_dir):
    import threading
    import time

    from dockpose.io.vision_files import read_camera, read_frames, read_image, read_mechanism
    from dockpose.status import Status
    from dockpose.stream.client import Subscription
    from dockpose.stream.messages import PoseMessage, pose_fields
    from dockpose.stream.sources import frames_from_table
    from dockpose.stream.transport import PosePublisher
    from dockpose.stream.vision_engine import VisionLiveEngine
    from dockpose.stream.vision_live import LatestCommand, run_vision_live

    cam = read_camera(frames_dir / "camera.yaml")
    engine = VisionLiveEngine(
        cam, read_mechanism(frames_dir / "active.yaml"), read_mechanism(frames_dir / "passive.yaml")
    )
    table = read_frames(frames_dir / "frames.csv")
    frames = list(frames_from_table(table))
    cmd_pub = PosePublisher("tcp://127.0.0.1:*")
    out_pub = PosePublisher("tcp://127.0.0.1:*")
    stop = threading.Event()
    A = frames[0].A2A_home  # the platform holds still: one commanded pose

    def command():
        k = 0
        while not stop.is_set() and k < 2000:
            f = pose_fields(A.R, A.t_mm)
            cmd_pub.publish(
                PoseMessage("pose", "cmd", k, 0.0, time.time(), Status.OK, frame="A2A_home", **f)
            )
            k += 1
            time.sleep(0.02)

    th = threading.Thread(target=command)
    th.start()
    sub = Subscription(cmd_pub.address)
    got = []
    try:
        time.sleep(0.5)  # the subscription has joined and a command is waiting
        run_vision_live(
            engine, frames, read_image, out_pub, commands=LatestCommand(sub), on_message=got.append
        )
    finally:
        stop.set()
        th.join(timeout=10)
        sub.close()
        cmd_pub.close()
        out_pub.close()
    poses = [m for m in got if m.kind == "pose"]
    assert len(poses) == 3 and poses[0].ok  # frame 0 was commanded exactly as in its file


def test_an_image_of_the_wrong_size_is_bad_input(frames_dir):
    from dockpose.errors import InputError
    from dockpose.io.vision_files import read_camera, read_frames, read_mechanism
    from dockpose.stream.sources import frames_from_table
    from dockpose.stream.vision_engine import VisionLiveEngine

    cam = read_camera(frames_dir / "camera.yaml")
    engine = VisionLiveEngine(
        cam, read_mechanism(frames_dir / "active.yaml"), read_mechanism(frames_dir / "passive.yaml")
    )
    fr = next(frames_from_table(read_frames(frames_dir / "frames.csv")))
    with pytest.raises(InputError, match="camera file says"):
        engine.measure(fr, np.zeros((10, 12), np.float32), 0.0)


def test_vision_live_from_a_video_file(frames_dir, tmp_path, capsys):
    import cv2

    from dockpose.io.vision_files import read_frames, read_image

    table = read_frames(frames_dir / "frames.csv")
    first = read_image(table.images[0])
    h, w = first.shape
    path = tmp_path / "run.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (w, h), False)
    assert vw.isOpened()
    for img in table.images:
        vw.write(np.clip(read_image(img) * 255.0, 0, 255).astype(np.uint8))
    vw.release()
    code, out, err = run_cli(
        [
            *_live_args(frames_dir),
            "--source",
            str(path),
            "--commands",
            str(frames_dir / "frames.csv"),
            "--publish",
            "tcp://127.0.0.1:*",
        ],
        capsys,
    )
    assert code == 0, err
    assert "frames 3 (" in out  # every video frame measured (or refused with a status)
    code, _, err = run_cli(
        [
            *_live_args(frames_dir),
            "--source",
            str(path),
            "--publish",
            "tcp://127.0.0.1:*",
        ],
        capsys,
    )
    assert code == 1 and "needs --commands" in err


@pytest.mark.parametrize("workers", [1, 3])
def test_prefetched_yields_frames_in_order_and_raises_a_loader_error_in_place(workers):
    import time
    from types import SimpleNamespace

    from dockpose.stream.sources import prefetched

    rng = np.random.default_rng(workers)
    delays = rng.uniform(0.0, 0.004, 12)  # later frames may decode first

    def load(k):
        time.sleep(delays[k])
        if k == 9:
            raise ValueError("frame 9 is unreadable")
        return np.full(2, k)

    frames = [SimpleNamespace(image=k) for k in range(12)]
    got = []
    with pytest.raises(ValueError, match="frame 9"):
        for fr, img, t_ready in prefetched(frames, load, depth=4, workers=workers):
            assert img[0] == fr.image and t_ready <= time.time()
            got.append(fr.image)
    assert got == list(range(9))


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("suffix", [".pgm", ".tif", ".bmp"])
def test_uncompressed_frames_read_as_the_same_pixels_as_png(tmp_path, dtype, suffix):
    from dockpose.errors import InputError
    from dockpose.io.vision_files import read_image, write_image

    top = np.iinfo(dtype).max
    img = np.random.default_rng(5).integers(0, top + 1, size=(37, 53)).astype(dtype)
    img[0, :3] = (0, top, 1)
    write_image(tmp_path / "f.png", img)
    if suffix == ".bmp" and dtype == np.uint16:
        with pytest.raises(InputError, match="8 bit only"):
            write_image(tmp_path / f"f{suffix}", img)
        return
    write_image(tmp_path / f"f{suffix}", img)
    png, bits = read_image(tmp_path / "f.png", return_bits=True)
    other, bits2 = read_image(tmp_path / f"f{suffix}", return_bits=True)
    assert bits == bits2 == (8 if dtype == np.uint8 else 16)
    np.testing.assert_array_equal(other, png)  # bit for bit
    np.testing.assert_array_equal(png, img.astype(np.float32) / np.float32(top))


def test_pgm_reader_header_comments_and_truncation(tmp_path):
    from dockpose.errors import InputError
    from dockpose.io.vision_files import read_image

    pix = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    (tmp_path / "c.pgm").write_bytes(b"P5\n# a camera's note\n4 3\n255\n" + pix.tobytes())
    np.testing.assert_array_equal(read_image(tmp_path / "c.pgm"), pix / np.float32(255))
    (tmp_path / "short.pgm").write_bytes(b"P5\n4 3\n255\n" + pix.tobytes()[:7])
    with pytest.raises(InputError, match="short.pgm"):
        read_image(tmp_path / "short.pgm")
    with pytest.raises(InputError, match="cannot write"):
        from dockpose.io.vision_files import write_image

        write_image(tmp_path / "f.jpg", pix)


def test_one_conversion_gives_the_quaternion_and_euler_angles_of_the_two_calls():
    import warnings

    from scipy.spatial.transform import Rotation

    from dockpose.geometry.rotations import (
        euler_zyx_from_R,
        quat_wxyz_and_euler_zyx_from_R,
        quat_wxyz_from_R,
    )

    rng = np.random.default_rng(8)
    Rs = list(Rotation.random(300, rng=rng).as_matrix())
    Rs += list(Rotation.from_euler("ZYX", [[0, 90, 0], [0, -90, 0], [180, 0, 0]], True).as_matrix())
    Rs += [R @ Rs[i - 1] @ Rs[i - 2].T for i, R in enumerate(Rs[:100])]  # composed
    noise = np.repeat([1e-14, 1e-12, 1e-11, 1e-6], 25)  # near, at and beyond scipy's test
    Rs += [R + rng.normal(0.0, s, (3, 3)) for R, s in zip(Rs[:100], noise, strict=True)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock, alike in both
        for R in Rs:
            q, e = quat_wxyz_and_euler_zyx_from_R(R)
            np.testing.assert_array_equal(q, quat_wxyz_from_R(R))
            np.testing.assert_array_equal(e, euler_zyx_from_R(R))
        # a stack (all valid, all beyond scipy's test, mixed) gives each matrix its own values
        singles = [quat_wxyz_and_euler_zyx_from_R(R) for R in Rs]
        for sel in (slice(0, 300), slice(len(Rs) - 25, len(Rs)), slice(len(Rs) - 60, len(Rs))):
            q, e = quat_wxyz_and_euler_zyx_from_R(np.array(Rs[sel]))
            np.testing.assert_array_equal(q, [s[0] for s in singles[sel]])
            np.testing.assert_array_equal(e, [s[1] for s in singles[sel]])
    with pytest.raises(ValueError, match="determinant"):
        quat_wxyz_and_euler_zyx_from_R(np.diag([1.0, 1.0, -1.0]))


def test_pgm_render_gives_the_png_pixels_and_vision_live_reads_it(frames_dir, tmp_path, capsys):
    from dockpose.io.vision_files import read_frames, read_image

    out = tmp_path / "pgm"
    code, _, err = run_cli(
        ["vision", "render", "--grid", "table3", "--limit", "2", "--image-format", "pgm"]
        + ["--out", str(out)],
        capsys,
    )
    assert code == 0, err
    png, pgm = read_frames(frames_dir / "frames.csv"), read_frames(out / "frames.csv")
    assert all(str(p).endswith(".pgm") for p in pgm.images)
    for a, b in zip(png.images[:2], pgm.images, strict=True):  # same seeds, same pixels
        np.testing.assert_array_equal(read_image(b), read_image(a))
    code, text, err = run_cli(
        [*_live_args(out), "--source", str(out), "--publish", "tcp://127.0.0.1:*"]
        + ["--decoders", "2"],
        capsys,
    )
    assert code == 0, err
    assert "frames 2 (ok 2)" in text


def test_image_format_choices_are_the_enum_values():
    import click

    from dockpose.cli.main import cli
    from dockpose.io.vision_files import ImageFormat

    ctx = click.Context(cli)
    render = cli.get_command(ctx, "vision").get_command(ctx, "render")
    (opt,) = [p for p in render.params if p.name == "image_format"]
    assert set(opt.type.choices) == {m.value for m in ImageFormat}
    assert [m.suffix for m in ImageFormat] == [".png", ".pgm", ".tif"]


def test_vision_live_measures_with_the_options_and_defaults_of_vision_measure(
    frames_dir, tmp_path, capsys, monkeypatch
):
    """The same frames give the same poses live and in files: one option set, one
    builder of the measurement's parameters, the passive file's docking conditions."""
    from dataclasses import replace

    import yaml

    from dockpose.cli.vision_live import live
    from dockpose.cli.vision_measure import default_measure_params, measure
    from dockpose.stream import vision_engine
    from dockpose.vision.acquire import DockingConditions
    from dockpose.vision.measure import BiasCorrection

    def options(cmd):
        return {p.name: p.default for p in cmd.params if p.name not in ("out_path", "quiet")}

    measure_opts = options(measure)
    live_opts = options(live)
    for name, default in measure_opts.items():
        if name != "frames_path":
            assert name in live_opts and live_opts[name] == default, name

    seen = []
    real_init = vision_engine.VisionLiveEngine.__init__

    def spy(self, camera, active, passive, params=None):
        seen.append(params)
        real_init(self, camera, active, passive, params)

    monkeypatch.setattr(vision_engine.VisionLiveEngine, "__init__", spy)
    folder = tmp_path / "f"
    folder.mkdir()
    for name in ("camera.yaml", "active.yaml", "frames.csv"):
        (folder / name).write_bytes((frames_dir / name).read_bytes())
    (folder / "images").symlink_to(frames_dir / "images")
    doc = yaml.safe_load((frames_dir / "passive.yaml").read_text())
    doc["docking_conditions"] = {"lateral_mm": 11.0, "axial_mm": 4.0, "angle_deg": 2.0}
    (folder / "passive.yaml").write_text(yaml.safe_dump(doc))
    base = [*_live_args(folder), "--source", str(folder), "--publish", "tcp://127.0.0.1:*"]
    code, _, err = run_cli(base, capsys)
    assert code == 0, err
    code, _, err = run_cli([*base, "--bias-correction", "none", "--max-sd", "1,0.2"], capsys)
    assert code == 0, err
    default, chosen = seen
    assert default == default_measure_params(folder / "passive.yaml")
    assert default.bias_correction is BiasCorrection.ESTIMATE  # the CLI's default
    assert default.docking == DockingConditions(11.0, 4.0, 2.0)
    assert chosen == replace(
        default, bias_correction=BiasCorrection.NONE, max_std_mm=1.0, max_std_deg=0.2
    )
