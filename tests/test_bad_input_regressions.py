"""Bad input found by a new user (issue 13): each case ends in one line naming the file, exit 1.

And the same rules on both chains: header-only files refused, time order checked,
missing output folders created, an output that cannot be written named as such.
"""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.configs import config_path
from dockpose.io.wmps_files import read_body, read_events, read_network
from tests.conftest import run_cli

BINARY = bytes(range(256)) * 2
CAM = str(config_path("vision/paper_camera.yaml"))


def _one_line_error(code, err, name):
    assert code == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert name in lines[0], err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim13")
    from dockpose.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["wmps", "simulate", "--duration", "1", "--pose", "1200,-800,600,2,-3,40",
              "--out", str(d)])  # fmt: skip
    assert exc.value.code == 0
    return d


def _solve(d, events, out, capsys, *more):
    return run_cli(
        ["wmps", "solve", "--network", str(d / "network.yaml"), "--body", str(d / "body.yaml"),
         "--events", str(events), "--out", str(out), *more],
        capsys,
    )  # fmt: skip


@pytest.mark.parametrize("option", ["--camera", "--active", "--poses"])
def test_binary_vision_inputs_are_one_line(tmp_path, capsys, option):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(BINARY)
    args = ["vision", "render", "--out", str(tmp_path / "r"), option, str(bad)]
    if option != "--poses":
        args += ["--grid", "table3", "--limit", "1"]
    msg = _one_line_error(*run_cli(args, capsys)[::2], "bad.yaml")
    assert "UTF-8" in msg or "text" in msg
    assert len(msg) < 200


def test_binary_frames_and_truth(tmp_path, capsys):
    bad = tmp_path / "frames.csv"
    bad.write_bytes(b"frame,time_s\n" + BINARY)
    args = ["vision", "measure", "--camera", CAM, "--active",
            str(config_path("vision/default_active.yaml")), "--passive",
            str(config_path("vision/default_passive.yaml")), "--frames", str(bad),
            "--out", str(tmp_path / "p.csv")]  # fmt: skip
    _one_line_error(*run_cli(args, capsys)[::2], "frames.csv")
    truth = tmp_path / "truth.csv"
    truth.write_bytes(BINARY)
    args = ["evaluate", "--truth", str(truth), "--poses", str(truth)]
    _one_line_error(*run_cli(args, capsys)[::2], "truth.csv")


def test_header_only_and_unordered_frames_refused_like_wmps(tmp_path):
    from dockpose.errors import InputError
    from dockpose.io.vision_files import FRAMES_COLUMNS, read_frames

    head = ",".join(FRAMES_COLUMNS) + "\n"
    (tmp_path / "h.csv").write_text(head)
    with pytest.raises(InputError, match="header but no rows"):
        read_frames(tmp_path / "h.csv")
    row = "{f},{t},x.png" + ",0" * 12 + "\n"
    (tmp_path / "x.png").write_bytes(b"")
    (tmp_path / "o.csv").write_text(head + row.format(f=0, t=0.2) + row.format(f=1, t=0.1))
    with pytest.raises(InputError, match="line 3.*strictly increasing"):
        read_frames(tmp_path / "o.csv")


def test_vision_yaml_errors_carry_the_line(tmp_path):
    from dockpose.errors import InputError
    from dockpose.io.vision_files import read_camera

    text = config_path("vision/paper_camera.yaml").read_text()
    text = text.replace("translation: [0.0, 0.0, 400.0]", "translation: [0.0, 0.0]")
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(InputError) as exc:
        read_camera(tmp_path / "c.yaml")
    assert exc.value.line is not None and "A_home2C.translation" in str(exc.value)


def test_events_header_with_spaces_and_huge_times(sim, tmp_path, capsys):
    net, body = read_network(sim / "network.yaml"), read_body(sim / "body.yaml")
    lines = (sim / "events.csv").read_text().splitlines()
    spaced = tmp_path / "spaced.csv"
    spaced.write_text("time_s, receiver, transmitter, kind\n" + "\n".join(lines[1:]) + "\n")
    ev, _ = read_events(spaced, net, body)
    ref, _ = read_events(sim / "events.csv", net, body)
    np.testing.assert_array_equal(ev.times_s, ref.times_s)
    huge = tmp_path / "huge.csv"
    k = len(lines) // 2
    bad = lines[k].split(",")
    bad[0] = "1e300"
    huge.write_text("\n".join([*lines[:k], ",".join(bad), *lines[k + 1 :]]) + "\n")
    msg = _one_line_error(*_solve(sim, huge, tmp_path / "p.csv", capsys)[::2], "huge.csv")
    assert f"line {k + 1}" in msg
    code, out, err = _solve(sim, huge, tmp_path / "p.csv", capsys, "--skip-bad-rows")
    assert code == 0, err
    assert "1 bad rows skipped" in out + err


