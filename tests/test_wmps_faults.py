"""Fault injection on raw events: each fault does what it says, seeded."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.wmps import faults
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.observations import KIND_SYNC
from dockpose.wmps.synthetic import random_body, random_network, random_pose, static_events


@pytest.fixture
def case(rng):
    net = random_network(rng, n_transmitters=4)
    body = random_body(rng, n_receivers=5)
    pose = random_pose(rng)
    events, _ = static_events(net, body, pose, 0.5, rng)
    return net, body, events


def _rows(ev):
    return set(
        zip(
            ev.times_s.tolist(),
            ev.receiver_index.tolist(),
            ev.transmitter_index.tolist(),
            ev.kind.tolist(),
            strict=True,
        )
    )


def _in_order(ev):
    return bool(np.all(np.diff(ev.times_s) >= 0))


@pytest.mark.parametrize("fraction", [0.01, 0.2])
def test_spurious_hits_added_marked_and_seeded(case, fraction):
    net, _, ev = case
    n_hits = int(np.sum(ev.kind != KIND_SYNC))
    a = faults.add_spurious_hits(ev, net, fraction, np.random.default_rng(3))
    b = faults.add_spurious_hits(ev, net, fraction, np.random.default_rng(3))
    assert a.n_added == round(fraction * n_hits) == int(a.faulty.sum())
    assert len(a.events) == len(ev) + a.n_added and _in_order(a.events)
    np.testing.assert_array_equal(a.events.times_s, b.events.times_s)
    # the original rows are all still there, unmarked
    clean = a.events.select(~a.faulty)
    assert _rows(clean) == _rows(ev)
    extra = a.events.select(a.faulty)
    assert np.all(extra.kind != KIND_SYNC)
    # each extra hit lies within half a revolution of a real hit of its pair
    period = np.array([tx.period_s for tx in net])
    for t, m, k in zip(extra.times_s, extra.receiver_index, extra.transmitter_index, strict=True):
        own = (ev.receiver_index == m) & (ev.transmitter_index == k) & (ev.kind != KIND_SYNC)
        assert np.min(np.abs(ev.times_s[own] - t)) <= 0.5 * period[k] + 1e-12


def test_bias_pair_shifts_angles_of_that_pair_only(case):
    net, _, ev = case
    bias = 5e-3
    out = faults.bias_pair(ev, net, 1, 2, bias)
    h0 = hits_from_events(ev, net)
    h1 = hits_from_events(out.events, net)
    pair0 = (h0.receiver_index == 1) & (h0.transmitter_index == 2)
    pair1 = (h1.receiver_index == 1) & (h1.transmitter_index == 2)
    assert out.n_changed == pair0.sum() > 0 and out.faulty.sum() == out.n_changed
    d = np.sort(h1.theta_rad[pair1]) - np.sort(h0.theta_rad[pair0])
    np.testing.assert_allclose(d, bias, rtol=2e-3)  # speed wander: nominal speed used
    np.testing.assert_array_equal(np.sort(h1.theta_rad[~pair1]), np.sort(h0.theta_rad[~pair0]))


def test_bias_transmitter_shifts_every_pair_of_that_transmitter(case):
    net, _, ev = case
    bias = 5e-3
    out = faults.bias_transmitter(ev, net, 2, bias)
    h0 = hits_from_events(ev, net)
    h1 = hits_from_events(out.events, net)
    tx0, tx1 = h0.transmitter_index == 2, h1.transmitter_index == 2
    assert out.n_changed == tx0.sum() > 0 and out.faulty.sum() == out.n_changed
    for rx in np.unique(h0.receiver_index[tx0]):
        a = np.sort(h0.theta_rad[tx0 & (h0.receiver_index == rx)])
        b = np.sort(h1.theta_rad[tx1 & (h1.receiver_index == rx)])
        np.testing.assert_allclose(b - a, bias, rtol=2e-3)
    np.testing.assert_array_equal(np.sort(h1.theta_rad[~tx1]), np.sort(h0.theta_rad[~tx0]))


def test_silence_sync_loss_and_block_remove_exactly_their_rows(case):
    net, _, ev = case
    t0, t1 = 0.1, 0.3
    win = (ev.times_s >= t0) & (ev.times_s < t1)
    s = faults.silence_transmitter(ev, 1, t0, t1)
    assert s.n_removed == np.sum(win & (ev.transmitter_index == 1)) > 0
    assert not np.any(
        (s.events.transmitter_index == 1) & (s.events.times_s >= t0) & (s.events.times_s < t1)
    )
    d = faults.drop_syncs(ev, t0, t1)
    assert d.n_removed == np.sum(win & (ev.kind == KIND_SYNC))
    assert np.sum(d.events.kind != KIND_SYNC) == np.sum(ev.kind != KIND_SYNC)
    d1 = faults.drop_syncs(ev, t0, t1, transmitter_index=0)
    assert d1.n_removed == np.sum(win & (ev.kind == KIND_SYNC) & (ev.transmitter_index == 0))
    b = faults.block_receiver(ev, 3, t0, t1)
    assert b.n_removed == np.sum(win & (ev.receiver_index == 3)) > 0
    assert len(b.events) == len(ev) - b.n_removed and _in_order(b.events)


def test_sparse_revolutions_drop_whole_revolutions(case):
    net, _, ev = case
    out = faults.sparse_revolutions(ev, net, 0.4, np.random.default_rng(1))
    rev_in = faults.revolution_index(ev, net)
    kept = _rows(out.events)
    # whole revolutions: a (transmitter, revolution) is either all kept or all gone
    for k in range(len(net)):
        for r in np.unique(rev_in[ev.transmitter_index == k]):
            sel = (ev.transmitter_index == k) & (rev_in == r)
            flags = {row in kept for row in _rows(ev.select(sel))}
            assert len(flags) == 1
    share = 1 - out.n_removed / len(ev)
    assert 0.25 < share < 0.55
    assert faults.sparse_revolutions(ev, net, 1.0, np.random.default_rng(1)).n_removed == 0


def test_disorder_rows_bounded_and_complete(case):
    _, _, ev = case
    out = faults.disorder_rows(ev, 2e-3, 0.1, np.random.default_rng(5))
    t = out.events.times_s
    assert out.n_changed > 0 and not _in_order(out.events)
    # no row is further than the bound behind the latest time written before it
    assert np.max(np.maximum.accumulate(t) - t) < 2e-3
    assert _rows(out.events) == _rows(ev)


def test_bad_arguments(case):
    net, _, ev = case
    with pytest.raises(ValueError):
        faults.add_spurious_hits(ev, net, -0.1, np.random.default_rng(0))
    with pytest.raises(ValueError):
        faults.sparse_revolutions(ev, net, 1.5, np.random.default_rng(0))
    with pytest.raises(ValueError):
        faults.disorder_rows(ev, -1.0, 0.1, np.random.default_rng(0))
