"""The one set of helpers behind every reader and writer: text, YAML, CSV, outputs.

Every problem becomes a one-line :class:`dockpose.errors.InputError` naming the
file and the line (1-based, header is line 1) or the key (a YAML path such as
``transmitters[2].position``), and saying what was expected.  The rules are the
same for both chains:

- text files must be UTF-8 (a byte-order mark is allowed); anything else is
  refused with the offset of the first bad byte, never echoed;
- numbers must be finite and within a lab's range (:data:`MAX_ABS_MM`,
  :data:`MAX_ABS_TIME_S`, :data:`MAX_ABS_DEG`): a value such as ``1e300`` is a
  corrupt file, not a pose;
- a rotation matrix must be orthonormal within :data:`ROTATION_TOL` with
  ``det > 0`` and is then snapped to the nearest rotation (:func:`as_rotation`);
- a CSV file with a header and no rows is refused;
- an output's missing folders are created; an output that cannot be written
  is an InputError naming it and the reason (:func:`writing`).
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
from collections.abc import Iterator, Sequence
from enum import StrEnum
from pathlib import Path

import numpy as np
import yaml

from dockpose.errors import InputError
from dockpose.geometry.rotations import R_nearest_from_matrix

#: Largest |coordinate| accepted in any file, mm (1 km: far beyond any hall).
MAX_ABS_MM = 1e6
#: Largest |time| accepted in any file, s (covers Unix-epoch clocks until 2286).
MAX_ABS_TIME_S = 1e10
#: Largest |angle| accepted in a degrees column (unwrapped angles allowed).
MAX_ABS_DEG = 1e5
#: Largest entry of |R^T R - I| accepted for a rotation matrix read from a file.
#: A matrix typed with 6 decimals is off by up to ~2e-6; an error of 1e-5 rad is
#: 2 arcsec, below every instrument of the project; a larger one is a wrong matrix.
ROTATION_TOL = 1e-5


def load_yaml_with_lines(path) -> tuple[object, dict[str, int]]:
    """Parse a YAML file and note the 1-based line of every key path.

    Returns
    -------
    data : the parsed document
    lines : dict
        ``{"transmitters": 2, "transmitters[0]": 3, "transmitters[0].id": 3, ...}``.
    """
    path = Path(path)
    text = read_text(path)
    loader = None
    try:
        loader = yaml.SafeLoader(text)
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except _YAML_FAILURES as exc:
        raise _yaml_error(exc, path) from None
    finally:
        if loader is not None:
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


def read_text(path) -> str:
    """The text of a UTF-8 file (a leading byte-order mark removed, newlines kept).

    Raises
    ------
    InputError
        Missing file, a folder, unreadable file, or bytes that are not UTF-8
        (the message gives the offset of the first bad byte, not the content).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError("file not found", source=str(path)) from None
    except IsADirectoryError:
        raise InputError("is a folder, expected a file", source=str(path)) from None
    except OSError as exc:
        raise InputError(f"cannot read file: {exc.strerror}", source=str(path)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"not a UTF-8 text file (byte 0x{data[exc.start]:02x} at offset {exc.start})",
            source=str(path),
        ) from None
    if "\x00" in text:
        raise InputError(
            f"not a text file (NUL byte at offset {text.index(chr(0))})", source=str(path)
        )
    return text.lstrip("\ufeff")


#: What PyYAML raises on bad documents: its own errors, and plain Python errors from
#: its constructors (an impossible date, a too deeply nested document).
_YAML_FAILURES = (yaml.YAMLError, ValueError, TypeError, OverflowError, RecursionError)


def check_utf8(path, chunk_bytes: int = 1 << 24) -> None:
    """Raise an InputError (with line and byte offset) if a file is not UTF-8 text.

    Streams the file, so it suits large tables read by other parsers (pyarrow).
    """
    import codecs

    decoder = codecs.getincrementaldecoder("utf-8")()
    offset = 0
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(chunk_bytes)
            final = not chunk
            try:
                decoder.decode(chunk, final=final)
            except UnicodeDecodeError as exc:
                pos = max(offset + exc.start - len(decoder.getstate()[0]), 0)
                fh.seek(0)
                line = fh.read(pos).count(b"\n") + 1
                raise InputError(
                    f"not a UTF-8 text file (byte at offset {pos})", source=str(path), line=line
                ) from None
            if final:
                return
            if b"\x00" in chunk:
                at = offset + chunk.index(b"\x00")
                raise InputError(f"not a text file (NUL byte at offset {at})", source=str(path))
            offset += len(chunk)


