"""3-D coordinates of single receivers: the standard wMPS output (paper 000, section 2).

A receiver seen by two or more transmitters lies on >= 3 of their planes (two
per transmitter); its GCS position minimises the weighted point-to-plane
distances (weights as the pose solver: ``sigma_theta * |d(dist)/d(theta)|``).
The linear initial value solves ``n_g . x = -d_g`` by least squares; then
Gauss-Newton steps re-weight at the current point (the problem is linear in
``x`` for fixed weights, so two to three steps converge).  Covariance
``(sum n n^T / sigma_d^2)^-1`` with the known ``sigma_theta``.

Rule: at least 3 planes from at least 2 transmitters (``too_few_constraints``
otherwise), and a full-rank normal matrix (``degenerate_geometry``).

:func:`locate_points` runs the pipeline's hit filter
(:mod:`dockpose.wmps.hit_filter`) and the gross-error rejection and chi-square
gate of :mod:`dockpose.wmps.robust` on every point, with the per-transmitter
noise model (:class:`dockpose.wmps.noise.MeasurementNoise`): a point whose
planes the model cannot explain is ``inconsistent``, with empty coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dockpose.status import Status
from dockpose.wmps.hit_filter import HitFilterSettings, filter_hits
from dockpose.wmps.network import Network
from dockpose.wmps.noise import DEFAULT_ANGLE_SIGMA_RAD, MeasurementNoise
from dockpose.wmps.observations import Hits
from dockpose.wmps.robust import GateSettings, robust_solve
from dockpose.wmps.solve import RANK_TOL, EpochConstraints, sigma_of_points

STATUS_OK = Status.OK
STATUS_NO_DATA = Status.NO_DATA
STATUS_TOO_FEW = Status.TOO_FEW_CONSTRAINTS
STATUS_DEGENERATE = Status.DEGENERATE_GEOMETRY
STATUS_NOT_CONVERGED = Status.NOT_CONVERGED


@dataclass(frozen=True)
class PointSolution:
    """One receiver's GCS position at one node.

    Attributes
    ----------
    status : str
    x_gcs_mm : ndarray, shape (3,) or None
        None unless ``status == "ok"``.
    cov_mm2 : ndarray, shape (3, 3) or None
    rms_mm : float
        RMS point-to-plane distance at the solution (NaN if none).
    n_planes, n_transmitters : int
    iterations : int
    """

    status: str
    x_gcs_mm: np.ndarray | None
    cov_mm2: np.ndarray | None
    rms_mm: float
    n_planes: int
    n_transmitters: int
    iterations: int


def locate_point(
    cons: EpochConstraints,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    max_iter: int = 10,
    xtol_mm: float = 1e-7,
) -> PointSolution:
    """GCS position of one receiver from its plane constraints (BCS positions unused).

    Parameters
    ----------
    cons : EpochConstraints
        The planes of one receiver at one node.
    angle_sigma_rad : float
    max_iter : int
    xtol_mm : float

    Returns
    -------
    PointSolution
    """
    P = len(cons)
    n_tx = len(np.unique(cons.transmitter_index))
    if P == 0:
        return PointSolution(STATUS_NO_DATA, None, None, float("nan"), 0, 0, 0)
    if P < 3 or n_tx < 2:
        return PointSolution(STATUS_TOO_FEW, None, None, float("nan"), P, n_tx, 0)
    n = cons.planes_gcs[:, :3]
    d = cons.planes_gcs[:, 3]
    F0 = n.T @ n
    ev = np.linalg.eigvalsh(F0)
    if ev[0] < 1e-10 * ev[-1]:
        return PointSolution(STATUS_DEGENERATE, None, None, float("nan"), P, n_tx, 0)
    x = np.linalg.solve(F0, -(n.T @ d))
    it = 0
    converged = False
    while it < max_iter:
        it += 1
        w2 = 1.0 / sigma_of_points(cons, np.broadcast_to(x, (P, 3)), angle_sigma_rad) ** 2
        F = (n * w2[:, None]).T @ n
        x_new = np.linalg.solve(F, -((n * w2[:, None]).T @ d))
        step = float(np.max(np.abs(x_new - x)))
        x = x_new
        if step < xtol_mm:
            converged = True
            break
    if not converged:
        return PointSolution(STATUS_NOT_CONVERGED, None, None, float("nan"), P, n_tx, it)
    w2 = 1.0 / sigma_of_points(cons, np.broadcast_to(x, (P, 3)), angle_sigma_rad) ** 2
    F = (n * w2[:, None]).T @ n
    dF = np.sqrt(np.diag(F))
    lam = np.linalg.eigvalsh(F / np.outer(dF, dF))
    if lam[0] < RANK_TOL * lam[-1]:
        return PointSolution(STATUS_DEGENERATE, None, None, float("nan"), P, n_tx, it)
    e = n @ x + d
    return PointSolution(STATUS_OK, x, np.linalg.inv(F), float(np.sqrt(e @ e / P)), P, n_tx, it)


class _PointProblem:
    """One receiver's planes at one node, for :func:`dockpose.wmps.robust.robust_solve`."""

    n_params = 3

    def __init__(self, cons: EpochConstraints, angle_sigma_rad: float):
        self.cons = cons
        self.angle_sigma_rad = angle_sigma_rad
        self.n_rows = len(cons)

    def solve(self, use, start):
        sol = locate_point(self.cons.select(use), self.angle_sigma_rad)
        if sol.status != STATUS_OK:
            return None, sol.status, sol.status
        return sol, Status.OK, ""

    def residuals_mm(self, sol) -> np.ndarray:
        return self.cons.planes_gcs[:, :3] @ sol.x_gcs_mm + self.cons.planes_gcs[:, 3]

    def sigma_mm(self, sol) -> np.ndarray:
        x = np.broadcast_to(sol.x_gcs_mm, (self.n_rows, 3))
        return sigma_of_points(self.cons, x, self.angle_sigma_rad)


