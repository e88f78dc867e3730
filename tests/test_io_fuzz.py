"""Fuzz every reader with mutated valid files: a valid result or a one-line InputError.

Each reader gets a small valid file written by dockpose's own writer, then
hypothesis mutates its bytes: truncations, byte flips, inserted bytes, deleted,
duplicated or swapped lines, numbers replaced by huge, tiny or non-finite
values, other text encodings.  The reader must either return (the file may
still be valid) or raise :class:`InputError` whose message is one short line
that names the file; any other exception is a bug (a traceback for a user).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dockpose.configs import config_path
from dockpose.errors import InputError
from dockpose.geometry.transforms import Pose
from dockpose.io import vision_files as vf
from dockpose.io.layout_files import read_tracker_csv, write_tracker_csv
from dockpose.io.points_csv import read_points_csv, write_points_csv
from dockpose.io.poses_csv import read_poses, read_truth, write_poses, write_truth
from dockpose.io.tum import read_tum, write_tum
from dockpose.io.wmps_files import read_body, read_events, read_network, write_events
from dockpose.vision.camera import Camera
from dockpose.vision.mechanism import default_active
from dockpose.wmps.body_calibration import TrackerData
from dockpose.wmps.observations import EventTable

EXAMPLES = 250
MAX_MESSAGE = 300
_NUMBER = re.compile(rb"-?\d+(\.\d+)?(e[+-]?\d+)?")
_WEIRD = [b"1e300", b"-1e300", b"1e-300", b"nan", b"inf", b"-inf", b"1e5", b"", b"0x1f", b"1,5"]


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """``data`` with one to three random mutations."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["cut", "flip", "insert", "line", "number", "encode"]))
        n = len(out)
        if kind == "cut" and n:
            out = out[: draw(st.integers(0, n - 1))]
        elif kind == "flip" and n:
            i = draw(st.integers(0, n - 1))
            out[i] = draw(st.integers(0, 255))
        elif kind == "insert":
            i = draw(st.integers(0, n))
            out[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif kind == "line":
            lines = bytes(out).split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            j = draw(st.integers(0, len(lines) - 1))
            op = draw(st.sampled_from(["drop", "dup", "swap"]))
            if op == "drop":
                del lines[i]
            elif op == "dup":
                lines.insert(i, lines[j])
            else:
                lines[i], lines[j] = lines[j], lines[i]
            out = bytearray(b"\n".join(lines))
        elif kind == "number":
            spans = [m.span() for m in _NUMBER.finditer(bytes(out))]
            if spans:
                a, b = spans[draw(st.integers(0, len(spans) - 1))]
                out[a:b] = draw(st.sampled_from(_WEIRD))
        elif kind == "encode":
            text = bytes(out).decode("utf-8", errors="replace") + " \u00e9\u4e2d"
            codec = draw(st.sampled_from(["utf-16", "latin-1", "cp1252", "utf-8-sig"]))
            out = bytearray(text.encode(codec, errors="replace"))
    return bytes(out)


def _check(reader, path, blob: bytes) -> None:
    path.write_bytes(blob)
    try:
        reader(path)
    except InputError as exc:
        msg = str(exc)
        assert "\n" not in msg, msg
        assert str(path) in msg, msg
        assert len(msg) <= MAX_MESSAGE + len(str(path)), msg


# ---------------------------------------------------------------- valid files


@pytest.fixture(scope="module")
def wmps_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("wmps_valid")
    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    body = read_body(config_path("wmps/agv_accuracy_body.yaml"))
    rng = np.random.default_rng(3)
    n = 30
    ev = EventTable(
        np.sort(rng.uniform(0.0, 0.2, n)),
        rng.integers(0, len(body.receiver_ids), n),
        rng.integers(0, len(net.ids), n),
        rng.integers(0, 3, n).astype(np.int8),
        body.receiver_ids,
        tuple(net.ids),
    )
    write_events(d / "events.csv", ev)
    write_events(d / "events.parquet", ev)
    return d, net, body


@pytest.fixture(scope="module")
def table_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("tables_valid")
    t = np.array([0.0, 0.05, 0.1, 0.15])
    rows = np.array([[1.0, 2, 3, 0.1, 0.2, 0.3]] * 4) + np.arange(4)[:, None]
    write_truth(d / "truth.csv", t, rows, frames=[0, 1, 2, 3])
    rows_p = rows.copy()
    rows_p[2] = np.nan
    write_poses(d / "poses.csv", t, rows_p, ["ok", "ok", "no_data", "ok"], {"rms_mm": t})
    q = np.tile([1.0, 0, 0, 0], (4, 1))
    write_tum(d / "poses.tum", t, rows[:, :3], q)
    write_tracker_csv(
        d / "tracker.csv",
        TrackerData(
            ("S1", "S2"),
            ("R1", "R2"),
            np.array([0, 0, 1, 1]),
            np.array([0, 1, 0, 1]),
            rows[:, :3] * 100,
            np.full(4, 0.01),
        ),
    )
    status = np.array([["ok", "too_few_planes"], ["ok", "ok"]], dtype=object)
    write_points_csv(
        d / "points.csv",
        [0.0, 0.05],
        ["R1", "R2"],
        np.ones((2, 2, 3)),
        np.full((2, 2, 3), 0.01),
        np.full((2, 2), 0.002),
        np.full((2, 2), 4),
        np.full((2, 2), 2),
        status,
    )
    return d


@pytest.fixture(scope="module")
def vision_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("vision_valid")
    vf.write_camera(d / "camera.yaml", Camera.paper_default())
    vf.write_mechanism(d / "mech.yaml", default_active())
    imgs = []
    for i in range(2):
        vf.write_image(d / f"f{i}.png", np.full((4, 4), 10 * i, np.uint8))
        imgs.append(d / f"f{i}.png")
    p = [Pose.from_euler_deg([0, 0, 70 + i], [0, 0, 0]) for i in range(2)]
    vf.write_frames(d / "frames.csv", [0, 1], [0.0, 0.1], imgs, p, p)
    return d


# ---------------------------------------------------------------- one test per reader

_SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)


