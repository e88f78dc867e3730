"""The one pose message of the live stream (msgpack, versioned).

Every live service of dockpose (``dockpose wmps live``, ``dockpose vision live``)
publishes the same message type; ``docs/stream-format.md`` is its reference.
A message is a msgpack map with short string keys; :data:`MESSAGE_VERSION` is
its first entry (``"v"``) and a reader refuses a version it does not know.

Three kinds (``"kind"``):

``pose``
    One epoch (wMPS time node) or frame (vision).  ``status`` is a
    :class:`dockpose.status.Status` value; only ``ok`` carries the pose, its
    covariance and a residual; every other status keeps the message with those
    fields empty (``None``), exactly as a poses file keeps the row.
``heartbeat``
    Nothing to report (no data arrived, the service waits): ``status`` says
    why, ``t_valid_s`` is the latest data time seen (NaN before any data).
``end``
    End of stream (input ended or the service stops); ``summary`` holds the
    service's counts.

Frames and units: the pose maps frame X into frame Y (``frame = "X2Y"``,
``x_Y = R x_X + t``): ``BCS2GCS`` for wMPS bodies, ``P2A`` for vision.  ``t_mm``
in mm, ``quat_wxyz`` (w, x, y, z), ``euler_deg`` the paper's ``(rx, ry, rz)``
with ``R = Rz(rz) Ry(ry) Rx(rx)``, deg.  ``cov`` is the 6x6 covariance of
``(x, y, z mm, rx, ry, rz deg)`` as a row-major list of 36 floats.  Times:
``t_valid_s`` in the data's own clock (events' ``time_s`` or frames'
``time_s``), ``t_published_s`` wall clock (Unix s), ``latency_s`` from the
arrival of the last input datagram or frame the epoch needed to publication.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import msgpack
import numpy as np

from dockpose.status import Status

MESSAGE_VERSION = 1
KINDS = ("pose", "heartbeat", "end")


class MessageError(ValueError):
    """A payload that is not a valid pose message of a known version."""


@dataclass(frozen=True)
class Quality:
    """How an estimate was supported.

    Attributes
    ----------
    n_used : int
        Constraints (wMPS plane hits) or vertices (vision) used.
    n_rejected : int
        Of those available, the ones rejected (unusable hits, vertices dropped).
    residual : float
        RMS residual (``residual_unit``); NaN without a pose.
    residual_unit : str
        ``"mm"`` (wMPS point-to-plane) or ``"px"`` (vision reprojection).
    n_input_gaps : int
        Input datagrams known lost (sequence gaps) while this epoch's data arrived.
    """

    n_used: int = 0
    n_rejected: int = 0
    residual: float = math.nan
    residual_unit: str = "mm"
    n_input_gaps: int = 0


@dataclass(frozen=True)
class PoseMessage:
    """One message of the live stream (see the module docstring for the fields)."""

    kind: str
    stream: str
    seq: int
    t_valid_s: float
    t_published_s: float
    status: Status
    frame: str = "BCS2GCS"
    t_mm: tuple | None = None
    quat_wxyz: tuple | None = None
    euler_deg: tuple | None = None
    cov: tuple | None = None
    quality: Quality = field(default_factory=Quality)
    latency_s: float = math.nan
    summary: dict | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise MessageError(f"unknown message kind {self.kind!r}")
        object.__setattr__(self, "status", Status(self.status))
        has_pose = self.t_mm is not None
        if self.status is Status.OK and self.kind == "pose":
            if not has_pose or self.quat_wxyz is None or self.euler_deg is None:
                raise MessageError("an ok pose message needs t_mm, quat_wxyz and euler_deg")
            vals = [*self.t_mm, *self.quat_wxyz, *self.euler_deg]
            if len(vals) != 10 or not all(math.isfinite(v) for v in vals):
                raise MessageError("an ok pose message needs 3 + 4 + 3 finite pose values")
            if self.cov is not None and len(self.cov) != 36:
                raise MessageError("cov must hold 36 values (6 x 6, row-major)")
        elif has_pose or self.quat_wxyz is not None or self.cov is not None:
            raise MessageError(f"a '{self.status}' {self.kind} message carries no pose fields")

    @property
    def ok(self) -> bool:
        """True for a pose message with status ``ok`` (the only kind with a pose)."""
        return self.kind == "pose" and self.status is Status.OK

    def cov_6x6(self) -> np.ndarray | None:
        """The covariance as an array, shape (6, 6), or None."""
        return None if self.cov is None else np.asarray(self.cov, dtype=float).reshape(6, 6)

    def to_bytes(self) -> bytes:
        """msgpack payload (version first)."""
        out = {"v": MESSAGE_VERSION}
        for f in _FIELDS:
            v = getattr(self, f)
            if v is not None:
                out[f] = v
        out["status"] = str(self.status)
        out["quality"] = self.quality.__dict__
        return msgpack.packb(out, use_bin_type=True)

    @classmethod
    def from_bytes(cls, payload: bytes) -> PoseMessage:
        """Decode a payload; :class:`MessageError` for anything but a valid message."""
        try:
            d = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        except (ValueError, msgpack.UnpackException, TypeError) as exc:
            raise MessageError(f"not a msgpack message: {exc}") from None
        if not isinstance(d, dict):
            raise MessageError("a message is a msgpack map")
        version = d.pop("v", None)
        if version != MESSAGE_VERSION:
            raise MessageError(f"message version {version!r} (this reader knows {MESSAGE_VERSION})")
        q = d.pop("quality", None) or {}
        try:
            quality = Quality(**q)
            for key in ("t_mm", "quat_wxyz", "euler_deg", "cov"):
                if key in d:
                    d[key] = tuple(float(v) for v in d[key])
            return cls(quality=quality, **d)
        except (TypeError, ValueError) as exc:
            raise MessageError(f"bad message fields: {exc}") from None


_FIELDS = tuple(f.name for f in fields(PoseMessage) if f.name not in ("status", "quality"))


def pose_fields(R, t_mm, cov_user=None) -> dict:
    """``t_mm``, ``quat_wxyz``, ``euler_deg`` (and ``cov``) of a pose, as message fields.

    Parameters
    ----------
    R : ndarray, shape (3, 3)
        Rotation X -> Y.
    t_mm : ndarray, shape (3,)
    cov_user : ndarray, shape (6, 6), optional
        Covariance of ``(x, y, z mm, rx, ry, rz deg)``; left out unless finite.
    """
    return pose_fields_many([R], [t_mm], [cov_user])[0]


def pose_fields_many(Rs, ts_mm, covs_user=None) -> list[dict]:
    """:func:`pose_fields` of several poses (the bodies of one wMPS node), the rotations
    converted in one scipy call; each dict equals :func:`pose_fields` of its pose.

    Parameters
    ----------
    Rs : sequence of ndarray, shape (3, 3) each, length N
    ts_mm : sequence of ndarray, shape (3,) each, length N
    covs_user : sequence of (ndarray, shape (6, 6), or None), length N, optional
    """
    from dockpose.geometry.rotations import quat_wxyz_and_euler_zyx_from_R

    n = len(Rs)
    if n == 0:
        return []
    quat, rxryrz = quat_wxyz_and_euler_zyx_from_R(np.asarray(Rs, dtype=float).reshape(n, 3, 3))
    quats, eulers = quat.tolist(), np.rad2deg(rxryrz).tolist()
    ts = np.asarray(ts_mm, dtype=float).reshape(n, 3).tolist()
    covs = [None] * n
    given = [k for k in range(n) if covs_user is not None and covs_user[k] is not None]
    if given:  # one array for all of them (a node's bodies)
        C = np.asarray([covs_user[k] for k in given], dtype=float).reshape(len(given), 36)
        finite = np.isfinite(C).all(axis=1).tolist()
        for k, ok, row in zip(given, finite, C.tolist(), strict=True):
            if ok:
                covs[k] = tuple(row)
    out = []
    for k in range(n):
        f = {"t_mm": tuple(ts[k]), "quat_wxyz": tuple(quats[k]), "euler_deg": tuple(eulers[k])}
        if covs[k] is not None:
            f["cov"] = covs[k]
        out.append(f)
    return out