@dataclass(frozen=True)
class PointSeries:
    """Positions of every receiver at every node.

    Attributes
    ----------
    times_s : ndarray, shape (T,)
    receiver_ids : tuple of str, length M
    x_gcs_mm : ndarray, shape (T, M, 3); NaN where not ok
    cov_mm2 : ndarray, shape (T, M, 3, 3); NaN where not ok
    rms_mm : ndarray, shape (T, M)
    n_planes, n_transmitters : ndarray of int, shape (T, M)
        Planes and transmitters used (after rejection).
    status : ndarray of str, shape (T, M)
    n_rejected : ndarray of int, shape (T, M)
        Planes rejected as gross errors.
    """

    times_s: np.ndarray
    receiver_ids: tuple
    x_gcs_mm: np.ndarray
    cov_mm2: np.ndarray
    rms_mm: np.ndarray
    n_planes: np.ndarray
    n_transmitters: np.ndarray
    status: np.ndarray
    n_rejected: np.ndarray | None = None

    @property
    def ok(self) -> np.ndarray:
        return self.status == STATUS_OK

    def std_mm(self) -> np.ndarray:
        """Standard deviations of x, y, z, shape (T, M, 3), mm."""
        return np.sqrt(np.maximum(np.diagonal(self.cov_mm2, axis1=2, axis2=3), 0.0))


def locate_points(
    hits: Hits,
    network: Network,
    node_times_s,
    angle_sigma_rad: float = DEFAULT_ANGLE_SIGMA_RAD,
    builder=None,
    n_receivers: int | None = None,
    noise: MeasurementNoise | None = None,
    gate: GateSettings | None = None,
) -> PointSeries:
    """Every receiver's GCS position at every node (latest-revolution constraints).

    Parameters
    ----------
    hits : Hits
    network : Network
    node_times_s : array_like, shape (T,)
    angle_sigma_rad : float
    builder : callable, optional
        ``builder(hits, network, node_times_s) -> dockpose.wmps.sync.Constraints``
        (default :func:`dockpose.wmps.sync.constraints_latest`, the ``none`` rule).
    n_receivers : int, optional
        Number of receivers (default ``len(hits.receiver_ids)``).
    noise : MeasurementNoise, optional
        Per-transmitter noise model; default: ``angle_sigma_rad`` for every
        transmitter with the default sync jitter.
    gate : GateSettings, optional
        Rejection and chi-square gate (default :class:`GateSettings`).

    Returns
    -------
    PointSeries
    """
    from dockpose.wmps.sync import constraints_latest

    nodes = np.asarray(node_times_s, dtype=float).reshape(-1)
    M = len(hits.receiver_ids) if n_receivers is None else n_receivers
    T = len(nodes)
    if noise is None:
        noise = MeasurementNoise.from_network(network, angle_sigma_rad=angle_sigma_rad)
    gate = gate or GateSettings()
    kept, _ = filter_hits(hits, network, noise, HitFilterSettings(), n_receivers=M)
    cons = (builder or constraints_latest)(kept, network, nodes)
    allc = EpochConstraints.from_planes(
        network, None, cons.plane_gcs, cons.receiver_index, cons.transmitter_index
    )
    sig = noise.head_angle_sigma_rad(cons.transmitter_index, cons.theta_rad, cons.period_s)
    if cons.angle_noise_gain is not None:
        sig = sig * cons.angle_noise_gain
    allc = EpochConstraints(
        allc.planes_gcs,
        allc.points_bcs_mm,
        allc.sweep_gcs,
        allc.sweep_offset_mm,
        allc.receiver_index,
        allc.transmitter_index,
        sig,
    )
    n_rej = np.zeros((T, M), int)
    x = np.full((T, M, 3), np.nan)
    cov = np.full((T, M, 3, 3), np.nan)
    rms = np.full((T, M), np.nan)
    n_pl = np.zeros((T, M), int)
    n_tx = np.zeros((T, M), int)
    status = np.full((T, M), STATUS_NO_DATA, dtype=object)
    key = cons.node_index * M + cons.receiver_index
    order = np.argsort(key, kind="stable")
    ks = key[order]
    cuts = np.flatnonzero(np.diff(ks)) + 1
    for grp in np.split(order, cuts) if len(order) else []:
        k, m = divmod(int(key[grp[0]]), M)
        c = allc.select(grp)
        out = robust_solve(_PointProblem(c, angle_sigma_rad), None, gate)
        status[k, m] = out.status.value
        n_pl[k, m] = out.n_used
        n_tx[k, m] = len(np.unique(c.transmitter_index[out.use]))
        n_rej[k, m] = out.n_rejected
        if out.status is Status.OK:
            sol = out.estimate
            x[k, m] = sol.x_gcs_mm
            cov[k, m] = sol.cov_mm2
            rms[k, m] = sol.rms_mm
    return PointSeries(
        nodes, tuple(hits.receiver_ids), x, cov, rms, n_pl, n_tx, status.astype(str), n_rej
    )
