"""Option values that arrive as strings (files, the CLI) turned into enum members.

Every option of dockpose with a fixed set of values is a :class:`enum.StrEnum`
in the module of its concept (``SyncMode``, ``MountKind``, ``BiasCorrection``,
...).  Where such a value enters (a dataclass, a solver's argument) it goes
through :func:`member_of`, so that a wrong value gives the same one-line
message everywhere: the option's name and its allowed values.
"""

from __future__ import annotations

from enum import StrEnum
from typing import TypeVar

E = TypeVar("E", bound=StrEnum)


def member_of(enum_type: type[E], value, name: str) -> E:
    """``value`` (a member or its string value) as a member of ``enum_type``.

    Parameters
    ----------
    enum_type : type of StrEnum
    value : StrEnum or str
    name : str
        What the value is for, as the message should name it (e.g. ``"objective"``).

    Raises
    ------
    ValueError
        ``"<name> must be one of <values>, not <value>"``.
    """
    if type(value) is enum_type:  # (a member already: the call is most of a solver's checks)
        return value
    try:
        return enum_type(value)
    except ValueError:
        choices = ", ".join(m.value for m in enum_type)
        raise ValueError(f"{name} must be one of {choices}, not {value!r}") from None
