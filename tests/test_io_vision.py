"""Vision file formats: exact round trips and one-line errors for bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.errors import InputError
from dockpose.geometry.transforms import Pose
from dockpose.io import vision_files as vf
from dockpose.io.poses_csv import (
    POSE_COLUMNS,
    pose_columns,
    read_poses,
    read_truth,
    write_poses,
    write_truth,
)
from dockpose.vision.camera import Camera
from dockpose.vision.mechanism import default_active, default_passive


def _cam():
    K = [[1400.25, 0.5, 1010.125], [0, 1401.5, 1030.75], [0, 0, 1]]
    pose = Pose.from_euler_deg([1.5, -2.25, 401.0], [0.3, -0.2, 12.0])
    return Camera(2048, 1536, K, [-0.12, 0.03, 1e-4, -2e-4, 0.001], pose)


def test_camera_round_trip(tmp_path):
    cam = _cam()
    vf.write_camera(tmp_path / "c.yaml", cam)
    back = vf.read_camera(tmp_path / "c.yaml")
    assert (back.width, back.height) == (2048, 1536)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.dist, cam.dist)
    np.testing.assert_allclose(back.A_home2C.matrix4(), cam.A_home2C.matrix4(), atol=1e-12)


def test_spec_example_camera(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(
        "width: 2048\nheight: 2048\n"
        "K: [[1454.545, 0, 1023.5], [0, 1454.545, 1023.5], [0, 0, 1]]   # pixels\n"
        "dist: [0, 0, 0, 0, 0]\n"
        "A_home2C:\n  rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n  translation: [0, 0, 400]\n"
    )
    cam = vf.read_camera(p)
    assert cam.K[0, 0] == 1454.545 and not cam.has_distortion
    np.testing.assert_array_equal(cam.A_home2C.t_mm, [0, 0, 400])


@pytest.mark.parametrize(
    "text, where",
    [
        ("height: 10\nK: [[1,0,0],[0,1,0],[0,0,1]]\nA_home2C: {}\n", "key 'width'"),
        ("width: 10\nheight: 10\nK: [[1,0],[0,1]]\nA_home2C: {}\n", "key 'K'"),
        ("width: 10\nheight: 10\nK: [[1,0,0],[0,1,0],[0,0,1]]\n", "key 'A_home2C'"),
        (
            "width: 10\nheight: 10\nK: [[1,0,0],[0,1,0],[0,0,1]]\n"
            "A_home2C: {rotation: [[1,0,0],[0,2,0],[0,0,1]], translation: [0,0,1]}\n",
            "key 'A_home2C.rotation'",
        ),
        (
            "width: 10\nheight: 10\nK: [[1,0,0],[0,1,0],[0,0,1]]\n"
            "A_home2C: {rotation: [[1,0,0],[0,1,0],[0,0,1]]}\n",
            "key 'A_home2C.translation'",
        ),
        ("width: 10\nheight: [1\n", "line"),
    ],
)
def test_camera_bad_input(tmp_path, text, where):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        vf.read_camera(p)
    msg = str(exc.value)
    assert "bad.yaml" in msg and where in msg and "\n" not in msg


@pytest.mark.parametrize("mech", [default_active(), default_passive()])
def test_mechanism_round_trip(tmp_path, mech):
    vf.write_mechanism(tmp_path / "m.yaml", mech)
    back = vf.read_mechanism(tmp_path / "m.yaml")
    assert back.id == mech.id and back.petal_ids == mech.petal_ids
    for a, b in zip(back.petals, mech.petals, strict=True):
        np.testing.assert_array_equal(a.outline_mm, b.outline_mm)
        assert a.bar_width_mm == b.bar_width_mm


@pytest.mark.parametrize(
    "petal, key",
    [
        ("{id: P2, bar_width_mm: 8}", "petals[0].outline"),
        ("{id: P2, outline: [[0,0,0],[1,0,0],[1,1,0]], bar_width_mm: 8}", "petals[0].outline"),
        (
            "{id: P2, outline: [[0,0,0],[1,0,0],[1,1,0],[0,1,5]], bar_width_mm: 8}",
            "petals[0].outline",
        ),
        ("{id: P2, outline: [[0,0,0],[1,0,0],[1,1,0],[0,1,0]], bar_width_mm: -1}", "bar_width_mm"),
        ("{outline: [[0,0,0],[1,0,0],[1,1,0],[0,1,0]], bar_width_mm: 8}", "petals[0].id"),
    ],
)
def test_mechanism_bad_input(tmp_path, petal, key):
    p = tmp_path / "m.yaml"
    p.write_text(f"id: passive\npetals:\n  - {petal}\n")
    with pytest.raises(InputError, match=key.replace("[", r"\[").replace("]", r"\]")):
        vf.read_mechanism(p)


def _poses(rng, n):
    return [Pose.from_euler_deg(rng.normal(0, 20, 3), rng.uniform(-5, 5, 3)) for _ in range(n)]


def test_frames_round_trip(tmp_path, rng):
    n = 4
    imgs = []
    for i in range(n):
        p = tmp_path / "img" / f"f{i:03d}.png"
        vf.write_image(p, np.full((4, 5), i, np.uint8))
        imgs.append(p)
    A, P = _poses(rng, n), _poses(rng, n)
    times = np.sort(rng.uniform(0, 10, n))
    vf.write_frames(tmp_path / "frames.csv", list(range(n)), times, imgs, A, P)
    text = (tmp_path / "frames.csv").read_text().splitlines()
    assert text[0] == ",".join(vf.FRAMES_COLUMNS)
    assert text[1].split(",")[2] == "img/f000.png"
    t = vf.read_frames(tmp_path / "frames.csv")
    assert list(t.frames) == list(range(n))
    np.testing.assert_allclose(t.times_s, times, rtol=0, atol=1e-12)
    assert [p.resolve() for p in imgs] == t.images
    for a, b in zip(t.A2A_home, A, strict=True):
        np.testing.assert_allclose(a.matrix4(), b.matrix4(), atol=1e-9)
    for a, b in zip(t.P2A, P, strict=True):
        np.testing.assert_allclose(a.matrix4(), b.matrix4(), atol=1e-9)


def _frames_text(header=None, row=None):
    h = header or ",".join(vf.FRAMES_COLUMNS)
    r = row or "0,0.0,a.png,0,0,0,0,0,0,0,0,110,0,0,0"
    return h + "\n" + r + "\n"


@pytest.mark.parametrize(
    "header, row, where",
    [
        (None, "0,0.0,missing.png,0,0,0,0,0,0,0,0,110,0,0,0", "line 2"),
        (None, "0,0.0,a.png,0,0,x,0,0,0,0,0,110,0,0,0", "key 'az_mm'"),
        (None, "0,0.0,a.png,0,0,0,0,0,0,0,0,110,0,0", "line 2"),
        (",".join(vf.FRAMES_COLUMNS[:-1]), "0,0.0,a.png,0,0,0,0,0,0,0,0,110,0,0", "key 'prz_deg'"),
        (",".join(vf.FRAMES_COLUMNS + ["bogus"]), "0,0,a.png,0,0,0,0,0,0,0,0,110,0,0,0,1", "bogus"),
        (None, "zero,0.0,a.png,0,0,0,0,0,0,0,0,110,0,0,0", "key 'frame'"),
    ],
)
def test_frames_bad_input(tmp_path, header, row, where):
    vf.write_image(tmp_path / "a.png", np.zeros((3, 3), np.uint8))
    p = tmp_path / "frames.csv"
    p.write_text(_frames_text(header, row))
    with pytest.raises(InputError) as exc:
        vf.read_frames(p)
    assert "frames.csv" in str(exc.value) and where in str(exc.value)


def test_truth_round_trip(tmp_path, rng):
    n = 3
    P2A, A2C, P2C = _poses(rng, n), _poses(rng, n), _poses(rng, n)
    extra = {**pose_columns(vf.TRUTH_A2C_PREFIX, A2C), **pose_columns(vf.TRUTH_P2C_PREFIX, P2C)}
    write_truth(tmp_path / "t.csv", [0.0, 0.1, 0.2], P2A, extra=extra, frames=[5, 6, 7])
    t = read_truth(tmp_path / "t.csv")
    assert list(t.frames) == [5, 6, 7]
    got_a = [Pose.from_xyz_euler_deg(r) for r in t.columns6(vf.TRUTH_A2C_PREFIX)]
    got_p = [Pose.from_xyz_euler_deg(r) for r in t.columns6(vf.TRUTH_P2C_PREFIX)]
    for got, want in ((t.poses(), P2A), (got_a, A2C), (got_p, P2C)):
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a.matrix4(), b.matrix4(), atol=1e-9)
    write_truth(tmp_path / "t2.csv", [0.0], P2A[:1], frames=[1])
    t2 = read_truth(tmp_path / "t2.csv")
    assert t2.columns6(vf.TRUTH_A2C_PREFIX) is None and t2.columns6(vf.TRUTH_P2C_PREFIX) is None
    (tmp_path / "t3.csv").write_text("frame,time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg\n1,0,0,0,0,0,0\n")
    with pytest.raises(InputError, match="rz_deg"):
        read_truth(tmp_path / "t3.csv")


def test_poses_round_trip_with_unmeasured_rows(tmp_path):
    xyz = np.array([[1.0, 2.0, 3.0, 0.1, 0.2, 0.3], [np.nan] * 6, [4.0, 5, 6, 0, 0, 0]])
    status = ["ok", "too_few_vertices", "ok"]
    extra = {"n_vertices_active": [6, 3, 6], "rms_px": [0.2, np.nan, 0.3]}
    write_poses(tmp_path / "p.csv", [0.0, 0.5, 1.0], xyz, status, extra, frames=[0, 1, 2])
    lines = (tmp_path / "p.csv").read_text().splitlines()
    assert lines[0] == ",".join(["frame", *POSE_COLUMNS, "status", "n_vertices_active", "rms_px"])
    assert lines[2] == "1,0.500000000000,,,,,,,too_few_vertices,3,"
    t = read_poses(tmp_path / "p.csv")
    np.testing.assert_allclose(t.xyz_euler_deg, xyz, atol=1e-9)
    assert t.status == status and list(t.ok) == [True, False, True]
    np.testing.assert_array_equal(t.extra["rms_px"], [0.2, np.nan, 0.3])
    assert t.pose(1) is None and t.pose(0) is not None
    (tmp_path / "bad.csv").write_text(
        "frame,time_s,y_mm,x_mm,z_mm,rx_deg,ry_deg,rz_deg\n0,0,0,0,0,0,0,0\n"
    )
    with pytest.raises(InputError, match="bad.csv"):
        read_poses(tmp_path / "bad.csv")
    (tmp_path / "half.csv").write_text(",".join(["frame", *POSE_COLUMNS]) + "\n0,0,1,,,,,\n")
    with pytest.raises(InputError, match="line 2"):
        read_poses(tmp_path / "half.csv")


@pytest.mark.parametrize("dtype, scale", [(np.uint8, 255.0), (np.uint16, 65535.0)])
def test_image_round_trip(tmp_path, rng, dtype, scale):
    img = rng.integers(0, int(scale) + 1, size=(7, 9)).astype(dtype)
    vf.write_image(tmp_path / "i.png", img)
    back, bits = vf.read_image(tmp_path / "i.png", return_bits=True)
    assert back.dtype == np.float32 and bits == (8 if dtype == np.uint8 else 16)
    np.testing.assert_allclose(back * scale, img, atol=1e-2)


@pytest.mark.parametrize("dtype, scale", [(np.uint8, 255), (np.uint16, 65535)])
def test_image_grey_levels_are_the_float32_quotient_of_every_value(tmp_path, dtype, scale):
    # every grey level the file can hold, in a PGM (our reader) and a PNG (OpenCV's)
    img = np.arange(scale + 1, dtype=dtype).reshape(-1, 256)
    want = img.astype(np.float32) / np.float32(scale)
    for name in ("all.pgm", "all.png"):
        vf.write_image(tmp_path / name, img)
        back = vf.read_image(tmp_path / name)
        assert back.dtype == np.float32 and back.flags.c_contiguous
        np.testing.assert_array_equal(back, want)


def test_image_bad_input(tmp_path):
    import cv2

    with pytest.raises(InputError, match="not found"):
        vf.read_image(tmp_path / "none.png")
    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match="rgb.png"):
        vf.read_image(tmp_path / "rgb.png")
    cv2.imwrite(str(tmp_path / "f.tiff"), np.zeros((4, 4), np.float32))
    with pytest.raises(InputError, match="bit depth"):
        vf.read_image(tmp_path / "f.tiff")
    (tmp_path / "junk.png").write_text("not a png")
    with pytest.raises(InputError, match="junk.png"):
        vf.read_image(tmp_path / "junk.png")


_finite = st.floats(-1e5, 1e5, allow_nan=False, allow_infinity=False)


def test_poses_round_trip_property(tmp_path_factory):
    d = tmp_path_factory.mktemp("prop")

    @settings(max_examples=40, deadline=None)
    @given(
        st.lists(
            st.tuples(st.lists(_finite, min_size=6, max_size=6), st.booleans()),
            min_size=1,
            max_size=5,
        ),
        st.lists(_finite, min_size=5, max_size=5),
    )
    def check(rows, times):
        n = len(rows)
        xyz = np.array([r if ok else [np.nan] * 6 for r, ok in rows], dtype=float)
        t = np.array((times * 2)[:n])
        status = ["ok" if ok else "no_vertices" for _, ok in rows]
        t = np.sort(t)
        write_poses(d / "p.csv", t, xyz, status, frames=list(range(n)))
        back = read_poses(d / "p.csv")
        np.testing.assert_allclose(back.xyz_euler_deg, xyz, rtol=0, atol=1e-9)
        np.testing.assert_allclose(back.times_s, t, rtol=0, atol=1e-12)
        assert back.status == status

    check()


def test_mechanism_round_trip_property(tmp_path_factory):
    from dockpose.vision.mechanism import Mechanism, Petal, petal_outline_mm

    d = tmp_path_factory.mktemp("mech")

    @settings(max_examples=25, deadline=None)
    @given(
        st.floats(-np.pi, np.pi),
        st.floats(50, 500),
        st.floats(0.5, 30),
        st.floats(-0.7, 0.7),
    )
    def check(az, r, w, lean):
        m = Mechanism("m", [Petal("X1", petal_outline_mm(az, 1.0, r, lean_rad=lean), w)])
        vf.write_mechanism(d / "m.yaml", m)
        back = vf.read_mechanism(d / "m.yaml")
        np.testing.assert_array_equal(back.petals[0].outline_mm, m.petals[0].outline_mm)
        assert back.petals[0].bar_width_mm == w

    check()
