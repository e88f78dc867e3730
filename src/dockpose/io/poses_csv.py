"""Poses and truth files of both chains: one table type, one reader and one writer each.

Both specs share the pose columns ``time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg``
(a pose X2Y: position in mm, Euler angles in degrees with
``R = Rz(rz) @ Ry(ry) @ Rx(rx)``); the vision spec puts a ``frame`` column
first.  A poses file then has ``status`` and any further columns; a row that is
not ``ok`` keeps its time and status and has empty pose fields.  A truth file
has a pose in every row; simulators may add further columns (e.g. the vision
renderer's true ``a2c_*`` and ``p2c_*`` poses, see :func:`pose_columns`).

Both files are read into a :class:`PosesTable`; :meth:`PosesTable.series`
gives the measured rows as a :class:`~dockpose.geometry.series.PoseSeries`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dockpose.errors import InputError
from dockpose.geometry.series import PoseSeries
from dockpose.geometry.transforms import Pose
from dockpose.io.common import (
    check_time_order,
    csv_body,
    format_fixed,
    parse_float_field,
    parse_int_field,
    write_csv,
)
from dockpose.status import Status

XYZ_EULER_COLUMNS = ("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")
POSE_COLUMNS = ("time_s", *XYZ_EULER_COLUMNS)
TIME_DECIMALS = 12
MM_DECIMALS = 9
DEG_DECIMALS = 12


@dataclass
class PosesTable:
    """A poses or truth file in memory.

    Attributes
    ----------
    times_s : ndarray, shape (N,)
    xyz_euler_deg : ndarray, shape (N, 6)
        ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]``; NaN rows where not ``ok``.
    status : list of str, length N
        ``"ok"`` for a measured pose.  Files without a ``status`` column get
        ``"ok"`` where all six fields are present and ``"no_data"`` elsewhere;
        truth files are ``"ok"`` throughout.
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
        """Bool mask (N,) of the rows with status ``"ok"`` (the only rows with a pose)."""
        return np.array([s == Status.OK for s in self.status], dtype=bool)

    def pose(self, i: int) -> Pose | None:
        """The pose of row ``i``, or None when the row has none."""
        row = self.xyz_euler_deg[i]
        return Pose.from_xyz_euler_deg(row) if np.all(np.isfinite(row)) else None

    def poses(self) -> list[Pose | None]:
        """:meth:`pose` of every row."""
        return [self.pose(i) for i in range(len(self))]

    def series(self) -> PoseSeries:
        """The ``ok`` rows as a pose series (times must be strictly increasing)."""
        ok = self.ok
        return PoseSeries.from_xyz_euler_deg(self.times_s[ok], self.xyz_euler_deg[ok])

    def columns6(self, prefix: str) -> np.ndarray | None:
        """The (N, 6) pose in the extra columns ``<prefix>x_mm .. <prefix>rz_deg``, or None."""
        names = [prefix + c for c in XYZ_EULER_COLUMNS]
        if not all(n in self.extra for n in names):
            return None
        return np.stack([np.asarray(self.extra[n], dtype=float) for n in names], axis=1)


def pose_rows(poses, n: int | None = None) -> np.ndarray:
    """Rows ``[x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg]`` (N, 6) of poses given in any form.

    Parameters
    ----------
    poses : PoseSeries, sequence of (Pose or None), or array_like (N, 6)
        None entries become NaN rows.
    n : int, optional
        Expected number of rows.

    Raises
    ------
    ValueError
        Another number of rows than ``n``.
    """
    if isinstance(poses, PoseSeries):
        rows = poses.xyz_euler_deg()
    elif len(poses) and any(isinstance(p, Pose) or p is None for p in poses):
        rows = np.array(
            [p.xyz_euler_deg() if p is not None else np.full(6, np.nan) for p in poses], float
        )
    else:
        rows = np.asarray(poses, dtype=float).reshape(-1, 6)
    if n is not None and len(rows) != n:
        raise ValueError(f"{len(rows)} poses for {n} times")
    return rows


def pose_columns(prefix: str, poses, n: int | None = None) -> dict[str, np.ndarray]:
    """Extra columns ``<prefix>x_mm .. <prefix>rz_deg`` of poses, for :func:`write_truth`."""
    rows = pose_rows(poses, n)
    return {prefix + c: rows[:, j] for j, c in enumerate(XYZ_EULER_COLUMNS)}


