"""The sender's clock in the event datagrams (format version 2, issue 12 item 6).

A receiver that has every datagram of a sender up to one reporting clock ``c``
knows no event earlier than ``c`` is still to come: a node is ready as soon as
the clock passes it, without waiting for a later event or the guard, and it is
the same node.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dockpose.stream import datagrams
from dockpose.stream.sources import _clock_reports, datagram_slices
from dockpose.stream.wmps_engine import WmpsLiveEngine, live_settings

from .test_live_engine import BODY, NET, _events, _same_results


def test_a_clock_makes_a_version_2_datagram_and_survives_the_round_trip():
    with_clock = datagrams.encode(
        3, 9, 4, [1.5, 1.6], ["R1", "R2"], ["T1", "T1"], [1, 2], clock_s=1.61
    )
    dg = datagrams.decode(with_clock)
    assert with_clock[4] == 2 and dg.clock_s == 1.61 and len(dg) == 2
    assert dg.receiver == ("R1", "R2") and np.array_equal(dg.times_s, [1.5, 1.6])
    plain = datagrams.encode(3, 9, 4, [1.5], ["R1"], ["T1"], [1])
    assert plain[4] == 1 and math.isnan(datagrams.decode(plain).clock_s)  # version 1 as before
    idle = datagrams.decode(datagrams.encode(3, 9, 5, [], [], [], [], clock_s=2.0))
    assert len(idle) == 0 and idle.clock_s == 2.0 and not idle.end
    with pytest.raises(ValueError, match="finite"):
        datagrams.encode(3, 9, 6, [], [], [], [], clock_s=math.inf)


def _recrc(data: bytes) -> bytes:
    import zlib

    body = data[:-4]
    return body + datagrams.CRC.pack(zlib.crc32(body))


def test_bad_clock_datagrams_are_refused_with_a_reason():
    good = datagrams.encode(1, 2, 3, [0.5], ["R1"], ["T1"], [0], clock_s=0.6)
    as_v1 = bytearray(good)
    as_v1[4] = 1  # the CLOCK flag in a version-1 datagram
    reasons = []
    for bad in (
        _recrc(bytes(as_v1)),
        good[: datagrams.HEADER.size + 5],  # cut inside the clock
        _recrc(good[: datagrams.HEADER.size] + datagrams.CLOCK.pack(math.nan) + good[32:]),
    ):
        with pytest.raises(datagrams.DatagramError) as err:
            datagrams.decode(bad)
        reasons.append(err.value.reason)
    assert reasons == ["bad_version", "truncated", "bad_time"]


def test_replay_clocks_never_claim_an_event_still_to_come(rng):
    t = np.sort(rng.uniform(0.0, 0.2, 400))
    t[150:160] += 0.03  # a gap of data, and rows a little out of order after it
    t[200:203] = t[200:203][::-1]
    slices = datagram_slices(t)
    t_send = np.array([t[b - 1] for _, b in slices])
    clocks = _clock_reports(t, slices, t_send, 0.001)
    for i, (_, b) in enumerate(slices):
        assert clocks.after[i] <= t[b:].min(initial=math.inf)  # nothing earlier unsent
        assert clocks.after[i] <= t_send[i]
        a = slices[i][0]
        for c in clocks.idle[i]:
            assert c < t[a:].min()
    assert sum(len(g) for g in clocks.idle) > 0  # the gap was reported while idle


def _feed_with_clocks(engine, events, clocks, rate_hz):
    """The datagrams replay sends (1 ms of events each, and the clock alone while there
    is no event; with ``clocks``); per node the data time of the datagram that made it
    ready and every body's result."""
    out = {}
    slices = datagram_slices(events.times_s)
    t_send = np.array([events.times_s[b - 1] for _, b in slices])
    reports = _clock_reports(events.times_s, slices, t_send, 0.001)

    def collect(t_data):
        for t in engine.ready_nodes():
            out[round(t * rate_hz)] = (t_data, [engine.solve(n, t) for n in engine.names])

    for i, (a, b) in enumerate(slices):
        for c in reports.idle[i] if clocks else ():
            engine.add_clock(c)
            collect(c)
        part = events.select(slice(a, b))
        ids = (*part.receiver_ids, *part.transmitter_ids)
        engine.add_coded(
            part.times_s, ids, part.receiver_index, part.transmitter_index + len(part.receiver_ids),
            part.kind, 0.0, complete=True,
        )  # fmt: skip
        if clocks:
            engine.add_clock(reports.after[i])
        collect(t_send[i])
    return out


def test_nodes_ready_on_the_clock_are_sooner_and_the_same():
    ev = _events(1.0, 3, seconds=1.2)
    st = live_settings()
    plain = _feed_with_clocks(WmpsLiveEngine(NET, {"t": BODY}, 200.0, st), ev, False, 200.0)
    clock = _feed_with_clocks(WmpsLiveEngine(NET, {"t": BODY}, 200.0, st), ev, True, 200.0)
    _same_results(plain, clock)
    sooner = np.array([plain[k][0] - clock[k][0] for k in clock])
    # never later; sooner wherever the next event came more than 1 ms after the node
    assert sooner.min() >= 0 and (sooner > 0).mean() >= 0.3
    # the wait past the node: up to the next event without the clock; with it at most
    # the idle spacing (1 ms) past the latest event
    wait = np.array([clock[k][0] - k / 200.0 for k in clock])
    assert (
        np.percentile(wait, 99)
        <= 0.0015
        < np.percentile([plain[k][0] - k / 200.0 for k in plain], 99)
    )
    # the clock alone, with no later event, makes a node ready
    eng = WmpsLiveEngine(NET, {"t": BODY}, 200.0, st)
    head = ev.select(ev.times_s < 0.7)
    eng.add_event_table(head)
    before = eng.ready_nodes()
    eng.add_clock(float(head.times_s[-1]) + 0.02)
    after = eng.ready_nodes()
    assert after and after[0] > before[-1] and after[-1] < head.times_s[-1] + 0.02
