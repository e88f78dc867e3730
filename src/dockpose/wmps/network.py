"""A wMPS network: the transmitters of one measurement field, looked up by id."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from dockpose.wmps.transmitter import Transmitter


@dataclass(frozen=True)
class Network:
    """The set of transmitters of a field, in file order.

    Attributes
    ----------
    transmitters : tuple of Transmitter
    """

    transmitters: tuple[Transmitter, ...]

    def __init__(self, transmitters: Sequence[Transmitter]):
        object.__setattr__(self, "transmitters", tuple(transmitters))
        ids = [t.id for t in self.transmitters]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise ValueError(f"duplicate transmitter id(s): {sorted(dup)}")

    @property
    def ids(self) -> list[str]:
        return [t.id for t in self.transmitters]

    def index_of(self, transmitter_id: str) -> int:
        """Position of a transmitter; KeyError naming the id if unknown."""
        for k, t in enumerate(self.transmitters):
            if t.id == transmitter_id:
                return k
        raise KeyError(f"unknown transmitter id '{transmitter_id}'")

    def __getitem__(self, key: int | str) -> Transmitter:
        if isinstance(key, str):
            return self.transmitters[self.index_of(key)]
        return self.transmitters[key]

    def __len__(self) -> int:
        return len(self.transmitters)

    def __iter__(self) -> Iterator[Transmitter]:
        return iter(self.transmitters)
