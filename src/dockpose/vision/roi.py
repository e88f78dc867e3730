"""ROI prediction from the commanded poses (paper 001, section 4.1.1, eq. 6-11).

Each guide petal gets one square region of interest in the image.  Its centre is
the projection of the petal's geometric centre through the *commanded* poses,

    x_C = A_home2C @ A2A_home @ x_A                    (active petals, eq. 6-9)
    x_C = A_home2C @ A2A_home @ P2A_expected @ x_P     (passive petals)

and its side is the paper's eq. 11, ``d_roi = L f / Z``, with

* ``L = extent + bar_width + 2 margin_mm``: ``extent`` the largest distance between
  two outline points of the petal (its true size, any mechanism file), the bar
  width so both edges of every bar are inside, and ``margin_mm`` on each side for
  the error of the commanded poses (default :data:`DEFAULT_MARGIN_MM`);
* ``Z`` the *smallest* depth of the petal's outline points in the camera frame
  (the paper uses the depth of the centre; the nearest point keeps the ROI
  conservative for petals that are tilted towards the camera).

The ROI is clipped to the image.  A ROI whose clipped box is empty, or whose petal
centre is behind the camera, is marked ``inside = False``.

Per frame and mechanism the points are projected in one compiled pass and the
boxes computed in one compiled loop; :func:`predict_rois_and_petals` gives the
ROIs and the predicted petal sides (:mod:`dockpose.vision.correspond`) from a
single projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import NO_DISTORTION, project_kernel, project_points_px
from dockpose.vision.correspond import (
    PredictedPetal,
    mechanism_geometry,
    petals_from_arrays,
    predict_sides_kernel,
)

DEFAULT_MARGIN_MM = 12.0
"""Pose-uncertainty margin per side of the ROI, mm.

