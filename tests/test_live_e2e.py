"""End to end on 127.0.0.1: replay of experiment 2 -> dockpose wmps live -> docking controller.

Three real processes, as a lab would run them: the replay (the stand-in for the
receiver hub) sends a short simulated docking approach of paper 000 5.2 as UDP
datagrams, the live service solves and publishes the tracker pose, the example
controller issues the docking command at 0.45 m.  Then the recording made by
the live service is solved again offline and must give the published poses
bit for bit.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "src" / "dockpose" / "configs" / "wmps"
START_M = 0.62  # a short approach: 0.17 m to the docking distance at 30 mm/s


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_line(proc, text: str, timeout_s: float) -> str:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        line = proc.stderr.readline()
        if text in line:
            return line
        if proc.poll() is not None:
            break
    raise AssertionError(f"no '{text}' from the live service")


def _stop(*procs):
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


def test_replay_live_controller_docks_at_045_m(tmp_path):
    from dockpose.cli.wmps_live import docking_events
    from dockpose.io.wmps_files import write_events

    events = docking_events(START_M, seed=3)
    write_events(tmp_path / "events.parquet", events)
    udp, tcp = free_port(), free_port(socket.SOCK_STREAM)
    py = [sys.executable, "-m", "dockpose"]
    live = subprocess.Popen(
        [
            *py,
            "wmps",
            "live",
            "--network",
            str(CONFIGS / "table1_roof_network.yaml"),
            "--body",
            f"tracker={CONFIGS / 'table3_body.yaml'}",
            "--listen",
            f"udp://127.0.0.1:{udp}",
            "--publish",
            f"tcp://127.0.0.1:{tcp}",
            "--rate",
            "5",
            "--record",
            str(tmp_path / "rec"),
            "--exit-on-end",
            "--duration",
            "90",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    ctrl = replay = None
    try:
        _wait_for_line(live, "listening on", 60)
        ctrl = subprocess.Popen(
            [
                sys.executable,
                str(ROOT / "examples" / "docking_controller.py"),
                f"tcp://127.0.0.1:{tcp}",
                "--timeout",
                "80",
                "--stale",
                "1.0",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(1.0)  # the subscription is up before the first pose
        replay = subprocess.run(
            [
                *py,
                "wmps",
                "replay",
                str(tmp_path / "events.parquet"),
                "--end",
                "7.0",
                "--to",
                f"udp://127.0.0.1:{udp}",
                "--speed",
                "1",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert replay.returncode == 0, replay.stderr
        out, err = ctrl.communicate(timeout=30)
        assert ctrl.returncode == 0, out + err
        live_out, live_err = live.communicate(timeout=30)
        assert live.returncode == 0, live_err
    finally:
        _stop(*(p for p in (live, ctrl) if p is not None))
    dock = [ln for ln in out.splitlines() if ln.startswith("DOCK")]
    assert len(dock) == 1, out
    fields = dict(kv.split("=") for kv in dock[0].split()[1:])
    t_dock, d_meas = float(fields["t_valid_s"]), float(fields["distance_mm"])
    assert d_meas <= 450.0
    # the command came at the right place: the measured distance agrees with the
    # truth (sub-mm), and it came no later than the service's lag bound (0.5 s)
    # plus two nodes of travel at 30 mm/s (a loaded machine publishes epochs late)
    from dockpose.experiments.docking import docking_trajectory

    traj, target = docking_trajectory(START_M * 1000.0)
    _, t_true = traj.pose_at(np.array([t_dock]))
    d_true = float(np.linalg.norm((t_true[0] - target.t_mm) @ target.R))
    assert abs(d_true - d_meas) < 2.0, (d_true, d_meas)
    assert 450.0 - 30.0 * (0.5 + 2 / 5) - 2.0 <= d_true <= 452.0, d_true
    assert "poses:" in live_out  # the one summary line

    # the recording solves again offline to the same poses, bit for bit
    from dockpose.io.live_record import read_recording
    from dockpose.stream.wmps_live import resolve_recording

    rec = read_recording(tmp_path / "rec")
    again = {(r.body, round(r.t_node_s, 9)): r for r in resolve_recording(rec)}
    m = rec.messages.to_pydict()
    n_ok = 0
    for i, kind in enumerate(m["kind"]):
        if kind != "pose" or m["status"][i] != "ok":
            continue
        r = again[(m["stream"][i], round(m["t_valid_s"][i], 9))]
        assert str(r.status) == "ok"
        assert [m[c][i] for c in ("x_mm", "y_mm", "z_mm")] == r.t_mm.tolist()
        n_ok += 1
    assert n_ok >= 5  # (how many of the 5 Hz epochs were ok depends on the machine's load)


def test_ctrl_c_stops_the_live_service_cleanly_with_its_summary_line(tmp_path):
    import signal

    udp, tcp = free_port(), free_port(socket.SOCK_STREAM)
    live = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dockpose",
            "wmps",
            "live",
            "--network",
            str(CONFIGS / "table1_roof_network.yaml"),
            "--body",
            str(CONFIGS / "table3_body.yaml"),
            "--listen",
            f"udp://127.0.0.1:{udp}",
            "--publish",
            f"tcp://127.0.0.1:{tcp}",
            "--record",
            str(tmp_path / "rec"),
            "--duration",
            "60",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_line(live, "listening on", 60)
        time.sleep(0.5)
        live.send_signal(signal.SIGINT)
        out, err = live.communicate(timeout=20)
    finally:
        _stop(live)
    assert live.returncode == 0, err
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("poses: none; heartbeats")
    from dockpose.io.live_record import read_recording

    rec = read_recording(tmp_path / "rec")  # closed properly: readable
    assert "end" in rec.messages.column("kind").to_pylist()


def test_wmps_live_logs_transmitters_receivers_and_poses_to_rerun(tmp_path):
    import pytest

    pytest.importorskip("rerun")
    from dockpose.cli.wmps_live import docking_events
    from dockpose.io.wmps_files import write_events
    from tests.test_viewer import _entities

    write_events(tmp_path / "events.parquet", docking_events(START_M, seed=5))
    udp, tcp = free_port(), free_port(socket.SOCK_STREAM)
    rrd = tmp_path / "live.rrd"
    py = [sys.executable, "-m", "dockpose"]
    live = subprocess.Popen(
        [*py, "wmps", "live", "--network", str(CONFIGS / "table1_roof_network.yaml")]
        + ["--body", f"tracker={CONFIGS / 'table3_body.yaml'}", "--rate", "5"]
        + ["--listen", f"udp://127.0.0.1:{udp}", "--publish", f"tcp://127.0.0.1:{tcp}"]
        + ["--rerun", str(rrd), "--exit-on-end", "--duration", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_line(live, "listening on", 60)
        replay = subprocess.run(
            [*py, "wmps", "replay", str(tmp_path / "events.parquet"), "--end", "2.0"]
            + ["--to", f"udp://127.0.0.1:{udp}", "--speed", "max"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert replay.returncode == 0, replay.stderr
        out, err = live.communicate(timeout=60)
    finally:
        _stop(live)
    assert live.returncode == 0, err
    assert "ok" in out  # some epochs solved (the summary line counts them)
    ent = _entities(rrd)
    assert "Points3D:labels" in ent["/world/transmitters"]
    assert "Points3D:positions" in ent["/world/tracker/points"]
    assert "Transform3D:translation" in ent["/world/tracker"]
