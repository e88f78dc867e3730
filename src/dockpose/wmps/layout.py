"""wMPS network design: coverage and accuracy maps, and layout optimisation.

Everything here is a *prediction* from the geometry of the network (paper 000,
section 2): which transmitters reach a point, and the Cramér-Rao (Fisher
information) uncertainty of a receiver's 3-D coordinates or of a body's 6-DOF
pose from the plane constraints, when every head angle carries independent
Gaussian noise ``sigma_theta`` (paper: better than 2 arcsec).

The model of one constraint and the Fisher information are those of
:mod:`dockpose.wmps.bounds` (the one uncertainty model, vectorised over
points): a hit counts when the transmitter's :class:`CoverageModel` reaches
the point (cone, blind cone, range) and the plane's fan passes it; the pose
tangent is ``(dphi, dt)`` about the body origin, rotation first.

All maps are vectorised over the grid points (one loop over transmitters,
planes and receivers), so a 40 m x 30 m platform at 100 mm spacing
(~120,000 points) takes seconds.

Layout optimisation
-------------------
:func:`optimise_layout` places ``n`` transmitters (roof: x, y at a fixed
height, heads down; floor: x, y at a fixed height plus tilt and its azimuth)
to minimise the worst (or a percentile of the) predicted uncertainty over a
coarse grid covering the area and a height band.  It runs
``scipy.optimize.differential_evolution`` (seeded, with the regular grid
layout as one member of the initial population), then a compass (pattern)
search from the best member.  The yaw of a transmitter whose axis is vertical
does not change which planes pass a point (the head sweeps 360 deg), so it is
not optimised; it is set to 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from scipy.optimize import differential_evolution

from dockpose.choices import member_of
from dockpose.wmps.body import Body
from dockpose.wmps.bounds import (
    POSITION_BLOCK,
    ROTATION_BLOCK,
    angle_gradients_gcs,
    covariance_from_information,
    point_information,
    pose_information,
    rss_sigma,
)
from dockpose.wmps.network import Network
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD
from dockpose.wmps.transmitter import CoverageModel, MountKind, Transmitter, mount_kind

# --------------------------------------------------------------------------- grids


def grid_points_gcs(
    area_mm: Sequence[float],
    spacing_mm: float,
    heights_mm: Sequence[float],
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A regular grid over ``area = (x0, x1, y0, y1)`` at the given heights.

    Parameters
    ----------
    area_mm : (x0, x1, y0, y1), mm, GCS
    spacing_mm : float
        Grid step in x and y, mm; the last row/column is at ``x1``/``y1`` when
        the extent is a multiple of the step, otherwise just inside.
    heights_mm : sequence of float
        z values of the layers, mm.

    Returns
    -------
    points_gcs_mm : ndarray, shape (Nz * Ny * Nx, 3)
        In C order of ``(z, y, x)``.
    axes : (xs, ys, zs)
        The 1-D coordinate axes.
    """
    x0, x1, y0, y1 = (float(v) for v in area_mm)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"empty area {area_mm}")
    if spacing_mm <= 0:
        raise ValueError("spacing must be positive")
    xs = x0 + spacing_mm * np.arange(int(np.floor((x1 - x0) / spacing_mm + 1e-9)) + 1)
    ys = y0 + spacing_mm * np.arange(int(np.floor((y1 - y0) / spacing_mm + 1e-9)) + 1)
    zs = np.asarray(heights_mm, dtype=float).reshape(-1)
    Z, Y, X = np.meshgrid(zs, ys, xs, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    return pts, (xs, ys, zs)


# ------------------------------------------------------------------ coverage


def reach_mask(network: Network, x_gcs_mm) -> np.ndarray:
    """Which transmitters reach which points (both planes hit).

    Parameters
    ----------
    network : Network
    x_gcs_mm : array_like, shape (N, 3)

    Returns
    -------
    ndarray of bool, shape (K, N)
    """
    x = np.asarray(x_gcs_mm, dtype=float).reshape(-1, 3)
    out = np.zeros((len(network), len(x)), dtype=bool)
    for k, tx in enumerate(network):
        _, hit = angle_gradients_gcs(tx, x)
        out[k] = hit[0] & hit[1]
    return out


def coverage_count(network: Network, x_gcs_mm) -> np.ndarray:
    """Number of transmitters that reach each point; shape (N,), int."""
    return reach_mask(network, x_gcs_mm).sum(axis=0)


# --------------------------------------------------------------------------- maps


@dataclass
class AccuracyMap:
    """Predicted coverage and uncertainty on a grid.

    Attributes
    ----------
    points_gcs_mm : ndarray, shape (N, 3)
    axes : (xs, ys, zs), the 1-D grid axes (points are in C order of z, y, x)
    n_tx : ndarray, shape (N,), int
        Transmitters reaching a single receiver at the point.
    point_sigma_mm : ndarray, shape (N,)
        RSS 3-D 1-sigma of a single receiver there, mm (inf: not determined).
    point_cov_mm2 : ndarray, shape (N, 3, 3)
    pose_pos_sigma_mm, pose_rot_sigma_rad : ndarray, shape (N,) or None
        RSS 1-sigma of the body pose there (position of the body origin, mm;
        small-rotation vector, rad); inf where the pose is not determined.
    pose_min_tx : ndarray, shape (N,) or None
        Fewest transmitters reaching any one of the body's receivers.
    angle_sigma_rad : float
    """

    points_gcs_mm: np.ndarray
    axes: tuple
    n_tx: np.ndarray
    point_sigma_mm: np.ndarray
    point_cov_mm2: np.ndarray
    angle_sigma_rad: float
    pose_pos_sigma_mm: np.ndarray | None = None
    pose_rot_sigma_rad: np.ndarray | None = None
    pose_min_tx: np.ndarray | None = None
    body_rotation: np.ndarray | None = field(default=None)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid shape (Nz, Ny, Nx)."""
        xs, ys, zs = self.axes
        return (len(zs), len(ys), len(xs))


def accuracy_map(
    network: Network,
    points_gcs_mm,
    axes=None,
    body: Body | None = None,
    R_body2gcs=None,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
) -> AccuracyMap:
    """Coverage and predicted uncertainty at each grid point.

    Parameters
    ----------
    network : Network
    points_gcs_mm : array_like, shape (N, 3)
    axes : (xs, ys, zs) or None
        The grid axes from :func:`grid_points_gcs` (kept for plotting).
    body : Body, optional
        When given, also the 6-DOF pose uncertainty of this body with its
        origin at each point and orientation ``R_body2gcs`` (default identity).
    angle_sigma_rad : float

    Returns
    -------
    AccuracyMap
    """
    pts = np.asarray(points_gcs_mm, dtype=float).reshape(-1, 3)
    n_tx = coverage_count(network, pts)
    info = point_information(network, pts, angle_sigma_rad)
    cov, _ = covariance_from_information(info)
    out = AccuracyMap(
        points_gcs_mm=pts,
        axes=axes if axes is not None else (pts[:, 0], pts[:, 1], pts[:, 2]),
        n_tx=n_tx,
        point_sigma_mm=rss_sigma(cov),
        point_cov_mm2=cov,
        angle_sigma_rad=angle_sigma_rad,
    )
    if body is not None:
        R = np.eye(3) if R_body2gcs is None else np.asarray(R_body2gcs, dtype=float)
        pinfo, counts = pose_information(network, body, R, pts, angle_sigma_rad)
        pcov, _ = covariance_from_information(pinfo)
        out.pose_pos_sigma_mm = rss_sigma(pcov, POSITION_BLOCK)
        out.pose_rot_sigma_rad = rss_sigma(pcov, ROTATION_BLOCK)
        out.pose_min_tx = counts.min(axis=1)
        out.body_rotation = R
    return out


@dataclass(frozen=True)
class MapSummary:
    """Summary figures of an :class:`AccuracyMap`.

    Attributes
    ----------
    n_points : int
    share_covered : dict int -> float
        Share of grid points reached by >= N transmitters, N = 1..4.
    point_median_mm, point_p95_mm, point_worst_mm : float
        Over the points where a single receiver is determined (>= 2 transmitters).
    share_point_determined : float
    pose_* : float or None
        The same for the body pose (position mm, orientation deg).
    """

    n_points: int
    share_covered: dict
    share_point_determined: float
    point_median_mm: float
    point_p95_mm: float
    point_worst_mm: float
    share_pose_determined: float | None = None
    pose_pos_median_mm: float | None = None
    pose_pos_p95_mm: float | None = None
    pose_pos_worst_mm: float | None = None
    pose_rot_median_deg: float | None = None
    pose_rot_p95_deg: float | None = None
    pose_rot_worst_deg: float | None = None


def _stats(v):
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return np.inf, np.inf, np.inf
    return float(np.median(v)), float(np.percentile(v, 95)), float(v.max())


def summarise_map(amap: AccuracyMap) -> MapSummary:
    """Share of area covered by >= 1..4 transmitters and uncertainty statistics."""
    n = len(amap.n_tx)
    share = {k: float(np.mean(amap.n_tx >= k)) for k in (1, 2, 3, 4)}
    fin = np.isfinite(amap.point_sigma_mm)
    med, p95, worst = _stats(amap.point_sigma_mm)
    kw = {}
    if amap.pose_pos_sigma_mm is not None:
        pm, pp, pw = _stats(amap.pose_pos_sigma_mm)
        rm, rp, rw = _stats(np.rad2deg(amap.pose_rot_sigma_rad))
        kw = dict(
            share_pose_determined=float(np.mean(np.isfinite(amap.pose_pos_sigma_mm))),
            pose_pos_median_mm=pm,
            pose_pos_p95_mm=pp,
            pose_pos_worst_mm=pw,
            pose_rot_median_deg=rm,
            pose_rot_p95_deg=rp,
            pose_rot_worst_deg=rw,
        )
    return MapSummary(
        n_points=n,
        share_covered=share,
        share_point_determined=float(np.mean(fin)),
        point_median_mm=med,
        point_p95_mm=p95,
        point_worst_mm=worst,
        **kw,
    )


# -------------------------------------------------------------- Monte Carlo check


def locate_point_from_angles(
    network: Network,
    transmitter_index,
    plane_index,
    theta_rad,
    x0_gcs_mm,
    iterations: int = 10,
) -> np.ndarray:
    """Maximum-likelihood position of one static receiver from its hit angles.

    Gauss-Newton on the head-angle residuals (equal weights), starting at
    ``x0``; used to check the Fisher-information prediction by Monte Carlo.

    Parameters
    ----------
    network : Network
    transmitter_index, plane_index : array_like of int, shape (H,)
    theta_rad : array_like, shape (H,)
        Measured head angles, rad.
    x0_gcs_mm : array_like, shape (3,)

    Returns
    -------
    x_gcs_mm : ndarray, shape (3,)
    """
    k_idx = np.asarray(transmitter_index, dtype=int)
    i_idx = np.asarray(plane_index, dtype=int)
    th = np.asarray(theta_rad, dtype=float)
    x = np.asarray(x0_gcs_mm, dtype=float).copy()
    for _ in range(iterations):
        J = np.zeros((len(th), 3))
        r = np.zeros(len(th))
        for k in np.unique(k_idx):
            tx = network[int(k)]
            grads, _ = angle_gradients_gcs(tx, x[None])
            x_l = tx.lcs_from_gcs(x)
            for i in (0, 1):
                sel = (k_idx == k) & (i_idx == i)
                if not np.any(sel):
                    continue
                pred = tx.head_angle_of_point_lcs(i, x_l)
                r[sel] = np.angle(np.exp(1j * (th[sel] - pred)))
                J[sel] = grads[i, 0]
        dx, *_ = np.linalg.lstsq(J, r, rcond=None)
        x = x + dx
        if np.linalg.norm(dx) < 1e-9:
            break
    return x


def monte_carlo_point_sigma(
    network: Network,
    x_gcs_mm,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    n_trials: int = 500,
    rng: np.random.Generator | None = None,
) -> float:
    """Empirical RSS 3-D 1-sigma of a located receiver (Monte Carlo).

    Draws head angles of a static receiver at ``x`` with Gaussian noise and
    locates it with :func:`locate_point_from_angles`.

    Returns
    -------
    float
        ``sqrt(mean |x_hat - x|^2)``, mm.
    """
    rng = np.random.default_rng() if rng is None else rng
    x = np.asarray(x_gcs_mm, dtype=float).reshape(3)
    ks, is_, ths = [], [], []
    for k, tx in enumerate(network):
        x_l = tx.lcs_from_gcs(x)
        if not tx.coverage.reaches_lcs(x_l):
            continue
        for i in (0, 1):
            th = float(tx.head_angle_of_point_lcs(i, x_l))
            if np.isfinite(th):
                ks.append(k)
                is_.append(i)
                ths.append(th)
    ths = np.array(ths)
    if len(ths) < 3:
        return np.inf
    err2 = np.empty(n_trials)
    for n in range(n_trials):
        meas = ths + rng.normal(0.0, angle_sigma_rad, len(ths))
        xh = locate_point_from_angles(network, ks, is_, meas, x, iterations=5)
        err2[n] = np.sum((xh - x) ** 2)
    return float(np.sqrt(err2.mean()))


# --------------------------------------------------------------------- optimisation


@dataclass(frozen=True)
class LayoutProblem:
    """What :func:`optimise_layout` designs for.

    Attributes
    ----------
    area_mm : (x0, x1, y0, y1)
        The region that must be measured (GCS, mm).
    heights_mm : sequence of float
        Heights (z) of the evaluation layers inside the height band.
    n : int
        Number of transmitters.
    kind : MountKind
        Roof or floor transmitters (the string is accepted).
    mount_height_mm : float
        Roof height (roof) or head height (floor), mm.
    keep_out_mm : list of (x0, x1, y0, y1)
        Rectangles where no transmitter may stand.
    bounds_mm : (x0, x1, y0, y1)
        Where transmitters may stand (default: the area).
    planes_lcs : ndarray, shape (2, 4) or (K, 2, 4)
        Plane coefficients of the designed transmitters (cycled if K < n);
        default :data:`DEFAULT_ROOF_PLANES` / :data:`DEFAULT_FLOOR_PLANES`.
    coverage : CoverageModel
    max_tilt_rad : float
        Floor transmitters only: largest tilt of the axis from vertical.
    """

    area_mm: tuple
    heights_mm: tuple
    n: int
    kind: MountKind = MountKind.ROOF
    mount_height_mm: float = 9000.0
    keep_out_mm: tuple = ()
    bounds_mm: tuple | None = None
    planes_lcs: np.ndarray | None = None
    coverage: CoverageModel | None = None
    max_tilt_rad: float = np.deg2rad(10.0)

    def __post_init__(self):
        object.__setattr__(self, "kind", mount_kind(self.kind))


class LayoutObjective(StrEnum):
    """Which statistic of the per-point uncertainty the layout optimiser minimises."""

    WORST = "worst"  #: the largest value over the grid
    PERCENTILE = "percentile"  #: a chosen percentile of the values


def layout_objective_from(value) -> LayoutObjective:
    """``value`` (a member or its string) as a :class:`LayoutObjective`; ValueError otherwise."""
    return member_of(LayoutObjective, value, "objective")


# the planes of the built-in configs' first transmitters (Table 1 roof T1, 8x8 m floor T1):
# 15 deg (roof) / 30 deg (floor) between each plane and the axis
DEFAULT_ROOF_PLANES = np.array(
    [[0.0, -0.965858318, 0.259070858, 0.0], [0.483729362, 0.835995332, 0.259070858, -0.178118368]]
)
DEFAULT_FLOOR_PLANES = np.array(
    [[0.0, -0.865992179, 0.500057542, 0.0], [0.429433977, 0.752016565, 0.500057542, -0.309428936]]
)


def _R_down() -> np.ndarray:
    """LCS -> GCS for a head looking down: +Z_lcs = -Z_gcs (det +1)."""
    return np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def _R_tilted(tilt_rad: float, azimuth_rad: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    axis = np.array([-np.sin(azimuth_rad), np.cos(azimuth_rad), 0.0])
    return Rotation.from_rotvec(axis * tilt_rad).as_matrix()


def network_from_params(problem: LayoutProblem, params) -> Network:
    """Build the network of a parameter vector of :func:`optimise_layout`.

    Roof: ``params = [x_1, y_1, x_2, y_2, ...]`` (mm).  Floor: ``[x, y, tilt_rad,
    azimuth_rad] * n``.
    """
    p = np.asarray(params, dtype=float)
    per = 2 if problem.kind is MountKind.ROOF else 4
    p = p.reshape(problem.n, per)
    planes = problem.planes_lcs
    if planes is None:
        planes = DEFAULT_ROOF_PLANES if problem.kind is MountKind.ROOF else DEFAULT_FLOOR_PLANES
    planes = np.asarray(planes, dtype=float).reshape(-1, 2, 4)
    cov = problem.coverage or CoverageModel.default_for(problem.kind)
    txs = []
    for j, row in enumerate(p):
        if problem.kind is MountKind.ROOF:
            R = _R_down()
        else:
            R = _R_tilted(row[2], row[3])
        txs.append(
            Transmitter(
                id=f"T{j + 1}",
                speed_rev_s=25.0 + 2.0 * j,
                planes_lcs=planes[j % len(planes)],
                R_lcs2gcs=R,
                p_lcs_in_gcs_mm=[row[0], row[1], problem.mount_height_mm],
                kind=problem.kind,
                coverage=cov,
            )
        )
    return Network(txs)


def params_from_network(problem: LayoutProblem, network: Network) -> np.ndarray:
    """The parameter vector of :func:`optimise_layout` that starts from ``network``.

    Positions come from the transmitters' x, y (mm); a floor layout starts
    untilted.  The inverse of :func:`network_from_params` for those fields.

    Raises
    ------
    ValueError
        ``network`` has another number of transmitters than ``problem.n``.
    """
    if len(network) != problem.n:
        raise ValueError(f"has {len(network)} transmitters, the problem {problem.n}")
    xy = np.array([t.p_lcs_in_gcs_mm[:2] for t in network], dtype=float)
    if problem.kind is MountKind.ROOF:
        return xy.ravel()
    return np.concatenate([xy, np.zeros((problem.n, 2))], axis=1).ravel()


def regular_layout_params(problem: LayoutProblem) -> np.ndarray:
    """A regular rows x columns layout over the area (the optimiser's start)."""
    x0, x1, y0, y1 = problem.area_mm
    w, h = x1 - x0, y1 - y0
    best = None
    for rows in range(1, problem.n + 1):
        cols = int(np.ceil(problem.n / rows))
        score = abs((w / cols) - (h / rows))
        if best is None or score < best[0]:
            best = (score, rows, cols)
    _, rows, cols = best
    pts = []
    for r in range(rows):
        in_row = min(cols, problem.n - r * cols)
        if in_row <= 0:
            break
        for c in range(in_row):
            pts.append((x0 + w * (c + 0.5) / in_row, y0 + h * (r + 0.5) / rows))
    pts = np.array(pts[: problem.n])
    if problem.kind is MountKind.ROOF:
        return pts.ravel()
    extra = np.zeros((problem.n, 2))
    return np.concatenate([pts, extra], axis=1).ravel()


def _keep_out_violation(problem: LayoutProblem, params) -> float:
    per = 2 if problem.kind is MountKind.ROOF else 4
    xy = np.asarray(params).reshape(problem.n, per)[:, :2]
    v = 0.0
    for x0, x1, y0, y1 in problem.keep_out_mm:
        dx = np.minimum(xy[:, 0] - x0, x1 - xy[:, 0])
        dy = np.minimum(xy[:, 1] - y0, y1 - xy[:, 1])
        inside = (dx > 0) & (dy > 0)
        v += float(np.sum(np.minimum(dx, dy)[inside]))
    return v


def _push_out_of_keep_out(problem: LayoutProblem, params) -> np.ndarray:
    """Move start positions inside a keep-out rectangle to its nearest edge (+1 mm)."""
    per = 2 if problem.kind is MountKind.ROOF else 4
    p = np.asarray(params, dtype=float).reshape(problem.n, per).copy()
    for x0, x1, y0, y1 in problem.keep_out_mm:
        for row in p:
            x, y = row[:2]
            if x0 < x < x1 and y0 < y < y1:
                moves = [(x - x0, (x0 - 1.0, y)), (x1 - x, (x1 + 1.0, y))]
                moves += [(y - y0, (x, y0 - 1.0)), (y1 - y, (x, y1 + 1.0))]
                row[:2] = min(moves)[1]
    return p.ravel()


def layout_objective(
    problem: LayoutProblem,
    params,
    body: Body | None,
    R_body2gcs=None,
    objective: LayoutObjective | str = LayoutObjective.WORST,
    percentile: float = 95.0,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    grid_spacing_mm: float = 1000.0,
    cap_mm: float = 100.0,
    _cache: dict | None = None,
) -> float:
    """The optimiser's cost (mm) on a coarse grid.

    ``s`` is, per grid point, the RSS position sigma of the body pose (with a
    body) or the RSS 3-D sigma of a single receiver (without), capped at
    ``cap_mm`` (undetermined points count as the cap).  The cost is the worst
    (``LayoutObjective.WORST``) or the ``percentile``-th value of ``s`` plus
    ``cap_mm`` times the share of points at the cap, so that a layout that
    leaves fewer points unmeasured is always better.  A transmitter inside a
    keep-out rectangle adds ``10 * cap_mm`` plus its depth inside (mm).
    """
    if _cache is not None and "pts" in _cache:
        pts = _cache["pts"]
    else:
        pts, _ = grid_points_gcs(problem.area_mm, grid_spacing_mm, problem.heights_mm)
        if _cache is not None:
            _cache["pts"] = pts
    net = network_from_params(problem, params)
    s = _sigma_metric(net, pts, body, R_body2gcs, angle_sigma_rad)
    v = _keep_out_violation(problem, params)
    return _cost_of(s, objective, percentile, cap_mm) + (10.0 * cap_mm + v if v > 0 else 0.0)


def _sigma_metric(net, pts, body, R_body2gcs, angle_sigma_rad):
    if body is None:
        cov, _ = covariance_from_information(point_information(net, pts, angle_sigma_rad))
    else:
        R = np.eye(3) if R_body2gcs is None else R_body2gcs
        info, _ = pose_information(net, body, R, pts, angle_sigma_rad)
        return rss_sigma(covariance_from_information(info)[0], POSITION_BLOCK)
    return rss_sigma(cov)


def _cost_of(s, objective, percentile, cap_mm):
    s = np.where(np.isfinite(s), np.minimum(s, cap_mm), cap_mm)
    worst = layout_objective_from(objective) is LayoutObjective.WORST
    stat = float(s.max()) if worst else float(np.percentile(s, percentile))
    return stat + cap_mm * float(np.mean(s >= cap_mm))


def layout_cost(
    network: Network,
    points_gcs_mm,
    body: Body | None = None,
    R_body2gcs=None,
    objective: LayoutObjective | str = LayoutObjective.WORST,
    percentile: float = 95.0,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    cap_mm: float = 100.0,
) -> float:
    """The cost of :func:`layout_objective` for any network on given points (mm).

    Used to compare an optimised layout with a reference (e.g. Table 1) by the
    same measure, on the coarse or on a fine grid.
    """
    pts = np.asarray(points_gcs_mm, dtype=float).reshape(-1, 3)
    s = _sigma_metric(network, pts, body, R_body2gcs, angle_sigma_rad)
    return _cost_of(s, objective, percentile, cap_mm)


@dataclass
class LayoutResult:
    """Outcome of :func:`optimise_layout`.

    Attributes
    ----------
    network : Network
    params : ndarray
    cost_mm : float
        Objective on the coarse grid.
    start_cost_mm : float
        Objective of the regular starting layout.
    n_evaluations : int
    """

    network: Network
    params: np.ndarray
    cost_mm: float
    start_cost_mm: float
    n_evaluations: int


def _global_phase(f, bounds, start, seed, popsize, maxiter):
    """Differential evolution with the start layout (and a cloud near it) in the population."""
    lo_a, hi_a = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    rng = np.random.default_rng(seed)
    npop = max(5, popsize * len(start))
    init = lo_a + (hi_a - lo_a) * rng.random((npop, len(start)))
    # members near the start layout help the global phase on a tight budget
    spread = 0.1 * (hi_a - lo_a)
    for j in range(1, npop // 3):
        init[j] = np.clip(start + rng.normal(0.0, 1.0, len(start)) * spread, lo_a, hi_a)
    init[0] = start
    res = differential_evolution(
        f,
        bounds,
        maxiter=maxiter,
        init=init,
        seed=seed,
        polish=False,
        tol=0.0,
        mutation=(0.5, 1.0),
        recombination=0.7,
    )
    return np.asarray(res.x, dtype=float), float(res.fun)


def _compass_search(f, best_p, best_c, per, lo_a, hi_a, rounds):
    """Move one parameter at a time by +-step while that helps; halve the steps each round.

    Steps start at 2 m (positions) and 2 deg (floor tilt and azimuth).
    """
    step_xy = 2000.0
    step_ang = np.deg2rad(2.0)
    for _ in range(rounds):
        improved = True
        while improved:
            improved = False
            for j in range(len(best_p)):
                step = step_xy if (j % per) < 2 else step_ang
                for sgn in (1.0, -1.0):
                    cand = best_p.copy()
                    cand[j] = np.clip(cand[j] + sgn * step, lo_a[j], hi_a[j])
                    c = f(cand)
                    if c < best_c - 1e-9:
                        best_p, best_c, improved = cand, c, True
                        break
        step_xy /= 2.0
        step_ang /= 2.0
    return best_p, best_c


def optimise_layout(
    problem: LayoutProblem,
    body: Body | None = None,
    R_body2gcs=None,
    objective: LayoutObjective | str = LayoutObjective.WORST,
    percentile: float = 95.0,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    grid_spacing_mm: float = 1000.0,
    seed: int = 0,
    de_maxiter: int = 30,
    de_popsize: int = 4,
    compass_rounds: int = 6,
    initial_params=None,
    cap_mm: float = 100.0,
    progress=None,
) -> LayoutResult:
    """Choose transmitter positions (and floor tilts) minimising the objective.

    Global phase: ``scipy.optimize.differential_evolution`` (seeded; the
    regular layout, or ``initial_params``, is a member of the initial
    population; ``polish=False``).  Local phase: compass search, moving one
    transmitter at a time by +-step in x and y (and tilt/azimuth for floor), the
    step halving from 2 m to 125 mm when no move improves.

    Parameters
    ----------
    problem : LayoutProblem
    body : Body, optional
        Optimise the pose uncertainty of this body (else a single receiver's).
    objective : LayoutObjective
        ``WORST``: the largest value over the grid; ``PERCENTILE``: the
        ``percentile``-th value (the strings are accepted).
    grid_spacing_mm : float
        Coarse evaluation grid of the optimiser.
    seed : int
    de_maxiter, de_popsize : int
        Differential-evolution budget (``de_maxiter=0`` skips the global phase).
    compass_rounds : int
        Step halvings of the local phase.
    initial_params : array_like, optional
        Start layout (default :func:`regular_layout_params`).
    cap_mm : float
        Uncertainty cap of the cost (see :func:`layout_objective`).
    progress : callable, optional
        ``progress(1)`` after each evaluation of the objective.

    Returns
    -------
    LayoutResult
    """
    objective = layout_objective_from(objective)
    bx0, bx1, by0, by1 = problem.bounds_mm or problem.area_mm
    per = 2 if problem.kind is MountKind.ROOF else 4
    lo = [bx0, by0] + ([0.0, -np.pi] if per == 4 else [])
    hi = [bx1, by1] + ([problem.max_tilt_rad, np.pi] if per == 4 else [])
    bounds = list(zip(lo * problem.n, hi * problem.n, strict=True))
    lo_a, hi_a = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    cache: dict = {}
    n_eval = [0]

    def f(p):
        n_eval[0] += 1
        if progress is not None:
            progress(1)
        return layout_objective(
            problem,
            np.clip(p, lo_a, hi_a),
            body,
            R_body2gcs,
            objective,
            percentile,
            angle_sigma_rad,
            grid_spacing_mm,
            cap_mm,
            cache,
        )

    start = (
        regular_layout_params(problem)
        if initial_params is None
        else np.asarray(initial_params, dtype=float).ravel()
    )
    start = np.clip(_push_out_of_keep_out(problem, start), lo_a, hi_a)
    start_cost = f(start)
    best_p, best_c = start.copy(), start_cost
    if de_maxiter > 0:
        p, c = _global_phase(f, bounds, start, seed, de_popsize, de_maxiter)
        if c < best_c:
            best_p, best_c = p, c
    best_p, best_c = _compass_search(f, best_p, best_c, per, lo_a, hi_a, compass_rounds)
    return LayoutResult(
        network=network_from_params(problem, best_p),
        params=best_p,
        cost_mm=best_c,
        start_cost_mm=start_cost,
        n_evaluations=n_eval[0],
    )
