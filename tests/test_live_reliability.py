"""The wMPS live service under faults, with real sockets on 127.0.0.1 (bounded in time).

Each test runs the service in a thread, replays a few seconds of a simulated
docking approach into it (the replay injects the fault), and checks that the
service kept running, counted what it dropped, and never published a pose as
ok that the data do not support: every ok pose lies within a few predicted
standard deviations of the truth, and the nodes whose data were missing are
published with a non-ok status.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from dockpose.configs import config_path
from dockpose.io.wmps_files import read_body, read_network
from dockpose.status import Status
from dockpose.stream import datagrams
from dockpose.stream.client import Gap, Subscription
from dockpose.stream.sources import Faults, replay_events
from dockpose.stream.transport import PosePublisher, UdpEventReceiver
from dockpose.stream.wmps_engine import WmpsLiveEngine, live_settings
from dockpose.stream.wmps_live import WmpsLiveService

RATE_HZ = 5.0
T_END_S = 3.6


@pytest.fixture(scope="module")
def scene():
    from dockpose.experiments.docking import docking_trajectory
    from dockpose.wmps.simulate import simulate_events

    net = read_network(config_path("wmps/table1_roof_network.yaml"))
    body = read_body(config_path("wmps/table3_body.yaml"))
    traj, _ = docking_trajectory(1500.0)
    sim = simulate_events(net, body, traj, 0.0, T_END_S, rng=np.random.default_rng(5))
    engine = WmpsLiveEngine(net, {"tracker": body}, RATE_HZ, live_settings())
    engine.add_event_table(sim.events)
    engine.solve("tracker", 1.0)  # loads the compiled kernels before any timing matters
    return net, body, traj, sim.events


class Run:
    """A live service on loopback ports, in a thread, with every message kept."""

    def __init__(self, net, body, max_lag_s=5.0, hwm=1000):
        self.engine = WmpsLiveEngine(net, {"tracker": body}, RATE_HZ, live_settings())
        self.receiver = UdpEventReceiver("udp://127.0.0.1:0")
        self.publisher = PosePublisher("tcp://127.0.0.1:*", hwm=hwm)
        self.messages = []
        self.service = WmpsLiveService(
            self.engine,
            self.receiver,
            self.publisher,
            max_lag_s=max_lag_s,
            on_message=self.messages.append,
        )
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.summary = None

    def _run(self):
        self.summary = self.service.run(stop=self.stop, duration_s=60)

    def __enter__(self):
        self.thread.start()
        return self

    def replay(self, events, **kw):
        return replay_events(events, self.receiver.address, speed=kw.pop("speed", 3.0), **kw)

    def settle(self, last_event_s, quiet_s=0.3, limit_s=30.0):
        """Wait until the service has read up to ``last_event_s`` and published it all."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < limit_s:
            if self.engine.data_clock_s >= last_event_s - 1e-9:
                break
            time.sleep(0.05)
        while time.monotonic() - t0 < limit_s:
            n = sum(m.kind == "pose" for m in self.messages)
            time.sleep(quiet_s)
            if sum(m.kind == "pose" for m in self.messages) == n:
                return

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=20)
        assert not self.thread.is_alive()
        self.receiver.close()
        self.publisher.close()

    def poses(self):
        return [m for m in self.messages if m.kind == "pose"]


def assert_ok_poses_supported(msgs, traj, k_sigma=6.0, floor_mm=0.05):
    """Every ok pose within k sigma (predicted, per axis) of the truth, plus a small floor."""
    n = 0
    for m in msgs:
        assert m.kind in ("pose", "heartbeat", "end")
        if not m.ok:
            assert m.t_mm is None and m.cov is None
            continue
        _, t_true = traj.pose_at(np.array([m.t_valid_s]))
        sd = np.sqrt(np.diag(m.cov_6x6())[:3])
        err = np.abs(np.asarray(m.t_mm) - t_true[0])
        assert np.all(err <= k_sigma * sd + floor_mm), (m.t_valid_s, err, sd)
        n += 1
    return n


