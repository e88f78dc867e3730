"""Files of network design and calibration: accuracy-map grid CSV, tracker CSV.

Accuracy-map grid (``map.csv``), one row per grid point::

    x_mm,y_mm,z_mm,n_tx,point_sigma_mm[,pose_min_tx,pose_pos_sigma_mm,pose_rot_sigma_deg]

``n_tx``: transmitters reaching a single receiver there; an uncertainty that is
not determined (too few constraints) is written as an empty field.

Laser-tracker measurement file (``tracker.csv``, header row required)::

    station,receiver,x_mm,y_mm,z_mm[,sigma_mm]

One row per receiver measured at one body station; coordinates in the tracker
frame (mm).  ``station`` and ``receiver`` are id strings.  The optional
``sigma_mm`` is the isotropic 1-sigma of that point (mm); without it the
calibration uses its tracker noise model.  Extra columns are ignored.
"""

from __future__ import annotations

import csv

import numpy as np

from dockpose.errors import InputError
from dockpose.io.common import csv_header, csv_rows, format_fixed, open_text, parse_float_field
from dockpose.wmps.body_calibration import TrackerData


def write_map_csv(path, amap) -> None:
    """Write an :class:`dockpose.wmps.layout.AccuracyMap` as the grid CSV."""
    cols = ["x_mm", "y_mm", "z_mm", "n_tx", "point_sigma_mm"]
    pts = amap.points_gcs_mm
    data = [
        format_fixed(pts[:, 0], 1),
        format_fixed(pts[:, 1], 1),
        format_fixed(pts[:, 2], 1),
        [str(int(v)) for v in amap.n_tx],
        format_fixed(np.where(np.isfinite(amap.point_sigma_mm), amap.point_sigma_mm, np.nan), 5),
    ]
    if amap.pose_pos_sigma_mm is not None:
        cols += ["pose_min_tx", "pose_pos_sigma_mm", "pose_rot_sigma_deg"]
        pos = amap.pose_pos_sigma_mm
        rot = np.rad2deg(amap.pose_rot_sigma_rad)
        data += [
            [str(int(v)) for v in amap.pose_min_tx],
            format_fixed(np.where(np.isfinite(pos), pos, np.nan), 5),
            format_fixed(np.where(np.isfinite(rot), rot, np.nan), 7),
        ]
    with open_text(path, "w") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(cols)
        w.writerows(zip(*data, strict=True))


TRACKER_COLUMNS = ("station", "receiver", "x_mm", "y_mm", "z_mm")


def read_tracker_csv(path) -> TrackerData:
    """Read a tracker measurement file; bad rows raise an InputError naming the line.

    Raises
    ------
    InputError
        Missing column, non-numeric or non-finite value, non-positive sigma,
        a receiver measured twice at one station, or an empty file.
    """
    src = str(path)
    rows = csv_rows(path)
    line, header, col = csv_header(rows, src, TRACKER_COLUMNS)
    has_sigma = "sigma_mm" in col
    st_ids: dict[str, int] = {}
    rc_ids: dict[str, int] = {}
    si, ri, pts, sig, seen = [], [], [], [], {}
    for line, f in rows:
        if len(f) < len(header):
            raise InputError(f"expected {len(header)} fields, got {len(f)}", source=src, line=line)
        s, r = f[col["station"]], f[col["receiver"]]
        if not s or not r:
            raise InputError("empty station or receiver id", source=src, line=line)
        xyz = [parse_float_field(f[col[c]], src, line, c) for c in ("x_mm", "y_mm", "z_mm")]
        if has_sigma:
            sv = parse_float_field(f[col["sigma_mm"]], src, line, "sigma_mm")
            if sv <= 0:
                raise InputError("column 'sigma_mm': must be > 0", source=src, line=line)
            sig.append(sv)
        if (s, r) in seen:
            raise InputError(
                f"receiver '{r}' measured twice at station '{s}' (first on line {seen[(s, r)]})",
                source=src,
                line=line,
            )
        seen[(s, r)] = line
        si.append(st_ids.setdefault(s, len(st_ids)))
        ri.append(rc_ids.setdefault(r, len(rc_ids)))
        pts.append(xyz)
    if not pts:
        raise InputError("no measurements", source=src)
    return TrackerData(
        station_ids=tuple(st_ids),
        receiver_ids=tuple(rc_ids),
        station_index=np.array(si, dtype=int),
        receiver_index=np.array(ri, dtype=int),
        points_tracker_mm=np.array(pts, dtype=float),
        sigma_mm=np.array(sig, dtype=float) if has_sigma else None,
    )


def write_tracker_csv(path, data: TrackerData) -> None:
    """Write a tracker measurement file that :func:`read_tracker_csv` reads back."""
    cols = list(TRACKER_COLUMNS) + (["sigma_mm"] if data.sigma_mm is not None else [])
    p = data.points_tracker_mm
    fields = [
        [data.station_ids[i] for i in data.station_index],
        [data.receiver_ids[i] for i in data.receiver_index],
        format_fixed(p[:, 0], 6),
        format_fixed(p[:, 1], 6),
        format_fixed(p[:, 2], 6),
    ]
    if data.sigma_mm is not None:
        fields.append(format_fixed(data.sigma_mm, 6))
    with open_text(path, "w") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(cols)
        w.writerows(zip(*fields, strict=True))
