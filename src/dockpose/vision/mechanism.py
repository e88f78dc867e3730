"""Docking mechanisms and their guide petals (paper 001, section 3 and Figure 3).

A guide petal is a flat frame of three bars.  Its centre line is the outline
``base corner, tip vertex, tip vertex, base corner`` (``outline_mm[0..3]``, mm,
in the mechanism's own frame A or P).  Side ``k`` (k = 0, 1, 2) is the bar from
``outline[k]`` to ``outline[k + 1]``; its two edges lie ``bar_width_mm / 2``
either side of the centre line, in the petal plane.  The measured features are
the tip vertices ``outline[1]`` and ``outline[2]`` (vision-data spec).

Default designs (:func:`default_active`, :func:`default_passive`)
-----------------------------------------------------------------
Half-size mechanisms like the paper's test platform, three petals each:

- petal base centre line at ``R_BASE_MM = 170`` mm from the axis (the ring),
  base width ``BASE_WIDTH_MM = 120`` mm, tip width ``TIP_WIDTH_MM = 40`` mm,
  petal length ``PETAL_LENGTH_MM = 80`` mm measured in the petal plane, tips
  69.3 mm from the ring plane, bars ``BAR_WIDTH_MM = 8`` mm wide.
- active petals lean inwards by ``LEAN_DEG = 30`` deg from the axis (tips 130 mm
  from the axis); passive petals flare outwards by 30 deg
  (``PASSIVE_LEAN_DEG = -30``, tips 210 mm from the axis), forming the capture
  funnel.  Why not inwards: seen from the camera on the active axis, inward
  leaning passive petals would be almost edge-on (about 12 deg between their
  plane and the line of sight, the side bars foreshortened 4.5x); flared they
  are seen at about 47 deg.
- active mechanism A: petals ``A1, A3, A5`` at azimuths -30, 90, 210 deg about
  +z (azimuth measured from +x towards +y), so that +Y passes through petal 3
  (paper Table 1); they point along +z (the closing direction).
- passive mechanism P: petals ``P2, P4, P6`` at azimuths 30, 150, 270 deg
  (interleaved with the active ones) pointing along -z, since P's axes are
  parallel to A's in the nominal docking state.

All six tip vertices of one mechanism lie in one plane (``z = +69.3`` mm in A,
``z = -69.3`` mm in P): the vertices are **coplanar**; the PnP must handle that.

Why it fits the paper camera
----------------------------
The paper camera (2048 px, f = 1454.5 px) has a 70.3 deg field of view: a point
stays inside the image while its normalised radius ``r / z`` is below
``1023.5 / 1454.5 = 0.70`` (on the image axes; more towards the corners).  The
default camera mounting puts the active ring 400 mm in front of the camera
(``A_home2C`` translation ``[0, 0, 400]``, camera on the active hatch, looking
along +z through the ring).  The passive mechanism stays fixed at 110 mm from
the active home position (see :mod:`dockpose.vision.grid`), so it is seen at
z = 441..510 mm, and the active petals at z = 400..540 mm over the Table 3 poses.
The outermost active petal point (a base corner, 183.5 mm from the axis) plus the
largest lateral offset of the active mechanism over the grid (about 35 mm)
gives ``r / z <= 219 / 400 = 0.55`` (800 px from the centre); the passive
tips reach ``211 / 441 = 0.48``.  Every outline
point of both mechanisms stays more than 150 px inside the image for every
Table 3 pose (tested in ``tests/test_vision_mechanism.py``).  Each petal spans
about +-19 deg of azimuth at its base and +-9 deg at its tip, while the petals of
the two mechanisms are 60 deg apart: the two sets do not hide each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

R_BASE_MM = 170.0
BASE_WIDTH_MM = 120.0
TIP_WIDTH_MM = 40.0
PETAL_LENGTH_MM = 80.0
LEAN_DEG = 30.0
PASSIVE_LEAN_DEG = -30.0
BAR_WIDTH_MM = 8.0
ACTIVE_AZIMUTHS_DEG = (-30.0, 90.0, 210.0)
PASSIVE_AZIMUTHS_DEG = (30.0, 150.0, 270.0)


@dataclass(frozen=True)
class Petal:
    """One guide petal.

    Attributes
    ----------
    id : str
        Petal name, e.g. ``"A3"`` or ``"P2"``.
    outline_mm : ndarray, shape (4, 3)
        Centre line of the frame in the mechanism's own frame, mm:
        base corner, tip vertex, tip vertex, base corner.
    bar_width_mm : float
        Width of each flat bar, mm.
    """

    id: str
    outline_mm: np.ndarray
    bar_width_mm: float = BAR_WIDTH_MM

    def __post_init__(self):
        out = np.asarray(self.outline_mm, dtype=float)
        if out.shape != (4, 3):
            raise ValueError(f"petal {self.id}: outline must be (4, 3), got {out.shape}")
        object.__setattr__(self, "outline_mm", out)
        object.__setattr__(self, "bar_width_mm", float(self.bar_width_mm))

    @property
    def vertices_mm(self) -> np.ndarray:
        """The two measured tip vertices ``outline[1], outline[2]``, shape (2, 3), mm."""
        return self.outline_mm[1:3].copy()

    @property
    def centre_mm(self) -> np.ndarray:
        """Geometric centre of the petal (mean of its four outline points), shape (3,), mm."""
        return self.outline_mm.mean(axis=0)

    @property
    def normal(self) -> np.ndarray:
        """Unit normal of the petal plane (least-squares plane through the outline), (3,)."""
        _, _, Vt = np.linalg.svd(self.outline_mm - self.centre_mm)
        n = Vt[2]
        # orient it consistently: along (side 0) x (side 2 reversed)
        ref = np.cross(
            self.outline_mm[1] - self.outline_mm[0], self.outline_mm[3] - self.outline_mm[0]
        )
        if np.dot(n, ref) < 0:
            n = -n
        return n

    @property
    def planarity_mm(self) -> float:
        """Largest distance of an outline point from the petal plane, mm."""
        return float(np.max(np.abs((self.outline_mm - self.centre_mm) @ self.normal)))

    def plane(self) -> np.ndarray:
        """Petal plane ``(a, b, c, d)`` with unit normal, ``n . x + d = 0`` (mm)."""
        n = self.normal
        return np.concatenate([n, [-float(n @ self.centre_mm)]])

    def side_centre_lines(self) -> np.ndarray:
        """Centre-line segments of the three sides, shape (3, 2, 3): ``[k] = (start, end)``, mm."""
        o = self.outline_mm
        return np.stack([o[0:2], o[1:3], o[2:4]])

    def _side_offsets(self) -> np.ndarray:
        """Unit in-plane vectors perpendicular to each side, shape (3, 3).

        They point to the "left" of the side direction about the plane normal;
        for the default convex petals that is towards the inside of the frame
        for all three sides, or towards the outside for all three.
        """
        n = self.normal
        lines = self.side_centre_lines()
        d = lines[:, 1] - lines[:, 0]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        off = np.cross(n, d)
        return off / np.linalg.norm(off, axis=1, keepdims=True)

    def bar_edge_lines(self) -> np.ndarray:
        """The two edges of each bar as infinite 3-D lines, shape (3, 2, 2, 3).

        ``[k, e] = (point_mm, unit_direction)`` for side ``k`` and edge ``e``
        (``e = 0`` at ``+bar_width/2`` along :meth:`_side_offsets`, ``e = 1`` at
        ``-bar_width/2``).  Both edges are parallel to the side's centre line and
        lie in the petal plane; their mean is the centre line.
        """
        lines = self.side_centre_lines()
        d = lines[:, 1] - lines[:, 0]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        off = self._side_offsets() * (0.5 * self.bar_width_mm)
        out = np.empty((3, 2, 2, 3))
        out[:, 0, 0] = lines[:, 0] + off
        out[:, 1, 0] = lines[:, 0] - off
        out[:, :, 1] = d[:, None, :]
        return out

    def bar_quads_mm(self) -> np.ndarray:
        """Corners of each flat bar as a planar quadrilateral, shape (3, 4, 3), mm.

        Order per bar: ``(+edge at start, +edge at end, -edge at end, -edge at
        start)``.  Where two bars meet at a tip vertex their edges are mitred (the
        corner is the intersection of the matching edge lines), so the three bars
        tile the frame without overlap; at the base corners the bars end square,
        perpendicular to their centre lines.
        """
        edges = self.bar_edge_lines()
        lines = self.side_centre_lines()
        off = self._side_offsets() * (0.5 * self.bar_width_mm)
        quads = np.empty((3, 4, 3))
        for e, sgn in ((0, 1.0), (1, -1.0)):
            start = [lines[0, 0] + sgn * off[0], None, None]
            end = [None, None, lines[2, 1] + sgn * off[2]]
            for k in range(2):  # joint between side k and side k+1
                p = _intersect_lines(
                    edges[k, e, 0], edges[k, e, 1], edges[k + 1, e, 0], edges[k + 1, e, 1]
                )
                end[k] = p
                start[k + 1] = p
            for k in range(3):
                if e == 0:
                    quads[k, 0], quads[k, 1] = start[k], end[k]
                else:
                    quads[k, 3], quads[k, 2] = start[k], end[k]
        return quads


def _intersect_lines(p1, d1, p2, d2) -> np.ndarray:
    """Closest point between two (coplanar) 3-D lines ``p + s d``; midpoint of the common normal."""
    A = np.array([[d1 @ d1, -(d1 @ d2)], [d1 @ d2, -(d2 @ d2)]])
    b = np.array([(p2 - p1) @ d1, (p2 - p1) @ d2])
    s, t = np.linalg.solve(A, b)
    return 0.5 * ((p1 + s * d1) + (p2 + t * d2))


@dataclass(frozen=True)
class Mechanism:
    """A docking mechanism: its id and its guide petals, in its own frame (mm).

    Attributes
    ----------
    id : str
        ``"active"``, ``"passive"`` or any name.
    petals : tuple of Petal
    """

    id: str
    petals: tuple

    def __post_init__(self):
        object.__setattr__(self, "petals", tuple(self.petals))

    @property
    def n_petals(self) -> int:
        return len(self.petals)

    @property
    def petal_ids(self) -> list[str]:
        return [p.id for p in self.petals]

    def vertices_mm(self) -> np.ndarray:
        """Measured vertices, shape (2 * n_petals, 3), mm.

        ``outline[1], outline[2]`` of each petal, in petal order.
        """
        if not self.petals:
            return np.zeros((0, 3))
        return np.concatenate([p.vertices_mm for p in self.petals], axis=0)

    def vertex_ids(self) -> list[str]:
        """Names of :meth:`vertices_mm` rows: ``"<petal>.1"``, ``"<petal>.2"``."""
        return [f"{p.id}.{k}" for p in self.petals for k in (1, 2)]

    def petal_centres_mm(self) -> np.ndarray:
        """Geometric centre of each petal, shape (n_petals, 3), mm.

        These are the ROI centres of paper eq. 6-9.
        """
        return np.array([p.centre_mm for p in self.petals]).reshape(-1, 3)

    def petal_plane(self, i: int) -> np.ndarray:
        """Plane ``(a, b, c, d)`` (unit normal, mm) of petal ``i`` in the mechanism frame."""
        return self.petals[i].plane()

    def outline_points_mm(self) -> np.ndarray:
        """All outline points, shape (4 * n_petals, 3), mm, petal order."""
        if not self.petals:
            return np.zeros((0, 3))
        return np.concatenate([p.outline_mm for p in self.petals], axis=0)

    def bar_quads_mm(self) -> np.ndarray:
        """Corners of every bar, shape (3 * n_petals, 4, 3), mm (see :meth:`Petal.bar_quads_mm`)."""
        if not self.petals:
            return np.zeros((0, 4, 3))
        return np.concatenate([p.bar_quads_mm() for p in self.petals], axis=0)

    def outer_extent_mm(self) -> float:
        """Largest distance of a bar corner from the mechanism's z axis, mm."""
        q = self.bar_quads_mm().reshape(-1, 3)
        return float(np.max(np.hypot(q[:, 0], q[:, 1]))) if len(q) else 0.0


