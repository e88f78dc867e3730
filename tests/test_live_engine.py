"""The incremental wMPS engine is the batch pipeline fed one node at a time."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.configs import config_path
from dockpose.errors import InputError
from dockpose.io.wmps_files import read_body, read_network
from dockpose.status import Status
from dockpose.stream.wmps_engine import WmpsLiveEngine, live_settings
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.body import Body
from dockpose.wmps.pipeline import measure_poses

NET = read_network(config_path("wmps/table1_roof_network.yaml"))
BODY = read_body(config_path("wmps/table3_body.yaml"))


def _events(start_m, seed, seconds=2.0, body=BODY):
    from dockpose.experiments.docking import docking_trajectory
    from dockpose.wmps.simulate import simulate_events

    traj, _ = docking_trajectory(start_m * 1000.0)
    return simulate_events(NET, body, traj, 0.0, seconds, rng=np.random.default_rng(seed)).events


def _feed(engine, events, chunk=23):
    """Feed events in datagram-sized chunks; solve every node as it becomes ready."""
    out = []
    for a in range(0, len(events), chunk):
        engine.add_event_table(events.select(slice(a, a + chunk)))
        for t in engine.ready_nodes():
            out += [engine.solve(name, t) for name in engine.names]
    return out


@pytest.mark.parametrize(
    ("start_m", "seed", "mode", "latency_s"),
    [(1.0, 1, "motion", 0.0), (6.0, 2, "lagrange1", 0.0), (3.0, 7, "motion", 0.06)],
)
def test_live_nodes_equal_the_batch_pipeline_bit_for_bit(start_m, seed, mode, latency_s):
    ev = _events(start_m, seed)
    st = live_settings(mode, latency_s)
    eng = WmpsLiveEngine(NET, {"tracker": BODY}, 10.0, st)
    live = _feed(eng, ev)
    nodes = np.array([r.t_node_s for r in live])
    assert len(nodes) >= 14 and np.allclose(np.diff(nodes), 0.1)
    batch = measure_poses(hits_from_events(ev, NET), NET, BODY, nodes, st)
    assert [str(r.status) for r in live] == [str(s) for s in batch.status]
    ok = batch.ok
    assert ok.mean() > 0.9
    got = np.array([r.t_mm for r in live if r.status is Status.OK])
    assert np.array_equal(got, batch.t_mm[ok])
    cov = np.array([r.cov_user[:3, :3] for r in live if r.status is Status.OK])
    assert np.array_equal(cov, batch.cov[ok][:, :3, :3])


def test_two_bodies_on_one_network_each_equal_their_own_batch():
    b2 = Body([f"S_{r}" for r in BODY.receiver_ids], BODY.positions_bcs_mm)
    e1, e2 = _events(2.0, 3), _events(5.0, 4)
    # one stream of events: body 2's receiver indices shifted past body 1's
    from dockpose.wmps.observations import EventTable

    t = np.concatenate([e1.times_s, e2.times_s])
    order = np.argsort(t, kind="stable")
    rx = np.concatenate([e1.receiver_index, e2.receiver_index + len(BODY)])[order]
    merged = EventTable(
        t[order],
        rx,
        np.concatenate([e1.transmitter_index, e2.transmitter_index])[order],
        np.concatenate([e1.kind, e2.kind])[order],
        BODY.receiver_ids + b2.receiver_ids,
        tuple(NET.ids),
    )
    st = live_settings()
    eng = WmpsLiveEngine(NET, {"a": BODY, "b": b2}, 10.0, st)
    live = _feed(eng, merged)
    for name, _body, ev in (("a", BODY, e1), ("b", b2, e2)):
        rows = [r for r in live if r.body == name]
        nodes = np.array([r.t_node_s for r in rows])
        batch = measure_poses(hits_from_events(ev, NET), NET, BODY, nodes, st)
        assert [str(r.status) for r in rows] == [str(s) for s in batch.status]
        got = np.array([r.t_mm for r in rows if r.status is Status.OK])
        assert np.array_equal(got, batch.t_mm[batch.ok]) and batch.ok.mean() > 0.9


def test_receiver_ids_shared_by_two_bodies_are_refused():
    with pytest.raises(InputError, match="in two bodies"):
        WmpsLiveEngine(NET, {"a": BODY, "b": BODY}, 10.0, live_settings())


def test_unknown_ids_are_counted_and_the_buffer_stays_bounded():
    ev = _events(3.0, 5, seconds=6.0)
    eng = WmpsLiveEngine(NET, {"tracker": BODY}, 2.0, live_settings())
    n_bad = eng.add_events([0.1, 0.2], ["R1", "nobody"], ["T99", "T1"], [0, 0], 0.0)
    assert n_bad == 2 and eng.n_unknown_ids == 2
    sizes = []
    for a in range(0, len(ev), 200):
        eng.add_event_table(ev.select(slice(a, a + 200)))
        for t in eng.ready_nodes():
            eng.solve("tracker", t)
            sizes.append(eng.buffered_events())
    per_s = len(ev) / 6.0
    assert max(sizes[2:]) < per_s * (eng.lookback_s + eng.max_period_s + 0.6)


@pytest.mark.parametrize("seed", range(3))
def test_live_equals_batch_on_faulted_streams(seed):
    """Reflections, a silent transmitter, lost syncs, a blocked receiver, random datagram
    sizes: every node the live engine solves equals the batch pipeline's, bit for bit."""
    from dockpose.wmps import faults

    rng = np.random.default_rng(40 + seed)
    ev = _events(float(rng.uniform(1.0, 8.0)), 50 + seed, seconds=2.5)
    ev = faults.add_spurious_hits(ev, NET, float(rng.uniform(0.01, 0.1)), rng).events
    a = float(rng.uniform(0.5, 1.5))
    ev = faults.silence_transmitter(ev, int(rng.integers(len(NET))), a, a + 0.4).events
    a = float(rng.uniform(0.5, 1.5))
    ev = faults.drop_syncs(ev, a, a + 0.5).events
    a = float(rng.uniform(0.5, 1.5))
    ev = faults.block_receiver(ev, int(rng.integers(len(BODY))), a, a + 0.3).events
    st = live_settings("motion")
    eng = WmpsLiveEngine(NET, {"tracker": BODY}, 20.0, st)
    live = _feed(eng, ev, chunk=int(rng.integers(5, 60)))
    nodes = np.array([r.t_node_s for r in live])
    batch = measure_poses(hits_from_events(ev, NET), NET, BODY, nodes, st)
    statuses = [str(r.status) for r in live]
    assert statuses == [str(s) for s in batch.status]
    assert 0.3 < batch.ok.mean() < 1.0  # the sync loss leaves nodes unsolved
    got = np.array([r.t_mm for r in live if r.status is Status.OK])
    assert np.array_equal(got, batch.t_mm[batch.ok])
    R = np.array([r.R_body2gcs for r in live if r.status is Status.OK])
    assert np.array_equal(R, batch.R_body2gcs[batch.ok])
    assert eng.late_events() == 0


