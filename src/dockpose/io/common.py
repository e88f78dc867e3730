"""Helpers shared by the file readers and writers: YAML loading, key checks, CSV.

Every problem becomes a one-line :class:`dockpose.errors.InputError` naming the
file and the line (1-based, header is line 1) or the key (a YAML path such as
``transmitters[2].position``).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import yaml

from dockpose.errors import InputError


def load_yaml_with_lines(path) -> tuple[object, dict[str, int]]:
    """Parse a YAML file and note the 1-based line of every key path.

    Returns
    -------
    data : the parsed document
    lines : dict
        ``{"transmitters": 2, "transmitters[0]": 3, "transmitters[0].id": 3, ...}``.
    """
    path = Path(path)
    text = _read_text(path)
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, path) from None
    finally:
        loader.dispose()
    lines: dict[str, int] = {}

    def walk(n, prefix: str) -> None:
        if isinstance(n, yaml.MappingNode):
            for k, v in n.value:
                name = f"{prefix}.{k.value}" if prefix else str(k.value)
                lines.setdefault(name, k.start_mark.line + 1)
                walk(v, name)
        elif isinstance(n, yaml.SequenceNode):
            for i, v in enumerate(n.value):
                name = f"{prefix}[{i}]"
                lines.setdefault(name, v.start_mark.line + 1)
                walk(v, name)

    if node is not None:
        walk(node, "")
    return data, lines


def line_of_key(lines: dict[str, int], key: str | None) -> int | None:
    """Line of ``key`` or of its nearest parent that is in the file (for missing keys)."""
    while key:
        if key in lines:
            return lines[key]
        cut = max(key.rfind("."), key.rfind("["))
        key = key[:cut] if cut > 0 else ""
    return None


def with_line(exc: InputError, lines: dict[str, int]) -> InputError:
    """The same error with the line of its key added (if it has a key and no line)."""
    if exc.line is not None or exc.key is None:
        return exc
    line = line_of_key(lines, exc.key)
    if line is None:
        return exc
    return InputError(exc.bare_message, source=exc.source, line=line, key=exc.key)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("file not found", source=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read file: {exc}", source=str(path)) from None


def _yaml_error(exc: Exception, path: Path) -> InputError:
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    line = mark.line + 1 if mark is not None else None
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return InputError(f"YAML syntax error: {problem}", source=str(path), line=line)


def load_yaml(path) -> object:
    """Parse a YAML file; syntax errors name the file and the line.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    The parsed document (dict, list, ...).
    """
    path = Path(path)
    text = _read_text(path)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, path) from None


def dump_yaml(path, data, header: str | None = None) -> None:
    """Write ``data`` as block-style YAML (floats in full precision), optional comment header."""
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    Path(path).write_text(text, encoding="utf-8")


def require_mapping(value, source, key: str, what: str) -> dict:
    """``value`` if it is a mapping, else an InputError naming ``key``."""
    if not isinstance(value, dict):
        raise InputError(f"{what} must be a mapping", source=source, key=key)
    return value


def require_list(value, source, key: str, what: str, non_empty: bool = True) -> list:
    """``value`` if it is a (non-empty) list, else an InputError naming ``key``."""
    if not isinstance(value, list):
        raise InputError(f"{what} must be a list", source=source, key=key)
    if non_empty and not value:
        raise InputError(f"{what} is empty", source=source, key=key)
    return value


def get_key(mapping: dict, name: str, source, key_prefix: str, who: str):
    """``mapping[name]``; missing -> ``InputError("<who>: missing key '<name>'")``."""
    if name not in mapping or mapping[name] is None:
        key = f"{key_prefix}.{name}" if key_prefix else name
        raise InputError(f"{who}: missing key '{name}'", source=source, key=key)
    return mapping[name]


def as_id(value, source, key: str, who: str) -> str:
    """An id string (YAML ints are accepted and turned into their decimal text)."""
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise InputError(f"{who}: id must be a string, got {value!r}", source=source, key=key)
    text = str(value).strip()
    if not text:
        raise InputError(f"{who}: id is empty", source=source, key=key)
    return text


def as_float_array(value, shape: tuple[int, ...], source, key: str, who: str) -> np.ndarray:
    """A finite float array of exactly ``shape`` from nested YAML lists.

    Raises
    ------
    InputError
        Naming ``key`` when the value is not numeric, not finite or of another shape.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"{who}: expected numbers of shape {shape}, got {value!r}", source=source, key=key
        ) from None
    if arr.shape != shape:
        raise InputError(
            f"{who}: expected shape {shape}, got {arr.shape}", source=source, key=key
        ) from None
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{who}: values must be finite", source=source, key=key)
    return arr