def _fuzz(reader, valid_path, target):
    data = valid_path.read_bytes()

    @_SETTINGS
    @given(mutated(data))
    def run(blob):
        _check(reader, target, blob)

    run()


@pytest.mark.parametrize("name", ["events.csv", "events.parquet"])
def test_fuzz_events(wmps_files, name):
    d, net, body = wmps_files
    _fuzz(lambda p: read_events(p, net, body), d / name, d / f"fuzz_{name}")
    _fuzz(lambda p: read_events(p, net, body, skip_bad_rows=True), d / name, d / f"fz2_{name}")


@pytest.mark.parametrize(
    ("reader", "name"),
    [(read_network, "wmps/accuracy_8x8_network.yaml"), (read_body, "wmps/agv_accuracy_body.yaml")],
)
def test_fuzz_network_and_body(tmp_path, reader, name):
    _fuzz(reader, config_path(name), tmp_path / "f.yaml")


@pytest.mark.parametrize(
    ("reader", "name"),
    [
        (read_truth, "truth.csv"),
        (read_poses, "poses.csv"),
        (read_tum, "poses.tum"),
        (read_tracker_csv, "tracker.csv"),
        (read_points_csv, "points.csv"),
    ],
)
def test_fuzz_tables(table_files, tmp_path, reader, name):
    _fuzz(reader, table_files / name, tmp_path / name)


@pytest.mark.parametrize(
    ("reader", "name"),
    [
        (vf.read_camera, "camera.yaml"),
        (vf.read_mechanism, "mech.yaml"),
        (vf.read_frames, "frames.csv"),
        (vf.read_image, "f1.png"),
    ],
)
def test_fuzz_vision(vision_files, reader, name):
    _fuzz(reader, vision_files / name, vision_files / f"fuzz_{name}")
