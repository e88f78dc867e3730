"""Camera intrinsics from chessboard images (OpenCV), and synthetic calibration views.

``calibrate_chessboard`` finds the inner corners of a ``cols x rows`` chessboard
in each image (``cv2.findChessboardCorners`` with ``CALIB_CB_ADAPTIVE_THRESH |
CALIB_CB_NORMALIZE_IMAGE``, refined by ``cv2.cornerSubPix``) and solves
``cv2.calibrateCamera`` for ``K`` and the distortion ``k1 k2 p1 p2 k3``.
Each image is first searched at :data:`CHECK_SIDE_PX` with OpenCV's fast check:
an image without a board is given up within a fraction of a second (a full
search of a 2048 px image without a board can take minutes), with its reason.
Images are grey ``uint8`` / ``uint16`` arrays or float arrays in [0, 1]; this
module reads no files (the CLI does).

:func:`synthetic_views` renders chessboard views with
:func:`dockpose.vision.render.render_chessboard` for tests and demos.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from dockpose.errors import InputError
from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera
from dockpose.vision.render import RenderParams, chessboard_corners_mm, render_chessboard

FIND_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
CALIB_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-12)
MIN_VIEWS = 3
#: Longest side of the reduced copy that is searched first for the board, px.
CHECK_SIDE_PX = 512
#: Reasons an image was not used.
NO_BOARD = "no {cols}x{rows} chessboard found (check --pattern: inner corners)"
NO_BOARD_FULL = "board seen at low resolution but its corners not found at full resolution"


@dataclass
class Calibration:
    """Result of :func:`calibrate_chessboard`.

    Attributes
    ----------
    width, height, K, dist
        The estimated intrinsics, as in :class:`~dockpose.vision.camera.Camera`.
    rms_px : float
        RMS reprojection error over all corners, px.
    used : list of str
        Names of the images in which the board was found.
    skipped : list of str
        Names of the images in which it was not.
    reasons : dict of str -> str
        Why each skipped image was not used.
    board2C : list of Pose
        Board pose per used view (mm).
    """

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    used: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    board2C: list = field(default_factory=list)
    reasons: dict = field(default_factory=dict)

    def camera(self, A_home2C: Pose | None = None) -> Camera:
        """A :class:`Camera` with these intrinsics; ``A_home2C`` defaults to the paper mounting."""
        if A_home2C is None:
            A_home2C = Camera.paper_default().A_home2C
        return Camera(self.width, self.height, self.K, self.dist, A_home2C)


def parse_pattern(text: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)`` inner corners (columns, rows); ValueError if malformed."""
    parts = str(text).lower().replace("*", "x").split("x")
    if len(parts) != 2:
        raise ValueError(f"pattern must look like 9x6, got '{text}'")
    cols, rows = (int(p) for p in parts)
    if cols < 2 or rows < 2:
        raise ValueError(f"pattern needs at least 2x2 inner corners, got '{text}'")
    return cols, rows


