"""Points files of ``dockpose wmps locate``: GCS coordinates of single receivers.

One row per time node per receiver, columns :data:`POINT_COLUMNS`:
``time_s`` (s), ``receiver`` (id from the body file), ``x_mm, y_mm, z_mm``
(position in the global frame of the network file, mm), their standard
deviations ``sd_*_mm``, the angle-residual RMS ``rms_mm`` (mm at the
receiver's range), the planes and transmitters used, and ``status``
(``ok`` or why the receiver could not be located at that node).  A row that
is not ``ok`` keeps its time, receiver and status and has empty numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dockpose.io.common import (
    csv_body,
    format_fixed,
    open_text,
    parse_float_field,
    parse_int_field,
)

POINT_COLUMNS = (
    "time_s",
    "receiver",
    "x_mm",
    "y_mm",
    "z_mm",
    "sd_x_mm",
    "sd_y_mm",
    "sd_z_mm",
    "rms_mm",
    "n_planes",
    "n_transmitters",
    "status",
)
TIME_DECIMALS = 12
MM_DECIMALS = 9


@dataclass
class PointsTable:
    """A points file in memory, one entry per row.

    Attributes
    ----------
    times_s : ndarray, shape (N,)
    receiver_ids : list of str, length N
    x_gcs_mm, std_mm : ndarray, shape (N, 3)
        Position in the global frame and its standard deviations, mm; NaN where
        the row is not ``ok``.
    rms_mm : ndarray, shape (N,)
    n_planes, n_transmitters : ndarray of int, shape (N,)
    status : list of str, length N
    """

    times_s: np.ndarray
    receiver_ids: list
    x_gcs_mm: np.ndarray
    std_mm: np.ndarray
    rms_mm: np.ndarray
    n_planes: np.ndarray
    n_transmitters: np.ndarray
    status: list


def write_points_csv(
    path, times_s, receiver_ids, x_gcs_mm, std_mm, rms_mm, n_planes, n_transmitters, status
) -> int:
    """Write a points file: one row per node per receiver.

    Parameters
    ----------
    path : str or Path
    times_s : array_like, shape (T,)
        Time nodes, s.
    receiver_ids : sequence of str, length M
    x_gcs_mm, std_mm : array_like, shape (T, M, 3)
        Receiver positions in the global frame and their standard deviations, mm.
    rms_mm : array_like, shape (T, M)
    n_planes, n_transmitters : array_like of int, shape (T, M)
    status : array_like of str, shape (T, M)
        ``"ok"`` or the reason; numbers of a row not ``ok`` are written empty.

    Returns
    -------
    int
        Rows written (``T * M``).
    """
    st = np.asarray(status, dtype=object)
    T, M = st.shape
    ok = (st == "ok").reshape(-1)
    x = np.asarray(x_gcs_mm, dtype=float).reshape(-1, 3).copy()
    sd = np.asarray(std_mm, dtype=float).reshape(-1, 3).copy()
    rms = np.asarray(rms_mm, dtype=float).reshape(-1).copy()
    x[~ok], sd[~ok], rms[~ok] = np.nan, np.nan, np.nan
    times = format_fixed(np.repeat(np.asarray(times_s, dtype=float), M), TIME_DECIMALS)
    cols = [format_fixed(x[:, j], MM_DECIMALS) for j in range(3)]
    cols += [format_fixed(sd[:, j], MM_DECIMALS) for j in range(3)]
    cols.append(format_fixed(rms, MM_DECIMALS))
    rx = np.tile(np.asarray(list(receiver_ids), dtype=object), T)
    npl = np.asarray(n_planes, dtype=int).reshape(-1)
    ntx = np.asarray(n_transmitters, dtype=int).reshape(-1)
    st = st.reshape(-1)
    with open_text(path, "w") as fh:
        fh.write(",".join(POINT_COLUMNS) + "\n")
        for i in range(T * M):
            vals = [c[i] for c in cols]
            fh.write(",".join([times[i], str(rx[i]), *vals, str(npl[i]), str(ntx[i]), str(st[i])]))
            fh.write("\n")
    return T * M


def read_points_csv(path) -> PointsTable:
    """Read a points file written by :func:`write_points_csv` (or by a lab's own tool).

    Raises
    ------
    InputError
        Missing or duplicate columns, a wrong field count, a non-numeric value,
        or an ``ok`` row with an empty coordinate (naming the file and line).
    """
    source = str(path)
    _, _, index, body = csv_body(path, POINT_COLUMNS)
    times, rx, nums, npl, ntx, status = [], [], [], [], [], []
    num_cols = POINT_COLUMNS[2:9]
    for line, fields in body:
        st = fields[index["status"]]
        times.append(parse_float_field(fields[index["time_s"]], source, line, "time_s"))
        rx.append(fields[index["receiver"]])
        # an ok row needs its coordinates; sds and RMS may be empty (unknown)
        nums.append(
            [
                parse_float_field(
                    fields[index[c]], source, line, c, allow_empty=st != "ok" or j >= 3
                )
                for j, c in enumerate(num_cols)
            ]
        )
        npl.append(parse_int_field(fields[index["n_planes"]], source, line, "n_planes"))
        ntx.append(parse_int_field(fields[index["n_transmitters"]], source, line, "n_transmitters"))
        status.append(st)
    v = np.array(nums, dtype=float).reshape(-1, 7)
    return PointsTable(
        np.array(times, dtype=float),
        rx,
        v[:, 0:3],
        v[:, 3:6],
        v[:, 6],
        np.array(npl, dtype=int),
        np.array(ntx, dtype=int),
        status,
    )
