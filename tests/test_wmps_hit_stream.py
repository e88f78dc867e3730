"""The incremental hit stream equals the whole-file angle rule and causal filter, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from dockpose.configs import config_path
from dockpose.io.wmps_files import read_body, read_network
from dockpose.wmps import faults
from dockpose.wmps.angles import hits_from_events
from dockpose.wmps.hit_filter import HitFilterSettings, filter_hits
from dockpose.wmps.hit_stream import HitStream
from dockpose.wmps.noise import MeasurementNoise
from dockpose.wmps.observations import KIND_SYNC

NET = read_network(config_path("wmps/table1_roof_network.yaml"))
BODY = read_body(config_path("wmps/table3_body.yaml"))
NOISE = MeasurementNoise.from_network(NET)


def _events(seed: int, seconds: float, start_m: float):
    from dockpose.experiments.docking import docking_trajectory
    from dockpose.wmps.simulate import simulate_events

    traj, _ = docking_trajectory(start_m * 1000.0)
    rng = np.random.default_rng(seed)
    return simulate_events(NET, BODY, traj, 0.0, seconds, rng=rng).events


def _faulted(seed: int):
    """A random lab day: reflections, a silent transmitter, lost syncs, a blocked receiver."""
    rng = np.random.default_rng(100 + seed)
    ev = _events(seed, 1.6, float(rng.uniform(1.0, 8.0)))
    ev = faults.add_spurious_hits(ev, NET, float(rng.uniform(0.0, 0.1)), rng).events
    a = float(rng.uniform(0.2, 1.0))
    ev = faults.silence_transmitter(ev, int(rng.integers(len(NET))), a, a + 0.3).events
    a = float(rng.uniform(0.2, 1.0))
    tx = None if rng.random() < 0.5 else int(rng.integers(len(NET)))
    ev = faults.drop_syncs(ev, a, a + float(rng.uniform(0.02, 0.3)), tx).events
    a = float(rng.uniform(0.2, 1.0))
    ev = faults.block_receiver(ev, int(rng.integers(len(BODY))), a, a + 0.2).events
    if rng.random() < 0.5:
        ev = faults.sparse_revolutions(ev, NET, 0.6, rng).events
    return ev, rng


def _push(stream, ev, a, b):
    stream.push(ev.times_s[a:b], ev.receiver_index[a:b], ev.transmitter_index[a:b], ev.kind[a:b])


def _batch(ev):
    hits = hits_from_events(ev, NET)
    kept, report = filter_hits(hits, NET, NOISE, HitFilterSettings(causal=True), len(BODY))
    return kept, report


def _feed(ev, rng, horizons):
    """Push the events in random chunks; advance to each horizon once its data are in."""
    stream = HitStream(NET, BODY.receiver_ids, NOISE)
    cuts = np.sort(rng.integers(0, len(ev), size=len(ev) // 40))
    bounds = np.unique(np.r_[0, cuts, len(ev)])
    h = 0
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        _push(stream, ev, a, b)
        clock = ev.times_s[b - 1]
        while h < len(horizons) and horizons[h] < clock:
            stream.advance(horizons[h])
            h += 1
    stream.advance(np.inf)
    return stream


FIELDS = (
    ("times_s", "t"),
    ("receiver_index", "rx"),
    ("transmitter_index", "tx"),
    ("plane_index", "plane"),
    ("theta_rad", "theta"),
    ("sync_s", "sync"),
    ("period_s", "period"),
)


@pytest.mark.parametrize("seed", range(6))
def test_stream_keeps_the_hits_of_the_whole_file_rule_bit_for_bit(seed):
    ev, rng = _faulted(seed)
    kept, _ = _batch(ev)
    horizons = np.sort(rng.uniform(0.0, ev.times_s[-1], 60))
    stream = _feed(ev, rng, horizons)
    got, _ = stream.window(-np.inf, np.inf)
    # filter_hits removes the last, still open revolutions; the stream never closes them
    assert len(got) == len(kept) > 300
    for name, _col in FIELDS:
        assert np.array_equal(getattr(got, name), getattr(kept, name)), name
    assert stream.n_late_events == 0


@pytest.mark.parametrize("seed", range(3))
def test_every_window_holds_the_hits_available_by_its_horizon(seed):
    ev, rng = _faulted(10 + seed)
    kept, _ = _batch(ev)
    avail = kept.sync_s + kept.period_s
    stream = HitStream(NET, BODY.receiver_ids, NOISE)
    order = np.argsort(ev.times_s, kind="stable")
    ev = ev.select(order)
    t = 0.3
    for a in range(0, len(ev), 97):
        _push(stream, ev, a, a + 97)
        while t + 0.003 < ev.times_s[min(a + 96, len(ev) - 1)]:
            stream.advance(t)
            got, _ = stream.window(t - 0.3, t)
            sure = (kept.times_s > t - 0.3) & (avail <= t - 1e-9)
            maybe = (kept.times_s > t - 0.3) & (avail <= t + 1e-9) & (kept.times_s <= t)
            assert np.isin(kept.times_s[sure], got.times_s).all()
            assert np.isin(got.times_s, kept.times_s[maybe]).all()
            stream.trim_before(t - 0.5)
            t += float(rng.uniform(0.005, 0.05))


def test_late_events_are_dropped_and_counted_and_memory_stays_bounded():
    ev = _events(3, 4.0, 4.0)
    stream = HitStream(NET, BODY.receiver_ids, NOISE)
    sizes = []
    for a in range(0, len(ev), 200):
        _push(stream, ev, a, a + 200)
        h = ev.times_s[min(a + 199, len(ev) - 1)] - 0.002
        stream.advance(h)
        stream.trim_before(h - 0.5)
        sizes.append(stream.buffered())
    assert max(sizes[len(sizes) // 2 :]) <= 1.3 * max(sizes[: len(sizes) // 2])
    stream.push([stream.horizon_s - 0.01], [0], [0], [1])
    stream.advance(stream.horizon_s + 0.01)
    assert stream.n_late_events == 1


def test_a_silent_sync_leaves_no_hit_waiting_forever():
    ev = _events(4, 2.0, 3.0)
    tx = int(np.argmax(np.bincount(ev.transmitter_index[ev.kind != KIND_SYNC])))
    ev = faults.drop_syncs(ev, 0.5, 2.0, tx).events  # a seen transmitter loses its syncs for good
    stream = HitStream(NET, BODY.receiver_ids, NOISE)
    stream.push(ev.times_s, ev.receiver_index, ev.transmitter_index, ev.kind)
    stream.advance(2.0)
    waiting = stream.p_g[: int(stream.n_pend[0])] % len(NET) == tx
    assert waiting.sum() <= 2 * len(BODY) * 2 * 7 and stream.dropped()["sync_gap"] > 0


@pytest.mark.parametrize("seed", range(3))
def test_window_rows_give_the_builders_constraints_bit_for_bit(seed):
    """The live motion node's rows (each hit's plane and sigma kept since it entered the
    store, the window found by one compiled pass) equal build_constraints and the
    measurer's row sigmas on the same hits, row for row, at every node."""
    from dockpose.wmps.pipeline import (
        MeasureSettings,
        PoseMeasurer,
        build_constraints,
        causal_window_s,
        node_window_constraints,
    )

    ev, rng = _faulted(20 + seed)
    st = MeasureSettings.default(causal=True)
    measurer = PoseMeasurer(NET, BODY, st, NOISE)
    stream = HitStream(NET, BODY.receiver_ids, NOISE)
    order = np.argsort(ev.times_s, kind="stable")
    ev = ev.select(order)
    t, n_rows = 0.4, 0
    for a in range(0, len(ev), 113):
        _push(stream, ev, a, a + 113)
        while t + 0.003 < ev.times_s[min(a + 112, len(ev) - 1)]:
            stream.advance(t)
            hits, _ = stream.window(t - 0.6, t)
            ref = build_constraints(hits, NET, np.array([t]), st)
            rows = stream.window_rows(*causal_window_s(st, t))
            got = node_window_constraints(rows, NET, t, st)
            assert len(got) == len(ref)
            n_rows += len(ref)
            for name in (
                "receiver_index", "transmitter_index", "plane_index", "theta_rad",
                "plane_gcs", "axis_gcs", "centre_gcs_mm", "dt_s", "latest_used_s",
                "source_time_s", "period_s", "angle_noise_gain", "node_times_s",
            ):  # fmt: skip
                assert np.array_equal(getattr(got, name), getattr(ref, name)), name
            assert np.array_equal(rows["angle_sigma"], measurer.row_angle_sigma_rad(ref))
            stream.trim_before(t - 1.0)
            t += float(rng.uniform(0.005, 0.05))
    assert n_rows > 2000