def test_skipped_nodes_keep_the_input_bounded_and_late_events_are_counted():
    ev = _events(3.0, 6, seconds=5.0)
    eng = WmpsLiveEngine(NET, {"tracker": BODY}, 20.0, live_settings())
    sizes = []
    for a in range(0, len(ev), 150):
        eng.add_event_table(ev.select(slice(a, a + 150)))
        for t in eng.ready_nodes():
            eng.skip("tracker", t)  # a service far behind publishes every node late
        sizes.append(eng.buffered_events())
    per_s = len(ev) / 5.0
    assert max(sizes[2:]) < per_s * (eng.lookback_s + eng.max_period_s + 0.6)
    assert eng.late_events() == 0
    # an event of a time already processed: dropped, counted, across a sender restart
    t_old = eng.streams[0].horizon_s - 0.05
    eng.add_events([t_old], [BODY.receiver_ids[0]], [NET.ids[0]], [1], 0.0)
    eng.skip("tracker", eng.node_time(eng.next_node_k))
    assert eng.late_events() == 1
    eng.reset()
    assert eng.late_events() == 1


def _feed_slices(engine, events, complete, rate_hz):
    """Feed 1 ms datagrams (as replay sends them); per node the datagram that made it
    ready and every body's result."""
    from dockpose.stream.sources import datagram_slices

    out = {}
    for i, (a, b) in enumerate(datagram_slices(events.times_s)):
        part = events.select(slice(a, b))
        ids = (*part.receiver_ids, *part.transmitter_ids)
        engine.add_coded(
            part.times_s, ids, part.receiver_index, part.transmitter_index + len(part.receiver_ids),
            part.kind, 0.0, complete=complete(i),
        )  # fmt: skip
        for t in engine.ready_nodes():
            out[round(t * rate_hz)] = (i, [engine.solve(n, t) for n in engine.names])
    return out


