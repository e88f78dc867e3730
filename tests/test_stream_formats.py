"""The event datagram and the pose message: round trips, fuzzing, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dockpose.status import Status
from dockpose.stream import datagrams
from dockpose.stream.messages import (
    MessageError,
    PoseMessage,
    Quality,
    pose_fields,
    pose_fields_many,
)
from dockpose.stream.transport import SequenceTracker

IDS = st.text(
    alphabet=st.characters(min_codepoint=33, max_codepoint=0x2FF), min_size=1, max_size=12
)


@st.composite
def event_batches(draw):
    n = draw(st.integers(0, datagrams.MAX_EVENTS))
    rx = draw(st.lists(IDS, min_size=1, max_size=6))
    tx = draw(st.lists(IDS, min_size=1, max_size=10))
    times = draw(
        st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=n, max_size=n).map(sorted)
    )
    r = [rx[draw(st.integers(0, len(rx) - 1))] for _ in range(n)]
    x = [tx[draw(st.integers(0, len(tx) - 1))] for _ in range(n)]
    k = draw(st.lists(st.integers(0, 2), min_size=n, max_size=n))
    return np.array(times, float), r, x, np.array(k, np.int8)


@settings(max_examples=150, deadline=None)
@given(batch=event_batches(), seq=st.integers(0, 2**32 - 1), end=st.booleans())
def test_datagram_round_trip(batch, seq, end):
    t, r, x, k = batch
    data = datagrams.encode(7, 12345, seq, t, r, x, k, end=end)
    assert len(data) <= 24 + 4 + 255 * 13 + 11 * len(t)
    dg = datagrams.decode(data)
    assert (dg.sender_id, dg.session, dg.seq, dg.end) == (7, 12345, seq, end)
    assert np.array_equal(dg.times_s, t) and list(dg.receiver) == r and list(dg.transmitter) == x
    assert np.array_equal(dg.kind, k)


@settings(max_examples=300, deadline=None)
@given(junk=st.binary(max_size=400))
def test_random_bytes_never_decode_as_events(junk):
    with pytest.raises(datagrams.DatagramError) as exc:
        datagrams.decode(junk)
    assert exc.value.reason in datagrams.DROP_REASONS


def _valid_datagram(rng) -> bytes:
    n = int(rng.integers(1, 60))
    t = np.sort(rng.uniform(0, 10, n))
    r = [f"R{v}" for v in rng.integers(1, 7, n)]
    x = [f"T{v}" for v in rng.integers(1, 11, n)]
    return datagrams.encode(1, 2, 3, t, r, x, rng.integers(0, 3, n))


def test_truncated_and_corrupted_datagrams_are_refused_with_a_reason():
    rng = np.random.default_rng(12)
    reasons = set()
    for _ in range(300):
        data = _valid_datagram(rng)
        cut = data[: int(rng.integers(0, len(data)))]
        with pytest.raises(datagrams.DatagramError) as exc:
            datagrams.decode(cut)
        reasons.add(exc.value.reason)
        flipped = bytearray(data)
        i = int(rng.integers(0, len(data)))
        flipped[i] ^= 1 << int(rng.integers(0, 8))
        with pytest.raises(datagrams.DatagramError) as exc:
            datagrams.decode(bytes(flipped))
        reasons.add(exc.value.reason)
    assert {"truncated", "bad_crc"} <= reasons and reasons <= set(datagrams.DROP_REASONS)


def test_encode_refuses_what_the_format_cannot_hold():
    with pytest.raises(ValueError):
        datagrams.encode(1, 1, 0, np.zeros(101), ["R"] * 101, ["T"] * 101, np.zeros(101))
    with pytest.raises(ValueError):
        datagrams.encode(1, 1, 0, [0.0], ["x" * 256], ["T"], [0])


def test_fields_of_several_poses_are_those_of_each_pose(rng):
    from scipy.spatial.transform import Rotation

    Rs = list(Rotation.random(5, rng=rng).as_matrix())
    Rs[3] = Rs[3] + 1e-7  # beyond scipy's orthonormality test: orthogonalised, alike
    ts = rng.normal(0.0, 1000.0, (5, 3))
    covs = [np.eye(6) * 0.01, None, np.full((6, 6), np.nan), rng.normal(size=(6, 6)), None]
    many = pose_fields_many(Rs, ts, covs)
    assert many == [pose_fields(R, t, c) for R, t, c in zip(Rs, ts, covs, strict=True)]
    assert [("cov" in f) for f in many] == [True, False, False, True, False]
    assert all(type(v) is float for f in many for vals in f.values() for v in vals)
    assert pose_fields_many([], []) == []


def test_pose_message_round_trip_and_rules():
    R = np.eye(3)
    f = pose_fields(R, [1.0, 2.0, 3.0], np.eye(6) * 0.01)
    q = Quality(40, 2, 0.1)
    msg = PoseMessage("pose", "tracker", 5, 1.25, 1e9, Status.OK, quality=q, latency_s=0.003, **f)
    back = PoseMessage.from_bytes(msg.to_bytes())
    assert back == msg and back.ok and back.status is Status.OK
    assert np.allclose(back.cov_6x6(), np.eye(6) * 0.01)
    hb = PoseMessage("heartbeat", "tracker", 6, math.nan, 1e9, Status.NO_DATA)
    back = PoseMessage.from_bytes(hb.to_bytes())
    assert back.kind == "heartbeat" and not back.ok and back.t_mm is None
    with pytest.raises(MessageError):  # a non-ok message cannot carry a pose
        PoseMessage("pose", "s", 0, 0.0, 0.0, Status.NO_DATA, **f)
    with pytest.raises(MessageError):  # an ok pose needs its fields, finite
        PoseMessage("pose", "s", 0, 0.0, 0.0, Status.OK)
    bad = dict(f, t_mm=(math.nan, 0.0, 0.0))
    with pytest.raises(MessageError):
        PoseMessage("pose", "s", 0, 0.0, 0.0, Status.OK, **bad)
    with pytest.raises(MessageError):
        PoseMessage.from_bytes(b"\x93\x01\x02")  # msgpack, but not a message
    import msgpack

    with pytest.raises(MessageError):
        PoseMessage.from_bytes(msgpack.packb({"v": 99, "kind": "pose"}))


@settings(max_examples=200, deadline=None)
@given(junk=st.binary(max_size=200))
def test_random_payloads_never_decode_as_messages(junk):
    try:
        PoseMessage.from_bytes(junk)
    except MessageError:
        return
    raise AssertionError("random bytes decoded as a pose message")


def test_sequence_tracker_classifies_loss_duplicates_reordering_restarts():
    tr = SequenceTracker(window=100)
    tags = [tr.accept(1, 10, s) for s in (0, 1, 2, 5, 3, 3, 6)]
    assert tags == ["new", "new", "new", "new", "reordered", "duplicate", "new"]
    assert tr.n_missing() == 1  # seq 4
    assert tr.accept(1, 11, 0) == "restart"
    assert tr.counts["restarts"] == 1 and tr.n_lost() == 1
    for s in range(1, 300):
        tr.accept(1, 11, s)
    assert tr.accept(1, 11, 10) == "too_old"


def test_a_known_id_table_decodes_as_a_new_one(rng):
    """decode looks up id tables it decoded before: with the table known or not, every
    valid, truncated or corrupted datagram (CRC intact or not) gives the same events or
    the same reason and message."""
    import zlib

    def outcome(data):
        try:
            d = datagrams.decode(data)
        except datagrams.DatagramError as exc:
            return exc.reason, str(exc)
        return d.ids, d.times_s.tobytes(), d.receiver_code.tolist(), d.transmitter_code.tolist()

    variants = []
    for _ in range(200):
        data = _valid_datagram(rng)
        body = bytearray(data[:-4])
        body[24 + int(rng.integers(0, 8))] = int(rng.integers(0, 256))  # in the id table
        variants += [data, data[: int(rng.integers(0, len(data)))], bytes(body) + data[-4:]]
        variants.append(bytes(body) + zlib.crc32(bytes(body)).to_bytes(4, "little"))
    datagrams._ID_TABLES.clear()
    cold = []
    for v in variants:
        cold.append(outcome(v))
        datagrams._ID_TABLES.clear()
    warm = [outcome(v) for v in variants]  # the tables of the valid ones now known
    assert len(datagrams._ID_TABLES) > 0
    assert warm == cold
    assert {o[0] for o in cold if isinstance(o[0], str)} >= {"truncated", "bad_crc"}
