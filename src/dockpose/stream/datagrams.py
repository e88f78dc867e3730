"""The UDP datagram of raw wMPS events (versioned; reference: ``docs/stream-format.md``).

One datagram carries one to :data:`MAX_EVENTS` events ``(time, receiver,
transmitter, kind)`` of the spec's events file, as hardware (or
``dockpose wmps replay``) sends them.  Little-endian throughout::

    header, 24 bytes
      0  4s   magic        b"DPWE"
      4  u8   version      1, or 2 with the CLOCK flag
      5  u8   flags        bit 0: END (the sender's last datagram of this session)
                           bit 1: CLOCK (version 2: the clock field follows)
      6  u8   n_ids        entries of the id table
      7  u8   reserved     0
      8  u32  sender_id    the sender (a receiver hub, a replay)
     12  u32  session      random at each sender start: a new value is a restart
     16  u32  seq          0, 1, 2, ... within a session
     20  u16  count        events in this datagram
     22  u16  reserved     0
    clock, 8 bytes (CLOCK only): f64 clock_s, every event of this sender earlier
      than clock_s is in this datagram or an earlier one of the session
    id table, n_ids entries: u8 length (1..255), then that many UTF-8 bytes
    events, count x 11 bytes: f64 time_s, u8 receiver, u8 transmitter, u8 kind
    trailer: u32 CRC-32 (zlib) of every byte before it

Ids: ``receiver`` and ``transmitter`` index the datagram's own id table, which
holds the spec's string ids (``"R1"``, ``"T7"``) used in it.  Every datagram is
thus decodable on its own (no dictionary to lose with a lost datagram) and the
ids are the files' ids.  ``kind``: 0 sync, 1 plane1, 2 plane2 (as
:data:`dockpose.wmps.observations.KIND_NAMES`).  ``time_s`` is the receiver
clock, as in the events file.

A sender that knows its own clock reports it (``CLOCK``), in its event
datagrams and, while it has no event to send, in datagrams of none: a receiver
that has every datagram up to one of them knows no event before ``clock_s`` is
still to come, without waiting for a later event (``docs/stream-format.md``).

Decoding checks everything and raises :class:`DatagramError` with a short
``reason`` (one of :data:`DROP_REASONS`) that the receiver counts.  The events'
checks and codes are one compiled pass (:func:`_event_codes_kernel`): the live
service decodes hundreds of datagrams a second, and their numpy form was a
dozen small array calls per datagram.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np
from numba import njit

MAGIC = b"DPWE"
VERSION = 2
VERSIONS = (1, 2)  # read; written: 1 without a clock, 2 with one
FLAG_END = 0x01
FLAG_CLOCK = 0x02
CLOCK = struct.Struct("<d")
HEADER = struct.Struct("<4sBBBBIIIHH")
EVENT_DTYPE = np.dtype(
    [("time_s", "<f8"), ("receiver", "u1"), ("transmitter", "u1"), ("kind", "u1")]
)
CRC = struct.Struct("<I")
MAX_DATAGRAM_BYTES = 1400  # below a 1500-byte Ethernet MTU: never fragmented
MAX_EVENTS = 100
DROP_REASONS = (
    "truncated",
    "bad_magic",
    "bad_version",
    "bad_length",
    "bad_crc",
    "bad_id",
    "bad_kind",
    "bad_time",
)


class DatagramError(ValueError):
    """A datagram that cannot be decoded; ``reason`` is one of :data:`DROP_REASONS`."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class EventDatagram:
    """A decoded datagram.

    Attributes
    ----------
    sender_id, session, seq : int
    end : bool
        The sender's last datagram of this session.
    clock_s : float
        The sender's clock (``CLOCK``): every event of the session earlier than it
        is in this datagram or an earlier one; NaN when not reported.
    times_s : ndarray, shape (N,), float64
    ids : tuple of str
        The datagram's id table (the spec's string ids).
    receiver_code, transmitter_code : ndarray, shape (N,), int64
        Each event's receiver and transmitter as indices into ``ids``.
    kind : ndarray, shape (N,), int8
    """

    sender_id: int
    session: int
    seq: int
    end: bool
    times_s: np.ndarray
    ids: tuple
    receiver_code: np.ndarray
    transmitter_code: np.ndarray
    kind: np.ndarray
    clock_s: float = float("nan")

    def __len__(self) -> int:
        return len(self.times_s)

    @property
    def receiver(self) -> tuple:
        """Each event's receiver id, length N."""
        return tuple(self.ids[i] for i in self.receiver_code)

    @property
    def transmitter(self) -> tuple:
        """Each event's transmitter id, length N."""
        return tuple(self.ids[i] for i in self.transmitter_code)