def test_binary_events_header_not_echoed(sim, tmp_path, capsys):
    bad = tmp_path / "events.csv"
    bad.write_bytes(BINARY)
    msg = _one_line_error(*_solve(sim, bad, tmp_path / "p.csv", capsys)[::2], "events.csv")
    assert len(msg) < 200


def test_receiver_far_outside_the_hall(sim, tmp_path, capsys):
    body = (sim / "body.yaml").read_text()
    first = body.index("position: [") + len("position: [")
    (tmp_path / "body.yaml").write_text(body[:first] + "1e300, " + body[first:].split(",", 1)[1])
    (tmp_path / "network.yaml").write_text((sim / "network.yaml").read_text())
    code, _, err = _solve(tmp_path, sim / "events.csv", tmp_path / "p.csv", capsys)
    msg = _one_line_error(code, err, "body.yaml")
    assert "line" in msg and "position" in msg
    assert "RuntimeWarning" not in err


def test_output_folders_same_rule_on_both_sides(sim, tmp_path, capsys):
    # missing folders are created ...
    code, _, err = _solve(sim, sim / "events.csv", tmp_path / "new" / "deep" / "p.csv", capsys)
    assert code == 0 and (tmp_path / "new" / "deep" / "p.csv").is_file(), err
    # ... a file in the way is named with its reason, not "no such directory"
    (tmp_path / "afile").write_text("x")
    code, _, err = _solve(sim, sim / "events.csv", tmp_path / "afile" / "p.csv", capsys)
    msg = _one_line_error(code, err, "afile")
    assert "no such directory" not in msg
    args = ["wmps", "simulate", "--duration", "1", "--pose", "0,0,0,0,0,0",
            "--out", str(tmp_path / "afile" / "sim")]  # fmt: skip
    _one_line_error(*run_cli(args, capsys)[::2], "afile")
    args = ["vision", "render", "--grid", "table3", "--limit", "1",
            "--out", str(tmp_path / "afile" / "r")]  # fmt: skip
    _one_line_error(*run_cli(args, capsys)[::2], "afile")


def test_check_writable_fails_early_and_creates_nothing(tmp_path):
    from dockpose.errors import InputError
    from dockpose.io.common import check_writable

    check_writable(tmp_path / "new" / "deep" / "p.csv")  # folders would be created later
    assert not (tmp_path / "new").exists()
    with pytest.raises(InputError, match="is a folder"):
        check_writable(tmp_path)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="afile is a file, not a folder"):
        check_writable(tmp_path / "afile" / "sub" / "p.csv")


def test_a_stray_late_event_time_is_refused_at_once(sim, tmp_path, capsys):
    """One event at 1e5 s after a 1 s recording: refused with its reason, not minutes of nodes."""
    lines = (sim / "events.csv").read_text().splitlines()
    t, rest = lines[-1].split(",", 1)
    bad = tmp_path / "events.csv"
    bad.write_text("\n".join([*lines, f"100000.000000000,{rest}"]) + "\n")
    code, _, err = _solve(sim, bad, tmp_path / "p.csv", capsys)
    msg = _one_line_error(code, err, "events.csv")
    assert "time_s" in msg and "--start/--end" in msg
    # the part before the stray stamp is still solvable, as the message says
    code, _, err = _solve(sim, bad, tmp_path / "p.csv", capsys, "--end", t)
    assert code == 0, err


def test_network_planes_beyond_a_labs_range_are_refused(tmp_path):
    """Plane coefficients of 1e300 overflowed the normalisation to NaN planes; now one line."""
    from dockpose.errors import InputError
    from dockpose.io.wmps_files import read_network

    path = tmp_path / "net.yaml"
    path.write_text(
        "transmitters:\n"
        "  - id: T1\n"
        "    speed_rev_s: 30\n"
        "    planes: [[0, 1e300, 0, 0], [1, 0, 0, 0]]\n"
        "    rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n"
        "    position: [0, 0, 0]\n"
    )
    with pytest.raises(InputError, match=r"planes"):
        read_network(path)
