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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dockpose.geometry.transforms import Pose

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
    from dockpose.vision.correspond import mechanism_geometry

    mid = mechanism_id if mechanism_id is not None else str(getattr(mechanism, "id", "?"))
    geom = mechanism_geometry(mechanism)
    n = geom.n_petals
    if n == 0:
        return []
    f_px = camera.focal_px
    pts = M2C.apply(np.concatenate([geom.centre_mm, geom.outline_mm.reshape(-1, 3)]))
    centre_C = pts[:n]
    z_near = np.minimum(pts[n:, 2].reshape(n, 4).min(axis=1), centre_C[:, 2])
    uv_all = camera.project(centre_C)
    L = geom.extent_mm + geom.bar_width_mm + 2.0 * margin_mm
    out = []
    for i, petal in enumerate(mechanism.petals):
        pid = str(getattr(petal, "id", i))
        zn = float(z_near[i])
        if centre_C[i, 2] <= 0 or zn <= 0:
            out.append(
                PetalROI(mid, i, pid, np.full(2, np.nan), np.nan, (0, 0, 0, 0), zn, False, True)
            )
            continue
        uv = uv_all[i]
        side = max(float(L[i]) * f_px / zn, MIN_SIDE_PX)
        half = 0.5 * side
        if not np.all(np.isfinite(uv)):
            out.append(PetalROI(mid, i, pid, uv, side, (0, 0, 0, 0), zn, False, True))
            continue
        # pixel centres at integers: the box covers [u - half, u + half]
        x0u, y0u = int(np.floor(uv[0] - half + 0.5)), int(np.floor(uv[1] - half + 0.5))
        x1u, y1u = int(np.floor(uv[0] + half + 0.5)) + 1, int(np.floor(uv[1] + half + 0.5)) + 1
        x0, y0 = max(x0u, 0), max(y0u, 0)
        x1, y1 = min(x1u, camera.width), min(y1u, camera.height)
        clipped = (x0, y0, x1, y1) != (x0u, y0u, x1u, y1u)
        inside = bool(x1 - x0 >= MIN_SIDE_PX and y1 - y0 >= MIN_SIDE_PX)
        box = (x0, y0, x1, y1) if inside else (0, 0, 0, 0)
        out.append(PetalROI(mid, i, pid, uv, side, box, zn, inside, bool(clipped)))
    return out