def encode(
    sender_id: int,
    session: int,
    seq: int,
    times_s,
    receiver,
    transmitter,
    kind,
    end: bool = False,
    clock_s: float | None = None,
) -> bytes:
    """One datagram of events (at most :data:`MAX_EVENTS`, at most 255 distinct ids).

    Parameters
    ----------
    sender_id, session, seq : int
        Unsigned 32-bit.
    times_s : array_like, shape (N,)
    receiver, transmitter : sequence of str, length N
    kind : array_like of int, shape (N,)
        0 sync, 1 plane1, 2 plane2.
    end : bool
        Mark the sender's last datagram.
    clock_s : float, optional
        The sender's clock, s (finite): no event of the session earlier than it is
        still to be sent.  Given, the datagram is version 2 with ``CLOCK``; else
        version 1 (readable by every reader).
    """
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    n = len(t)
    if n > MAX_EVENTS:
        raise ValueError(f"at most {MAX_EVENTS} events per datagram, got {n}")
    table: dict[str, int] = {}
    r_idx = np.empty(n, np.uint8)
    x_idx = np.empty(n, np.uint8)
    for i, (r, x) in enumerate(zip(receiver, transmitter, strict=True)):
        r_idx[i] = table.setdefault(str(r), len(table))
        x_idx[i] = table.setdefault(str(x), len(table))
    if len(table) > 255:
        raise ValueError("more than 255 distinct ids in one datagram")
    ids = b"".join(_id_bytes(s) for s in table)
    ev = np.empty(n, EVENT_DTYPE)
    ev["time_s"], ev["receiver"], ev["transmitter"] = t, r_idx, x_idx
    ev["kind"] = np.asarray(kind, dtype=np.uint8).reshape(-1)
    flags = FLAG_END if end else 0
    clock = b""
    if clock_s is not None:
        if not np.isfinite(clock_s):
            raise ValueError(f"clock_s must be finite, got {clock_s!r}")
        flags |= FLAG_CLOCK
        clock = CLOCK.pack(float(clock_s))
    version = 2 if clock else 1
    head = HEADER.pack(MAGIC, version, flags, len(table), 0, sender_id, session, seq, n, 0)
    body = head + clock + ids + ev.tobytes()
    return body + CRC.pack(zlib.crc32(body))


def _id_bytes(s: str) -> bytes:
    b = s.encode("utf-8")
    if not 1 <= len(b) <= 255:
        raise ValueError(f"an id must be 1..255 UTF-8 bytes: {s!r}")
    return bytes([len(b)]) + b


def decode(data: bytes) -> EventDatagram:
    """Decode and check one datagram; :class:`DatagramError` if it is not valid."""
    if len(data) < HEADER.size + CRC.size:
        raise DatagramError("truncated", f"{len(data)} bytes, shorter than a header")
    magic, version, flags, n_ids, _, sender, session, seq, count, _ = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise DatagramError("bad_magic", f"magic {magic!r}")
    if version not in VERSIONS or (flags & FLAG_CLOCK and version < 2):
        raise DatagramError(
            "bad_version", f"version {version} flags {flags:#x} (this reader knows {VERSIONS})"
        )
    (crc,) = CRC.unpack_from(data, len(data) - CRC.size)
    start = HEADER.size
    clock_s = float("nan")
    if flags & FLAG_CLOCK:
        start += CLOCK.size
        if len(data) < start + CRC.size:
            raise DatagramError("truncated", f"{len(data)} bytes, shorter than a clock header")
    ids, pos = _id_table(data, n_ids, start)
    expected = pos + count * EVENT_DTYPE.itemsize + CRC.size
    if len(data) != expected:
        reason = "truncated" if len(data) < expected else "bad_length"
        raise DatagramError(reason, f"{len(data)} bytes, header says {expected}")
    if zlib.crc32(memoryview(data)[: len(data) - CRC.size]) != crc:
        raise DatagramError("bad_crc", "CRC-32 mismatch")
    if flags & FLAG_CLOCK:
        (clock_s,) = CLOCK.unpack_from(data, HEADER.size)
        if not np.isfinite(clock_s):
            raise DatagramError("bad_time", "non-finite clock")
    t = np.frombuffer(data, EVENT_DTYPE, count=count, offset=pos)["time_s"].astype(np.float64)
    rc, tc, kind = np.empty(count, np.int64), np.empty(count, np.int64), np.empty(count, np.int8)
    if count:
        raw = np.frombuffer(data, np.uint8, count=count * EVENT_DTYPE.itemsize, offset=pos)
        bad = _event_codes_kernel(raw, n_ids, t, rc, tc, kind)
        if bad:
            raise DatagramError(*_EVENT_ERRORS[bad - 1])
    return EventDatagram(
        sender_id=sender,
        session=session,
        seq=seq,
        end=bool(flags & FLAG_END),
        times_s=t,
        ids=ids,
        receiver_code=rc,
        transmitter_code=tc,
        kind=kind,
        clock_s=clock_s,
    )


