"""Transport of the live stream: UDP event datagrams in, ZeroMQ PUB pose messages out.

:class:`UdpEventReceiver` binds a UDP socket, decodes each datagram
(:mod:`dockpose.stream.datagrams`), and keeps per sender the account of what it
dropped and why (:class:`SequenceTracker`: duplicates, datagrams lost by
sequence gaps, reordered ones, sender restarts).  Arrival times are the
kernel's receive time stamps (``SO_TIMESTAMP`` on Linux) so that the latency
a message reports includes the time a datagram waited in the socket buffer.

:class:`PosePublisher` binds a ZeroMQ PUB socket with a send high-water mark:
a subscriber that does not keep up loses messages at its own queue (it sees
them as sequence gaps, :mod:`dockpose.stream.client`) and never blocks the
publisher.  Messages go out as two frames ``[stream id, msgpack payload]`` so
a subscriber can filter by stream.
"""

from __future__ import annotations

import errno
import random
import socket
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from urllib.parse import urlparse

from dockpose.errors import InputError
from dockpose.stream.datagrams import DatagramError, decode
from dockpose.stream.messages import PoseMessage

_SO_TIMESTAMP = 29  # Linux <asm-generic/socket.h>; struct timeval ancillary data
_TIMEVAL = struct.Struct("@ll")
RECV_BUFFER_BYTES = 8 << 20
DEFAULT_HWM = 1000


def parse_udp_address(text: str, option: str = "--listen") -> tuple[str, int]:
    """``udp://HOST:PORT`` -> ``(host, port)``; InputError naming ``option`` otherwise."""
    u = urlparse(text)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme != "udp" or not u.hostname or port is None:
        raise InputError(f"expected udp://HOST:PORT, got {text!r}", key=option)
    return u.hostname, port


def check_zmq_address(text: str, option: str = "--publish") -> str:
    """A ZeroMQ endpoint ``tcp://HOST:PORT`` or ``ipc://PATH``; InputError otherwise."""
    u = urlparse(text)
    if u.scheme not in ("tcp", "ipc", "inproc") or not (u.netloc or u.path):
        raise InputError(f"expected tcp://HOST:PORT (or ipc://PATH), got {text!r}", key=option)
    return text


@dataclass
class _SenderState:
    session: int
    highest: int
    seen: set = field(default_factory=set)
    missing: set = field(default_factory=set)


class SequenceTracker:
    """Per-sender sequence bookkeeping: duplicates, gaps, reordering, restarts.

    Parameters
    ----------
    window : int
        Sequence numbers remembered behind the highest one seen: a datagram
        within the window that filled a gap counts as reordered; a gap older
        than the window counts as lost; a datagram older than the window is
        dropped (``too_old``), as its duplicate status is unknown.
    """

    def __init__(self, window: int = 4096):
        self.window = int(window)
        self.senders: dict[int, _SenderState] = {}
        self.counts: Counter = Counter()

    def accept(self, sender: int, session: int, seq: int) -> str:
        """Classify one datagram: ``"new"``, ``"restart"``, ``"reordered"``, or a drop
        reason ``"duplicate"`` / ``"too_old"``."""
        st = self.senders.get(sender)
        if st is None or st.session != session:
            if st is not None:
                self.counts["restarts"] += 1
                self.counts["lost"] += len(st.missing)
            self.senders[sender] = _SenderState(session, seq, {seq})
            return "new" if st is None else "restart"
        if seq in st.seen:
            self.counts["duplicate"] += 1
            return "duplicate"
        if seq > st.highest:
            if seq - st.highest > 1:
                gap = range(max(st.highest + 1, seq - self.window), seq)
                st.missing.update(gap)
                self.counts["gaps"] += 1
            st.highest = seq
            st.seen.add(seq)
            self._age(st)
            return "new"
        if seq <= st.highest - self.window:
            self.counts["too_old"] += 1
            return "too_old"
        st.seen.add(seq)
        st.missing.discard(seq)
        self.counts["reordered"] += 1
        return "reordered"

    def _age(self, st: _SenderState) -> None:
        floor = st.highest - self.window
        if len(st.seen) > 2 * self.window:
            st.seen = {s for s in st.seen if s > floor}
        old = [s for s in st.missing if s <= floor]
        if old:
            self.counts["lost"] += len(old)
            st.missing.difference_update(old)

    def n_missing(self) -> int:
        """Datagrams currently missing (lost unless they still arrive reordered)."""
        return sum(len(st.missing) for st in self.senders.values())

    def n_lost(self) -> int:
        """Datagrams lost so far: aged-out gaps plus the ones still missing."""
        return int(self.counts["lost"]) + self.n_missing()


