"""Vision files (the vision data spec; see docs/formats.md): camera, mechanism, frames, images.

- camera file (YAML): :func:`read_camera`, :func:`write_camera`
- mechanism file (YAML): :func:`read_mechanism`, :func:`write_mechanism`
- frames file (CSV): :func:`read_frames` -> :class:`FramesTable`, :func:`write_frames`
- grey PNG images: :func:`read_image`, :func:`write_image`

Truth and poses files are shared with the wMPS chain and live in
:mod:`dockpose.io.poses_csv` (true ``A2C`` and ``P2C`` are the extra columns
``a2c_*`` and ``p2c_*`` of a vision truth file: :data:`TRUTH_A2C_PREFIX`).
Every bad input raises a one-line :class:`InputError` naming the file and the
line or key (YAML keys with their line).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import cv2
import numpy as np

from dockpose.errors import InputError
from dockpose.geometry.transforms import Pose
from dockpose.io.common import (
    MAX_ABS_MM,
    as_float,
    as_float_array,
    as_id,
    as_int,
    as_rotation,
    check_time_order,
    csv_body,
    dump_yaml,
    format_fixed,
    get_key,
    parse_float_field,
    parse_int_field,
    read_yaml_with,
    require_list,
    require_mapping,
    write_csv,
    writing,
)
from dockpose.io.poses_csv import DEG_DECIMALS, MM_DECIMALS, TIME_DECIMALS, pose_rows
from dockpose.vision.camera import Camera
from dockpose.vision.mechanism import Mechanism, Petal

POSE_COLUMNS = ["x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"]
FRAMES_COLUMNS = (
    ["frame", "time_s", "image"]
    + ["ax_mm", "ay_mm", "az_mm", "arx_deg", "ary_deg", "arz_deg"]
    + ["px_mm", "py_mm", "pz_mm", "prx_deg", "pry_deg", "prz_deg"]
)
#: prefixes of the optional truth columns written by our renderer: true A2C and P2C
TRUTH_A2C_PREFIX = "a2c_"
TRUTH_P2C_PREFIX = "p2c_"
#: largest image side accepted in a camera file, px
MAX_IMAGE_SIDE_PX = 100_000


def _flow(rows) -> list:
    return [[float(x) for x in r] for r in np.asarray(rows, dtype=float)]


# --------------------------------------------------------------------------- camera


def read_camera(path) -> Camera:
    """Read a camera file (YAML, spec "camera file").

    Keys ``width``, ``height`` (px), ``K`` (3x3 px), ``dist`` (up to 5 OpenCV
    coefficients ``k1 k2 p1 p2 k3``; optional, zeros if absent), ``A_home2C``
    with ``rotation`` (3x3, the rule of :func:`dockpose.io.common.as_rotation`)
    and ``translation`` (3, mm).

    Raises
    ------
    InputError
        Naming the file, the key and its line.
    """
    return read_yaml_with(path, _camera_from_doc, "camera file")


def _camera_from_doc(data: dict, source: str) -> Camera:
    who = "camera"
    size = []
    for key in ("width", "height"):
        v = as_int(get_key(data, key, source, "", who), source, key, who, minimum=1)
        if v > MAX_IMAGE_SIDE_PX:
            raise InputError(f"{who}: {key} {v} px is beyond {MAX_IMAGE_SIDE_PX}", source, key=key)
        size.append(v)
    K = as_float_array(get_key(data, "K", source, "", who), (3, 3), source, "K", who)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise InputError(
            f"{who}: K is not an intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]",
            source=source,
            key="K",
        )
    dist_raw = data.get("dist")
    if dist_raw is None:
        dist = np.zeros(5)
    else:
        dist_list = require_list(dist_raw, source, "dist", f"{who}: dist", non_empty=False)
        if len(dist_list) > 5:
            raise InputError(
                f"{who}: dist: expected up to 5 numbers k1 k2 p1 p2 k3, got {len(dist_list)}",
                source=source,
                key="dist",
            )
        dist = np.array([as_float(v, source, f"dist[{i}]", who) for i, v in enumerate(dist_list)])
    pose = require_mapping(
        get_key(data, "A_home2C", source, "", who), source, "A_home2C", f"{who}: A_home2C"
    )
    R = as_rotation(
        get_key(pose, "rotation", source, "A_home2C", who), source, "A_home2C.rotation", who
    )
    t = as_float_array(
        get_key(pose, "translation", source, "A_home2C", who),
        (3,),
        source,
        "A_home2C.translation",
        who,
        max_abs=MAX_ABS_MM,
    )
    return Camera(size[0], size[1], K, dist, Pose(R, t))


def write_camera(path, camera: Camera) -> None:
    """Write ``camera`` as a camera file (YAML); :func:`read_camera` reads it back exactly."""
    dump_yaml(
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

    Keys ``id`` and ``petals``: a list of ``{id, outline (4x3 mm), bar_width_mm}``;
    each outline must be planar (its four points in one plane).

    Raises
    ------
    InputError
        Naming the file, the key and its line.
    """
    return read_yaml_with(path, _mechanism_from_doc, "mechanism file")