def assert_sequence_contiguous(msgs):
    seqs = [m.seq for m in msgs if m.stream == "tracker"]
    assert seqs == list(range(len(seqs)))


def test_loss_and_bursts_are_counted_and_never_give_an_unsupported_pose(scene):
    net, body, traj, events = scene
    with Run(net, body) as run:
        counts = run.replay(events, faults=Faults(loss=0.01, burst_ms=50, bursts_per_s=2), seed=3)
        run.settle(events.times_s[-1] - 0.1)
    assert counts["lost"] > 0 and counts["burst_lost"] > 0
    lost = run.summary["dropped"].get("lost", 0)
    sent_missing = counts["lost"] + counts["burst_lost"]
    assert lost == sent_missing  # every lost datagram seen as a sequence gap
    n_ok = assert_ok_poses_supported(run.messages, traj)
    assert n_ok >= 0.8 * len(run.poses())
    assert any(m.quality.n_input_gaps > 0 for m in run.poses())
    assert_sequence_contiguous(run.messages)


def test_duplicates_and_reordering_are_dropped_or_restored(scene):
    net, body, traj, events = scene
    with Run(net, body) as run:
        counts = run.replay(events, faults=Faults(duplicate=0.05, reorder=0.05), seed=4)
        run.settle(events.times_s[-1] - 0.1)
    assert run.receiver.dropped["duplicate"] == counts["duplicated"] > 0
    assert 0 < run.summary["reordered"] <= counts["reordered"]  # a held one may still be in order
    assert run.summary["dropped"].get("lost", 0) == 0
    n_ok = assert_ok_poses_supported(run.messages, traj)
    assert n_ok >= 0.9 * len(run.poses())


def test_malformed_and_truncated_datagrams_are_counted_and_the_service_goes_on(scene):
    net, body, traj, events = scene
    rng = np.random.default_rng(21)
    junk = [rng.bytes(int(n)) for n in rng.integers(0, 300, 80)]
    good = datagrams.encode(9, 1, 0, [1.0, 1.1], ["R1", "R2"], ["T1", "T2"], [0, 1])
    junk += [good[: int(c)] for c in rng.integers(0, len(good) - 1, 40)]
    with Run(net, body) as run:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host, port = run.receiver.address[6:].rsplit(":", 1)

        def spray():
            for j in junk:  # bounded: 120 datagrams, 5 ms apart
                sock.sendto(j, (host, int(port)))
                time.sleep(0.005)

        th = threading.Thread(target=spray)
        th.start()
        run.replay(events, seed=5)
        th.join(timeout=10)
        sock.close()
        run.settle(events.times_s[-1] - 0.1)
    dropped = run.receiver.dropped
    assert sum(dropped[r] for r in datagrams.DROP_REASONS) == len(junk)
    assert dropped["truncated"] >= 40
    assert assert_ok_poses_supported(run.messages, traj) >= 0.9 * len(run.poses())


def test_a_transmitter_stopping_and_syncs_lost_for_half_a_second(scene):
    net, body, traj, events = scene
    t = events.times_s
    t7 = list(net.ids).index(net.ids[0])
    is_sync = events.kind == 0
    keep = ~(is_sync & (t >= 2.0) & (t < 2.5))  # every sync lost for 0.5 s
    keep &= ~((events.transmitter_index == t7) & (t >= 1.5))  # one transmitter stops
    with Run(net, body) as run:
        run.replay(events.select(keep), seed=6)
        run.settle(events.times_s[keep][-1])
    poses = run.poses()
    assert assert_ok_poses_supported(run.messages, traj) >= 5
    # a node whose causal window (0.3 s before it) lies inside the sync outage
    # has no timed hit: it must not be ok
    blind = [m for m in poses if 2.3 + 0.04 <= m.t_valid_s < 2.5]
    assert blind and all(not m.ok for m in blind)
    assert any(m.ok for m in poses if m.t_valid_s > 2.9)  # and it recovers


