"""In-memory forms of wMPS raw data and of the observations derived from it.

:class:`EventTable` is the events file of the spec (``time_s, receiver,
transmitter, kind``) with the ids replaced by indices into the body's receivers
and the network's transmitters.  Whatever produced the data (hardware, our
simulator, another tool), solvers see only this.

:class:`Hits` is one row per plane hit with its head angle, made from an
``EventTable`` by :mod:`dockpose.wmps.angles` following the spec's sync rule.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

KIND_SYNC = 0
KIND_PLANE1 = 1
KIND_PLANE2 = 2
KIND_NAMES = ("sync", "plane1", "plane2")
KIND_CODES = {name: code for code, name in enumerate(KIND_NAMES)}


@dataclass(frozen=True)
class EventTable:
    """Raw wMPS events, in time order.

    Attributes
    ----------
    times_s : ndarray, shape (N,), float64
        Receiver clock time of each event, s.
    receiver_index : ndarray, shape (N,), int
        Index into ``receiver_ids`` (the body file's receivers, in file order).
    transmitter_index : ndarray, shape (N,), int
        Index into ``transmitter_ids`` (the network file's transmitters).
    kind : ndarray, shape (N,), int8
        ``KIND_SYNC``, ``KIND_PLANE1`` or ``KIND_PLANE2``.
    receiver_ids, transmitter_ids : tuple of str
    """

    times_s: np.ndarray
    receiver_index: np.ndarray
    transmitter_index: np.ndarray
    kind: np.ndarray
    receiver_ids: tuple[str, ...]
    transmitter_ids: tuple[str, ...]

    def __post_init__(self):
        object.__setattr__(self, "times_s", np.asarray(self.times_s, dtype=np.float64))
        object.__setattr__(self, "receiver_index", np.asarray(self.receiver_index, dtype=np.int64))
        object.__setattr__(
            self, "transmitter_index", np.asarray(self.transmitter_index, dtype=np.int64)
        )
        object.__setattr__(self, "kind", np.asarray(self.kind, dtype=np.int8))
        object.__setattr__(self, "receiver_ids", tuple(self.receiver_ids))
        object.__setattr__(self, "transmitter_ids", tuple(self.transmitter_ids))
        n = len(self.times_s)
        for name in ("receiver_index", "transmitter_index", "kind"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"EventTable.{name} has a different length from times_s")

    def __len__(self) -> int:
        return len(self.times_s)

    def select(self, mask) -> EventTable:
        """The events where ``mask`` (bool array or index array) selects."""
        return _rows(self, mask, EventTable)


@dataclass(frozen=True)
class Hits:
    """Plane hits with their head angles (one row per hit).

    Attributes
    ----------
    times_s : ndarray, shape (H,)
        Hit time, s.
    receiver_index, transmitter_index : ndarray, shape (H,), int
    plane_index : ndarray, shape (H,), int
        0 for plane 1, 1 for plane 2.
    theta_rad : ndarray, shape (H,)
        Head angle at the hit, rad, in [0, 2 pi) (spec rule).
    sync_s : ndarray, shape (H,)
        The sync ``s0`` that opened the hit's revolution, s.
    period_s : ndarray, shape (H,)
        Revolution period used for the angle, s.
    receiver_ids, transmitter_ids : tuple of str
    period_closed : ndarray of bool, shape (H,), or None
        True where the revolution's closing sync ``s1`` was seen, so the
        angle is exact under the spec's constant-speed rule; False where the
        spec's fallback (the period before ``s0``, or the nominal speed) was
        used -- those angles carry the revolution-to-revolution speed change
        (tens of arcsec).  None means all closed.
    bridged : ndarray of bool, shape (H,), or None
        True where the revolution was reconstructed across a missing sync (the
        interval split into equal revolutions): under speed wander such an
        angle is off by tens of arcsec.  None means none bridged.
    """

    times_s: np.ndarray
    receiver_index: np.ndarray
    transmitter_index: np.ndarray
    plane_index: np.ndarray
    theta_rad: np.ndarray
    sync_s: np.ndarray
    period_s: np.ndarray
    receiver_ids: tuple[str, ...]
    transmitter_ids: tuple[str, ...]
    period_closed: np.ndarray | None = None
    bridged: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.times_s)

    def bridged_mask(self) -> np.ndarray:
        """``bridged`` as a bool array (all False when not recorded), shape (H,)."""
        if self.bridged is None:
            return np.zeros(len(self.times_s), dtype=bool)
        return np.asarray(self.bridged, dtype=bool)

    def closed_mask(self) -> np.ndarray:
        """``period_closed`` as a bool array (all True when not recorded), shape (H,)."""
        if self.period_closed is None:
            return np.ones(len(self.times_s), dtype=bool)
        return np.asarray(self.period_closed, dtype=bool)

    def select(self, mask) -> Hits:
        """The hits where ``mask`` (bool array or index array) selects (a plain :class:`Hits`)."""
        return _rows(self, mask, Hits)


def _rows(table, mask, cls):
    """A ``cls`` (the table's own class or a base of it) of the rows ``mask`` selects.

    Array fields of ``cls`` are indexed by ``mask``; the others (the id tuples,
    optional columns left as None) are kept as they are.  Fields that only a
    subclass adds (e.g. an account of dropped events) are not carried over.
    """
    values = {}
    for f in fields(cls):
        value = getattr(table, f.name)
        values[f.name] = value[mask] if isinstance(value, np.ndarray) else value
    return cls(**values)
