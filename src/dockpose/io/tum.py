"""TUM trajectory files: one pose per line, ``t tx ty tz qx qy qz qw``.

The TUM RGB-D benchmark format (used by evo and similar tools): time in
seconds, position in METRES, quaternion scalar-last.  ``#`` starts a comment.
Inside dockpose positions are mm and quaternions scalar-first (``quat_wxyz``);
the conversion happens only here.  Unsolved poses are not written (the poses
CSV keeps them with their status).
"""

from __future__ import annotations

import numpy as np

from dockpose.errors import InputError
from dockpose.io.common import MAX_ABS_MM, MAX_ABS_TIME_S, open_text, read_text, short_text

MM_PER_M = 1000.0


def write_tum(path, times_s, t_mm, quat_wxyz, ok=None) -> int:
    """Write a TUM trajectory file.

    Parameters
    ----------
    path : str or Path
    times_s : array_like, shape (N,)
        Pose times, s.
    t_mm : array_like, shape (N, 3)
        Positions (X2Y translation), mm; written in metres.
    quat_wxyz : array_like, shape (N, 4)
        Rotations, scalar first; written ``qx qy qz qw`` (normalised).
    ok : array_like of bool, shape (N,), optional
        Rows to write; rows with any non-finite value are never written.

    Returns
    -------
    int
        Number of poses written.
    """
    times = np.asarray(times_s, dtype=float).reshape(-1)
    t = np.asarray(t_mm, dtype=float).reshape(-1, 3)
    q = np.asarray(quat_wxyz, dtype=float).reshape(-1, 4)
    n = len(times)
    if len(t) != n or len(q) != n:
        raise ValueError("times_s, t_mm and quat_wxyz differ in length")
    keep = np.isfinite(times) & np.all(np.isfinite(t), axis=1) & np.all(np.isfinite(q), axis=1)
    if ok is not None:
        ok = np.asarray(ok, dtype=bool).reshape(-1)
        if len(ok) != n:
            raise ValueError("ok and times_s differ in length")
        keep &= ok
    norms = np.linalg.norm(q, axis=1)
    keep &= norms > 0
    with open_text(path, "w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw  (s, m, unit quaternion scalar-last)\n")
        for i in np.flatnonzero(keep):
            x, y, z = t[i] / MM_PER_M
            w, qx, qy, qz = q[i] / norms[i]
            fh.write(
                f"{times[i]:.9f} {x:.10f} {y:.10f} {z:.10f} "
                f"{qx:.12f} {qy:.12f} {qz:.12f} {w:.12f}\n"
            )
    return int(keep.sum())


def read_tum(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM trajectory file.

    Returns
    -------
    times_s : ndarray, shape (N,)
    t_mm : ndarray, shape (N, 3)
        Converted from metres to mm.
    quat_wxyz : ndarray, shape (N, 4)
        Scalar first (converted from the file's scalar-last order).

    Raises
    ------
    InputError
        Naming the file and the line for a line without 8 numbers.
    """
    source = str(path)
    rows = []
    for line_no, line in enumerate(read_text(path).splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(
                f"expected 8 values 't tx ty tz qx qy qz qw', got {len(parts)}",
                source=source,
                line=line_no,
            )
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(
                f"not a number in {short_text(text, 60)}", source=source, line=line_no
            ) from None
        if not np.all(np.isfinite(vals)):
            raise InputError("non-finite value", source=source, line=line_no)
        if abs(vals[0]) > MAX_ABS_TIME_S or max(abs(v) for v in vals[1:4]) > MAX_ABS_MM / MM_PER_M:
            raise InputError("value beyond the range of a lab", source=source, line=line_no)
        rows.append(vals)
    a = np.array(rows, dtype=float).reshape(-1, 8)
    quat_wxyz = np.concatenate([a[:, 7:8], a[:, 4:7]], axis=1)
    return a[:, 0].copy(), a[:, 1:4] * MM_PER_M, quat_wxyz