def _same_results(x, y):
    assert x.keys() == y.keys()
    for k in x:
        for r, s in zip(x[k][1], y[k][1], strict=True):
            assert str(r.status) == str(s.status)
            if r.status is Status.OK:
                assert np.array_equal(r.t_mm, s.t_mm) and np.array_equal(r.cov_user, s.cov_user)
                assert np.array_equal(r.R_body2gcs, s.R_body2gcs)


def test_complete_input_makes_nodes_ready_without_the_guard_and_gives_the_same_poses():
    ev = _events(1.0, 3, seconds=1.2)
    st = live_settings()
    guard = _feed_slices(WmpsLiveEngine(NET, {"t": BODY}, 200.0, st), ev, lambda i: False, 200.0)
    fast = _feed_slices(WmpsLiveEngine(NET, {"t": BODY}, 200.0, st), ev, lambda i: True, 200.0)
    _same_results(guard, fast)
    ok = sum(r.status is Status.OK for _, rs in fast.values() for r in rs)
    assert ok > 0.9 * len(fast) > 100
    sooner = np.array([guard[k][0] - fast[k][0] for k in fast])
    # never later; sooner wherever an event fell within the guard after the node
    # (the events come in bunches: a datagram holds up to 1 ms of them, some ms apart)
    print("nodes ready sooner:", (sooner > 0).mean())
    assert sooner.min() >= 0 and (sooner > 0).mean() >= 0.3
    # input not complete from datagram 300 on (a sequence gap): the guard again
    part = _feed_slices(WmpsLiveEngine(NET, {"t": BODY}, 200.0, st), ev, lambda i: i < 300, 200.0)
    _same_results(guard, part)
    late = [k for k in part if part[k][0] > 300]
    assert late and all(part[k][0] == guard[k][0] for k in late)


def test_input_out_of_time_order_turns_the_guard_back_on():
    from dockpose.stream.wmps_engine import InputOrder

    ev = _events(1.0, 3, seconds=1.0)
    eng = WmpsLiveEngine(NET, {"t": BODY}, 200.0, live_settings())
    early, late = ev.select(ev.times_s < 0.8), ev.select(ev.times_s >= 0.8)
    eng.add_event_table(late.select(slice(0, 40)))  # ... and the sender goes back in time:
    eng.add_coded(
        early.times_s[-5:], (*ev.receiver_ids, *ev.transmitter_ids), early.receiver_index[-5:],
        early.transmitter_index[-5:] + len(ev.receiver_ids), early.kind[-5:], 0.0, complete=True,
    )  # fmt: skip
    assert eng.complete_clock_s == -np.inf  # no guard-free readiness from here on
    order = InputOrder()
    assert order.accept(1, 7, 0) and order.accept(1, 7, 1)
    assert not order.accept(1, 7, 3)  # 2 missing
    assert order.accept(1, 7, 2)  # filled in (reordered)
    assert order.accept(1, 9, 0)  # a restart: a new session, complete
    assert not order.accept(2, 1, 0)  # a second sender: their relative order is unknown