def _yaml_error(exc: Exception, path: Path) -> InputError:
    if isinstance(exc, RecursionError):
        return InputError("YAML document nested too deeply", source=str(path))
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    line = mark.line + 1 if mark is not None else None
    text = str(exc).strip()
    problem = getattr(exc, "problem", None) or (
        text.splitlines()[0] if text else type(exc).__name__
    )
    return InputError(f"YAML syntax error: {short_text(problem, 120)}", source=str(path), line=line)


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
    text = read_text(path)
    try:
        return yaml.safe_load(text)
    except _YAML_FAILURES as exc:
        raise _yaml_error(exc, path) from None


class _Dumper(yaml.SafeDumper):
    """The safe dumper, writing option and status enums as their plain string values."""


_Dumper.add_multi_representer(StrEnum, lambda dumper, v: dumper.represent_str(v.value))


def dump_yaml(path, data, header: str | None = None) -> None:
    """Write ``data`` as block-style YAML (floats in full precision), optional comment header."""
    text = yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=None, width=100)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    with writing(path) as out:
        out.write_text(text, encoding="utf-8")


def output_dir(path) -> Path:
    """An output folder, created with its parents; an InputError naming it if that fails."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise InputError(
            "cannot create folder: a file of that name exists", source=str(path)
        ) from None
    except OSError as exc:
        raise InputError(f"cannot create folder: {exc.strerror}", source=str(path)) from None
    return path


def read_yaml_with(path, build, what: str | None = None):
    """``build(document, source)`` of a YAML file; its key errors get their line.

    Parameters
    ----------
    path : str or Path
    build : callable (document, source) -> object
        Checks the document and builds the result; raises InputError naming keys.
    what : str, optional
        File kind (e.g. ``"camera file"``): the top level must then be a mapping.
    """
    if what is None:
        doc, lines = load_yaml_with_lines(path)
    else:
        doc, lines = load_yaml_mapping(path, what)
    try:
        return build(doc, str(path))
    except InputError as exc:
        raise with_line(exc, lines) from None


def load_yaml_mapping(path, what: str) -> tuple[dict, dict[str, int]]:
    """A YAML file whose top level is a mapping, with the line of every key.

    Parameters
    ----------
    path : str or Path
    what : str
        Name of the file kind for the message (e.g. ``"camera file"``).

    Returns
    -------
    data : dict
    lines : dict of key path -> 1-based line (see :func:`load_yaml_with_lines`)
    """
    data, lines = load_yaml_with_lines(path)
    if not isinstance(data, dict):
        raise InputError(f"{what}: expected a YAML mapping at the top level", source=str(path))
    return data, lines


def check_writable(path) -> None:
    """Fail before a long run, not after it, when :func:`writing` could not write ``path``.

    Raises the InputError that writing would (a folder in the way, a file where
    a folder must be, no permission) without creating anything.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError("cannot write: is a folder", source=str(path))
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise InputError(f"cannot write: {folder} is a file, not a folder", source=str(path))
    if not os.access(folder, os.W_OK):
        raise InputError(f"cannot write: permission denied in {folder}", source=str(path))


@contextlib.contextmanager
def writing(path):
    """Context for writing one output file: folders created, OS errors made InputErrors.

    Missing parent folders are created (the same rule for every command).  Any
    ``OSError`` while writing becomes a one-line InputError naming ``path`` and
    the reason (permission denied, disk full, a folder in the way, ...).

    Yields
    ------
    Path
        ``path`` as a :class:`pathlib.Path`.
    """
    path = Path(path)
    try:
        if path.is_dir():
            raise InputError("cannot write: is a folder", source=str(path))
        path.parent.mkdir(parents=True, exist_ok=True)
        yield path
    except InputError:
        raise
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise InputError(f"cannot write: {reason}", source=str(path)) from None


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
        raise InputError(
            f"{who}: id must be a string, got {short_text(value)}", source=source, key=key
        )
    text = str(value).strip()
    if not text:
        raise InputError(f"{who}: id is empty", source=source, key=key)
    return text


def as_float_array(
    value, shape: tuple[int, ...], source, key: str, who: str, max_abs: float | None = None
) -> np.ndarray:
    """A finite float array of exactly ``shape`` from nested YAML lists.

    Parameters
    ----------
    max_abs : float, optional
        Largest magnitude accepted (e.g. :data:`MAX_ABS_MM` for coordinates).

    Raises
    ------
    InputError
        Naming ``key`` when the value is not numeric, not finite, too large or
        of another shape.
    """
    if isinstance(value, bool) or _has_bool(value):
        raise InputError(
            f"{who}: expected numbers of shape {shape}, got {short_text(value)}",
            source=source,
            key=key,
        )
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError(
            f"{who}: expected numbers of shape {shape}, got {short_text(value)}",
            source=source,
            key=key,
        ) from None
    if arr.shape != shape:
        raise InputError(
            f"{who}: expected shape {shape}, got {arr.shape}", source=source, key=key
        ) from None
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{who}: values must be finite", source=source, key=key)
    if max_abs is not None and arr.size and np.max(np.abs(arr)) > max_abs:
        raise InputError(
            f"{who}: value {np.max(np.abs(arr)):.3g} is beyond {max_abs:g} in magnitude",
            source=source,
            key=key,
        )
    return arr