def _mechanism_from_doc(data: dict, source: str) -> Mechanism:
    who = "mechanism"
    mid = as_id(get_key(data, "id", source, "", who), source, "id", who)
    petals_raw = require_list(get_key(data, "petals", source, "", who), source, "petals", "petals")
    petals = []
    seen = set()
    for i, pr in enumerate(petals_raw):
        prefix = f"petals[{i}]"
        pr = require_mapping(pr, source, prefix, f"petal #{i + 1}")
        pwho = f"petal #{i + 1}"
        pid = as_id(get_key(pr, "id", source, prefix, pwho), source, f"{prefix}.id", pwho)
        if pid in seen:
            raise InputError(f"duplicate petal id '{pid}'", source=source, key=f"{prefix}.id")
        seen.add(pid)
        pwho = f"petal '{pid}'"
        outline = as_float_array(
            get_key(pr, "outline", source, prefix, pwho),
            (4, 3),
            source,
            f"{prefix}.outline",
            pwho,
            max_abs=MAX_ABS_MM,
        )
        key = f"{prefix}.bar_width_mm"
        w = as_float(get_key(pr, "bar_width_mm", source, prefix, pwho), source, key, pwho)
        if not 0 < w <= MAX_ABS_MM:
            raise InputError(f"{pwho}: bar_width_mm must be > 0, got {w}", source, key=key)
        petal = Petal(pid, outline, w)
        scale = max(np.ptp(outline, axis=0).max(), 1e-9)
        if not petal.planarity_mm <= 1e-3 * scale + 1e-6:
            raise InputError(
                f"{pwho}: outline is not planar ({petal.planarity_mm:.3g} mm off its plane)",
                source=source,
                key=f"{prefix}.outline",
            )
        petals.append(petal)
    return Mechanism(mid, petals)


DOCKING_KEYS = ("lateral_mm", "axial_mm", "angle_deg")


def read_docking_conditions(path):
    """The optional ``docking_conditions`` key of a (passive) mechanism file, or None.

    ``docking_conditions: {lateral_mm: 25, axial_mm: 10, angle_deg: 5}``: how far
    the true ``P2A`` may lie from the frames file's ``p*`` (half ranges; any key
    left out keeps its default, see :class:`dockpose.vision.acquire.DockingConditions`).
    """
    return read_yaml_with(path, _docking_from_doc, "mechanism file")


def _docking_from_doc(data: dict, source: str):
    from dockpose.vision.acquire import DockingConditions

    raw = data.get("docking_conditions")
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise InputError("expected a mapping", source=source, key="docking_conditions")
    kw = {}
    for k, v in raw.items():
        key = f"docking_conditions.{k}"
        if k not in DOCKING_KEYS:
            raise InputError(
                f"unknown key (expected one of {', '.join(DOCKING_KEYS)})", source=source, key=key
            )
        x = as_float(v, source, key, "docking conditions")
        if x < 0:
            raise InputError("expected a number >= 0", source=source, key=key)
        kw[k] = x
    return DockingConditions(**kw)


def write_mechanism(path, mechanism: Mechanism) -> None:
    """Write ``mechanism`` as a mechanism file (YAML), read back exactly by `read_mechanism`."""
    dump_yaml(
        path,
        {
            "id": mechanism.id,
            "petals": [
                {"id": p.id, "outline": _flow(p.outline_mm), "bar_width_mm": float(p.bar_width_mm)}
                for p in mechanism.petals
            ],
        },
    )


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
        Frames in file order; times strictly increasing.

    Raises
    ------
    InputError
        Naming the file and the line: missing or unknown column, a header
        without rows, a duplicate frame, times not strictly increasing, a
        non-number or a value beyond a lab's range, an empty or missing image.
    """
    path = Path(path)
    source = str(path)
    _, header, idx, body = csv_body(path, FRAMES_COLUMNS)
    unknown = [c for c in header if c not in FRAMES_COLUMNS]
    if unknown:
        raise InputError(f"unknown column '{unknown[0]}'", source=source, line=1, key=unknown[0])
    frames, times, images, arows, prows = [], [], [], [], []
    seen: dict[int, int] = {}
    for line, r in body:
        f = parse_int_field(r[idx["frame"]], source, line, "frame")
        if f in seen:
            raise InputError(
                f"duplicate frame {f} (first on line {seen[f]})", source=source, line=line
            )
        seen[f] = line
        frames.append(f)
        times.append(parse_float_field(r[idx["time_s"]], source, line, "time_s"))
        rel = r[idx["image"]]
        if not rel:
            raise InputError("empty value in column 'image'", source=source, line=line)
        img = (path.parent / rel).resolve()
        if check_images and not img.is_file():
            raise InputError(f"image file not found: {rel}", source=source, line=line)
        images.append(img)
        arows.append([parse_float_field(r[idx[c]], source, line, c) for c in FRAMES_COLUMNS[3:9]])
        prows.append([parse_float_field(r[idx[c]], source, line, c) for c in FRAMES_COLUMNS[9:15]])
    check_time_order(np.array(times), [ln for ln, _ in body], source, strict=True)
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
    a = pose_rows(A2A_home, n)
    p = pose_rows(P2A, n)
    rels = []
    for im in images:
        im = Path(im)
        if im.is_absolute():
            try:
                im = im.relative_to(path.parent.resolve())
            except ValueError:
                pass
        rels.append(im.as_posix())
    columns = [
        [str(int(f)) for f in frames],
        format_fixed(np.asarray(times_s, float), TIME_DECIMALS),
    ]
    columns.append(rels)
    for rows in (a, p):
        for j in range(6):
            columns.append(format_fixed(rows[:, j], MM_DECIMALS if j < 3 else DEG_DECIMALS))
    write_csv(path, FRAMES_COLUMNS, columns)


# --------------------------------------------------------------------------- images


def read_image(path, return_bits: bool = False):
    """Read a grey-level PNG (8 or 16 bit) as float32 in [0, 1].

    8-bit images are divided by 255, 16-bit images by 65535, so both give the
    same scale (1.0 = full scale of the file).  Any single-channel 8- or 16-bit
    file OpenCV reads is accepted the same way, e.g. the uncompressed PGM, TIFF
    or BMP a camera's stand-in may write: they decode about ten times faster
    than a compressed PNG (``docs/live.md``).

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
    img = _read_pgm(path) if path.suffix.lower() == ".pgm" else None
    if img is None:
        try:
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        except cv2.error:
            img = None
    if img is None:
        raise InputError("not a readable image", source=str(path))
    if img.ndim != 2 and not (img.ndim == 3 and img.shape[2] == 1):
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
    img = img.reshape(img.shape[0], img.shape[1])
    # one pass, the same float32 values as astype(float32) / np.float32(scale) for
    # every 8- and 16-bit value (tests/test_io_vision.py), a quarter faster than
    # numpy's divide with a float32 result
    out = cv2.divide(np.ascontiguousarray(img), scale, dtype=cv2.CV_32F)
    return (out, bits) if return_bits else out


