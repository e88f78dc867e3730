"""CLI of the live stream: stream record / echo against a real publisher, bad arguments."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from dockpose.configs import config_path
from dockpose.status import Status
from dockpose.stream.messages import PoseMessage, Quality, pose_fields
from dockpose.stream.transport import PosePublisher
from tests.conftest import run_cli

NET = str(config_path("wmps/table1_roof_network.yaml"))
BODY = str(config_path("wmps/table3_body.yaml"))


def _subscriber_monitor(pub):
    """A monitor of ``pub``'s handshakes, made before any subscriber connects."""
    import zmq

    return pub.sock.get_monitor_socket(zmq.EVENT_HANDSHAKE_SUCCEEDED)


def _wait_for_subscriber(pub, mon, timeout_s=30.0):
    """Block until a subscriber has connected (ZeroMQ handshake), plus its SUBSCRIBE."""
    from zmq.utils.monitor import recv_monitor_message

    try:
        if mon.poll(int(timeout_s * 1000)):
            recv_monitor_message(mon)
    finally:
        pub.sock.disable_monitor()
        mon.close(0)
    time.sleep(0.3)  # the subscription message follows the handshake


def _publish_run(pub, mon, n=12):
    """n messages on stream 'tracker' (every third not ok, one heartbeat), then end."""
    _wait_for_subscriber(pub, mon)
    seq = 0
    for k in range(n):
        t = 1.0 + 0.05 * k
        if k % 3 == 2:
            msg = PoseMessage("pose", "tracker", seq, t, time.time(), Status.TOO_FEW_CONSTRAINTS)
        else:
            R = np.eye(3)
            f = pose_fields(R, [1000.0 + k, 2000.0, 3000.0], np.eye(6) * 0.04)
            msg = PoseMessage(
                "pose", "tracker", seq, t, time.time(), Status.OK, quality=Quality(30, 1, 0.1), **f
            )
        pub.publish(msg)
        seq += 1
        if k == 5:
            seq += 2  # two messages lost on the way: a gap
        time.sleep(0.01)
    pub.publish(PoseMessage("heartbeat", "tracker", seq, 1.6, time.time(), Status.NO_DATA))
    pub.publish(PoseMessage("end", "tracker", seq + 1, 1.6, time.time(), Status.NO_DATA))


def test_stream_record_writes_the_poses_file_and_tum(tmp_path, capsys):
    from dockpose.io.poses_csv import read_poses

    pub = PosePublisher("tcp://127.0.0.1:*")
    th = threading.Thread(target=_publish_run, args=(pub, _subscriber_monitor(pub), 12))
    th.start()
    try:
        out, tum = tmp_path / "p.csv", tmp_path / "p.tum"
        code, text, err = run_cli(
            [
                "stream",
                "record",
                pub.address,
                "--out",
                str(out),
                "--tum",
                str(tum),
                "--timeout",
                "20",
            ],
            capsys,
        )
    finally:
        th.join(timeout=20)
        pub.close()
    assert code == 0, err
    assert "gaps 1 (2 messages missing)" in text and "heartbeats 1" in text
    table = read_poses(out)
    assert len(table.times_s) == 12
    assert list(table.status).count("ok") == 8
    ok = np.asarray(table.status) == "ok"
    assert np.allclose(table.xyz_euler_deg[ok][:, 0], [1000 + k for k in range(12) if k % 3 != 2])
    assert np.all(np.isnan(table.xyz_euler_deg[~ok]))
    lines = [ln for ln in tum.read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(lines) == 8 and abs(float(lines[0].split()[1]) - 1.0) < 1e-12  # metres


def test_stream_echo_plain_prints_each_message_and_a_summary(capsys):
    pub = PosePublisher("tcp://127.0.0.1:*")
    th = threading.Thread(target=_publish_run, args=(pub, _subscriber_monitor(pub), 6))
    th.start()
    try:
        code, text, err = run_cli(
            ["stream", "echo", pub.address, "--plain", "--timeout", "20"], capsys
        )
    finally:
        th.join(timeout=20)
        pub.close()
    assert code == 0, err
    assert "too_few_constraints" in text and "poses: ok 4, too_few_constraints 2" in text


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--listen", "tcp://127.0.0.1:5", "--publish", "tcp://127.0.0.1:*"], "udp://HOST:PORT"),
        (["--listen", "udp://127.0.0.1:0", "--publish", "nonsense"], "tcp://HOST:PORT"),
        (
            ["--listen", "udp://127.0.0.1:0", "--publish", "tcp://127.0.0.1:*", "--rate", "0"],
            "--rate",
        ),
        (
            ["--listen", "udp://127.0.0.1:0", "--publish", "tcp://127.0.0.1:*", "--latency", "-1"],
            "--latency",
        ),
    ],
)
def test_wmps_live_refuses_bad_arguments(args, words, capsys):
    code, _, err = run_cli(["wmps", "live", "--network", NET, "--body", BODY, *args], capsys)
    assert code == 1 and words in err


def test_wmps_live_refuses_one_receiver_in_two_bodies(capsys):
    code, _, err = run_cli(
        [
            "wmps",
            "live",
            "--network",
            NET,
            "--body",
            f"a={BODY}",
            "--body",
            f"b={BODY}",
            "--listen",
            "udp://127.0.0.1:0",
            "--publish",
            "tcp://127.0.0.1:*",
        ],
        capsys,
    )
    assert code == 1 and "is in two bodies" in err


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--to", "udp://127.0.0.1:9"], "EVENTS file or --experiment"),
        (["--to", "udp://127.0.0.1:9", "--experiment", "docking", "--speed", "0"], "--speed"),
        (["--to", "udp://127.0.0.1:9", "--experiment", "docking", "--loss", "2"], "[0, 1]"),
        (["--to", "127.0.0.1:9", "--experiment", "docking"], "udp://HOST:PORT"),
    ],
)
def test_wmps_replay_refuses_bad_arguments(args, words, capsys):
    code, _, err = run_cli(["wmps", "replay", *args], capsys)
    assert code == 1 and words in err


def test_wmps_replay_sends_a_file_to_a_socket(tmp_path, capsys):
    from dockpose.cli.wmps_live import docking_events
    from dockpose.io.wmps_files import write_events
    from dockpose.stream.transport import UdpEventReceiver

    write_events(tmp_path / "e.csv", docking_events(0.6, seed=2).select(slice(0, 500)))
    rx = UdpEventReceiver("udp://127.0.0.1:0")
    try:
        code, text, err = run_cli(
            [
                "wmps",
                "replay",
                str(tmp_path / "e.csv"),
                "--to",
                rx.address,
                "--speed",
                "max",
                "--duplicate",
                "0.1",
                "--seed",
                "4",
            ],
            capsys,
        )
        got = []
        for _ in range(100):
            items = rx.receive(timeout_s=0.2)
            if not items:
                break
            got += items
    finally:
        rx.close()
    assert code == 0, err
    n_events = sum(len(dg) for dg, _, _ in got)
    assert n_events == 500 and "replayed 500 events" in text
    assert rx.dropped["duplicate"] > 0 and got[-1][0].end