def _has_bool(value) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, list | tuple):
        return any(_has_bool(v) for v in value)
    return False


def short_text(value, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def as_rotation(value, source, key: str, who: str) -> np.ndarray:
    """A rotation matrix from a YAML 3x3 list: the one validity rule of dockpose.

    Accepted when every entry of ``|R^T R - I|`` is at most :data:`ROTATION_TOL`
    and ``det(R) > 0``; the matrix is then replaced by the nearest proper
    rotation (so a matrix typed with a few decimals works), unless it already
    is one to rounding (so a file written by dockpose reads back exactly).

    Raises
    ------
    InputError
        ``"<who>: not a rotation matrix (max |R^T R - I| = .., det = ..; tolerance 1e-05)"``.
    """
    R = as_float_array(value, (3, 3), source, key, who)
    with np.errstate(over="ignore", invalid="ignore"):
        ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
        det = float(np.linalg.det(R))
    if not ortho <= ROTATION_TOL or not det > 0:
        raise InputError(
            f"{who}: not a rotation matrix (max |R^T R - I| = {ortho:.3g}, det = {det:.6g}; "
            f"tolerance {ROTATION_TOL:g})",
            source=source,
            key=key,
        )
    return R if ortho <= 1e-14 else R_nearest_from_matrix(R)


def as_float(value, source, key: str, who: str, allow_inf: bool = False) -> float:
    """One number (bool rejected); must be finite unless ``allow_inf``."""
    if isinstance(value, bool) or isinstance(value, str):
        raise InputError(
            f"{who}: expected a number, got {short_text(value)}", source=source, key=key
        )
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(
            f"{who}: expected a number, got {short_text(value)}", source=source, key=key
        ) from None
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise InputError(
            f"{who}: value must be finite, got {short_text(value)}", source=source, key=key
        )
    return x


def as_int(value, source, key: str, who: str, minimum: int | None = None) -> int:
    """One integer (bool and floats rejected), at least ``minimum`` when given."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(
            f"{who}: expected an integer, got {short_text(value)}", source=source, key=key
        )
    if minimum is not None and value < minimum:
        raise InputError(f"{who}: must be >= {minimum}, got {value}", source=source, key=key)
    return value


def open_text(path, mode: str = "r"):
    """Open a text file (newline='' for csv); for reading prefer :func:`read_text`.

    Writing creates missing parent folders; every OS error is an InputError
    naming the file and the reason.
    """
    path = Path(path)
    if "r" in mode:
        try:
            return open(path, mode, encoding="utf-8", newline="")
        except FileNotFoundError:
            raise InputError("file not found", source=str(path)) from None
        except OSError as exc:
            raise InputError(f"cannot read file: {exc.strerror}", source=str(path)) from None
    with writing(path):
        return open(path, mode, encoding="utf-8", newline="")


class _GuardedWriter:
    """A text file whose OS errors (disk full, ...) become InputErrors naming it."""

    def __init__(self, fh, path):
        self._fh, self._path = fh, path

    def write(self, text: str) -> int:
        try:
            return self._fh.write(text)
        except OSError as exc:
            raise InputError(f"cannot write: {exc.strerror}", source=str(self._path)) from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        try:
            self._fh.close()
        except OSError as err:
            if exc[0] is None:
                raise InputError(f"cannot write: {err.strerror}", source=str(self._path)) from None
        return False


def csv_rows(path) -> Iterator[tuple[int, list[str]]]:
    """Rows of a CSV file as ``(line_number, fields)``; blank lines skipped, fields stripped.

    The first yielded row is the header (line 1 if the file starts with it).
    The whole file is decoded first (:func:`read_text`), so an encoding error
    is an InputError before any row.
    """
    text = read_text(path)
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        for fields in reader:
            if not fields or all(not f.strip() for f in fields):
                continue
            yield reader.line_num, [f.strip() for f in fields]
    except csv.Error as exc:
        raise InputError(f"CSV error: {exc}", source=str(path), line=reader.line_num) from None


def csv_body(path, required: Sequence[str]):
    """Header and data rows of a CSV table, checked for the rules every table shares.

    Parameters
    ----------
    path : str or Path
    required : sequence of str
        Columns that must be in the header.

    Returns
    -------
    header_line : int
    header : list of str
    index : dict of str -> int
        Column position of each name.
    body : list of (line, fields)
        Every data row, each with exactly ``len(header)`` fields.

    Raises
    ------
    InputError
        Empty file, header without rows, missing or duplicate column, a row
        with another number of fields (naming its line).
    """
    source = str(path)
    rows = csv_rows(path)
    header_line, header, index = csv_header(rows, source, required)
    body = []
    for line, fields in rows:
        if len(fields) != len(header):
            raise InputError(
                f"wrong number of fields: {len(fields)} instead of {len(header)}",
                source=source,
                line=line,
            )
        body.append((line, fields))
    if not body:
        raise InputError("file has a header but no rows", source=source, line=header_line)
    return header_line, header, index, body


def write_csv(path, header: Sequence[str], columns: Sequence[Sequence[str]]) -> None:
    """Write a CSV table from columns of already formatted text (no quoting needed).

    Parameters
    ----------
    path : str or Path
    header : sequence of str
    columns : sequence of sequences of str
        One per header name, all of the same length.

    Raises
    ------
    ValueError
        A field that would need CSV quoting (a programming error).
    InputError
        The file cannot be written.
    """
    n = len(columns[0]) if columns else 0
    for name, col in zip(header, columns, strict=True):
        if len(col) != n:
            raise ValueError(f"column '{name}' has {len(col)} values, expected {n}")
    with open_text(path, "w") as raw, _GuardedWriter(raw, path) as fh:
        fh.write(",".join(header) + "\n")
        for i in range(n):
            row = [col[i] for col in columns]
            for text in row:
                if any(ch in text for ch in ',"\n\r'):
                    raise ValueError(f"value {text!r} would need CSV quoting")
            fh.write(",".join(row) + "\n")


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
    header = [h.lstrip("\ufeff").strip('"') for h in header]
    index: dict[str, int] = {}
    for i, name in enumerate(header):
        if name in index:
            raise InputError(f"duplicate column '{name}' in header", source=str(source), line=line)
        index[name] = i
    for name in required:
        if name not in index:
            raise InputError(f"missing column '{name}'", source=str(source), line=line, key=name)
    return line, header, index


def limit_of_column(column: str) -> float | None:
    """The lab range of a column by its unit suffix (``_s``, ``_mm``, ``_deg``), else None."""
    if column.endswith("_s"):
        return MAX_ABS_TIME_S
    if column.endswith("_mm"):
        return MAX_ABS_MM
    if column.endswith("_deg"):
        return MAX_ABS_DEG
    return None


def parse_float_field(text: str, source, line: int, column: str, allow_empty: bool = False):
    """A finite float from a CSV field, within its column's lab range; empty -> NaN if allowed.

    The range comes from the unit suffix of ``column`` (:func:`limit_of_column`).
    Errors name the file, the line and the column (as the key).
    """
    if text == "":
        if allow_empty:
            return math.nan
        raise InputError("empty value", source=source, line=line, key=column)
    try:
        x = float(text)
    except ValueError:
        raise InputError(
            f"not a number: {short_text(text, 40)}", source=source, line=line, key=column
        ) from None
    if not math.isfinite(x):
        raise InputError(
            f"not finite: {short_text(text, 40)}", source=source, line=line, key=column
        )
    limit = limit_of_column(column)
    if limit is not None and abs(x) > limit:
        raise InputError(
            f"{x:.6g} is beyond the range of a lab (|value| <= {limit:g})",
            source=source,
            line=line,
            key=column,
        )
    return x


def parse_int_field(text: str, source, line: int, column: str) -> int:
    """An integer from a CSV field; errors name the file, line and column."""
    try:
        return int(text)
    except ValueError:
        raise InputError(
            f"not an integer: {short_text(text, 40)}", source=source, line=line, key=column
        ) from None


def check_time_order(times_s: np.ndarray, lines: Sequence[int], source, strict: bool) -> None:
    """Times in order (``strict``: strictly increasing), else an InputError naming the line."""
    t = np.asarray(times_s, dtype=float)
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0) if strict else np.flatnonzero(d < 0)
    if len(bad):
        k = int(bad[0]) + 1
        rule = "strictly increasing" if strict else "in time order"
        raise InputError(
            f"time_s {t[k]!r} after {t[k - 1]!r}: times must be {rule}",
            source=str(source),
            line=int(lines[k]),
        )


def format_fixed(values: np.ndarray, decimals: int) -> list[str]:
    """Fixed-point text of each value (``'%.<decimals>f'``); NaN -> empty string."""
    fmt = f"{{:.{decimals}f}}"
    return ["" if not math.isfinite(v) else fmt.format(v) for v in np.asarray(values, float)]