_PGM_SEP = rb"(?:\s+|#[^\n]*\n)+"  # white space and comment lines between header fields
_PGM_HEADER = re.compile(rb"P5" + (_PGM_SEP + rb"(\d+)") * 3 + rb"\s")


def _read_pgm(path: Path) -> np.ndarray | None:
    """A binary PGM (``P5``, maxval 255 or 65535) read straight into an array, or None.

    The pixels as OpenCV gives them (16 bit: big-endian in the file), several
    times faster than ``cv2.imread`` for a large frame.  None for anything else
    (other maxval, a truncated file, not a PGM): the caller asks OpenCV.
    """
    with open(path, "rb") as fh:
        head = fh.read(512)
        m = _PGM_HEADER.match(head)
        if m is None:
            return None
        w, h, maxval = (int(g) for g in m.groups())
        if maxval not in (255, 65535) or w < 1 or h < 1:
            return None
        dtype = np.dtype(np.uint8) if maxval == 255 else np.dtype(">u2")
        fh.seek(m.end())
        data = np.fromfile(fh, dtype=dtype, count=w * h)
    if data.size != w * h:
        return None
    return data.reshape(h, w).astype(np.uint16) if maxval == 65535 else data.reshape(h, w)


IMAGE_SUFFIXES = (".png", ".pgm", ".tif", ".tiff", ".bmp")
"""Image files :func:`write_image` writes: PNG (the spec's), or uncompressed PGM, TIFF, BMP."""


class ImageFormat(StrEnum):
    """The frame file types a writer of frames folders offers (``vision render --image-format``)."""

    PNG = "png"  #: the spec's format (compressed; about 40 ms to decode 4 Mpixel)
    PGM = "pgm"  #: binary PGM, uncompressed (the fastest to read)
    TIFF = "tiff"  #: uncompressed TIFF

    @property
    def suffix(self) -> str:
        """The file name suffix, e.g. ``".tif"``."""
        return ".tif" if self is ImageFormat.TIFF else f".{self.value}"


def write_image(path, image) -> None:
    """Write a grey image; ``image`` must be uint8 or uint16, shape (H, W).

    The file's suffix picks the format (:data:`IMAGE_SUFFIXES`): PNG (OpenCV's
    default compression), or, as a camera's stand-in that decodes fast, PGM,
    TIFF (written uncompressed) or BMP (8 bit only).
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"expected a 2-D uint8 or uint16 image, got {img.dtype} {img.shape}")
    suffix = Path(path).suffix.lower()
    if suffix not in IMAGE_SUFFIXES or (suffix == ".bmp" and img.dtype != np.uint8):
        raise InputError(
            f"cannot write a {img.dtype} image as '{suffix}' (use one of "
            f"{', '.join(IMAGE_SUFFIXES)}; BMP is 8 bit only)",
            source=str(path),
        )
    flags = [cv2.IMWRITE_TIFF_COMPRESSION, 1] if suffix in (".tif", ".tiff") else []
    with writing(path) as path:
        try:
            ok = cv2.imwrite(str(path), img, flags)
        except cv2.error:
            ok = False
        if not ok:
            raise InputError("cannot write image (unwritable place or bad name)", source=str(path))