def _format_extra(name: str, values) -> list[str]:
    arr = np.asarray(values)
    if arr.dtype.kind in "iub":
        return [str(int(v)) for v in arr]
    if arr.dtype.kind == "f":
        return ["" if not math.isfinite(v) else repr(float(v)) for v in arr]
    out = []
    for v in arr.tolist():
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            out.append("")
        elif isinstance(v, float):
            out.append(repr(v))
        else:
            out.append(str(v))
    return out


def _check_status(status, rows: np.ndarray) -> list[str]:
    n = len(rows)
    if isinstance(status, str):
        status = [status] * n
    status = [str(s) for s in status]
    if len(status) != n:
        raise ValueError(f"status has {len(status)} entries, expected {n}")
    for i, s in enumerate(status):
        if not s or any(ch in s for ch in ',"\n\r'):
            raise ValueError(f"status {s!r} of row {i} is empty or needs CSV quoting")
        if s == Status.OK and not np.all(np.isfinite(rows[i])):
            raise ValueError(f"row {i} has status 'ok' but a non-finite pose {rows[i]}")
    return status


def _write_table(path, times_s, rows, status, extra, frames) -> None:
    times = np.asarray(times_s, dtype=float).reshape(-1)
    n = len(times)
    if len(rows) != n:
        raise ValueError(f"{len(rows)} poses for {n} times")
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
        columns.append(status)
    for name, values in (extra or {}).items():
        if name in header:
            raise ValueError(f"extra column '{name}' clashes with a standard column")
        if len(values) != n:
            raise ValueError(f"extra column '{name}' has {len(values)} values, expected {n}")
        header.append(name)
        columns.append(_format_extra(name, values))
    write_csv(path, header, columns)


def write_poses(path, times_s, poses, status, extra=None, frames=None) -> None:
    """Write a poses file: ``[frame,]`` the seven pose columns, ``status``, then ``extra``.

    Parameters
    ----------
    path : str or Path
        Missing folders are created.
    times_s : array_like, shape (N,)
        Time of each pose, s.
    poses : array_like (N, 6), sequence of (Pose or None), or PoseSeries
        The measured pose of each row (see :func:`pose_rows`).  NaN (or None)
        only in rows whose status is not ``"ok"``; written as empty fields.
    status : str or sequence of str, length N
        ``"ok"`` or a word saying why the row has no pose (a :class:`Status`).
    extra : dict of str -> array_like (N,), optional
        Further columns in order (e.g. ``qw, qx, qy, qz, rms_mm, n_constraints,
        sd_x_mm``); floats are written in full precision, NaN as empty.
    frames : array_like of int (N,), optional
        Vision spec: a leading ``frame`` column.

    Times are written with 12 decimals, mm with 9, degrees with 12.

    Raises
    ------
    ValueError
        NaN in an ``"ok"`` row, lengths that differ, a status with a comma.
    InputError
        The file cannot be written.
    """
    rows = pose_rows(poses)
    _write_table(path, times_s, rows, _check_status(status, rows), extra, frames)


def write_truth(path, times_s, poses, extra=None, frames=None) -> None:
    """Write a truth file: ``[frame,]`` the seven pose columns, then ``extra``.

    Parameters
    ----------
    path : str or Path
    times_s : array_like, shape (N,)
        Strictly increasing, s.
    poses : array_like (N, 6), sequence of Pose, or PoseSeries
        The true pose at each time (X2Y, mm); all finite.
    extra : dict of str -> array_like (N,), optional
        Further columns, e.g. ``pose_columns("a2c_", A2C)``.
    frames : array_like of int (N,), optional
        Vision spec: a leading ``frame`` column.
    """
    rows = pose_rows(poses)
    if not np.all(np.isfinite(rows)):
        raise ValueError("write_truth: every truth pose must be finite")
    _write_table(path, times_s, rows, None, extra, frames)


def _read_table(path, kind: str):
    """Header, index, body and leading-column check of a poses or truth file."""
    source = str(path)
    _, header, index, body = csv_body(path, POSE_COLUMNS)
    lead = ["frame", *POSE_COLUMNS] if header and header[0] == "frame" else list(POSE_COLUMNS)
    if header[: len(lead)] != lead:
        bad = next(c for c, h in zip(lead, header + [""] * len(lead), strict=False) if c != h)
        raise InputError(
            f"{kind} file: the first columns must be {','.join(lead)}",
            source=source,
            line=1,
            key=bad,
        )
    return header, index, body


