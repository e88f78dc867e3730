"""Stand-ins for hardware: an events file replayed as datagrams, frames from a folder or a video.

:func:`replay_events` plays an :class:`~dockpose.wmps.observations.EventTable`
to a UDP address as a receiver hub would: events in time order, packed into
datagrams of at most ``batch_s`` of data time (and at most
:data:`~dockpose.stream.datagrams.MAX_EVENTS` events), each sent when its last
event has happened (``speed`` times real time, or as fast as possible), with
optional faults (:class:`Faults`): random loss, loss bursts, duplicates,
reordering.  All randomness comes from one seeded generator.

:func:`frames_from_directory` and :func:`frames_from_video` yield
:class:`~dockpose.vision.measure.FrameInput` rows for the vision live service.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from dockpose.stream import datagrams
from dockpose.stream.transport import UdpEventSender
from dockpose.wmps.observations import EventTable


@dataclass(frozen=True)
class Faults:
    """Network faults injected by the replay.

    Attributes
    ----------
    loss : float
        Probability that a datagram is lost.
    burst_ms : float
        Length of loss bursts (every datagram lost), ms; 0: none.
    bursts_per_s : float
        Mean rate of bursts (Poisson, in data time).
    duplicate : float
        Probability that a datagram is sent twice.
    reorder : float
        Probability that a datagram is held back and sent after the next one or two.
    """

    loss: float = 0.0
    burst_ms: float = 0.0
    bursts_per_s: float = 1.0
    duplicate: float = 0.0
    reorder: float = 0.0

    def __post_init__(self):
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"--{name} must lie in [0, 1], got {v}")
        if self.burst_ms < 0 or self.bursts_per_s < 0:
            raise ValueError("--burst-ms must be >= 0")


def datagram_slices(times_s: np.ndarray, batch_s: float = 0.001, max_events: int = 100):
    """Split time-ordered events into datagrams: index ranges ``[(a, b), ...]``.

    A datagram holds consecutive events spanning at most ``batch_s`` of data
    time and at most ``max_events`` of them.
    """
    t = np.asarray(times_s, dtype=float)
    out = []
    a, n = 0, len(t)
    while a < n:
        b = int(np.searchsorted(t, t[a] + batch_s, side="right"))
        b = min(max(b, a + 1), a + max_events, n)
        out.append((a, b))
        a = b
    return out


def _burst_mask(t_send: np.ndarray, faults: Faults, rng) -> np.ndarray:
    lost = np.zeros(len(t_send), dtype=bool)
    if faults.burst_ms <= 0 or faults.bursts_per_s <= 0 or len(t_send) == 0:
        return lost
    t0, t1 = float(t_send[0]), float(t_send[-1])
    n = rng.poisson(faults.bursts_per_s * max(t1 - t0, 0.0))
    for start in rng.uniform(t0, t1, size=n):
        lost |= (t_send >= start) & (t_send < start + faults.burst_ms * 1e-3)
    return lost


@dataclass(frozen=True)
class ClockReports:
    """The sender's clock in a replay (:func:`replay_events`).

    ``after[i]``: sent with slice ``i``'s datagram, the earliest event time not yet
    sent (the slice's last time, or less where the file's rows are out of order);
    ``idle[i]``: the clocks of the event-free datagrams sent before slice ``i``,
    one per ``batch_s`` of data time with no event.
    """

    after: list
    idle: list


def _clock_reports(times_s, slices, t_send, batch_s: float) -> ClockReports:
    """The :class:`ClockReports` of ``slices`` (:func:`datagram_slices`) of ``times_s``,
    ``t_send`` each slice's send time (its last event's), s."""
    t = np.asarray(times_s, dtype=float)
    n = len(t)
    # the earliest time at or after each row: nothing earlier is still to come
    later = np.minimum.accumulate(t[::-1])[::-1] if n else t
    after, idle = [], []
    prev = None
    for i, (_, b) in enumerate(slices):
        nxt = later[b] if b < n else math.inf
        after.append(float(min(t_send[i], nxt)))
        gaps = []
        if prev is not None:
            k = 1
            while prev + k * batch_s < min(t_send[i], later[slices[i][0]]):
                gaps.append(float(prev + k * batch_s))
                k += 1
        idle.append(gaps)
        prev = after[-1]
    return ClockReports(after, idle)


def replay_events(
    events: EventTable,
    address: str,
    speed: float = 1.0,
    faults: Faults | None = None,
    seed: int = 0,
    batch_s: float = 0.001,
    sender_id: int = 1,
    session: int | None = None,
    stop: threading.Event | None = None,
    progress=None,
) -> Counter:
    """Send ``events`` to ``udp://HOST:PORT`` as datagrams; returns the counts.

    Parameters
    ----------
    events : EventTable
        In time order.
    address : str
    speed : float
        Data time per wall time (1: real time); ``math.inf``: as fast as possible.
    faults : Faults, optional
    seed : int
        Seed of the fault draws.
    batch_s : float
        Data time one datagram may span, s.
    sender_id, session : int
        Header fields; ``session`` random if None.
    stop : threading.Event, optional
        Set it to stop early (the END datagram is still sent).
    progress : callable, optional
        Called with the data time of each datagram sent.

    Returns
    -------
    Counter
        ``datagrams`` (of events, built), ``clock_datagrams`` (of no event, the
        clock alone while idle: :class:`ClockReports`), ``sent``, ``lost`` (either
        kind), ``burst_lost``, ``duplicated``, ``reordered``, ``events``.
    """
    faults = faults or Faults()
    rng = np.random.default_rng(seed)
    sender = UdpEventSender(address, sender_id=sender_id, session=session)
    counts: Counter = Counter()
    rx_ids = np.asarray(events.receiver_ids, dtype=object)
    tx_ids = np.asarray(events.transmitter_ids, dtype=object)
    slices = datagram_slices(events.times_s, batch_s)
    t_send = np.array([events.times_s[b - 1] for _, b in slices]) if slices else np.zeros(0)
    burst = _burst_mask(t_send, faults, rng)
    lost = (rng.random(len(slices)) < faults.loss) | burst
    dup = rng.random(len(slices)) < faults.duplicate
    hold = rng.random(len(slices)) < faults.reorder
    hold_for = rng.integers(1, 3, size=len(slices))
    held: list[tuple[int, bytes]] = []  # (release after this many more datagrams, payload)
    clocks = _clock_reports(events.times_s, slices, t_send, batch_s)
    clock_rng = np.random.default_rng([seed, 1])  # (the data datagrams' draws unchanged)
    seq = 0

    def header():
        nonlocal seq
        seq += 1
        return sender.sender_id, sender.session, seq - 1

    wall0 = time.monotonic()
    data0 = float(t_send[0]) if len(t_send) else 0.0

    def wait_for(t_data):
        if math.isfinite(speed):
            wait = wall0 + (t_data - data0) / speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)

    try:
        for i, (a, b) in enumerate(slices):
            if stop is not None and stop.is_set():
                break
            for t_clock in clocks.idle[i]:
                # nothing to send for a while: the clock alone, as a hub does when idle
                wait_for(t_clock)
                payload = datagrams.encode(*header(), [], [], [], [], clock_s=t_clock)
                counts["clock_datagrams"] += 1
                if clock_rng.random() < faults.loss:
                    counts["lost"] += 1
                else:
                    sender.send(payload)
                    counts["sent"] += 1
            wait_for(t_send[i])
            payload = datagrams.encode(
                *header(),
                events.times_s[a:b],
                rx_ids[events.receiver_index[a:b]],
                tx_ids[events.transmitter_index[a:b]],
                events.kind[a:b],
                clock_s=clocks.after[i],
            )
            counts["datagrams"] += 1
            counts["events"] += b - a
            if lost[i]:
                counts["burst_lost" if burst[i] else "lost"] += 1
            elif hold[i]:
                held.append((int(hold_for[i]), payload))
                counts["reordered"] += 1
            else:
                sender.send(payload)
                counts["sent"] += 1
                if dup[i]:
                    sender.send(payload)
                    counts["duplicated"] += 1
            still = []
            for left, p in held:
                if left <= 0:
                    sender.send(p)
                    counts["sent"] += 1
                else:
                    still.append((left - 1, p))
            held = still
            if progress is not None:
                progress(float(t_send[i]))
        for _, p in held:
            sender.send(p)
            counts["sent"] += 1
        for _ in range(3):  # the END marker, three times against loss
            sender.send(datagrams.encode(*header(), [], [], [], [], True))
    finally:
        sender.close()
    return counts


def frames_from_table(table, base=None) -> Iterator:
    """FrameInput rows of a frames table (:func:`dockpose.io.vision_files.read_frames`)."""
    from dockpose.vision.measure import FrameInput

    for f, t, img, a, p in zip(
        table.frames, table.times_s, table.images, table.A2A_home, table.P2A, strict=True
    ):
        yield FrameInput(int(f), float(t), img, a, p)


def frames_from_video(path, commands_table, rate_hz: float | None = None) -> Iterator:
    """FrameInput rows of a video file (OpenCV), grey levels, with commanded poses.

    Frame ``k`` takes row ``k`` of ``commands_table`` (a frames table: its
    ``time_s`` and commanded poses; its image column is not used).  The video
    ends the sequence, or the table does, whichever is shorter.
    """
    import cv2

    from dockpose.errors import InputError
    from dockpose.vision.measure import FrameInput

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError("cannot open the video", source=str(path))
    try:
        for k in range(len(commands_table.frames)):
            ok, img = cap.read()
            if not ok:
                return
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            yield FrameInput(
                int(commands_table.frames[k]),
                float(commands_table.times_s[k]),
                img,
                commands_table.A2A_home[k],
                commands_table.P2A[k],
            )
    finally:
        cap.release()


def prefetched(frames, load_image, depth: int = 4, workers: int = 1) -> Iterator:
    """``(frame, image, available_wall_s)`` in frame order, images read ahead in threads.

    Reading and decoding an image (OpenCV and NumPy release the GIL) then
    overlaps the measurement of the previous frames; at most ``depth`` images
    are read ahead.  ``workers`` threads decode at the same time (a compressed
    PNG of 4 Mpixel costs about 40 ms of one core, more than a frame at the
    target rate; on a machine with a free core, two decoders nearly double the
    rate).  ``available_wall_s`` is when the frame's image was ready.
    ``load_image`` None: the frames' ``image`` are arrays already.
    """
    import queue
    from concurrent.futures import ThreadPoolExecutor

    workers = max(int(workers), 1)
    q: queue.Queue = queue.Queue(maxsize=max(int(depth), 1))
    done = object()
    stop = threading.Event()

    def load(fr):
        img = load_image(fr.image) if load_image is not None else fr.image
        return fr, img, time.time()

    pool = ThreadPoolExecutor(max_workers=workers) if workers > 1 else None

    def reader():
        try:
            for fr in frames:
                if stop.is_set():
                    return
                q.put(pool.submit(load, fr) if pool is not None else load(fr))
        except BaseException as exc:  # handed to the consumer, raised there
            q.put(exc)
            return
        q.put(done)

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item.result() if pool is not None else item
    finally:
        stop.set()
        while th.is_alive():  # unblock a reader waiting on a full queue
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(timeout=0.05)
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
