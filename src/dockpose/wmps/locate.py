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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dockpose.wmps.network import Network
from dockpose.wmps.observations import Hits
from dockpose.wmps.solve import (
    DEFAULT_SIGMA_THETA_RAD,
    RANK_TOL,
    STATUS_DEGENERATE,
    STATUS_NO_DATA,
    STATUS_NOT_CONVERGED,
    STATUS_OK,
    STATUS_TOO_FEW,
    EpochConstraints,
    sigma_of_points,
)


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
    sigma_theta_rad: float = DEFAULT_SIGMA_THETA_RAD,
    max_iter: int = 10,
    xtol_mm: float = 1e-7,
) -> PointSolution:
    """GCS position of one receiver from its plane constraints (BCS positions unused).

    Parameters
    ----------
    cons : EpochConstraints
        The planes of one receiver at one node.
    sigma_theta_rad : float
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
        w2 = 1.0 / sigma_of_points(cons, np.broadcast_to(x, (P, 3)), sigma_theta_rad) ** 2
        F = (n * w2[:, None]).T @ n
        x_new = np.linalg.solve(F, -((n * w2[:, None]).T @ d))
        step = float(np.max(np.abs(x_new - x)))
        x = x_new
        if step < xtol_mm:
            converged = True
            break
    if not converged:
        return PointSolution(STATUS_NOT_CONVERGED, None, None, float("nan"), P, n_tx, it)
    w2 = 1.0 / sigma_of_points(cons, np.broadcast_to(x, (P, 3)), sigma_theta_rad) ** 2
    F = (n * w2[:, None]).T @ n
    dF = np.sqrt(np.diag(F))
    lam = np.linalg.eigvalsh(F / np.outer(dF, dF))
    if lam[0] < RANK_TOL * lam[-1]:
        return PointSolution(STATUS_DEGENERATE, None, None, float("nan"), P, n_tx, it)
    e = n @ x + d
    return PointSolution(STATUS_OK, x, np.linalg.inv(F), float(np.sqrt(e @ e / P)), P, n_tx, it)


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
    status : ndarray of str, shape (T, M)
    """

    times_s: np.ndarray
    receiver_ids: tuple
    x_gcs_mm: np.ndarray
    cov_mm2: np.ndarray
    rms_mm: np.ndarray
    n_planes: np.ndarray
    n_transmitters: np.ndarray
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == STATUS_OK

    def sd_mm(self) -> np.ndarray:
        """Standard deviations of x, y, z, shape (T, M, 3), mm."""
        return np.sqrt(np.maximum(np.diagonal(self.cov_mm2, axis1=2, axis2=3), 0.0))


def locate_points(
    hits: Hits,
    network: Network,
    node_times_s,
    sigma_theta_rad: float = DEFAULT_SIGMA_THETA_RAD,
    builder=None,
    n_receivers: int | None = None,
) -> PointSeries:
    """Every receiver's GCS position at every node (latest-revolution constraints).

    Parameters
    ----------
    hits : Hits
    network : Network
    node_times_s : array_like, shape (T,)
    sigma_theta_rad : float
    builder : callable, optional
        ``builder(hits, network, node_times_s) -> dockpose.wmps.sync.Constraints``
        (default :func:`dockpose.wmps.epochs.latest_revolution_constraints`).
    n_receivers : int, optional
        Number of receivers (default ``len(hits.receiver_ids)``).

    Returns
    -------
    PointSeries
    """
    from dockpose.wmps.epochs import latest_revolution_constraints

    nodes = np.asarray(node_times_s, dtype=float).reshape(-1)
    M = len(hits.receiver_ids) if n_receivers is None else n_receivers
    T = len(nodes)
    cons = (builder or latest_revolution_constraints)(hits, network, nodes)
    allc = EpochConstraints.from_planes(
        network, None, cons.plane_gcs, cons.receiver_index, cons.transmitter_index
    )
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
        sol = locate_point(allc.select(grp), sigma_theta_rad)
        status[k, m] = sol.status
        n_pl[k, m] = sol.n_planes
        n_tx[k, m] = sol.n_transmitters
        if sol.status == STATUS_OK:
            x[k, m] = sol.x_gcs_mm
            cov[k, m] = sol.cov_mm2
            rms[k, m] = sol.rms_mm
    return PointSeries(nodes, tuple(hits.receiver_ids), x, cov, rms, n_pl, n_tx, status.astype(str))