def _read_frames(index, body, source) -> np.ndarray | None:
    if "frame" not in index:
        return None
    j = index["frame"]
    return np.array([parse_int_field(f[j], source, ln, "frame") for ln, f in body], np.int64)


def _read_extra(header, index, body, known) -> dict[str, np.ndarray]:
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
    return extra


def read_truth(path) -> PosesTable:
    """Read a truth file: the true pose at each time (both specs).

    Parameters
    ----------
    path : str or Path
        CSV whose first columns are ``[frame,]time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg``;
        further columns are kept in ``extra``.

    Returns
    -------
    PosesTable
        Status ``"ok"`` in every row; times strictly increasing.

    Raises
    ------
    InputError
        Naming the file and the line: missing or misplaced column, empty field,
        non-number or value beyond a lab's range, times not strictly
        increasing, a header without rows.
    """
    source = str(path)
    header, index, body = _read_table(path, "truth")
    n = len(body)
    values = np.empty((n, 7))
    cols = [index[c] for c in POSE_COLUMNS]
    for i, (line, fields) in enumerate(body):
        for j, (c, name) in enumerate(zip(cols, POSE_COLUMNS, strict=True)):
            values[i, j] = parse_float_field(fields[c], source, line, name)
    check_time_order(values[:, 0], [ln for ln, _ in body], source, strict=True)
    frames = _read_frames(index, body, source)
    extra = _read_extra(header, index, body, {*POSE_COLUMNS, "frame"})
    return PosesTable(
        values[:, 0].copy(), values[:, 1:].copy(), [Status.OK.value] * n, extra, frames
    )


def read_poses(path) -> PosesTable:
    """Read a poses file (ours, or another tool's with only the pose columns).

    Parameters
    ----------
    path : str or Path
        CSV whose first columns are ``[frame,]time_s,x_mm,...,rz_deg``, then
        optionally ``status`` and further columns.

    Returns
    -------
    PosesTable

    Raises
    ------
    InputError
        Naming the file and the line: missing or misplaced column, non-number,
        times going backwards, a status ``"ok"`` with empty pose fields, some
        pose fields empty and others not, a header without rows.
    """
    source = str(path)
    header, index, body = _read_table(path, "poses")
    n = len(body)
    times = np.empty(n)
    rows = np.empty((n, 6))
    jt = index["time_s"]
    jp = [index[c] for c in XYZ_EULER_COLUMNS]
    js = index.get("status")
    status = []
    for i, (line, fields) in enumerate(body):
        times[i] = parse_float_field(fields[jt], source, line, "time_s")
        for k, j in enumerate(jp):
            rows[i, k] = parse_float_field(fields[j], source, line, XYZ_EULER_COLUMNS[k], True)
        complete = bool(np.all(np.isfinite(rows[i])))
        if not complete and not np.all(np.isnan(rows[i])):
            raise InputError(
                "pose fields must be all filled or all empty", source=source, line=line
            )
        if js is None:
            status.append(Status.OK.value if complete else Status.NO_DATA.value)
            continue
        s = fields[js]
        if not s:
            raise InputError("empty status", source=source, line=line, key="status")
        if s == Status.OK and not complete:
            raise InputError("status 'ok' but pose fields are empty", source=source, line=line)
        status.append(s)
    check_time_order(times, [ln for ln, _ in body], source, strict=False)
    frames = _read_frames(index, body, source)
    extra = _read_extra(header, index, body, {*POSE_COLUMNS, "status", "frame"})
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
    write_csv(path, ERROR_COLUMNS, columns)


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
    _, index, body = _read_table(path, "reference")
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
    check_time_order(v[:, 0], lines, source, strict=True)
    return v[:, 0].copy(), v[:, 1:4].copy(), (v[:, 4:].copy() if has[0].all() else None)


__all__ = [
    "POSE_COLUMNS",
    "XYZ_EULER_COLUMNS",
    "PosesTable",
    "pose_columns",
    "pose_rows",
    "read_poses",
    "read_reference",
    "read_truth",
    "write_pose_errors",
    "write_poses",
    "write_truth",
]
