"""The vision measurement fed frame by frame: one ``P2A`` pose message per frame.

The only place where the live service calls the vision chain; it calls the
same :func:`dockpose.vision.measure.measure_frame` as ``dockpose vision
measure`` does, frame after frame, with the same tracking state as
:func:`dockpose.vision.measure.measure_frames` (the previous frame's ``P2A``
as prior while it was ok and within the docking conditions of its ``p*``), and
turns each result into a :class:`~dockpose.stream.messages.PoseMessage`
(``frame = "P2A"``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from dockpose.errors import InputError
from dockpose.geometry.so3 import cov_user_from_tangent
from dockpose.status import Status
from dockpose.stream.messages import PoseMessage, Quality, pose_fields
from dockpose.vision.measure import FrameInput, FrameMeasurement, MeasureParams, measure_frame


@dataclass(frozen=True)
class FrameResult:
    """One frame's measurement with its timing.

    Attributes
    ----------
    frame : FrameInput
    measurement : FrameMeasurement
    available_s : float
        Wall clock when the frame's image was available (read or decoded).
    """

    frame: FrameInput
    measurement: FrameMeasurement
    available_s: float


class VisionLiveEngine:
    """Measures frames one at a time with fixed camera, mechanisms and parameters."""

    def __init__(self, camera, active, passive, params: MeasureParams | None = None):
        self.camera, self.active, self.passive = camera, active, passive
        self.params = params or MeasureParams()
        self.n_vertices_max = 2 * (len(active.petals) + len(passive.petals))
        self.prior = None  # tracking state, as measure_frames keeps it

    def measure(self, frame: FrameInput, image: np.ndarray, available_s: float) -> FrameResult:
        """Measure one frame; an image of another size than the camera's is bad input."""
        want = (self.camera.height, self.camera.width)
        if np.shape(image) != want:
            where = frame.image if not isinstance(frame.image, np.ndarray) else None
            raise InputError(
                f"frame {frame.frame}: image of shape {np.shape(image)}, the camera file "
                f"says {want[1]}x{want[0]} px",
                source=None if where is None else str(where),
            )
        m = measure_frame(
            image,
            self.camera,
            self.active,
            self.passive,
            frame.A2A_home,
            frame.P2A_expected,
            self.params,
            None,
            self.prior,
        )
        self.prior = None
        if m.status == "ok" and self.params.docking.contains(m.P2A, frame.P2A_expected, slack=1.5):
            self.prior = m.P2A
        return FrameResult(frame, m, available_s)

    def message(self, r: FrameResult, stream: str, seq: int) -> PoseMessage:
        """The pose message of a frame result (published now)."""
        m = r.measurement
        status = Status(m.status)
        fields = {}
        if status is Status.OK and m.P2A is not None:
            cov = None
            if m.cov_6x6 is not None:
                cov = cov_user_from_tangent(np.asarray(m.cov_6x6), m.P2A.R)
            fields = pose_fields(m.P2A.R, m.P2A.t_mm, cov)
        n_used = int(m.active.n_vertices + m.passive.n_vertices)
        rms = [v for v in (m.active.rms_px, m.passive.rms_px) if math.isfinite(v)]
        residual = float(np.sqrt(np.mean(np.square(rms)))) if rms else math.nan
        now = time.time()
        return PoseMessage(
            kind="pose",
            stream=stream,
            seq=seq,
            t_valid_s=float(r.frame.time_s),
            t_published_s=now,
            status=status,
            frame="P2A",
            quality=Quality(n_used, self.n_vertices_max - n_used, residual, "px", 0),
            latency_s=now - r.available_s,
            **fields,
        )
