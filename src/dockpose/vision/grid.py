"""The paper's experiment grid (paper 001, section 5, Table 3): 8 groups x 243 poses.

Reading of Table 3
------------------
The extracted table has six columns ``X Y Z Rx Ry Rz`` but only X, Z and Rx are
filled: in the original the X entry spans the X and Y columns and the Rx entry
spans Rx, Ry and Rz (merged cells).  The text says each group has
``243 = 3^5`` poses "defined by selected combinations of X, Y, Z, Rx, Ry, and Rz,
and each of them had three different values": with Z fixed per group, the five
varying quantities X, Y, Rx, Ry, Rz take three values each.  So group ``g`` is
the full factorial of

- X, Y in ``{-a, 0, +a}`` mm (the X column),
- Z fixed (the Z column, the distance between the two ring planes),
- Rx, Ry, Rz in ``{-b, 0, +b}`` deg (the Rx column),

e.g. group 1: X, Y in {-25, 0, 25} mm, Z = 110 mm, Rx, Ry, Rz in {-5, 0, 5} deg.
The poses are ``P2A`` (the passive mechanism in the active mechanism's frame,
Euler ``R = Rz Ry Rx``), as commanded (paper: "not precise relative poses but
rather ... input data to control the active docking mechanism").

Which mechanism moves
---------------------
As in the paper, the passive mechanism is fixed and the active one (on the
Stewart platform) moves.  The passive mechanism sits at ``P_FIXED2A_HOME``: on
the axis, ``Z_HOME_MM = 110`` mm in front of the active home position (the
platform's retracted pose, where group 1's nominal pose is reached with the
platform at home).  To give a commanded ``P2A`` the platform moves the active
mechanism to::

    A2A_home = P_fixed2A_home @ inverse(P2A)

The camera is fixed to the chasing spacecraft (``A_home2C``), so the passive
mechanism appears at the same place in every image and the active petals move.
"""

from __future__ import annotations

import itertools

import numpy as np

from dockpose.geometry.transforms import Pose

#: (group, X/Y half-range mm, Z mm, Rx/Ry/Rz half-range deg), paper Table 3
TABLE3 = (
    (1, 25.0, 110.0, 5.0),
    (2, 25.0, 100.0, 2.5),
    (3, 25.0, 90.0, 2.5),
    (4, 20.0, 80.0, 2.0),
    (5, 20.0, 70.0, 2.0),
    (6, 15.0, 60.0, 1.5),
    (7, 15.0, 50.0, 1.5),
    (8, 10.0, 40.0, 2.0),
)

Z_HOME_MM = 110.0
P_FIXED2A_HOME = Pose(np.eye(3), [0.0, 0.0, Z_HOME_MM])


def table3_rows(groups=None) -> list[tuple[int, np.ndarray]]:
    """The grid as file rows: ``(group, [x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg])``.

    Parameters
    ----------
    groups : iterable of int, optional
        Groups to include (1..8); all by default.

    Returns
    -------
    list of (int, ndarray shape (6,))
        Groups in increasing order; within a group the full factorial with X
        varying slowest, then Y, Rx, Ry, Rz (243 rows per group).
    """
    wanted = set(range(1, 9)) if groups is None else {int(g) for g in groups}
    unknown = wanted - set(range(1, 9))
    if unknown:
        raise ValueError(f"unknown Table 3 group(s) {sorted(unknown)}; groups are 1..8")
    rows = []
    for g, a, z, b in TABLE3:
        if g not in wanted:
            continue
        lin = (-a, 0.0, a)
        ang = (-b, 0.0, b)
        for x, y, rx, ry, rz in itertools.product(lin, lin, ang, ang, ang):
            rows.append((g, np.array([x, y, z, rx, ry, rz])))
    return rows


def table3_grid(groups=None) -> list[tuple[int, Pose]]:
    """The paper's Table 3 commanded relative poses ``P2A``: ``[(group, P2A), ...]``.

    Parameters
    ----------
    groups : iterable of int, optional
        Groups to include (1..8); all 8 x 243 = 1944 poses by default.

    Returns
    -------
    list of (int, Pose)
        ``P2A`` (mm, Euler ``R = Rz Ry Rx``); order as :func:`table3_rows`.
    """
    return [(g, Pose.from_xyz_euler_deg(row)) for g, row in table3_rows(groups)]


def A2A_home_from_P2A(P2A: Pose, P_fixed2A_home: Pose = P_FIXED2A_HOME) -> Pose:
    """Active-mechanism platform pose that realises ``P2A`` with the passive mechanism fixed.

    ``A2A_home = P_fixed2A_home @ inverse(P2A)`` (mm).
    """
    return P_fixed2A_home @ P2A.inverse()
