"""Pose CSV files of both specs: truth files (simulators) and poses files (solvers).

Columns ``time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg`` (a pose X2Y: position in
mm, Euler angles in degrees with ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``).  The vision
spec puts a ``frame`` column first; readers accept it and writers write it when
given ``frames``.  A poses file then has ``status`` and any further columns;
an unsolved row keeps its time and status and has empty pose fields.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dockpose.errors import InputError
from dockpose.geometry.series import PoseSeries
from dockpose.io.common import csv_header, csv_rows, format_fixed, open_text, parse_float_field

POSE_COLUMNS = ("time_s", "x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")
STATUS_OK = "ok"
TIME_DECIMALS = 12
MM_DECIMALS = 9
DEG_DECIMALS = 12


@dataclass
class PosesTable:
    """A poses file in memory.

    Attributes
    ----------
    times_s : ndarray, shape (N,)
    xyz_euler_deg : ndarray, shape (N, 6)
        ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]``; NaN rows where unsolved.
    status : list of str, length N
        ``"ok"`` for a measured pose.  Files without a ``status`` column get
        ``"ok"`` where all six fields are present and ``"missing"`` elsewhere.
    extra : dict of str -> ndarray, shape (N,)
        Further columns in file order: float arrays (NaN for empty fields) when
        every value is numeric, else object arrays of strings.
    frames : ndarray of int, shape (N,), or None
        The vision spec's leading ``frame`` column, when the file has one.
    """

    times_s: np.ndarray
    xyz_euler_deg: np.ndarray
    status: list[str]
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    frames: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.times_s)

    @property
    def ok(self) -> np.ndarray:
        """Bool mask (N,) of the rows with status ``"ok"``."""
        return np.array([s == STATUS_OK for s in self.status], dtype=bool)


def _read_table(path, required: Sequence[str]):
    """(header, index, rows) of a pose CSV; rows are (line, fields) with the right field count."""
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
    return header, index, body


def _read_frames(index, body, source) -> np.ndarray | None:
    if "frame" not in index:
        return None
    j = index["frame"]
    frames = []
    for line, fields in body:
        try:
            frames.append(int(fields[j]))
        except ValueError:
            raise InputError(
                f"column 'frame': not an integer: {fields[j]!r}", source=source, line=line
            ) from None
    return np.array(frames, dtype=np.int64)


def _check_increasing(times: np.ndarray, lines: list[int], source: str, strict: bool) -> None:
    d = np.diff(times)
    bad = np.flatnonzero(d <= 0) if strict else np.flatnonzero(d < 0)
    if len(bad):
        k = int(bad[0]) + 1
        rule = "strictly increasing" if strict else "in time order"
        raise InputError(
            f"time_s {times[k]!r} after {times[k - 1]!r}: times must be {rule}",
            source=source,
            line=lines[k],
        )


def read_truth(path) -> PoseSeries:
    """Read a truth file: the true pose at each time (wmps and vision specs).

    Parameters
    ----------
    path : str or Path
        CSV with at least ``time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg``
        (a leading ``frame`` column and further columns are allowed and ignored).

    Returns
    -------
    PoseSeries
        Times s (strictly increasing), ``t_mm`` (N, 3), ``R`` (N, 3, 3).

    Raises
    ------
    InputError
        Naming the file and the line: missing column, empty field, non-number,
        times not strictly increasing, empty file.
    """
    source = str(path)
    _, index, body = _read_table(path, POSE_COLUMNS)
    cols = [index[c] for c in POSE_COLUMNS]
    values = np.empty((len(body), 7))
    for i, (line, fields) in enumerate(body):
        for j, (c, name) in enumerate(zip(cols, POSE_COLUMNS, strict=True)):
            values[i, j] = parse_float_field(fields[c], source, line, name)
    _check_increasing(values[:, 0], [ln for ln, _ in body], source, strict=True)
    return PoseSeries.from_xyz_euler_deg(values[:, 0], values[:, 1:])


def write_truth(path, series: PoseSeries, frames=None) -> None:
    """Write a truth file (``time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg``).

    Parameters
    ----------
    path : str or Path
    series : PoseSeries
        The true pose at each time (X2Y, mm).
    frames : array_like of int, shape (N,), optional
        Vision spec: a leading ``frame`` column.

    Times are written with 12 decimals, mm with 9, degrees with 12.
    """
    rows = series.xyz_euler_deg()
    _write_pose_rows(path, series.times_s, rows, frames, None, {})


def _format_extra(values) -> list[str]:
    arr = np.asarray(values)
    if arr.dtype.kind in "iu":
        return [str(int(v)) for v in arr]
    if arr.dtype.kind == "b":
        return [str(int(v)) for v in arr]
    if arr.dtype.kind == "f":
        return ["" if not math.isfinite(v) else repr(float(v)) for v in arr]
    out = []
    for v in arr.tolist():
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            out.append("")
        else:
            text = str(v)
            if any(ch in text for ch in ',"\n\r'):
                raise ValueError(f"write_poses: value {text!r} would need CSV quoting")
            out.append(text)
    return out


def _write_pose_rows(path, times_s, xyz_euler_deg, frames, status, extra) -> None:
    times = np.asarray(times_s, dtype=float).reshape(-1)
    rows = np.asarray(xyz_euler_deg, dtype=float).reshape(-1, 6)
    n = len(times)
    if len(rows) != n:
        raise ValueError("times_s and xyz_euler_deg differ in length")
    if not np.all(np.isfinite(times)):
        raise ValueError("times_s must be finite")
    header = list(POSE_COLUMNS)
    columns = [format_fixed(times, TIME_DECIMALS)]
    for j in range(6):
        columns.append(format_fixed(rows[:, j], MM_DECIMALS if j < 3 else DEG_DECIMALS))
    if frames is not None:
        frames = np.asarray(frames).reshape(-1)
        if len(frames) != n:
            raise ValueError("frames and times_s differ in length")
        header.insert(0, "frame")
        columns.insert(0, [str(int(f)) for f in frames])
    if status is not None:
        header.append("status")
        columns.append(list(status))
    for name, values in extra.items():
        if name in header:
            raise ValueError(f"extra column '{name}' clashes with a standard column")
        if len(values) != n:
            raise ValueError(f"extra column '{name}' has {len(values)} values, expected {n}")
        header.append(name)
        columns.append(_format_extra(values))
    with open_text(path, "w") as fh:
        fh.write(",".join(header) + "\n")
        for i in range(n):
            fh.write(",".join(col[i] for col in columns) + "\n")


def write_poses(path, times_s, xyz_euler_deg, status, extra=None, frames=None) -> None:
    """Write a poses file: the seven spec columns, ``status``, then ``extra``.

    Parameters
    ----------
    path : str or Path
    times_s : array_like, shape (N,)
        Time node of each pose, s.
    xyz_euler_deg : array_like, shape (N, 6)
        ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]`` of the measured pose.  NaN
        is allowed only in rows whose status is not ``"ok"``; NaN values are
        written as empty fields.
    status : str or sequence of str, length N
        ``"ok"`` or a word saying why the row is not solved (no commas).
    extra : dict of str -> array_like (N,), optional
        Further columns in order (e.g. ``qw, qx, qy, qz, rms_mm, n_constraints,
        sd_x_mm``); floats are written in full precision, NaN as empty.
    frames : array_like of int (N,), optional
        Vision spec: a leading ``frame`` column.

    Raises
    ------
    ValueError
        NaN in an ``"ok"`` row, lengths that differ, a status with a comma.
    """
    rows = np.asarray(xyz_euler_deg, dtype=float).reshape(-1, 6)
    n = len(rows)
    if isinstance(status, str):
        status = [status] * n
    status = [str(s) for s in status]
    if len(status) != n:
        raise ValueError(f"status has {len(status)} entries, expected {n}")
    for i, s in enumerate(status):
        if not s or any(ch in s for ch in ',"\n\r'):
            raise ValueError(f"status {s!r} of row {i} is empty or needs CSV quoting")
        if s == STATUS_OK and not np.all(np.isfinite(rows[i])):
            raise ValueError(f"row {i} has status 'ok' but a non-finite pose {rows[i]}")
    _write_pose_rows(path, times_s, rows, frames, status, dict(extra or {}))


def read_poses(path) -> PosesTable:
    """Read a poses file (ours, or another tool's with only the seven spec columns).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    PosesTable

    Raises
    ------
    InputError
        Naming the file and the line: missing column, non-number, times going
        backwards, status ``"ok"`` with empty pose fields, empty file.
    """
    source = str(path)
    header, index, body = _read_table(path, POSE_COLUMNS)
    lines = [ln for ln, _ in body]
    n = len(body)
    times = np.empty(n)
    rows = np.empty((n, 6))
    jt = index["time_s"]
    jp = [index[c] for c in POSE_COLUMNS[1:]]
    js = index.get("status")
    status = []
    for i, (line, fields) in enumerate(body):
        times[i] = parse_float_field(fields[jt], source, line, "time_s")
        for k, j in enumerate(jp):
            rows[i, k] = parse_float_field(fields[j], source, line, POSE_COLUMNS[k + 1], True)
        complete = bool(np.all(np.isfinite(rows[i])))
        if js is None:
            status.append(STATUS_OK if complete else "missing")
            if not complete and not np.all(np.isnan(rows[i])):
                raise InputError("some pose fields are empty, others not", source=source, line=line)
        else:
            s = fields[js]
            if not s:
                raise InputError("empty status", source=source, line=line, key="status")
            if s == STATUS_OK and not complete:
                raise InputError("status 'ok' but pose fields are empty", source=source, line=line)
            status.append(s)
    _check_increasing(times, lines, source, strict=False)
    frames = _read_frames(index, body, source)
    known = set(POSE_COLUMNS) | {"status", "frame"}
    extra = {}
    for name in header:
        if name in known:
            continue
        j = index[name]
        texts = [fields[j] for _, fields in body]
        try:
            vals = np.array([float(t) if t != "" else np.nan for t in texts], dtype=float)
        except ValueError:
            vals = np.array(texts, dtype=object)
        extra[name] = vals
    return PosesTable(times, rows, status, extra, frames)


ERROR_COLUMNS = ("time_s", "dx_mm", "dy_mm", "dz_mm", "drx_deg", "dry_deg", "drz_deg")


def write_pose_errors(path, times_s, d_xyz_mm, d_rxryrz_deg) -> None:
    """Write per-pose errors (estimate - truth) as CSV, for plots such as paper 000 Fig. 10.

    Columns ``time_s,dx_mm,dy_mm,dz_mm,drx_deg,dry_deg,drz_deg``.

    Parameters
    ----------
    path : str or Path
    times_s : array_like, shape (K,)
    d_xyz_mm : array_like, shape (K, 3)
        Position errors, mm.
    d_rxryrz_deg : array_like, shape (K, 3)
        Euler-angle errors, deg.
    """
    times = np.asarray(times_s, dtype=float).reshape(-1)
    d = np.concatenate(
        [
            np.asarray(d_xyz_mm, float).reshape(-1, 3),
            np.asarray(d_rxryrz_deg, float).reshape(-1, 3),
        ],
        axis=1,
    )
    if len(d) != len(times):
        raise ValueError("times_s and the errors differ in length")
    columns = [format_fixed(times, TIME_DECIMALS)]
    columns += [format_fixed(d[:, j], MM_DECIMALS if j < 3 else DEG_DECIMALS) for j in range(6)]
    with open_text(path, "w") as fh:
        fh.write(",".join(ERROR_COLUMNS) + "\n")
        for i in range(len(times)):
            fh.write(",".join(col[i] for col in columns) + "\n")


def read_reference(path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read a reference (truth) file that may hold positions only.

    The truth file of the wMPS spec; a reference instrument that measures a
    point only (a motion-capture marker, a laser tracker on one reflector)
    leaves ``rx_deg ry_deg rz_deg`` empty in every row.

    Parameters
    ----------
    path : str or Path
        CSV with at least ``time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg``.

    Returns
    -------
    times_s : ndarray, shape (N,)
        Strictly increasing, s.
    xyz_mm : ndarray, shape (N, 3)
        Reference point (or body origin), GCS, mm.
    euler_deg : ndarray, shape (N, 3), or None
        ``rx, ry, rz`` (deg, ``R = Rz Ry Rx``); None for a position-only file.

    Raises
    ------
    InputError
        Naming the file and the line: missing column, empty position field,
        angles given in some rows and not in others (or partly in a row),
        non-number, times not strictly increasing, no rows.
    """
    source = str(path)
    _, index, body = _read_table(path, POSE_COLUMNS)
    angles = set(POSE_COLUMNS[4:])  # may be empty: a position-only reference

    def row(line, fields):
        return [
            parse_float_field(fields[index[c]], source, line, c, c in angles) for c in POSE_COLUMNS
        ]

    values = [row(line, fields) for line, fields in body]
    lines = [line for line, _ in body]
    v = np.array(values, dtype=float)
    has = np.isfinite(v[:, 4:])
    for k in range(len(v)):
        if has[k].any() != has[0].any() or has[k].any() != has[k].all():
            raise InputError(
                "rx_deg, ry_deg, rz_deg must be given in every row, or empty in every row "
                "(a position-only reference)",
                source=source,
                line=lines[k],
            )
    _check_increasing(v[:, 0], lines, source, strict=True)
    return v[:, 0].copy(), v[:, 1:4].copy(), (v[:, 4:].copy() if has[0].all() else None)
