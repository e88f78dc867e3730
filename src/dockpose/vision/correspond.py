"""Line-to-side correspondence (paper 001, section 4.2.1), predicted from the commanded poses.

The paper assigns each Hough line of a ROI to a petal side by a fixed angular
range of its ``theta`` (e.g. ``L1 in [1.0, 2.1] rad``).  Here the ranges are
*predicted*: the commanded poses put each side's two edges and centre line into
the image, and a detected line belongs to side ``k`` when its angle is within
``angle_tol_rad`` of the predicted centre line's and it lies within
``offset_tol_px`` of it.  The two edges of the side are then the pair of such
lines whose spacing is closest to the predicted bar width in pixels.  This works
for any mechanism file, and a side that is hidden or out of the image simply
yields no pair (its vertices are dropped, the others are still measured).

Lines are ``(theta, rho)`` with ``u cos(theta) + v sin(theta) = rho`` in full-image
pixels (OpenCV's ``HoughLines`` form, paper eq. 14-15).  Side ``k`` of a petal
runs from ``outline[k]`` to ``outline[k + 1]`` (k = 0, 1, 2).

The prediction runs every frame for every petal: the mechanism's mm points are
packed once per mechanism (:class:`MechanismGeometry`), projected in one compiled
pass, and the side lines derived in one compiled loop
(:func:`predicted_petals_from_px`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from dockpose.geometry.transforms import Pose
from dockpose.vision.camera import Camera, project_points_px

DEFAULT_ANGLE_TOL_RAD = 0.12
"""Half-width of a side's predicted angular range, rad (about 7 deg): covers the
image-angle change of a side for a few degrees of commanded-pose error."""


@dataclass(frozen=True)
class PredictedPetal:
    """A petal's sides as predicted in the image from a mechanism pose.

    All image quantities are ideal (undistorted) pixels: ``K @ (x/z, y/z, 1)``.

    Attributes
    ----------
    centre_ends_px : ndarray, shape (3, 2, 2)
        Start and end image points of each side's centre line.
    edge_ends_px : ndarray, shape (3, 2, 2, 2)
        ``[side, edge (-/+), end, uv]``: image end points of the two edges.
    theta_rad, rho_px : ndarray, shape (3,)
        Each side's predicted centre line (``theta`` in [0, pi)).
    half_width_px : ndarray, shape (3,)
        Half the bar width of each side in the image (at the side's midpoint), px.
    length_px : ndarray, shape (3,)
        Image length of each side's centre line, px.
    vertices_px : ndarray, shape (2, 2)
        Projections of ``outline[1]`` and ``outline[2]``.
    """

    centre_ends_px: np.ndarray
    edge_ends_px: np.ndarray
    theta_rad: np.ndarray
    rho_px: np.ndarray
    half_width_px: np.ndarray
    length_px: np.ndarray
    vertices_px: np.ndarray


def petal_plane_normal(outline_mm) -> np.ndarray:
    """Unit normal of the plane through a petal's four outline points (least squares), (3,)."""
    p = np.asarray(outline_mm, dtype=float).reshape(4, 3)
    n = np.cross(p[2] - p[0], p[3] - p[1])
    norm = np.linalg.norm(n)
    if norm < 1e-12:  # degenerate (collinear diagonals): fall back to SVD
        _, _, vt = np.linalg.svd(p - p.mean(axis=0))
        return vt[-1]
    return n / norm


def bar_edges_mm(outline_mm, bar_width_mm: float) -> np.ndarray:
    """3-D end points of the two edges of each side's bar, ``(3, 2, 2, 3)`` mm.

    ``[side, edge, end, xyz]``; edge 0 lies ``-bar_width/2`` and edge 1
    ``+bar_width/2`` along ``normal x side_direction`` in the petal plane.
    """
    p = np.asarray(outline_mm, dtype=float).reshape(4, 3)
    n = petal_plane_normal(p)
    out = np.empty((3, 2, 2, 3))
    for k in range(3):
        d = p[k + 1] - p[k]
        e = np.cross(n, d)
        e /= np.linalg.norm(e)
        for j, s in enumerate((-0.5, 0.5)):
            out[k, j, 0] = p[k] + s * bar_width_mm * e
            out[k, j, 1] = p[k + 1] + s * bar_width_mm * e
    return out


def ideal_px_from_camera_mm(K: np.ndarray, x_C_mm) -> np.ndarray:
    """Pinhole projection without distortion, (N, 3) mm -> (N, 2) ideal px.

    ``K @ (x/z, y/z, 1)`` for any ``z != 0`` (points behind the camera too).
    """
    return project_points_px(x_C_mm, None, K, nan_behind=False)[0]


@njit(cache=True, nogil=True)
def line_through_kernel(a_u, a_v, b_u, b_v):
    """``(theta, rho)`` of the line through image points a and b, ``theta`` in [0, pi)."""
    theta = np.arctan2(b_u - a_u, -(b_v - a_v)) % np.pi  # normal is perpendicular to b - a
    return theta, np.cos(theta) * a_u + np.sin(theta) * a_v


@njit(cache=True, nogil=True)
def _lines_through_kernel(a, b, theta_out, rho_out):
    """:func:`line_through_kernel` of rows of ``a``, ``b`` (N, 2).

    Into ``theta_out``, ``rho_out`` (N,).
    """
    for i in range(a.shape[0]):
        theta_out[i], rho_out[i] = line_through_kernel(a[i, 0], a[i, 1], b[i, 0], b[i, 1])


def line_through(a, b) -> tuple[float, float]:
    """``(theta, rho)`` of the line through image points a and b, ``theta`` in [0, pi)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    theta, rho = line_through_kernel(float(a[0]), float(a[1]), float(b[0]), float(b[1]))
    return float(theta), float(rho)


@dataclass(frozen=True)
class MechanismGeometry:
    """A mechanism's petal geometry in its own frame, precomputed once (mm).

    Attributes
    ----------
    outline_mm : ndarray, shape (n, 4, 3)
    edges_mm : ndarray, shape (n, 3, 2, 2, 3)
        ``[petal, side, edge, end, xyz]`` (see :func:`bar_edges_mm`).
    centre_mm : ndarray, shape (n, 3)
        Geometric centres (mean of the outline points).
    extent_mm : ndarray, shape (n,)
        Largest distance between two outline points of each petal.
    bar_width_mm : ndarray, shape (n,)
    vertices_mm : ndarray, shape (2 n, 3)
        ``outline[1], outline[2]`` of each petal, petal order.
    petal_ids : tuple of str
        The petals' ids (``str(petal.id)``, or the index for petals without one).
    points_mm : ndarray, shape (17 n, 3)
        Derived, C-contiguous: every point the predictions project, in one
        array: ``centre_mm`` (n rows), then ``outline_mm`` (4 n), then
        ``edges_mm`` (12 n), each in petal order.
    base_mm : ndarray, shape (2 n, 3)
        Derived, C-contiguous: ``outline[0], outline[3]`` of each petal (the
        base ends of sides 0 and 2, :func:`dockpose.vision.vertices.base_ends_mm`),
        computed once instead of per frame; not to be written to (a writeable
        array keeps the kernels taking it to one compiled specialisation).
    """

    outline_mm: np.ndarray
    edges_mm: np.ndarray
    centre_mm: np.ndarray
    extent_mm: np.ndarray
    bar_width_mm: np.ndarray
    vertices_mm: np.ndarray
    petal_ids: tuple = ()
    points_mm: np.ndarray = field(init=False, repr=False, compare=False)
    base_mm: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        pts = np.concatenate(
            [
                np.reshape(self.centre_mm, (-1, 3)),
                np.reshape(self.outline_mm, (-1, 3)),
                np.reshape(self.edges_mm, (-1, 3)),
            ]
        )
        object.__setattr__(self, "points_mm", np.ascontiguousarray(pts, dtype=float))
        outline = np.asarray(self.outline_mm, dtype=float).reshape(-1, 4, 3)
        base = np.ascontiguousarray(outline[:, [0, 3]].reshape(-1, 3))
        object.__setattr__(self, "base_mm", base)

    @property
    def n_petals(self) -> int:
        return len(self.outline_mm)


_GEOMETRY_CACHE: dict[int, tuple[object, MechanismGeometry]] = {}


def mechanism_geometry(mechanism) -> MechanismGeometry:
    """The :class:`MechanismGeometry` of a mechanism (cached per mechanism object)."""
    hit = _GEOMETRY_CACHE.get(id(mechanism))
    if hit is not None and hit[0] is mechanism:
        return hit[1]
    geom = geometry_from_petals(mechanism.petals)
    if len(_GEOMETRY_CACHE) > 32:
        _GEOMETRY_CACHE.clear()
    _GEOMETRY_CACHE[id(mechanism)] = (mechanism, geom)
    return geom


def geometry_from_petals(petals) -> MechanismGeometry:
    """:class:`MechanismGeometry` of a sequence of petals (not cached)."""
    petals = list(petals)
    n = len(petals)
    outline = np.array([np.asarray(p.outline_mm, dtype=float) for p in petals]).reshape(n, 4, 3)
    widths = np.array([float(p.bar_width_mm) for p in petals])
    edges = np.array([bar_edges_mm(o, w) for o, w in zip(outline, widths, strict=True)])
    edges = edges.reshape(n, 3, 2, 2, 3)
    d = outline[:, :, None, :] - outline[:, None, :, :]
    extent = np.sqrt((d * d).sum(axis=3)).reshape(n, -1).max(axis=1) if n else np.zeros(0)
    ids = tuple(str(getattr(p, "id", i)) for i, p in enumerate(petals))
    return MechanismGeometry(
        outline, edges, outline.mean(axis=1), extent, widths, outline[:, 1:3].reshape(-1, 3), ids
    )


def lines_through(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`line_through`: points ``(..., 2)`` -> ``theta, rho`` of shape ``(...)``."""
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    shape = a.shape[:-1]
    a2 = np.ascontiguousarray(a).reshape(-1, 2)
    b2 = np.ascontiguousarray(b).reshape(-1, 2)
    theta = np.empty(len(a2))
    rho = np.empty(len(a2))
    _lines_through_kernel(a2, b2, theta, rho)
    return theta.reshape(shape), rho.reshape(shape)


@njit(cache=True, nogil=True)
def predict_sides_kernel(pts, edge_px, ends_out, theta_out, rho_out, half_out, length_out):
    """Side lines of every petal from its projected points.

    ``pts`` (n, 4, 2) outline px, ``edge_px`` (n, 3, 2, 2, 2) edge ends px; fills
    ``ends_out`` (n, 3, 2, 2) and ``theta_out, rho_out, half_out, length_out`` (n, 3).
    """
    for i in range(pts.shape[0]):
        for k in range(3):
            for e in range(2):
                ends_out[i, k, e, 0] = pts[i, k + e, 0]
                ends_out[i, k, e, 1] = pts[i, k + e, 1]
            au, av, bu, bv = pts[i, k, 0], pts[i, k, 1], pts[i, k + 1, 0], pts[i, k + 1, 1]
            theta_out[i, k], rho_out[i, k] = line_through_kernel(au, av, bu, bv)
            length_out[i, k] = np.sqrt((bu - au) * (bu - au) + (bv - av) * (bv - av))
            # bar width at the side's midpoint: the distance between its two edges
            # across the side (along the centre line's normal); the vector between
            # the edges' mid points also has a component along the side when the
            # petal is seen obliquely
            du = (edge_px[i, k, 1, 0, 0] + edge_px[i, k, 1, 1, 0]) / 2.0
            du -= (edge_px[i, k, 0, 0, 0] + edge_px[i, k, 0, 1, 0]) / 2.0
            dv = (edge_px[i, k, 1, 0, 1] + edge_px[i, k, 1, 1, 1]) / 2.0
            dv -= (edge_px[i, k, 0, 0, 1] + edge_px[i, k, 0, 1, 1]) / 2.0
            th = theta_out[i, k]
            half_out[i, k] = 0.5 * abs(np.cos(th) * du + np.sin(th) * dv)
            # edge 0 is the one on the -normal side of the centre line (the order
            # the seeds and ROI pairs use); bar_edges_mm orders by the petal's own
            # in-plane direction, which the image may flip.  Under foreshortening
            # the two edges' square ends lie up to a bar width apart along the
            # side, so an edge sampled between its neighbour's ends runs its
            # profiles off the bar's end.
            if np.cos(th) * du + np.sin(th) * dv < 0.0:
                for j in range(2):
                    for c in range(2):
                        tmp = edge_px[i, k, 0, j, c]
                        edge_px[i, k, 0, j, c] = edge_px[i, k, 1, j, c]
                        edge_px[i, k, 1, j, c] = tmp


def predicted_petals_from_px(uv_px: np.ndarray, n_petals: int) -> list[PredictedPetal]:
    """The :class:`PredictedPetal` of every petal from its projected points.

    Parameters
    ----------
    uv_px : ndarray, shape (16 n, 2)
        Image positions of ``MechanismGeometry.points_mm[n:]``: the outline
        points (4 n rows), then the edge end points (12 n rows), px.  Ideal or
        distorted pixels: a side is the chord through its projected end points.
    n_petals : int

    Returns
    -------
    list of PredictedPetal
        One per petal; its arrays are views of arrays shared by all petals.
    """
    n = int(n_petals)
    uv = np.ascontiguousarray(uv_px, dtype=float).reshape(16 * n, 2)
    ends = np.empty((n, 3, 2, 2))
    lines = np.empty((4, n, 3))
    predict_sides_kernel(
        uv[: 4 * n].reshape(n, 4, 2), uv[4 * n :].reshape(n, 3, 2, 2, 2), ends, *lines
    )
    return petals_from_arrays(uv, ends, lines)


def petals_from_arrays(uv, ends, lines) -> list[PredictedPetal]:
    """:class:`PredictedPetal` views of ``uv`` (16 n, 2) and :func:`predict_sides_kernel`'s outputs.

    ``lines`` is ``(theta, rho, half_width, length)``, shape (4, n, 3).
    """
    n = len(ends)
    pts = uv[: 4 * n].reshape(n, 4, 2)
    edge_px = uv[4 * n :].reshape(n, 3, 2, 2, 2)
    theta, rho, half, length = lines
    verts = pts[:, 1:3]
    return [
        PredictedPetal(ends[i], edge_px[i], theta[i], rho[i], half[i], length[i], verts[i])
        for i in range(n)
    ]


def predict_petals(
    K: np.ndarray, geom: MechanismGeometry, M2C: Pose, project=None
) -> list[PredictedPetal]:
    """Predict every petal's side lines in the image from a mechanism pose.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Camera intrinsics, px.
    geom : MechanismGeometry
        From :func:`mechanism_geometry`.
    M2C : Pose
        Mechanism pose in the camera frame (commanded, or estimated).
    project : callable, optional
        ``project(x_C_mm (N, 3)) -> (N, 2) px``; e.g. ``camera.project`` to
        predict in the real (distorted) image, where a side is then the chord
        through its projected end points.  Default: ideal pinhole pixels.

    Returns
    -------
    list of PredictedPetal
        One per petal, in the mechanism's order.
    """
    n = geom.n_petals
    pts3 = geom.points_mm[n:]  # outline, then edges
    if project is None:
        uv = project_points_px(pts3, M2C, K, nan_behind=False)[0]
    elif getattr(project, "__func__", None) is Camera.project:
        # a camera's own projection: pose and distortion in one pass
        cam = project.__self__
        uv = project_points_px(pts3, M2C, cam.K, cam.dist)[0]
    else:
        uv = project(M2C.apply(pts3))
    return predicted_petals_from_px(uv, n)


def predict_petal(K: np.ndarray, petal, M2C: Pose) -> PredictedPetal:
    """Predict one petal's side lines in the image from a mechanism pose.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Camera intrinsics, px.
    petal : Petal
        ``outline_mm`` (4, 3) mm in the mechanism frame and ``bar_width_mm``.
    M2C : Pose
        Mechanism pose in the camera frame.

    Returns
    -------
    PredictedPetal
    """
    return predict_petals(K, geometry_from_petals([petal]), M2C)[0]


def wrap_half_pi(a):
    """Wrap an angle difference into [-pi/2, pi/2) (lines are undirected)."""
    return (np.asarray(a) + 0.5 * np.pi) % np.pi - 0.5 * np.pi


def signed_offset_px(theta, rho, ref_theta, ref_point) -> np.ndarray:
    """Signed distance from ``ref_point`` to lines ``(theta, rho)``, along the reference normal.

    Positive when the line lies on the ``(cos ref_theta, sin ref_theta)`` side of the point.
    """
    theta = np.asarray(theta, dtype=float)
    rho = np.asarray(rho, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    sign = np.where(c * np.cos(ref_theta) + s * np.sin(ref_theta) >= 0, 1.0, -1.0)
    return sign * (rho - (c * ref_point[0] + s * ref_point[1]))


def match_side_edges(
    lines_theta_rho,
    predicted: PredictedPetal,
    angle_tol_rad: float = DEFAULT_ANGLE_TOL_RAD,
    offset_tol_px: float = 30.0,
    width_tol: float = 0.4,
) -> list[tuple[int, int] | None]:
    """Assign detected lines to the petal's sides and pick each side's two edges.

    Parameters
    ----------
    lines_theta_rho : ndarray, shape (N, 2), or list of 3 such arrays
        Detected lines ``(theta, rho)`` in full-image px, strongest first (as
        ``cv2.HoughLines`` returns them); one array for all sides, or one per
        side (e.g. from a Hough transform restricted to the side's angular range).
        Returned indices refer to the array used for the side.
    predicted : PredictedPetal
        The petal's predicted sides.
    angle_tol_rad : float
        Half-width of each side's angular range around its predicted angle.
    offset_tol_px : float
        Largest distance of a line from the side's predicted centre line (at its
        midpoint), px; from the commanded-pose margin.
    width_tol : float
        Accepted relative deviation of the pair's spacing from the predicted bar
        width.

    Returns
    -------
    list of (int, int) or None
        For each side, the indices ``(i_minus, i_plus)`` of its two edge lines
        (``i_minus`` on the ``-normal`` side of the centre line), or None.
    """
    per_side = isinstance(lines_theta_rho, (list, tuple))
    arrs = []
    for k in range(3):
        a = np.asarray(lines_theta_rho[k] if per_side else lines_theta_rho, dtype=float)
        if a.ndim != 2:
            a = a.reshape(-1, 2)
        if a.shape[1] == 2:  # no votes: rank by order (strongest first)
            a = np.column_stack([a, np.arange(len(a), 0, -1, dtype=float)])
        arrs.append(a[:, :3])
    n_k = [len(a) for a in arrs]
    if sum(n_k) < 2:
        return [None, None, None]
    lines = np.concatenate(arrs)  # C-contiguous (N, 3)
    first = np.array([0, n_k[0], n_k[0] + n_k[1], n_k[0] + n_k[1] + n_k[2]], dtype=np.int64)
    pairs = np.empty((3, 2), dtype=np.int64)
    _match_side_edges_kernel(
        lines,
        first,
        np.ascontiguousarray(predicted.theta_rad, dtype=float),
        np.ascontiguousarray(predicted.centre_ends_px, dtype=float),
        np.ascontiguousarray(predicted.half_width_px, dtype=float),
        float(angle_tol_rad),
        float(offset_tol_px),
        float(width_tol),
        pairs,
    )
    return [None if ia < 0 else (ia, ib) for ia, ib in pairs.tolist()]


@njit(cache=True, nogil=True)
def _match_side_edges_kernel(
    lines, first, ref_theta, centre_ends, half_width, angle_tol, offset_tol, width_tol, out_pairs
):
    """Best edge pair per side; ``out_pairs`` (3, 2) local indices, ``-1`` for none.

    ``lines`` (N, 3) ``theta, rho, votes`` of all sides, side ``k`` in rows
    ``first[k]:first[k + 1]``.  A pair ``(a, b)`` qualifies when both lines are
    candidates of the side, ``b`` lies ``width (1 +- width_tol)`` on the ``+``
    side of ``a`` and their angles agree to ``angle_tol / 2``; the pair with
    the largest ``min(votes) 1e3 + votes_a + votes_b`` wins (the first in
    row-major order on ties; none when that best score is not finite).
    """
    n = lines.shape[0]
    dth = np.empty(n)
    off = np.empty(n)
    cand = np.empty(n, dtype=np.bool_)
    for k in range(3):
        mu = (centre_ends[k, 0, 0] + centre_ends[k, 1, 0]) / 2.0  # the side's mid point
        mv = (centre_ends[k, 0, 1] + centre_ends[k, 1, 1]) / 2.0
        for i in range(first[k], first[k + 1]):
            th, rh = lines[i, 0], lines[i, 1]
            d = (th - ref_theta[k] + 0.5 * np.pi) % np.pi - 0.5 * np.pi
            sign = 1.0 if np.cos(th - ref_theta[k]) >= 0 else -1.0
            o = sign * (rh - (np.cos(th) * mu + np.sin(th) * mv))
            dth[i] = d
            off[i] = o
            cand[i] = abs(d) <= angle_tol and abs(o) <= offset_tol
    for k in range(3):
        out_pairs[k, 0] = -1
        out_pairs[k, 1] = -1
        lo, hi = first[k], first[k + 1]
        width = 2.0 * half_width[k]
        best = -np.inf
        best_a = best_b = -1
        for a in range(lo, hi):
            if not cand[a]:
                continue
            for b in range(lo, hi):
                sep = off[b] - off[a]
                if not (cand[b] and sep > 0 and abs(sep - width) <= width_tol * width):
                    continue
                if not abs(dth[b] - dth[a]) <= 0.5 * angle_tol:
                    continue
                va, vb = lines[a, 2], lines[b, 2]
                score = min(va, vb) * 1e3 + va + vb
                if np.isnan(score) or np.isnan(va) or np.isnan(vb):
                    best = np.nan  # the first NaN is the maximum (as np.argmax): no pair
                    break
                if score > best:
                    best, best_a, best_b = score, a, b
            if np.isnan(best):
                break
        if np.isfinite(best):
            out_pairs[k, 0] = best_a - lo
            out_pairs[k, 1] = best_b - lo