def petal_outline_mm(
    azimuth_rad: float,
    direction: float = 1.0,
    r_base_mm: float = R_BASE_MM,
    base_width_mm: float = BASE_WIDTH_MM,
    tip_width_mm: float = TIP_WIDTH_MM,
    length_mm: float = PETAL_LENGTH_MM,
    lean_rad: float = np.deg2rad(LEAN_DEG),
) -> np.ndarray:
    """Outline of a symmetric trapezoidal petal standing on a ring, shape (4, 3), mm.

    Parameters
    ----------
    azimuth_rad : float
        Azimuth of the petal's line of symmetry about +z, from +x towards +y.
    direction : float
        +1 for petals pointing along +z (active), -1 along -z (passive).
    r_base_mm : float
        Distance of the base centre line from the axis (in the ring plane z = 0).
    base_width_mm, tip_width_mm : float
        Distance between the base corners and between the tip vertices.
    length_mm : float
        Distance from base to tip measured in the petal plane.
    lean_rad : float
        Inward lean of the petal plane from the mechanism axis (negative: flared
        outwards).

    Returns
    -------
    outline_mm : ndarray, shape (4, 3)
        Base corner, tip vertex, tip vertex, base corner (counter-clockwise seen
        from the tip side, i.e. increasing azimuth first for ``direction = +1``).
    """
    e_r = np.array([np.cos(azimuth_rad), np.sin(azimuth_rad), 0.0])
    e_t = np.array([-np.sin(azimuth_rad), np.cos(azimuth_rad), 0.0])
    e_z = np.array([0.0, 0.0, 1.0])
    up = -np.sin(lean_rad) * e_r + direction * np.cos(lean_rad) * e_z
    base = r_base_mm * e_r
    tip = base + length_mm * up
    hb, ht = 0.5 * base_width_mm, 0.5 * tip_width_mm
    s = 1.0 if direction > 0 else -1.0
    return np.array(
        [base - s * hb * e_t, tip - s * ht * e_t, tip + s * ht * e_t, base + s * hb * e_t]
    )


def default_active() -> Mechanism:
    """Default active mechanism (frame A): petals A1, A3, A5 at -30, 90, 210 deg, along +z."""
    ids = ("A1", "A3", "A5")
    petals = [
        Petal(i, petal_outline_mm(np.deg2rad(az), +1.0), BAR_WIDTH_MM)
        for i, az in zip(ids, ACTIVE_AZIMUTHS_DEG, strict=True)
    ]
    return Mechanism("active", petals)


def default_passive() -> Mechanism:
    """Default passive mechanism (frame P): petals P2, P4, P6 at 30, 150, 270 deg, along -z.

    The petals flare outwards by 30 deg (see the module docstring).
    """
    ids = ("P2", "P4", "P6")
    petals = [
        Petal(
            i,
            petal_outline_mm(np.deg2rad(az), -1.0, lean_rad=np.deg2rad(PASSIVE_LEAN_DEG)),
            BAR_WIDTH_MM,
        )
        for i, az in zip(ids, PASSIVE_AZIMUTHS_DEG, strict=True)
    ]
    return Mechanism("passive", petals)