def _as_u8(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"expected a grey image (H, W), got shape {img.shape}")
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    return np.clip(np.rint(img.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)


def board_seen(image, pattern: tuple[int, int]) -> bool:
    """Whether a reduced copy of the image (longest side :data:`CHECK_SIDE_PX`) shows the board.

    OpenCV's fast check on the reduced copy: a fraction of a second even on an
    image of noise, where a full-resolution search can run for minutes.
    """
    img = _as_u8(image)
    scale = min(1.0, CHECK_SIDE_PX / max(img.shape))
    small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    ok, _ = cv2.findChessboardCorners(
        small, tuple(pattern), flags=FIND_FLAGS | cv2.CALIB_CB_FAST_CHECK
    )
    return bool(ok)


def find_corners(image, pattern: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners of a chessboard, shape (cols * rows, 2) px, or None if not found.

    Corner order is OpenCV's (row by row); pixel (0, 0) is the centre of the
    top-left pixel.  Images whose reduced copy shows no board (:func:`board_seen`)
    are given up at once.
    """
    img = _as_u8(image)
    if not board_seen(img, pattern):
        return None
    return _corners_full(img, pattern)


def _corners_full(img: np.ndarray, pattern) -> np.ndarray | None:
    ok, corners = cv2.findChessboardCorners(img, tuple(pattern), flags=FIND_FLAGS)
    if not ok:
        return None
    corners = cv2.cornerSubPix(img, corners, (5, 5), (-1, -1), SUBPIX_CRITERIA)
    return corners.reshape(-1, 2).astype(float)


def _orient(uv: np.ndarray, pattern) -> np.ndarray:
    """OpenCV may return the corners in reverse order; make the first corner the top-left one."""
    cols, rows = pattern
    grid = uv.reshape(rows, cols, 2)
    if grid[0, 0, 1] + grid[0, 0, 0] > grid[-1, -1, 1] + grid[-1, -1, 0]:
        grid = grid[::-1, ::-1]
    return grid.reshape(-1, 2)


def calibrate_chessboard(
    images: Iterable[tuple[str, np.ndarray]],
    pattern: tuple[int, int],
    square_mm: float,
    fix_k3: bool = True,
    zero_tangent: bool = False,
    source: str | None = None,
    progress=None,
) -> Calibration:
    """Calibrate intrinsics from chessboard views.

    Parameters
    ----------
    images : iterable of (name, image)
        Grey images, all the same size (uint8, uint16 or float in [0, 1]).
    pattern : (cols, rows)
        Inner corners per row and per column.
    square_mm : float
        Side of a square, mm (sets the scale of the board poses only).
    fix_k3 : bool
        Keep ``k3 = 0`` (``cv2.CALIB_FIX_K3``; recommended unless the lens is a
        wide-angle with strong distortion).
    zero_tangent : bool
        Keep ``p1 = p2 = 0`` (``cv2.CALIB_ZERO_TANGENT_DIST``).
    source : str, optional
        Name of the image set for error messages (e.g. the glob pattern).
    progress : callable, optional
        ``progress(1)`` after each image.

    Returns
    -------
    Calibration

    Raises
    ------
    InputError
        No images, images of different sizes, or the board found in fewer than
        three images.
    """
    obj = chessboard_corners_mm(pattern, square_mm).astype(np.float32)
    obj_pts, img_pts, used, skipped = [], [], [], []
    reasons: dict[str, str] = {}
    size = None
    for name, image in images:
        img = np.asarray(image)
        if size is None:
            size = (img.shape[1], img.shape[0])
        elif (img.shape[1], img.shape[0]) != size:
            raise InputError(
                f"image size {img.shape[1]}x{img.shape[0]} differs from {size[0]}x{size[1]}",
                source=str(name),
            )
        seen = board_seen(img, pattern)
        uv = _corners_full(_as_u8(img), pattern) if seen else None
        if progress is not None:
            progress(1)
        if uv is None:
            skipped.append(str(name))
            reasons[str(name)] = (
                NO_BOARD.format(cols=pattern[0], rows=pattern[1]) if not seen else NO_BOARD_FULL
            )
            continue
        obj_pts.append(obj)
        img_pts.append(_orient(uv, pattern).astype(np.float32).reshape(-1, 1, 2))
        used.append(str(name))
    if size is None:
        raise InputError("no images to calibrate from", source=source)
    if len(used) < MIN_VIEWS:
        first = f"; {skipped[0]}: {reasons[skipped[0]]}" if skipped else ""
        raise InputError(
            f"chessboard {pattern[0]}x{pattern[1]} found in {len(used)} of "
            f"{len(used) + len(skipped)} images; need at least {MIN_VIEWS}{first}",
            source=source,
        )
    flags = 0
    if fix_k3:
        flags |= cv2.CALIB_FIX_K3
    if zero_tangent:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
        obj_pts, img_pts, size, None, None, flags=flags, criteria=CALIB_CRITERIA
    )
    poses = [
        Pose(cv2.Rodrigues(r)[0], np.asarray(t, dtype=float).reshape(3))
        for r, t in zip(rvecs, tvecs, strict=True)
    ]
    return Calibration(
        size[0],
        size[1],
        K,
        np.asarray(dist, float).reshape(-1)[:5],
        float(rms),
        used,
        skipped,
        poses,
        reasons,
    )


def synthetic_views(
    camera: Camera,
    pattern: tuple[int, int],
    square_mm: float,
    n_views: int,
    rng: np.random.Generator,
    distance_mm: float = 400.0,
    params: RenderParams | None = None,
) -> tuple[list[np.ndarray], list[Pose]]:
    """Render ``n_views`` chessboard views at varied, tilted poses in front of ``camera``.

    The board centre is placed at ``distance_mm`` (+-15 %) along a random
    direction within about 60 % of the half field of view, tilted by up to
    35 deg about x and y and turned by up to 20 deg about its normal.

    Returns
    -------
    images : list of ndarray (uint8 unless ``params.bits == 16``)
    board2C : list of Pose
        True board poses (board frame: corners at ``(i s, j s, 0)``, mm).
    """
    params = params or RenderParams(bits=8)
    cols, rows = pattern
    centre_board = np.array([(cols - 1) * square_mm / 2, (rows - 1) * square_mm / 2, 0.0])
    half_fov = np.array([camera.width, camera.height]) / (2.0 * np.diag(camera.K)[:2])
    images, poses = [], []
    while len(images) < n_views:
        z = distance_mm * rng.uniform(0.85, 1.15)
        xy = rng.uniform(-0.6, 0.6, 2) * half_fov * z * 0.5
        ang = np.concatenate([rng.uniform(-35, 35, 2), rng.uniform(-20, 20, 1)])
        R = Pose.from_euler_deg([0, 0, 0], ang).R
        t = np.array([xy[0], xy[1], z]) - R @ centre_board
        board2C = Pose(R, t)
        corners_uv = camera.project_from(board2C, chessboard_corners_mm(pattern, square_mm))
        if not camera.in_image(corners_uv, margin_px=3 * square_mm / z * camera.focal_px).all():
            continue
        images.append(render_chessboard(camera, board2C, pattern, square_mm, params, rng))
        poses.append(board2C)
    return images, poses
