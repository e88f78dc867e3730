"""Vision file formats (``/work/shared/spec/vision-data.md``, normative).

- camera file (YAML): :func:`read_camera`, :func:`write_camera`
- mechanism file (YAML): :func:`read_mechanism`, :func:`write_mechanism`
- frames file (CSV): :func:`read_frames` -> :class:`FramesTable`, :func:`write_frames`
- truth file (CSV): :func:`read_truth` -> :class:`TruthTable`, :func:`write_truth`
- poses file (CSV): :func:`read_poses` -> :class:`PosesTable`, :func:`write_poses`
- grey PNG images: :func:`read_image`, :func:`write_image`

Pose columns are ``x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg`` with
``R = Rz(rz) Ry(ry) Rx(rx)``; in memory poses are :class:`Pose` objects or
``(N, 6)`` arrays of those columns (``*_rows``).  Every bad input raises a
one-line :class:`InputError` naming the file and the line or key.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from dockpose.errors import InputError
from dockpose.geometry.rotations import R_nearest_from_matrix
from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.mechanism import Mechanism, Petal

POSE_COLUMNS = ["x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"]
FRAMES_COLUMNS = (
    ["frame", "time_s", "image"]
    + ["ax_mm", "ay_mm", "az_mm", "arx_deg", "ary_deg", "arz_deg"]
    + ["px_mm", "py_mm", "pz_mm", "prx_deg", "pry_deg", "prz_deg"]
)
TRUTH_COLUMNS = ["frame", "time_s"] + POSE_COLUMNS
#: optional truth columns written by our renderer: true A2C and P2C
TRUTH_A2C_COLUMNS = ["a2c_" + c for c in POSE_COLUMNS]
TRUTH_P2C_COLUMNS = ["p2c_" + c for c in POSE_COLUMNS]
POSES_COLUMNS = ["frame", "time_s"] + POSE_COLUMNS

ROTATION_TOL = 1e-3  # largest |R^T R - I| entry accepted (then snapped to SO(3))


# --------------------------------------------------------------------------- YAML helpers


def _load_yaml(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", source=str(path))
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark is not None else None
        raise InputError(f"not valid YAML ({exc.problem})", source=str(path), line=line) from None
    except yaml.YAMLError as exc:
        raise InputError(f"not valid YAML ({exc})", source=str(path)) from None
    if not isinstance(data, dict):
        raise InputError("expected a YAML mapping at the top level", source=str(path))
    return data


def _require(data: dict, key: str, path, prefix: str = ""):
    if not isinstance(data, dict) or key not in data:
        raise InputError("missing key", source=str(path), key=prefix + key)
    return data[key]


def _matrix(value, shape, path, key) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"expected a numeric {shape} matrix", source=str(path), key=key) from None
    if arr.shape != tuple(shape):
        raise InputError(
            f"expected shape {tuple(shape)}, got {arr.shape}", source=str(path), key=key
        )
    if not np.all(np.isfinite(arr)):
        raise InputError("non-finite value", source=str(path), key=key)
    return arr


def _rotation(value, path, key) -> np.ndarray:
    R = _matrix(value, (3, 3), path, key)
    if np.max(np.abs(R.T @ R - np.eye(3))) > ROTATION_TOL or np.linalg.det(R) <= 0:
        raise InputError(
            "not a rotation matrix (R^T R != I or det <= 0)", source=str(path), key=key
        )
    return R_nearest_from_matrix(R)


def _flow(rows) -> list:
    return [[float(x) for x in r] for r in np.asarray(rows, dtype=float)]


def _dump_yaml(path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=120))


# --------------------------------------------------------------------------- camera


def read_camera(path) -> Camera:
    """Read a camera file (YAML, spec "camera file").

    Keys ``width``, ``height`` (px), ``K`` (3x3 px), ``dist`` (up to 5 OpenCV
    coefficients ``k1 k2 p1 p2 k3``; optional, zeros if absent), ``A_home2C``
    with ``rotation`` (3x3) and ``translation`` (3, mm).
    """
    data = _load_yaml(path)
    size = []
    for key in ("width", "height"):
        v = _require(data, key, path)
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise InputError("expected a positive integer", source=str(path), key=key)
        size.append(v)
    K = _matrix(_require(data, "K", path), (3, 3), path, "K")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise InputError(
            "not an intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]",
            source=str(path),
            key="K",
        )
    dist_raw = data.get("dist", [0.0] * 5)
    try:
        dist = np.asarray(dist_raw, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError("expected a list of numbers", source=str(path), key="dist") from None
    if len(dist) > 5 or not np.all(np.isfinite(dist)):
        raise InputError(
            "expected up to 5 finite numbers k1 k2 p1 p2 k3", source=str(path), key="dist"
        )
    pose = _require(data, "A_home2C", path)
    R = _rotation(_require(pose, "rotation", path, "A_home2C."), path, "A_home2C.rotation")
    t = _matrix(
        _require(pose, "translation", path, "A_home2C."), (3,), path, "A_home2C.translation"
    )
    return Camera(size[0], size[1], K, dist, Pose(R, t))


def write_camera(path, camera: Camera) -> None:
    """Write ``camera`` as a camera file (YAML); :func:`read_camera` reads it back exactly."""
    _dump_yaml(
        path,
        {
            "width": int(camera.width),
            "height": int(camera.height),
            "K": _flow(camera.K),
            "dist": [float(x) for x in camera.dist],
            "A_home2C": {
                "rotation": _flow(camera.A_home2C.R),
                "translation": [float(x) for x in camera.A_home2C.t_mm],
            },
        },
    )


# --------------------------------------------------------------------------- mechanism


def read_mechanism(path) -> Mechanism:
    """Read a mechanism file (YAML, spec "mechanism file").

    Keys ``id`` and ``petals``: a list of ``{id, outline (4x3 mm), bar_width_mm}``.
    """
    data = _load_yaml(path)
    mid = _require(data, "id", path)
    petals_raw = _require(data, "petals", path)
    if not isinstance(petals_raw, list) or not petals_raw:
        raise InputError("expected a non-empty list of petals", source=str(path), key="petals")
    petals = []
    seen = set()
    for i, pr in enumerate(petals_raw):
        prefix = f"petals[{i}]."
        if not isinstance(pr, dict):
            raise InputError("expected a mapping", source=str(path), key=f"petals[{i}]")
        pid = str(_require(pr, "id", path, prefix))
        if pid in seen:
            raise InputError(f"duplicate petal id '{pid}'", source=str(path), key=prefix + "id")
        seen.add(pid)
        outline = _matrix(_require(pr, "outline", path, prefix), (4, 3), path, prefix + "outline")
        w = _require(pr, "bar_width_mm", path, prefix)
        if (
            isinstance(w, bool)
            or not isinstance(w, (int, float))
            or not (w > 0 and math.isfinite(w))
        ):
            raise InputError(
                "expected a positive number", source=str(path), key=prefix + "bar_width_mm"
            )
        petal = Petal(pid, outline, float(w))
        scale = max(np.ptp(outline, axis=0).max(), 1e-9)
        if petal.planarity_mm > 1e-3 * scale + 1e-6:
            raise InputError(
                f"outline is not planar ({petal.planarity_mm:.3g} mm off its plane)",
                source=str(path),
                key=prefix + "outline",
            )
        petals.append(petal)
    return Mechanism(str(mid), petals)


DOCKING_KEYS = ("lateral_mm", "axial_mm", "angle_deg")


def read_docking_conditions(path):
    """The optional ``docking_conditions`` key of a (passive) mechanism file, or None.

    ``docking_conditions: {lateral_mm: 25, axial_mm: 10, angle_deg: 5}``: how far
    the true ``P2A`` may lie from the frames file's ``p*`` (half ranges; any key
    left out keeps its default, see :class:`dockpose.vision.acquire.DockingConditions`).
    """
    from dockpose.vision.acquire import DockingConditions

    data = _load_yaml(path)
    raw = data.get("docking_conditions")
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise InputError("expected a mapping", source=str(path), key="docking_conditions")
    kw = {}
    for k, v in raw.items():
        key = f"docking_conditions.{k}"
        if k not in DOCKING_KEYS:
            raise InputError(
                f"unknown key (expected one of {', '.join(DOCKING_KEYS)})",
                source=str(path),
                key=key,
            )
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float))
            or not (math.isfinite(v) and v >= 0)
        ):
            raise InputError("expected a number >= 0", source=str(path), key=key)
        kw[k] = float(v)
    return DockingConditions(**kw)


def write_mechanism(path, mechanism: Mechanism) -> None:
    """Write ``mechanism`` as a mechanism file (YAML), read back exactly by `read_mechanism`."""
    _dump_yaml(
        path,
        {
            "id": mechanism.id,
            "petals": [
                {"id": p.id, "outline": _flow(p.outline_mm), "bar_width_mm": float(p.bar_width_mm)}
                for p in mechanism.petals
            ],
        },
    )


# --------------------------------------------------------------------------- CSV helpers


def _fmt(x) -> str:
    """Shortest text that reads back to the same float; empty for NaN."""
    if x is None:
        return ""
    if isinstance(x, str):
        return x
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    xf = float(x)
    return "" if math.isnan(xf) else repr(xf)


def _read_csv(path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", source=str(path))
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise InputError("empty file (no header)", source=str(path), line=1) from None
        header = [h.strip() for h in header]
        rows = []
        for row in reader:
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise InputError(
                    f"expected {len(header)} fields, got {len(row)}",
                    source=str(path),
                    line=reader.line_num,
                )
            rows.append((reader.line_num, [c.strip() for c in row]))
    return header, rows


def _check_header(header, required, path, allow_extra: bool, known_extra=()):
    dup = {h for h in header if header.count(h) > 1}
    if dup:
        raise InputError(f"duplicate column(s) {sorted(dup)}", source=str(path), line=1)
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(f"missing column '{missing[0]}'", source=str(path), line=1, key=missing[0])
    if not allow_extra:
        unknown = [c for c in header if c not in required and c not in known_extra]
        if unknown:
            raise InputError(
                f"unknown column '{unknown[0]}'", source=str(path), line=1, key=unknown[0]
            )


def _float(text, path, line, key, allow_empty=False) -> float:
    if text == "":
        if allow_empty:
            return math.nan
        raise InputError("empty field", source=str(path), line=line, key=key)
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"not a number: '{text}'", source=str(path), line=line, key=key) from None
    if not math.isfinite(v) and not allow_empty:
        raise InputError(f"not a finite number: '{text}'", source=str(path), line=line, key=key)
    return v


def _int(text, path, line, key) -> int:
    try:
        return int(text)
    except ValueError:
        raise InputError(
            f"not an integer: '{text}'", source=str(path), line=line, key=key
        ) from None


def _write_csv(path, header: list[str], rows) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        for r in rows:
            w.writerow([_fmt(x) for x in r])


def _rows6(poses, n, name) -> np.ndarray:
    """Poses given as (N, 6) rows or a sequence of Pose -> (N, 6) rows."""
    if len(poses) and isinstance(poses[0], Pose):
        arr = np.array([p.xyz_euler_deg() for p in poses])
    else:
        arr = np.asarray(poses, dtype=float).reshape(-1, 6)
    if len(arr) != n:
        raise ValueError(f"{name}: {len(arr)} poses for {n} frames")
    return arr


def _poses(rows: np.ndarray) -> list[Pose]:
    return [Pose.from_xyz_euler_deg(r) for r in rows]


# --------------------------------------------------------------------------- frames


@dataclass
class FramesTable:
    """Contents of a frames file.

    Attributes
    ----------
    frames : ndarray of int, shape (N,)
    times_s : ndarray, shape (N,)
    images : list of Path
        Image paths resolved relative to the frames file's folder.
    A2A_home_rows : ndarray, shape (N, 6)
        Commanded active-mechanism poses ``A2A_home`` (x, y, z mm, rx, ry, rz deg).
    P2A_rows : ndarray, shape (N, 6)
        Expected relative poses ``P2A`` (same columns).
    source : Path or None
        The file read.
    """

    frames: np.ndarray
    times_s: np.ndarray
    images: list
    A2A_home_rows: np.ndarray
    P2A_rows: np.ndarray
    source: Path | None = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def A2A_home(self) -> list[Pose]:
        """Commanded ``A2A_home`` poses, one :class:`Pose` per frame."""
        return _poses(self.A2A_home_rows)

    @property
    def P2A(self) -> list[Pose]:
        """Expected ``P2A`` poses, one :class:`Pose` per frame."""
        return _poses(self.P2A_rows)


def read_frames(path, check_images: bool = True) -> FramesTable:
    """Read a frames file (CSV, spec "frames file").

    Parameters
    ----------
    path : path-like
    check_images : bool
        Raise :class:`InputError` (naming the line) when an image file is missing.

    Returns
    -------
    FramesTable
    """
    path = Path(path)
    header, rows = _read_csv(path)
    _check_header(header, FRAMES_COLUMNS, path, allow_extra=False)
    idx = {c: header.index(c) for c in FRAMES_COLUMNS}
    frames, times, images, arows, prows = [], [], [], [], []
    seen = set()
    for line, r in rows:
        f = _int(r[idx["frame"]], path, line, "frame")
        if f in seen:
            raise InputError(f"duplicate frame {f}", source=str(path), line=line, key="frame")
        seen.add(f)
        frames.append(f)
        times.append(_float(r[idx["time_s"]], path, line, "time_s"))
        rel = r[idx["image"]]
        if not rel:
            raise InputError("empty field", source=str(path), line=line, key="image")
        img = (path.parent / rel).resolve()
        if check_images and not img.is_file():
            raise InputError(
                f"image file not found: {rel}", source=str(path), line=line, key="image"
            )
        images.append(img)
        arows.append([_float(r[idx[c]], path, line, c) for c in FRAMES_COLUMNS[3:9]])
        prows.append([_float(r[idx[c]], path, line, c) for c in FRAMES_COLUMNS[9:15]])
    return FramesTable(
        np.array(frames, dtype=int),
        np.array(times, dtype=float),
        images,
        np.array(arows, dtype=float).reshape(-1, 6),
        np.array(prows, dtype=float).reshape(-1, 6),
        path,
    )


def write_frames(path, frames, times_s, images, A2A_home, P2A) -> None:
    """Write a frames file.

    Parameters
    ----------
    path : path-like
    frames : sequence of int, shape (N,)
    times_s : sequence of float, shape (N,)
    images : sequence of str or Path
        Image paths; absolute paths are written relative to the frames file's folder.
    A2A_home, P2A : sequence of Pose or array (N, 6)
        Commanded active poses and expected relative poses.
    """
    path = Path(path)
    n = len(frames)
    a = _rows6(A2A_home, n, "A2A_home")
    p = _rows6(P2A, n, "P2A")
    rels = []
    for im in images:
        im = Path(im)
        if im.is_absolute():
            try:
                im = im.relative_to(path.parent.resolve())
            except ValueError:
                pass
        rels.append(im.as_posix())
    rows = [[int(frames[i]), float(times_s[i]), rels[i], *a[i], *p[i]] for i in range(n)]
    _write_csv(path, FRAMES_COLUMNS, rows)


# --------------------------------------------------------------------------- truth


@dataclass
class TruthTable:
    """Contents of a truth file.

    Attributes
    ----------
    frames : ndarray of int, shape (N,)
    times_s : ndarray, shape (N,)
    P2A_rows : ndarray, shape (N, 6)
        True ``P2A`` (x, y, z mm, rx, ry, rz deg).
    A2C_rows, P2C_rows : ndarray, shape (N, 6), or None
        True ``A2C`` and ``P2C`` when the file has the ``a2c_*`` / ``p2c_*`` columns.
    extra : dict of str -> list of str
        Any further columns, as text.
    """

    frames: np.ndarray
    times_s: np.ndarray
    P2A_rows: np.ndarray
    A2C_rows: np.ndarray | None = None
    P2C_rows: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def P2A(self) -> list[Pose]:
        return _poses(self.P2A_rows)

    @property
    def A2C(self) -> list[Pose] | None:
        return None if self.A2C_rows is None else _poses(self.A2C_rows)

    @property
    def P2C(self) -> list[Pose] | None:
        return None if self.P2C_rows is None else _poses(self.P2C_rows)


def read_truth(path) -> TruthTable:
    """Read a truth file (CSV, spec "truth file"); further columns are kept."""
    path = Path(path)
    header, rows = _read_csv(path)
    _check_header(header, TRUTH_COLUMNS, path, allow_extra=True)
    has_a = all(c in header for c in TRUTH_A2C_COLUMNS)
    has_p = all(c in header for c in TRUTH_P2C_COLUMNS)
    known = set(TRUTH_COLUMNS)
    if has_a:
        known |= set(TRUTH_A2C_COLUMNS)
    if has_p:
        known |= set(TRUTH_P2C_COLUMNS)
    extra_cols = [c for c in header if c not in known]
    frames, times, P2A, A2C, P2C = [], [], [], [], []
    extra = {c: [] for c in extra_cols}
    for line, r in rows:
        get = dict(zip(header, r, strict=True))
        frames.append(_int(get["frame"], path, line, "frame"))
        times.append(_float(get["time_s"], path, line, "time_s"))
        P2A.append([_float(get[c], path, line, c) for c in POSE_COLUMNS])
        if has_a:
            A2C.append([_float(get[c], path, line, c) for c in TRUTH_A2C_COLUMNS])
        if has_p:
            P2C.append([_float(get[c], path, line, c) for c in TRUTH_P2C_COLUMNS])
        for c in extra_cols:
            extra[c].append(get[c])
    return TruthTable(
        np.array(frames, dtype=int),
        np.array(times, dtype=float),
        np.array(P2A, dtype=float).reshape(-1, 6),
        np.array(A2C, dtype=float).reshape(-1, 6) if has_a else None,
        np.array(P2C, dtype=float).reshape(-1, 6) if has_p else None,
        extra,
    )


def write_truth(path, frames, times_s, P2A, A2C=None, P2C=None) -> None:
    """Write a truth file: the true ``P2A`` and optionally the true ``A2C`` and ``P2C``.

    Parameters
    ----------
    frames, times_s : sequences, shape (N,)
    P2A, A2C, P2C : sequence of Pose or array (N, 6)
        ``A2C`` / ``P2C`` go to the ``a2c_*`` / ``p2c_*`` columns when given.
    """
    n = len(frames)
    cols = list(TRUTH_COLUMNS)
    parts = [_rows6(P2A, n, "P2A")]
    if A2C is not None:
        cols += TRUTH_A2C_COLUMNS
        parts.append(_rows6(A2C, n, "A2C"))
    if P2C is not None:
        cols += TRUTH_P2C_COLUMNS
        parts.append(_rows6(P2C, n, "P2C"))
    data = np.concatenate(parts, axis=1)
    rows = [[int(frames[i]), float(times_s[i]), *data[i]] for i in range(n)]
    _write_csv(path, cols, rows)


# --------------------------------------------------------------------------- poses


@dataclass
class PosesTable:
    """Contents of a poses file (measured ``P2A``).

    Attributes
    ----------
    frames : ndarray of int, shape (N,)
    times_s : ndarray, shape (N,)
    xyz_euler_deg : ndarray, shape (N, 6)
        Measured ``P2A``; NaN where the frame was not measured (empty fields).
    status : list of str or None
        The ``status`` column, when present.
    extra : dict of str -> ndarray or list
        Further columns: float arrays (NaN for empty) when every entry is a
        number, else lists of text.
    """

    frames: np.ndarray
    times_s: np.ndarray
    xyz_euler_deg: np.ndarray
    status: list | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def measured(self) -> np.ndarray:
        """Boolean mask of rows with a complete pose, shape (N,)."""
        return np.all(np.isfinite(self.xyz_euler_deg), axis=1)

    def pose(self, i: int) -> Pose | None:
        """The measured ``P2A`` of row ``i`` or None when it was not measured."""
        row = self.xyz_euler_deg[i]
        return Pose.from_xyz_euler_deg(row) if np.all(np.isfinite(row)) else None


def write_poses(
    path,
    frames,
    times_s,
    xyz_euler_deg,
    status: Sequence[str] | None = None,
    extra: dict | None = None,
) -> None:
    """Write a poses file: ``frame,time_s,x_mm..rz_deg`` then ``status`` then ``extra``.

    Parameters
    ----------
    frames, times_s : sequences, shape (N,)
    xyz_euler_deg : array (N, 6) or sequence of (Pose or None)
        Measured ``P2A``; NaN rows or None entries become empty fields.
    status : sequence of str, shape (N,), optional
    extra : dict of column name -> sequence (N,), optional
        Further columns in dict order (numbers or text; NaN/None -> empty).
    """
    n = len(frames)
    if len(xyz_euler_deg) and any(isinstance(p, Pose) or p is None for p in xyz_euler_deg):
        xyz = np.array(
            [p.xyz_euler_deg() if p is not None else np.full(6, np.nan) for p in xyz_euler_deg]
        )
    else:
        xyz = np.asarray(xyz_euler_deg, dtype=float).reshape(-1, 6)
    if len(xyz) != n:
        raise ValueError(f"{len(xyz)} poses for {n} frames")
    cols = list(POSES_COLUMNS)
    extra = dict(extra or {})
    if status is not None:
        if len(status) != n:
            raise ValueError(f"{len(status)} status entries for {n} frames")
        cols.append("status")
    for k, v in extra.items():
        if k in cols:
            raise ValueError(f"extra column '{k}' clashes with a standard column")
        if len(v) != n:
            raise ValueError(f"extra column '{k}': {len(v)} entries for {n} frames")
        cols.append(k)
    rows = []
    for i in range(n):
        r = [int(frames[i]), float(times_s[i]), *xyz[i]]
        if status is not None:
            r.append(str(status[i]))
        r += [extra[k][i] for k in extra]
        rows.append(r)
    _write_csv(path, cols, rows)


def read_poses(path) -> PosesTable:
    """Read a poses file; the first eight columns must be the spec's, in order."""
    path = Path(path)
    header, rows = _read_csv(path)
    if header[: len(POSES_COLUMNS)] != POSES_COLUMNS:
        bad = next(
            (c for c, h in zip(POSES_COLUMNS, header + [""] * 8, strict=False) if c != h),
            POSES_COLUMNS[0],
        )
        raise InputError(
            f"the first columns must be {','.join(POSES_COLUMNS)}",
            source=str(path),
            line=1,
            key=bad,
        )
    _check_header(header, POSES_COLUMNS, path, allow_extra=True)
    rest = header[len(POSES_COLUMNS) :]
    frames, times, xyz, status = [], [], [], []
    text = {c: [] for c in rest if c != "status"}
    for line, r in rows:
        frames.append(_int(r[0], path, line, "frame"))
        times.append(_float(r[1], path, line, "time_s"))
        vals = [
            _float(r[2 + k], path, line, c, allow_empty=True) for k, c in enumerate(POSE_COLUMNS)
        ]
        n_nan = sum(math.isnan(v) for v in vals)
        if 0 < n_nan < 6:
            raise InputError(
                "pose fields must be all filled or all empty", source=str(path), line=line
            )
        xyz.append(vals)
        for c, v in zip(rest, r[len(POSES_COLUMNS) :], strict=True):
            if c == "status":
                status.append(v)
            else:
                text[c].append(v)
    extra = {}
    for c, vals in text.items():
        try:
            extra[c] = np.array([float(v) if v != "" else np.nan for v in vals], dtype=float)
        except ValueError:
            extra[c] = vals
    return PosesTable(
        np.array(frames, dtype=int),
        np.array(times, dtype=float),
        np.array(xyz, dtype=float).reshape(-1, 6),
        status if "status" in rest else None,
        extra,
    )