def as_float(value, source, key: str, who: str, allow_inf: bool = False) -> float:
    """One number (bool rejected); must be finite unless ``allow_inf``."""
    if isinstance(value, bool):
        raise InputError(f"{who}: expected a number, got {value!r}", source=source, key=key)
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(
            f"{who}: expected a number, got {value!r}", source=source, key=key
        ) from None
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise InputError(f"{who}: value must be finite, got {value!r}", source=source, key=key)
    return x


def open_text(path, mode: str = "r"):
    """Open a text file (newline='' for csv), turning a missing file into an InputError."""
    try:
        return open(path, mode, encoding="utf-8", newline="")
    except FileNotFoundError:
        what = "file not found" if "r" in mode else "cannot write: no such directory"
        raise InputError(what, source=str(path)) from None
    except OSError as exc:
        raise InputError(f"cannot open file: {exc}", source=str(path)) from None


def csv_rows(path) -> Iterator[tuple[int, list[str]]]:
    """Rows of a small CSV file as ``(line_number, fields)``; blank lines skipped.

    The first yielded row is the header (line 1 if the file starts with it).
    """
    with open_text(path) as fh:
        reader = csv.reader(fh)
        try:
            for fields in reader:
                if not fields or all(not f.strip() for f in fields):
                    continue
                yield reader.line_num, [f.strip() for f in fields]
        except csv.Error as exc:
            raise InputError(f"CSV error: {exc}", source=str(path), line=reader.line_num) from None


def csv_header(rows: Iterator[tuple[int, list[str]]], source, required: Sequence[str]):
    """Take the header row of :func:`csv_rows` and index its columns.

    Parameters
    ----------
    rows : iterator of (line, fields)
        From :func:`csv_rows`; the header is consumed.
    source : str
        File name for the errors.
    required : sequence of str
        Columns that must be present.

    Returns
    -------
    line : int
        Line number of the header.
    header : list of str
        Column names (a UTF-8 byte-order mark removed).
    index : dict of str -> int
        Column position of each name.

    Raises
    ------
    InputError
        Empty file, duplicate column, or missing required column.
    """
    try:
        line, header = next(rows)
    except StopIteration:
        raise InputError("empty file (no header)", source=str(source)) from None
    header = [h.lstrip("\ufeff") for h in header]
    index: dict[str, int] = {}
    for i, name in enumerate(header):
        if name in index:
            raise InputError(f"duplicate column '{name}' in header", source=str(source), line=line)
        index[name] = i
    for name in required:
        if name not in index:
            raise InputError(f"missing column '{name}'", source=str(source), line=line, key=name)
    return line, header, index


def parse_float_field(text: str, source, line: int, column: str, allow_empty: bool = False):
    """A finite float from a CSV field; empty -> NaN if ``allow_empty``."""
    if text == "":
        if allow_empty:
            return math.nan
        raise InputError(f"empty value in column '{column}'", source=source, line=line)
    try:
        x = float(text)
    except ValueError:
        raise InputError(
            f"column '{column}': not a number: {text!r}", source=source, line=line
        ) from None
    if not math.isfinite(x):
        raise InputError(f"column '{column}': not finite: {text!r}", source=source, line=line)
    return x


def format_fixed(values: np.ndarray, decimals: int) -> list[str]:
    """Fixed-point text of each value (``'%.<decimals>f'``); NaN -> empty string."""
    fmt = f"{{:.{decimals}f}}"
    return ["" if not math.isfinite(v) else fmt.format(v) for v in np.asarray(values, float)]
