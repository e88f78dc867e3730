"""The vision live service: frames in (folder or video), one ``P2A`` message per frame out.

Frames come from an iterator of :class:`~dockpose.vision.measure.FrameInput`
(:mod:`dockpose.stream.sources`), paced at ``rate_hz`` if given (a camera's
frame rate) or as fast as they can be measured.  The commanded pose of the
active mechanism comes with each frame (a frames file) or, with a
``commands`` subscription, from the latest ``A2A_home`` message received
before the frame: a frame measured before any command arrived is published
with status ``no_data``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import replace

import numpy as np

from dockpose.geometry.transforms import Pose
from dockpose.status import Status
from dockpose.stream.messages import PoseMessage
from dockpose.stream.sources import prefetched
from dockpose.stream.vision_engine import FrameResult, VisionLiveEngine


class LatestCommand:
    """The newest commanded ``A2A_home`` pose of a subscription (non-blocking)."""

    def __init__(self, subscription):
        self.sub = subscription
        self.pose: Pose | None = None

    def update(self) -> Pose | None:
        while True:
            item = self.sub.receive(timeout_s=0.0)
            if item is None:
                return self.pose
            if isinstance(item, PoseMessage) and item.ok:
                self.pose = Pose.from_quat_wxyz(np.asarray(item.t_mm), np.asarray(item.quat_wxyz))


def run_vision_live(
    engine: VisionLiveEngine,
    frames,
    load_image,
    publisher,
    stream: str = "P2A",
    rate_hz: float | None = None,
    commands: LatestCommand | None = None,
    stop: threading.Event | None = None,
    on_message=None,
    summary_out: dict | None = None,
    warm_up: bool = True,
    prefetch: int = 4,
    decoders: int = 1,
) -> dict:
    """Measure and publish every frame; returns the summary (also in the end message).

    Parameters
    ----------
    engine : VisionLiveEngine
    frames : iterable of FrameInput
    load_image : callable or None
        ``load_image(frame.image) -> ndarray``; None when images are arrays.
    publisher : PosePublisher
    stream : str
    rate_hz : float, optional
        Pace frames at this rate (None: as fast as possible).
    commands : LatestCommand, optional
        Commanded poses from a subscription instead of the frames' own.
    stop : threading.Event, optional
    on_message : callable, optional
    summary_out : dict, optional
        Filled with the summary even when the run is interrupted.
    warm_up : bool
        Measure the first frame once, unpublished, before the clock starts, so
        that loading the compiled kernels does not count as latency.
    prefetch : int
        Images read ahead (:func:`dockpose.stream.sources.prefetched`).
    decoders : int
        Threads reading and decoding images at the same time.

    Returns
    -------
    dict
        ``poses`` (count by status), ``frames``, ``seconds`` (wall, from the
        first published frame), ``cpu_s`` (this process's CPU time over those
        seconds, the decoding threads included), ``latency_p50_ms``,
        ``latency_p99_ms``, ``latency_max_ms`` (from the image ready to the
        pose published).
    """
    counts: Counter = Counter()
    latencies = []
    seq = 0
    t0 = time.monotonic()
    c0 = time.process_time()
    last_t = -math.inf

    def publish(msg):
        nonlocal seq
        publisher.publish(msg)
        seq += 1
        if on_message is not None:
            on_message(msg)

    stream_in = prefetched(frames, load_image, depth=prefetch, workers=decoders)
    try:
        for k, (fr, image, available) in enumerate(stream_in):
            if k == 0 and warm_up and commands is None:
                engine.measure(fr, image, available)  # loads the compiled kernels
                engine.prior = None  # the warm-up is not part of the sequence
                t0, c0 = time.monotonic(), time.process_time()
            if stop is not None and stop.is_set():
                break
            if rate_hz:
                wait = t0 + k / rate_hz - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            # the frame is handed over now (a camera delivers it at its frame time);
            # time it spent read ahead in the queue is not latency
            available = max(available, time.time())
            last_t = fr.time_s
            if commands is not None:
                A2A = commands.update()
                if A2A is None:
                    publish(
                        PoseMessage(
                            "pose", stream, seq, fr.time_s, time.time(), Status.NO_DATA, frame="P2A"
                        )
                    )
                    counts[str(Status.NO_DATA)] += 1
                    continue
                fr = replace(fr, A2A_home=A2A)
            r: FrameResult = engine.measure(fr, image, available)
            msg = engine.message(r, stream, seq)
            publish(msg)
            counts[str(msg.status)] += 1
            latencies.append(msg.latency_s)
    finally:
        stream_in.close()
        lat = np.asarray(latencies) if latencies else np.full(1, np.nan)
        summary = {
            "poses": dict(counts),
            "frames": int(sum(counts.values())),
            "seconds": time.monotonic() - t0,
            "cpu_s": time.process_time() - c0,
            "latency_p50_ms": float(np.nanpercentile(lat, 50) * 1e3),
            "latency_p99_ms": float(np.nanpercentile(lat, 99) * 1e3),
            "latency_max_ms": float(np.max(lat) * 1e3),
        }
        end = PoseMessage(
            "end", stream, seq, last_t, time.time(), Status.NO_DATA, frame="P2A", summary=summary
        )
        publish(end)
        if summary_out is not None:
            summary_out.update(summary)
    return summary