def test_sender_restart_with_a_new_sequence(scene):
    net, body, traj, events = scene
    first = events.select(events.times_s < 2.0)
    with Run(net, body) as run:
        run.replay(first, seed=7, session=111)
        run.settle(first.times_s[-1])
        n_before = len(run.poses())
        run.replay(events, seed=8, session=222)
        run.settle(events.times_s[-1])
    assert run.summary["restarts"] == 1
    after = run.poses()[n_before:]
    assert after and sum(m.ok for m in after) >= 0.8 * len(after)
    assert_ok_poses_supported(run.messages, traj)
    assert_sequence_contiguous(run.messages)  # the output stream has no gap


def test_silence_gives_heartbeats_and_no_pose(scene):
    net, body, traj, events = scene
    part = events.select(events.times_s < 1.6)
    with Run(net, body) as run:
        run.replay(part, seed=9)
        run.settle(part.times_s[-1])
        n = len(run.messages)
        time.sleep(1.0)
        quiet = run.messages[n:]
    assert quiet and all(m.kind == "heartbeat" and m.status is Status.NO_DATA for m in quiet)
    assert all(m.t_valid_s <= 1.6 for m in quiet)


def test_slow_subscriber_never_blocks_the_publisher_and_sees_its_gaps():
    from dockpose.stream.messages import PoseMessage

    pub = PosePublisher("tcp://127.0.0.1:*", hwm=10)
    slow = Subscription(pub.address, rcvhwm=10)
    try:
        time.sleep(0.3)  # the subscription is up
        n = 20000  # far more than the queues and the loopback TCP buffers hold

        def flood():
            for k in range(n):
                pub.publish(PoseMessage("heartbeat", "tracker", k, float(k), 0.0, "no_data"))

        th = threading.Thread(target=flood, daemon=True)
        th.start()
        th.join(timeout=60)
        blocked = th.is_alive()
        got = []
        for _ in range(n):
            item = slow.receive(timeout_s=0.3)
            if item is None:
                break
            got.append(item)
    finally:
        slow.close()
        pub.close()
    assert not blocked  # publishing never waited for the reader
    n_msgs = sum(not isinstance(i, Gap) for i in got)
    assert slow.counts["gaps"] >= 1 and n_msgs + slow.counts["missing"] <= n
    assert sum(isinstance(i, Gap) for i in got) == slow.counts["gaps"]
    assert n_msgs < n  # the reader lost messages at its high-water mark ...
    # ... and what it does get is in publishing order, each gap where numbers jump (which
    # messages a full queue drops depends on the scheduling, so no claim on which ones)
    seqs = [i.seq for i in got if not isinstance(i, Gap)]
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))
    assert sum(b - a - 1 for a, b in zip(seqs, seqs[1:], strict=False)) <= slow.counts["missing"]


def test_a_faulted_live_run_solves_again_offline_bit_for_bit(scene, tmp_path):
    """Loss, bursts, duplicates and reordering: the recording re-solves to every ok pose."""
    from dockpose.io.live_record import LiveRecorder, read_recording
    from dockpose.stream.wmps_engine import DEFAULT_GUARD_S
    from dockpose.stream.wmps_live import resolve_recording

    net, body, traj, events = scene
    with Run(net, body) as run:
        run.service.recorder = LiveRecorder(
            tmp_path / "rec",
            config_path("wmps/table1_roof_network.yaml"),
            {"tracker": config_path("wmps/table3_body.yaml")},
            {"rate_hz": RATE_HZ, "mode": "motion", "latency_s": 0.0, "guard_s": DEFAULT_GUARD_S},
        )
        faults = Faults(loss=0.02, burst_ms=30, bursts_per_s=1, duplicate=0.02, reorder=0.05)
        counts = run.replay(events, faults=faults, seed=11)
        run.settle(events.times_s[-1] - 0.1)
    assert counts["lost"] > 0 and counts["reordered"] > 0
    again = {round(r.t_node_s, 9): r for r in resolve_recording(read_recording(tmp_path / "rec"))}
    n_ok = 0
    for m in run.poses():
        r = again[round(m.t_valid_s, 9)]
        assert str(r.status) == str(m.status)
        if m.ok:
            assert r.t_mm.tolist() == list(m.t_mm)
            n_ok += 1
    assert n_ok >= 0.7 * len(run.poses())
