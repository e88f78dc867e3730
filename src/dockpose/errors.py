"""User-facing errors.

Every error that bad input can cause is a :class:`DockposeError` whose message is
one line naming the file and the line or key.  The CLI prints it and exits 1;
anything else is a bug and gets a traceback.
"""

from __future__ import annotations


class DockposeError(Exception):
    """A known, user-facing failure: one line, no traceback."""


class InputError(DockposeError):
    """Bad input data (malformed file, unknown id, missing key, ...).

    Parameters
    ----------
    message : str
        What is wrong.
    source : str, optional
        File path (or other source name) the bad data came from.
    line : int, optional
        1-based line number in ``source``.
    key : str, optional
        Key (YAML path or column) that is wrong.
    """

    def __init__(
        self,
        message: str,
        source: str | None = None,
        line: int | None = None,
        key: str | None = None,
    ):
        self.source = source
        self.line = line
        self.key = key
        self.bare_message = message
        where = []
        if source is not None:
            where.append(str(source))
        if line is not None:
            where.append(f"line {line}")
        if key is not None:
            where.append(f"key '{key}'")
        prefix = ": ".join([", ".join(where)]) + ": " if where else ""
        super().__init__((prefix + message).replace("\n", " "))


class SolveError(DockposeError):
    """An estimate could not be computed (too few constraints, degenerate geometry)."""
