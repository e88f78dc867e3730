"""Head angles from raw events by the spec's sync rule (dockpose.wmps.angles)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.network import Network
from dockpose.wmps.observations import KIND_PLANE1, KIND_PLANE2, KIND_SYNC, EventTable
from dockpose.wmps.synthetic import random_body, random_network, random_pose, static_events
from dockpose.wmps.transmitter import TWO_PI, Transmitter


def _one_tx_network(speed=30.0) -> Network:
    planes = [[0.0, -0.866025, 0.5, 0.0], [0.433013, 0.75, 0.5, 0.1]]
    return Network([Transmitter("T1", speed, planes, np.eye(3), [0.0, 0.0, 0.0])])


def _table(rows, n_rx=1):
    """rows: (time, receiver index, kind code) for transmitter 0."""
    rows = sorted(rows, key=lambda r: r[0])
    t = [r[0] for r in rows]
    return EventTable(
        t,
        [r[1] for r in rows],
        [0] * len(rows),
        [r[2] for r in rows],
        tuple(f"R{i + 1}" for i in range(n_rx)),
        ("T1",),
    )


def test_noise_free_static_events_give_the_true_angles(rng):
    net = random_network(rng)
    body = random_body(rng)
    pose = random_pose(rng)
    events, truth = static_events(net, body, pose, 1.0, rng, drop_probability=0.1)
    hits = hits_from_events(events, net)
    assert hits.n_dropped == 0 and hits.n_bridged == 0
    assert len(hits) == len(truth)
    np.testing.assert_array_equal(hits.times_s, truth.times_s)
    np.testing.assert_array_equal(hits.receiver_index, truth.receiver_index)
    np.testing.assert_array_equal(hits.plane_index, truth.plane_index)
    np.testing.assert_allclose(hits.theta_rad, truth.theta_rad, atol=1e-9, rtol=0)
    np.testing.assert_allclose(hits.sync_s, truth.sync_s, atol=1e-15, rtol=0)
    assert np.all((hits.theta_rad >= 0) & (hits.theta_rad < TWO_PI))


def test_speed_wander_is_exact_where_the_next_sync_exists(rng):
    net = random_network(rng, n_transmitters=3)
    body = random_body(rng, n_receivers=4)
    events, truth = static_events(net, body, random_pose(rng), 1.0, rng, speed_wander_rev_min=1.0)
    hits = hits_from_events(events, net)
    sy = events.kind == KIND_SYNC
    last_sync = {}
    for t, m, k in zip(
        events.times_s[sy], events.receiver_index[sy], events.transmitter_index[sy], strict=True
    ):
        last_sync[(m, k)] = max(t, last_sync.get((m, k), -np.inf))
    has_next = np.array(
        [
            t < last_sync[(m, k)]
            for t, m, k in zip(
                hits.times_s, hits.receiver_index, hits.transmitter_index, strict=True
            )
        ]
    )
    assert has_next.sum() > 0.8 * len(hits)
    np.testing.assert_allclose(hits.theta_rad[has_next], truth.theta_rad[has_next], atol=1e-9)
    # the last revolution: the spec says use the period before s0, which differs by the wander
    last = ~has_next
    assert np.any(np.abs(hits.theta_rad[last] - truth.theta_rad[last]) > 1e-7)
    np.testing.assert_allclose(hits.period_s[has_next], truth.period_s[has_next], rtol=1e-9)


def test_rule_cases_by_hand():
    net = _one_tx_network(speed=10.0)  # nominal period 0.1 s
    rows = [
        (0.010, 0, KIND_PLANE1),  # before the first sync: dropped
        (0.100, 0, KIND_SYNC),
        (0.100, 0, KIND_PLANE2),  # at the sync: angle 0
        (0.125, 0, KIND_PLANE1),  # quarter of [0.1, 0.2)
        (0.200, 0, KIND_SYNC),
        (0.230, 0, KIND_PLANE1),  # no next sync: period before s0 (0.1)
    ]
    hits = hits_from_events(_table(rows), net)
    assert hits.dropped["no_sync_before"] == 1
    np.testing.assert_array_equal(hits.dropped_event_index, [0])
    np.testing.assert_allclose(hits.theta_rad, [0.0, TWO_PI / 4, TWO_PI * 0.3], atol=1e-12)
    np.testing.assert_allclose(hits.period_s, [0.1, 0.1, 0.1])
    np.testing.assert_array_equal(hits.plane_index, [1, 0, 0])


def test_single_sync_uses_the_nominal_speed_and_missing_transmitter_is_counted():
    net = _one_tx_network(speed=20.0)  # 0.05 s
    rows = [(0.0, 0, KIND_SYNC), (0.0125, 0, KIND_PLANE1), (0.02, 1, KIND_PLANE2)]
    hits = hits_from_events(_table(rows, n_rx=2), net)
    np.testing.assert_allclose(hits.theta_rad, [TWO_PI / 4])
    assert hits.dropped["no_sync_from_transmitter"] == 1
    assert hits.n_dropped == 1


def test_missing_sync_is_bridged_and_counted():
    net = _one_tx_network(speed=10.0)
    syncs = [0.0, 0.1, 0.2, 0.4, 0.5]  # the sync at 0.3 is missing
    rows = [(s, 0, KIND_SYNC) for s in syncs]
    rows += [(0.35, 0, KIND_PLANE1), (0.25, 0, KIND_PLANE2)]
    hits = hits_from_events(_table(rows), net)
    assert hits.n_bridged == 2
    np.testing.assert_allclose(np.sort(hits.theta_rad), [np.pi, np.pi], atol=1e-9)
    np.testing.assert_allclose(np.sort(hits.sync_s), [0.2, 0.3], atol=1e-12)


def test_hit_inside_a_coverage_gap_is_dropped_not_timed_by_the_gap():
    """The receiver lost the transmitter for 2.2 s: the literal rule would divide by 2.2 s."""
    net = _one_tx_network(speed=10.0)
    syncs = [0.0, 0.1, 0.2, 2.4, 2.5, 2.6]
    rows = [(s, 0, KIND_SYNC) for s in syncs]
    rows += [(0.15, 0, KIND_PLANE1), (0.25, 0, KIND_PLANE1), (2.45, 0, KIND_PLANE2)]
    hits = hits_from_events(_table(rows), net)
    assert hits.dropped["sync_gap"] == 1
    np.testing.assert_allclose(hits.times_s, [0.15, 2.45])
    np.testing.assert_allclose(hits.theta_rad, [np.pi, np.pi], atol=1e-9)
    np.testing.assert_allclose(hits.period_s, [0.1, 0.1], atol=1e-12)


def test_hit_long_after_the_last_sync_is_dropped():
    net = _one_tx_network(speed=10.0)
    rows = [(0.0, 0, KIND_SYNC), (0.1, 0, KIND_SYNC), (0.35, 0, KIND_PLANE1)]
    hits = hits_from_events(_table(rows), net)
    assert len(hits) == 0 and hits.dropped["beyond_last_sync"] == 1


def test_groups_are_per_receiver():
    """A sync seen by one receiver does not open a revolution for another."""
    net = _one_tx_network(speed=10.0)
    rows = [
        (0.0, 0, KIND_SYNC),
        (0.02, 1, KIND_SYNC),
        (0.03, 0, KIND_PLANE1),
        (0.07, 1, KIND_PLANE1),
        (0.1, 0, KIND_SYNC),
        (0.12, 1, KIND_SYNC),
    ]
    hits = hits_from_events(_table(rows, n_rx=2), net)
    order = np.argsort(hits.receiver_index)
    np.testing.assert_allclose(hits.theta_rad[order], [TWO_PI * 0.3, TWO_PI * 0.5], atol=1e-12)


def test_mismatched_network_is_refused():
    net = _one_tx_network()
    ev = EventTable([0.0], [0], [0], [KIND_SYNC], ("R1",), ("T1", "T2"))
    with pytest.raises(ValueError):
        hits_from_events(ev, net)


@settings(max_examples=40, deadline=None)
@given(
    base=st.floats(0.02, 0.04),
    wander=st.lists(st.floats(-0.01, 0.01), min_size=2, max_size=8),
    phase=st.floats(0.0, 0.999),
    start=st.floats(-5.0, 5.0),
)
def test_angle_is_the_spec_fraction_of_the_revolution(base, wander, phase, start):
    periods = base * (1.0 + np.asarray(wander))
    net = _one_tx_network(speed=1.0 / base)
    syncs = start + np.concatenate([[0.0], np.cumsum(periods)])
    rows = [(s, 0, KIND_SYNC) for s in syncs]
    # a hit in every complete revolution
    hits_t = syncs[:-1] + phase * np.diff(syncs)
    rows += [(t, 0, KIND_PLANE1) for t in hits_t]
    hits = hits_from_events(_table(rows), net)
    assert len(hits) == len(hits_t) and hits.n_dropped == 0
    np.testing.assert_allclose(hits.theta_rad, TWO_PI * phase, atol=1e-6)


def test_large_table_is_handled_vectorised(rng):
    net = random_network(rng, n_transmitters=6)
    body = random_body(rng, n_receivers=6)
    events, truth = static_events(net, body, random_pose(rng), 5.0, rng)
    assert len(events) > 15000
    hits = hits_from_events(events, net)
    assert len(hits) == len(truth)
    assert int(np.sum(events.kind == KIND_PLANE2)) == int(np.sum(hits.plane_index == 1))
    assert KIND_PLANE1 == 1


def test_uneven_revolutions_are_not_mistaken_for_a_missing_sync():
    net = _one_tx_network(speed=30.0)
    syncs = [0.0, 0.025, 0.05, 0.09, 0.115]  # one 1.6x revolution: not a missing sync
    rows = [(s, 0, KIND_SYNC) for s in syncs] + [(0.07, 0, KIND_PLANE1)]
    hits = hits_from_events(_table(rows), net)
    assert hits.n_bridged == 0
    np.testing.assert_allclose(hits.theta_rad, [TWO_PI * 0.5])