# --------------------------------------------------------------------------- images


def read_image(path, return_bits: bool = False):
    """Read a grey-level PNG (8 or 16 bit) as float32 in [0, 1].

    8-bit images are divided by 255, 16-bit images by 65535, so both give the
    same scale (1.0 = full scale of the file).

    Parameters
    ----------
    path : path-like
    return_bits : bool
        Also return the bit depth (8 or 16).

    Returns
    -------
    image : ndarray float32, shape (height, width)
    bits : int, only when ``return_bits``
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("image file not found", source=str(path))
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError("not a readable image", source=str(path))
    if img.ndim != 2:
        raise InputError(
            f"expected a single-channel grey image, got {img.shape[2]} channels", source=str(path)
        )
    if img.dtype == np.uint8:
        bits, scale = 8, 255.0
    elif img.dtype == np.uint16:
        bits, scale = 16, 65535.0
    else:
        raise InputError(
            f"unsupported bit depth ({img.dtype}); expected 8 or 16 bit", source=str(path)
        )
    out = img.astype(np.float32) / np.float32(scale)
    return (out, bits) if return_bits else out


def write_image(path, image) -> None:
    """Write a grey image as PNG; ``image`` must be uint8 or uint16, shape (H, W)."""
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"expected a 2-D uint8 or uint16 image, got {img.dtype} {img.shape}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