Covers about 12 mm of position error of the commanded poses at the petal
(e.g. 5 mm of platform error plus 1 deg of attitude error at a 300 mm lever arm)."""

MIN_SIDE_PX = 16


@dataclass(frozen=True)
class PetalROI:
    """One petal's region of interest.

    Attributes
    ----------
    mechanism_id : str
        ``"active"`` or ``"passive"`` (or the mechanism file's id).
    petal_index : int
        Index of the petal in its mechanism file.
    petal_id : str
        The petal's id.
    centre_uv_px : ndarray, shape (2,)
        Predicted image position of the petal centre, px (pixel (0, 0) is the
        centre of the top-left pixel).
    side_px : float
        Side ``d_roi`` of the square ROI before clipping, px.
    box : tuple of int
        Clipped box ``(x0, y0, x1, y1)``, px; rows ``y0:y1`` and columns
        ``x0:x1`` of the image (``x1``, ``y1`` exclusive).
    depth_mm : float
        Smallest depth of the petal's outline points in the camera frame, mm.
    inside : bool
        False when the ROI lies outside the image (nothing to measure).
    clipped : bool
        True when part of the ROI was cut off by the image border.
    """

    mechanism_id: str
    petal_index: int
    petal_id: str
    centre_uv_px: np.ndarray
    side_px: float
    box: tuple[int, int, int, int]
    depth_mm: float
    inside: bool
    clipped: bool

    @property
    def offset_px(self) -> np.ndarray:
        """Image position of the ROI's top-left pixel, ``(x0, y0)`` px."""
        return np.array([self.box[0], self.box[1]], dtype=float)

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The ROI's sub-image (a view of ``image``)."""
        x0, y0, x1, y1 = self.box
        return image[y0:y1, x0:x1]


def camera_poses_from_commanded(A_home2C: Pose, A2A_home: Pose, P2A: Pose) -> tuple[Pose, Pose]:
    """Predicted mechanism poses in the camera frame from the commanded poses.

    Parameters
    ----------
    A_home2C : Pose
        Active mechanism at home in the camera frame (camera file).
    A2A_home : Pose
        Commanded pose of the active mechanism (frames file ``a*``).
    P2A : Pose
        Expected passive mechanism in the active frame (frames file ``p*``).

    Returns
    -------
    (A2C, P2C) : tuple of Pose
    """
    A2C = A_home2C @ A2A_home
    return A2C, A2C @ P2A


def petal_centre_mm(outline_mm) -> np.ndarray:
    """Geometric centre of a petal: the mean of its four outline points, (3,) mm."""
    return np.asarray(outline_mm, dtype=float).reshape(4, 3).mean(axis=0)


def petal_extent_mm(outline_mm) -> float:
    """Largest distance between two outline points of a petal, mm."""
    p = np.asarray(outline_mm, dtype=float).reshape(4, 3)
    d = p[:, None, :] - p[None, :, :]
    return float(np.sqrt((d * d).sum(axis=2)).max())


# box corners are computed in int64: positions beyond this (far outside any
# image) are clamped first, which changes neither the clipped box nor the flags
_BOX_LIMIT_PX = 2.0**52


@njit(cache=True, nogil=True)
def _roi_kernel(
    uv,
    z,
    n,
    extent_mm,
    bar_width_mm,
    margin_mm,
    f_px,
    width,
    height,
    out_side,
    out_depth,
    out_box,
    out_flags,
):
    """Eq. 11 boxes of ``n`` petals from their projected centres and outline depths.

    ``uv`` (5 n, 2) px and ``z`` (5 n,) mm: the ``n`` centres, then the ``4 n``
    outline points.  Fills ``out_side`` (n,) px, ``out_depth`` (n,) mm,
    ``out_box`` (n, 4) int64 and ``out_flags`` (n, 2) ``(inside, clipped)``; sets the
    centre rows of ``uv`` to NaN for petals behind the camera.
    """
    for i in range(n):
        z_near = z[i]
        for j in range(4):
            zo = z[n + 4 * i + j]
            if zo < z_near or np.isnan(zo):  # NaN propagates, as np.minimum
                z_near = zo
        out_depth[i] = z_near
        out_box[i, :] = 0
        out_flags[i, 0] = False
        out_flags[i, 1] = True
        if z[i] <= 0.0 or z_near <= 0.0:
            out_side[i] = np.nan
            uv[i, 0] = np.nan
            uv[i, 1] = np.nan
            continue
        side = (extent_mm[i] + bar_width_mm[i] + 2.0 * margin_mm) * f_px / z_near
        if MIN_SIDE_PX > side:
            side = float(MIN_SIDE_PX)
        out_side[i] = side
        u, v = uv[i, 0], uv[i, 1]
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        half = 0.5 * side
        # pixel centres at integers: the box covers [u - half, u + half]
        lim = _BOX_LIMIT_PX
        x0u = int(np.floor(min(max(u - half + 0.5, -lim), lim)))
        y0u = int(np.floor(min(max(v - half + 0.5, -lim), lim)))
        x1u = int(np.floor(min(max(u + half + 0.5, -lim), lim))) + 1
        y1u = int(np.floor(min(max(v + half + 0.5, -lim), lim))) + 1
        x0, y0 = max(x0u, 0), max(y0u, 0)
        x1, y1 = min(x1u, width), min(y1u, height)
        out_flags[i, 1] = x0 != x0u or y0 != y0u or x1 != x1u or y1 != y1u
        if x1 - x0 >= MIN_SIDE_PX and y1 - y0 >= MIN_SIDE_PX:
            out_flags[i, 0] = True
            out_box[i, 0], out_box[i, 1], out_box[i, 2], out_box[i, 3] = x0, y0, x1, y1


def _rois_from_projection(camera, geom, uv, z, margin_mm, mechanism_id) -> list[PetalROI]:
    """The :class:`PetalROI` list from the projected ``geom.points_mm[:5 n]``."""
    n = geom.n_petals
    side_depth = np.empty((2, n))
    box = np.empty((n, 4), dtype=np.int64)
    flags = np.empty((n, 2), dtype=np.bool_)
    _roi_kernel(*_roi_args(camera, geom, uv, z, margin_mm), *side_depth, box, flags)
    return _roi_list(geom, uv, side_depth, box, flags, mechanism_id)


def _roi_args(camera, geom, uv, z, margin_mm) -> tuple:
    """The inputs of :func:`_roi_kernel` before its outputs."""
    f_px = float(camera.focal_px)
    n, w, h = geom.n_petals, int(camera.width), int(camera.height)
    return uv, z, n, geom.extent_mm, geom.bar_width_mm, float(margin_mm), f_px, w, h


def _roi_list(geom, uv, side_depth, box, flags, mechanism_id) -> list[PetalROI]:
    """:class:`PetalROI` objects from :func:`_roi_kernel`'s outputs (centres: views of ``uv``)."""
    ids = geom.petal_ids
    side, depth = side_depth.tolist()
    return [
        PetalROI(mechanism_id, i, ids[i], uv[i], s, tuple(b), d, f[0], f[1])
        for i, (s, b, d, f) in enumerate(
            zip(side, box.tolist(), depth, flags.tolist(), strict=True)
        )
    ]


@njit(cache=True, nogil=True)
def _rois_and_petals_kernel(
    points_mm,
    R,
    t_mm,
    K,
    dist,
    nan_behind,
    uv,
    z,
    n,
    extent_mm,
    bar_width_mm,
    margin_mm,
    f_px,
    width,
    height,
    out_side,
    out_depth,
    out_box,
    out_flags,
    out_ends,
    out_lines,
):
    """Project ``MechanismGeometry.points_mm`` (17 n, 3) once, then the ROIs and the sides.

    Arguments as :func:`dockpose.vision.camera.project_kernel`, :func:`_roi_kernel`
    and :func:`dockpose.vision.correspond.predict_sides_kernel` (``out_lines`` (4, n, 3)
    holds its ``theta, rho, half_width, length``).
    """
    project_kernel(points_mm, R, t_mm, K, dist, nan_behind, uv, z)
    pts = uv[n : 5 * n].reshape(n, 4, 2)
    edge_px = uv[5 * n :].reshape(n, 3, 2, 2, 2)
    predict_sides_kernel(
        pts, edge_px, out_ends, out_lines[0], out_lines[1], out_lines[2], out_lines[3]
    )
    _roi_kernel(
        uv[: 5 * n],
        z[: 5 * n],
        n,
        extent_mm,
        bar_width_mm,
        margin_mm,
        f_px,
        width,
        height,
        out_side,
        out_depth,
        out_box,
        out_flags,
    )


def _mechanism_label(mechanism, mechanism_id) -> str:
    return mechanism_id if mechanism_id is not None else str(getattr(mechanism, "id", "?"))


def predict_rois(
    camera, mechanism, M2C: Pose, margin_mm: float = DEFAULT_MARGIN_MM, mechanism_id=None
) -> list[PetalROI]:
    """The square ROI of every petal of one mechanism (eq. 6-11).

    Parameters
    ----------
    camera : dockpose.vision.camera.Camera
        Intrinsics and distortion (the centre is projected with distortion).
    mechanism : Mechanism
        Has ``petals``, each with ``outline_mm`` (4, 3) mm in the mechanism frame
        and ``bar_width_mm``.
    M2C : Pose
        Predicted mechanism pose in the camera frame (from
        :func:`camera_poses_from_commanded`).
    margin_mm : float
        Pose-uncertainty margin added on each side, mm.
    mechanism_id : str, optional
        Label for the ROIs; defaults to ``mechanism.id``.

    Returns
    -------
    list of PetalROI
        One per petal, in the mechanism file's order.
    """
    geom = mechanism_geometry(mechanism)
    n = geom.n_petals
    if n == 0:
        return []
    uv, z = project_points_px(geom.points_mm[: 5 * n], M2C, camera.K, camera.dist)
    return _rois_from_projection(
        camera, geom, uv, z, margin_mm, _mechanism_label(mechanism, mechanism_id)
    )


def predict_rois_and_petals(
    camera, mechanism, M2C: Pose, margin_mm: float = DEFAULT_MARGIN_MM, mechanism_id=None
) -> tuple[list[PetalROI], list[PredictedPetal]]:
    """ROIs and predicted petal sides of one mechanism from one projection.

    The same results as::

        rois = predict_rois(camera, mechanism, M2C, margin_mm, mechanism_id)
        proj = camera.project if camera.has_distortion else None
        preds = predict_petals(camera.K, mechanism_geometry(mechanism), M2C, proj)

    i.e. the sides are predicted in the real image: with distortion when the
    camera has some, ideal pixels otherwise.

    Parameters
    ----------
    camera : dockpose.vision.camera.Camera
    mechanism : Mechanism
    M2C : Pose
        Predicted mechanism pose in the camera frame, mm.
    margin_mm : float
        Pose-uncertainty margin added on each side of a ROI, mm.
    mechanism_id : str, optional
        Label for the ROIs; defaults to ``mechanism.id``.

    Returns
    -------
    rois : list of PetalROI
    preds : list of dockpose.vision.correspond.PredictedPetal
        One of each per petal, in the mechanism file's order.
    """
    geom = mechanism_geometry(mechanism)
    n = geom.n_petals
    if n == 0:
        return [], []
    distorted = camera.has_distortion
    # without distortion the sides are ideal pixels, which do not blank points
    # behind the camera; the ROI kernel blanks its centres itself
    uv = np.empty((17 * n, 2))
    z = np.empty(17 * n)
    side_depth = np.empty((2, n))
    box = np.empty((n, 4), dtype=np.int64)
    flags = np.empty((n, 2), dtype=np.bool_)
    ends = np.empty((n, 3, 2, 2))
    lines = np.empty((4, n, 3))
    R, t = np.ascontiguousarray(M2C.R), np.ascontiguousarray(M2C.t_mm)
    dist = camera.dist if distorted else NO_DISTORTION
    _rois_and_petals_kernel(
        geom.points_mm,
        R,
        t,
        camera.K,
        dist,
        distorted,
        *_roi_args(camera, geom, uv, z, margin_mm),
        *side_depth,
        box,
        flags,
        ends,
        lines,
    )
    label = _mechanism_label(mechanism, mechanism_id)
    rois = _roi_list(geom, uv, side_depth, box, flags, label)
    return rois, petals_from_arrays(uv[n:], ends, lines)
