"""The measured body: receivers at known positions in its frame (BCS)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Body:
    """Receivers fixed on the body.

    Attributes
    ----------
    receiver_ids : tuple of str
    positions_bcs_mm : ndarray, shape (M, 3)
        Receiver positions in the body frame, mm.
    sigma_bcs_mm : ndarray, shape (M, 3) or None
        1-sigma uncertainty of each coordinate, when calibrated (optional).
    """

    receiver_ids: tuple[str, ...]
    positions_bcs_mm: np.ndarray
    sigma_bcs_mm: np.ndarray | None = None

    def __init__(self, receiver_ids: Sequence[str], positions_bcs_mm, sigma_bcs_mm=None):
        object.__setattr__(self, "receiver_ids", tuple(receiver_ids))
        pos = np.asarray(positions_bcs_mm, dtype=float).reshape(-1, 3)
        object.__setattr__(self, "positions_bcs_mm", pos)
        if sigma_bcs_mm is not None:
            sigma_bcs_mm = np.asarray(sigma_bcs_mm, dtype=float).reshape(-1, 3)
        object.__setattr__(self, "sigma_bcs_mm", sigma_bcs_mm)
        if len(self.receiver_ids) != len(pos):
            raise ValueError("one position per receiver id is required")
        ids = list(self.receiver_ids)
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise ValueError(f"duplicate receiver id(s): {sorted(dup)}")

    def index_of(self, receiver_id: str) -> int:
        try:
            return self.receiver_ids.index(receiver_id)
        except ValueError:
            raise KeyError(f"unknown receiver id '{receiver_id}'") from None

    def __len__(self) -> int:
        return len(self.receiver_ids)
