"""Client side of the live stream: subscribe, decode, detect gaps.

``subscribe(address)`` yields :class:`~dockpose.stream.messages.PoseMessage`
objects in arrival order, and a :class:`Gap` before a message whenever that
stream's sequence number jumped (messages lost on the way, e.g. dropped at
this subscriber's high-water mark because it read too slowly).  Every message
carries its stream's own sequence number, so each gap is seen.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass

from dockpose.stream.messages import MessageError, PoseMessage


@dataclass(frozen=True)
class Gap:
    """Messages of ``stream`` lost between ``after_seq`` and ``next_seq``.

    A ``next_seq`` lower than ``after_seq`` means the publisher restarted.
    """

    stream: str
    after_seq: int
    next_seq: int

    @property
    def n_missing(self) -> int:
        return max(self.next_seq - self.after_seq - 1, 0)


class Subscription:
    """An open subscription; iterate it, or call :meth:`receive`.

    Attributes
    ----------
    counts : Counter
        ``messages``, ``gaps``, ``missing`` (messages lost), ``bad`` (undecodable).
    """

    def __init__(self, address: str, streams=(), rcvhwm: int = 1000, conflate: bool = False):
        import zmq

        self._zmq = zmq
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.RCVHWM, int(rcvhwm))
        self.sock.setsockopt(zmq.LINGER, 0)
        if conflate:
            self.sock.setsockopt(zmq.CONFLATE, 1)
        for s in streams or [""]:
            self.sock.setsockopt(zmq.SUBSCRIBE, s.encode("utf-8"))
        self.sock.connect(address)
        self.last_seq: dict[str, int] = {}
        self.counts: Counter = Counter()
        self._pending: list = []

    def receive(self, timeout_s: float | None = None):
        """The next Gap or PoseMessage, or None after ``timeout_s`` (None: wait)."""
        if self._pending:
            return self._pending.pop(0)
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            wait = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            if not self.sock.poll(None if wait is None else int(wait * 1000)):
                return None
            frames = self.sock.recv_multipart()
            try:
                msg = PoseMessage.from_bytes(frames[-1])
            except MessageError:
                self.counts["bad"] += 1
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            self.counts["messages"] += 1
            prev = self.last_seq.get(msg.stream)
            self.last_seq[msg.stream] = msg.seq
            if prev is not None and msg.seq != prev + 1:
                gap = Gap(msg.stream, prev, msg.seq)
                self.counts["gaps"] += 1
                self.counts["missing"] += gap.n_missing
                self._pending.append(msg)
                return gap
            return msg

    def __iter__(self) -> Iterator:
        while True:
            item = self.receive()
            if item is not None:
                yield item

    def close(self) -> None:
        self.sock.close(0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def subscribe(
    address: str,
    streams=(),
    timeout_s: float | None = None,
    until_end: bool = True,
    rcvhwm: int = 1000,
) -> Iterator:
    """Yield the stream's messages (and :class:`Gap` markers) from ``address``.

    Parameters
    ----------
    address : str
        The publisher's endpoint, e.g. ``tcp://127.0.0.1:5601``.
    streams : sequence of str
        Stream ids to receive (default: all).
    timeout_s : float, optional
        Stop when nothing arrives for this long (None: wait forever).
    until_end : bool
        Stop after an end-of-stream message once every stream seen so far
        has ended.
    rcvhwm : int
        Receive high-water mark of this subscriber.

    Yields
    ------
    PoseMessage or Gap
    """
    with Subscription(address, streams, rcvhwm) as sub:
        ended: set = set()
        while True:
            item = sub.receive(timeout_s)
            if item is None:
                return
            yield item
            if isinstance(item, PoseMessage) and item.kind == "end":
                ended.add(item.stream)
                if until_end and ended >= set(sub.last_seq):
                    return