_EVENT_ERRORS = (
    ("bad_id", "event refers past the id table"),
    ("bad_kind", "kind is not 0, 1 or 2"),
    ("bad_time", "non-finite time"),
)


@njit(cache=True, nogil=True)
def _event_codes_kernel(raw, n_ids, times_s, receiver_code, transmitter_code, kind):
    """Check a datagram's events and copy out their codes.

    ``raw`` holds the events' bytes (N x 11, uint8), ``times_s`` their times.  Returns
    0 when every event is valid, else the first failed check over the whole datagram
    in the order 1 an id past the table, 2 a kind not 0, 1 or 2, 3 a non-finite time
    (an index into :data:`_EVENT_ERRORS`, plus one).  Fills ``receiver_code``,
    ``transmitter_code`` (int64) and ``kind`` (int8), shape (N,) each.
    """
    bad_id = False
    bad_kind = False
    bad_time = False
    for i in range(times_s.shape[0]):
        r = raw[11 * i + 8]
        x = raw[11 * i + 9]
        k = raw[11 * i + 10]
        if r >= n_ids or x >= n_ids:
            bad_id = True
        if k > 2:
            bad_kind = True
        if not np.isfinite(times_s[i]):
            bad_time = True
        receiver_code[i] = r
        transmitter_code[i] = x
        kind[i] = k
    if bad_id:
        return 1
    if bad_kind:
        return 2
    if bad_time:
        return 3
    return 0


_ID_TABLES: dict[bytes, tuple] = {}  # id tables decoded before, by their bytes


def _id_table(data: bytes, n_ids: int, start: int = HEADER.size) -> tuple[tuple, int]:
    """The datagram's ids and the offset after its id table (which begins at ``start``);
    DatagramError if bad.

    A sender repeats a few tables, so a table whose bytes were decoded before is
    looked up once its length bytes are checked; any other (or a bad one) is
    decoded id by id with the checks in their order.
    """
    end = len(data) - CRC.size
    pos = start
    for _ in range(n_ids):
        if pos >= end:
            break
        k = data[pos]
        if k == 0 or pos + 1 + k > end:
            break
        pos += 1 + k
    else:
        key = bytes(data[start:pos])
        ids = _ID_TABLES.get(key)
        if ids is not None:
            return ids, pos
    pos = start
    out = []
    for _ in range(n_ids):
        if pos >= end:
            raise DatagramError("truncated", "id table runs past the end")
        k = data[pos]
        if k == 0 or pos + 1 + k > end:
            raise DatagramError("truncated", "id runs past the end")
        try:
            out.append(data[pos + 1 : pos + 1 + k].decode("utf-8"))
        except UnicodeDecodeError:
            raise DatagramError("bad_id", "id is not UTF-8") from None
        pos += 1 + k
    ids = tuple(out)
    if len(_ID_TABLES) >= 4096:
        _ID_TABLES.clear()
    _ID_TABLES[bytes(data[start:pos])] = ids
    return ids, pos


def max_events_for(ids_bytes: int) -> int:
    """Events that fit one datagram beside an id table of ``ids_bytes`` bytes (and a clock)."""
    room = MAX_DATAGRAM_BYTES - HEADER.size - CLOCK.size - CRC.size - ids_bytes
    return max(1, min(MAX_EVENTS, room // EVENT_DTYPE.itemsize))