class UdpEventReceiver:
    """A bound UDP socket that yields decoded event datagrams with arrival times.

    Attributes
    ----------
    dropped : Counter
        Datagrams dropped, by reason (:data:`dockpose.stream.datagrams.DROP_REASONS`,
        ``duplicate``, ``too_old``).
    tracker : SequenceTracker
    n_received : int
        Datagrams read from the socket.
    """

    def __init__(self, address: str):
        host, port = parse_udp_address(address)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            self._stamps = sys.platform.startswith("linux")
            if self._stamps:
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMP, 1)
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise InputError(
                f"cannot listen on {address}: {exc.strerror}", key="--listen"
            ) from None
        self.address = f"udp://{host}:{self.sock.getsockname()[1]}"
        self.dropped: Counter = Counter()
        self.tracker = SequenceTracker()
        self.n_received = 0

    def receive(self, timeout_s: float, max_datagrams: int = 256) -> list:
        """Datagrams that arrive within ``timeout_s`` (then all already queued, up to a bound).

        Returns
        -------
        list of (EventDatagram, arrival_wall_s, tag)
            ``tag`` from :meth:`SequenceTracker.accept` (``new``, ``restart``,
            ``reordered``); dropped datagrams are counted, not returned.
        """
        out = []
        self.sock.settimeout(max(timeout_s, 0.0))
        for _ in range(max_datagrams):
            try:
                if self._stamps:
                    data, anc, _flags, _addr = self.sock.recvmsg(65536, socket.CMSG_SPACE(16))
                    t_arr = _arrival(anc)
                else:
                    data = self.sock.recv(65536)
                    t_arr = time.time()
            except (TimeoutError, BlockingIOError):
                break
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    break
                raise
            self.sock.settimeout(0.0)
            self.n_received += 1
            got = accept_datagram(data, self.tracker, self.dropped)
            if got is not None:
                out.append((got[0], t_arr, got[1]))
        return out

    def close(self) -> None:
        self.sock.close()


def accept_datagram(data: bytes, tracker, dropped, decode_fn=decode, error=DatagramError):
    """Decode one datagram and check its sequence number.

    Parameters
    ----------
    data : bytes
        The datagram as received.
    tracker : SequenceTracker
    dropped : collections.Counter
        A dropped datagram is counted here by its reason (the decoder's, or
        ``duplicate`` / ``too_old``).
    decode_fn, error : callable, exception type
        The decoder and the error it raises (benchmarks pass another revision's).

    Returns
    -------
    (Datagram, str) or None
        The datagram and its tag from :meth:`SequenceTracker.accept`, or None when
        it is dropped.
    """
    try:
        dg = decode_fn(data)
    except error as exc:
        dropped[exc.reason] += 1
        return None
    tag = tracker.accept(dg.sender_id, dg.session, dg.seq)
    if tag in ("duplicate", "too_old"):
        dropped[tag] += 1
        return None
    return dg, tag


def _arrival(ancillary) -> float:
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMP and len(data) >= _TIMEVAL.size:
            sec, usec = _TIMEVAL.unpack_from(data)
            return sec + usec * 1e-6
    return time.time()


class UdpEventSender:
    """Sends encoded datagrams to ``udp://HOST:PORT`` (the stand-in for hardware).

    ``session`` is random unless given, so a restarted sender is recognised.
    """

    def __init__(self, address: str, sender_id: int = 1, session: int | None = None):
        self.host, self.port = parse_udp_address(address, option="--to")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sender_id = int(sender_id)
        self.session = random.getrandbits(32) if session is None else int(session)

    def send(self, payload: bytes) -> None:
        try:
            self.sock.sendto(payload, (self.host, self.port))
        except OSError as exc:  # nobody listening yet (ICMP refused), buffer full
            if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN):
                raise

    def close(self) -> None:
        self.sock.close()


class PosePublisher:
    """ZeroMQ PUB socket for pose messages; never blocks.

    Parameters
    ----------
    address : str
        Endpoint to bind, e.g. ``tcp://127.0.0.1:5601`` or ``tcp://*:5601``.
    hwm : int
        Send high-water mark: messages queued per subscriber before that
        subscriber's new messages are dropped (it sees the gap).
    """

    def __init__(self, address: str, hwm: int = DEFAULT_HWM):
        import zmq

        check_zmq_address(address)
        self._zmq = zmq
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.PUB)
        self.sock.setsockopt(zmq.SNDHWM, int(hwm))
        self.sock.setsockopt(zmq.LINGER, 200)
        try:
            self.sock.bind(address)
        except zmq.ZMQError as exc:
            self.sock.close(0)
            raise InputError(f"cannot publish on {address}: {exc}", key="--publish") from None
        self.address = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.n_sent = 0
        self.n_not_queued = 0

    def publish(self, msg: PoseMessage) -> None:
        try:
            self.sock.send_multipart(
                [msg.stream.encode("utf-8"), msg.to_bytes()], flags=self._zmq.NOBLOCK
            )
            self.n_sent += 1
        except self._zmq.Again:
            self.n_not_queued += 1

    def close(self) -> None:
        self.sock.close(200)
