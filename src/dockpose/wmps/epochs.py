"""Body poses at time nodes: assemble each node's constraints, solve, warm-start.

Issue 2 treats the latest revolution as simultaneous: for every node time, for
every receiver x transmitter x plane, the hit of the latest revolution at or
before the node (``t_hit <= t_node``) is taken as if made at the node
(:func:`latest_revolution_constraints`).  A hit older than ``stale_factor``
revolution periods (its own revolution's period) before the node is *stale*
(the receiver lost that transmitter, or missed the hit) and is skipped.

Constraint-builder hook
-----------------------
:func:`measure_epochs` takes ``builder(hits, network, node_times_s) ->
dockpose.wmps.sync.Constraints``: any function giving, for all nodes at once,
the GCS planes referred to the node times (rows grouped by ``node_index``, with
``dt_s == 0``: the static solver treats each node's constraints as
simultaneous).  :func:`latest_revolution_constraints` is the default; the
Lagrange re-timing builders of :mod:`dockpose.wmps.sync`
(``constraints_lagrange``, via ``functools.partial`` for the order and latency)
plug in the same way.  Builders whose rows carry ``dt_s != 0`` (the motion
window) need a solver with a motion model (:mod:`dockpose.wmps.motion`) and are
refused here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dockpose.geometry.rotations import euler_zyx_from_R, quat_wxyz_from_R
from dockpose.geometry.so3 import cov_user_from_tangent
from dockpose.wmps.body import Body
from dockpose.wmps.network import Network
from dockpose.wmps.observations import Hits
from dockpose.wmps.solve import (
    DEFAULT_SIGMA_THETA_RAD,
    STATUS_OK,
    EpochConstraints,
    PoseSolution,
    solve_pose,
)
from dockpose.wmps.sync import Constraints, planes_gcs_from_angles

ConstraintBuilder = Callable[[Hits, Network, np.ndarray], Constraints]


def latest_revolution_constraints(
    hits: Hits,
    network: Network,
    node_times_s,
    stale_factor: float = 1.25,
    latency_s: float = 0.0,
) -> Constraints:
    """For every node: the latest hit of every receiver x transmitter x plane.

    Parameters
    ----------
    hits : Hits
        Head angles by the spec rule (:func:`dockpose.wmps.angles.hits_from_events`).
    network : Network
    node_times_s : array_like, shape (T,)
        Node times, s.
    stale_factor : float
        A hit older than ``stale_factor * period_s`` (its revolution's period)
        before the node is not used.  1.25: one revolution plus a 25 % margin.
    latency_s : float
        Hits up to ``t_node + latency_s`` are eligible (0: strictly causal, the
        issue-2 rule ``t_hit <= t_node``).

    Returns
    -------
    dockpose.wmps.sync.Constraints
        Rows sorted by node, receiver, transmitter, plane; ``dt_s = 0``;
        ``mode = "none"``.
    """
    nodes = np.asarray(node_times_s, dtype=float).reshape(-1)
    n_tx = max(len(network), 1)
    key = (hits.receiver_index * n_tx + hits.transmitter_index) * 2 + hits.plane_index
    order = np.lexsort((hits.times_s, key))
    ks = key[order]
    cuts = np.flatnonzero(np.diff(ks)) + 1
    starts = np.concatenate([[0], cuts]) if len(ks) else np.zeros(0, int)
    ends = np.concatenate([cuts, [len(ks)]]) if len(ks) else np.zeros(0, int)
    parts_node, parts_row = [], []
    for a, b in zip(starts, ends, strict=True):
        rows = order[a:b]
        t = hits.times_s[rows]
        j = np.searchsorted(t, nodes + latency_s, side="right") - 1
        ok = j >= 0
        jj = np.maximum(j, 0)
        r = rows[jj]
        ok &= nodes - hits.times_s[r] <= stale_factor * hits.period_s[r]
        idx = np.flatnonzero(ok)
        parts_node.append(idx)
        parts_row.append(r[idx])
    node_idx = np.concatenate(parts_node) if parts_node else np.zeros(0, int)
    row = np.concatenate(parts_row) if parts_row else np.zeros(0, int)
    srt = np.lexsort(
        (hits.plane_index[row], hits.transmitter_index[row], hits.receiver_index[row], node_idx)
    )
    node_idx, row = node_idx[srt], row[srt]
    tx, pl, th = hits.transmitter_index[row], hits.plane_index[row], hits.theta_rad[row]
    planes = planes_gcs_from_angles(network, tx, pl, th) if len(row) else np.zeros((0, 4))
    return Constraints(
        node_times_s=nodes,
        node_index=node_idx.astype(int),
        receiver_index=hits.receiver_index[row].astype(int),
        transmitter_index=tx.astype(int),
        plane_index=pl.astype(int),
        theta_rad=th,
        plane_gcs=planes,
        dt_s=np.zeros(len(row)),
        latest_used_s=hits.times_s[row],
        mode="none",
        latency_s=float(latency_s),
    )


def epoch_constraints(
    cons: Constraints, network: Network, body: Body | None
) -> list[EpochConstraints]:
    """Split node-grouped constraints into one :class:`EpochConstraints` per node."""
    allc = EpochConstraints.from_planes(
        network, body, cons.plane_gcs, cons.receiver_index, cons.transmitter_index
    )
    b = cons.bounds()
    return [allc.select(slice(b[k], b[k + 1])) for k in range(len(cons.node_times_s))]


@dataclass(frozen=True)
class EpochSeries:
    """Solved poses at the time nodes.

    Attributes
    ----------
    times_s : ndarray, shape (T,)
    solutions : list of PoseSolution
        One per node, with its status; ``pose`` only where ``status == "ok"``.
    mode : str
        The constraint builder's mode (``"none"`` for the latest revolution).
    """

    times_s: np.ndarray
    solutions: list
    mode: str = "none"

    def __len__(self) -> int:
        return len(self.solutions)

    @property
    def status(self) -> list[str]:
        return [s.status for s in self.solutions]

    @property
    def ok(self) -> np.ndarray:
        return np.array([s.status == STATUS_OK for s in self.solutions], bool)

    def status_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for s in self.solutions:
            out[s.status] = out.get(s.status, 0) + 1
        return out

    def R(self) -> np.ndarray:
        """Rotations, shape (T, 3, 3); NaN rows where not ok."""
        out = np.full((len(self), 3, 3), np.nan)
        for k, s in enumerate(self.solutions):
            if s.pose is not None:
                out[k] = s.pose.R
        return out

    def t_mm(self) -> np.ndarray:
        """Translations, shape (T, 3), mm; NaN rows where not ok."""
        out = np.full((len(self), 3), np.nan)
        for k, s in enumerate(self.solutions):
            if s.pose is not None:
                out[k] = s.pose.t_mm
        return out

    def _euler_rad(self) -> np.ndarray:
        ok = self.ok
        out = np.full((len(self), 3), np.nan)
        if ok.any():
            out[ok] = euler_zyx_from_R(self.R()[ok]).reshape(-1, 3)
        return out

    def xyz_euler_deg(self) -> np.ndarray:
        """``[x, y, z (mm), rx, ry, rz (deg)]`` per node, shape (T, 6); NaN where not ok."""
        return np.concatenate([self.t_mm(), np.rad2deg(self._euler_rad())], axis=1)

    def quat_wxyz(self) -> np.ndarray:
        """Quaternions (w, x, y, z), shape (T, 4); NaN where not ok."""
        ok = self.ok
        out = np.full((len(self), 4), np.nan)
        if ok.any():
            out[ok] = quat_wxyz_from_R(self.R()[ok]).reshape(-1, 4)
        return out

    def cov_user(self) -> np.ndarray:
        """Covariances of ``[x, y, z (mm), rx, ry, rz (deg)]``, (T, 6, 6); NaN where not ok."""
        ok = self.ok
        out = np.full((len(self), 6, 6), np.nan)
        if ok.any():
            ct = np.stack([s.cov_tangent for s in self.solutions if s.status == STATUS_OK])
            out[ok] = cov_user_from_tangent(ct, self.R()[ok])
        return out

    def sd_user(self) -> np.ndarray:
        """Standard deviations of ``[x, y, z (mm), rx, ry, rz (deg)]``, shape (T, 6)."""
        c = self.cov_user()
        return np.sqrt(np.maximum(np.diagonal(c, axis1=1, axis2=2), 0.0))

    def column(self, name: str) -> np.ndarray:
        """A per-node attribute of the solutions (e.g. ``"rms_mm"``, ``"n_constraints"``)."""
        return np.array([getattr(s, name) for s in self.solutions])


def measure_epochs(
    hits: Hits,
    network: Network,
    body: Body,
    node_times_s,
    method: str = "manifold",
    sigma_theta_rad: float = DEFAULT_SIGMA_THETA_RAD,
    builder: ConstraintBuilder | None = None,
    scale_by_variance_factor: bool = False,
    max_prior_gap_s: float = 1.0,
    progress: Callable[[int], None] | None = None,
) -> EpochSeries:
    """Body pose (BCS -> GCS) at every node time.

    Parameters
    ----------
    hits : Hits
        Plane hits with head angles; those whose revolution did not close
        (``Hits.period_closed`` False) are left out.
    network, body : Network, Body
    node_times_s : array_like, shape (T,)
    method : {"manifold", "paper", "scipy"}
        Refinement (:func:`dockpose.wmps.solve.solve_pose`).
    sigma_theta_rad : float
        Head-angle noise, rad (weights and covariance).
    builder : callable, optional
        ``builder(hits, network, node_times_s) -> Constraints`` (module
        docstring); default :func:`latest_revolution_constraints`.
    scale_by_variance_factor : bool
    max_prior_gap_s : float
        Warm start from the latest solved node if it is at most this old;
        otherwise (and at the first node) the linear initial value is used.
    progress : callable, optional
        Called with the number of nodes done (for a progress bar).

    Returns
    -------
    EpochSeries
    """
    nodes = np.asarray(node_times_s, dtype=float).reshape(-1)
    build = builder or latest_revolution_constraints
    # hits of a revolution whose closing sync was never seen carry the spec's
    # fallback period (tens of arcsec off under speed wander): not used
    cons = build(hits.select(hits.closed_mask()), network, nodes)
    if len(cons) and np.any(cons.dt_s != 0):
        raise ValueError(
            f"builder mode '{cons.mode}' gives constraints at their own times (dt_s != 0); "
            "the single-epoch solver needs constraints referred to the node"
        )
    per_node = epoch_constraints(cons, network, body)
    out: list[PoseSolution] = []
    prior, prior_t = None, -np.inf
    for k, c in enumerate(per_node):
        use = prior if nodes[k] - prior_t <= max_prior_gap_s else None
        sol = solve_pose(
            c,
            prior=use,
            method=method,
            sigma_theta_rad=sigma_theta_rad,
            scale_by_variance_factor=scale_by_variance_factor,
        )
        out.append(sol)
        if sol.status == STATUS_OK:
            prior, prior_t = sol.pose, nodes[k]
        if progress is not None:
            progress(k + 1)
    return EpochSeries(nodes, out, cons.mode)
