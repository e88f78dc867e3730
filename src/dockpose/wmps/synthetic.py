"""Random wMPS networks, bodies, poses and static observations, for tests and benchmarks.

Everything here is built from the transmitter model of
:mod:`dockpose.wmps.transmitter` only (no file I/O), so tests of the angle rule
and of the solvers can run before, and independently of, the event simulator.
Coverage limits are ignored: a receiver sees a transmitter whenever the lit half
of a plane passes it (the head angle of
:meth:`~dockpose.wmps.transmitter.Transmitter.head_angle_of_point_lcs` is
defined), unless a ``visible`` mask says otherwise.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from dockpose.geometry.transforms import Pose
from dockpose.wmps.body import Body
from dockpose.wmps.bounds import head_angles_of_points
from dockpose.wmps.network import Network
from dockpose.wmps.observations import (
    KIND_PLANE1,
    KIND_PLANE2,
    KIND_SYNC,
    EventTable,
    Hits,
)
from dockpose.wmps.transmitter import TWO_PI, Transmitter


def random_planes_lcs(rng: np.random.Generator) -> np.ndarray:
    """Two calibrated planes at head angle 0 (LCS), like the paper's transmitters.

    Plane 1 contains the LCS X axis (paper's LCS definition) and leans forward
    about 30 deg from the rotation axis; plane 2 leans backward by about as
    much (the two form a V, so the time between the hits measures elevation),
    its fan trails plane 1's by 80-100 deg of head angle, and it misses the
    origin by a fraction of a millimetre (see ``tools/make_builtin_configs.py``).

    Returns
    -------
    ndarray, shape (2, 4), unit normals
    """
    b1 = np.deg2rad(30.0 + rng.uniform(-2, 2))
    b2 = np.deg2rad(30.0 + rng.uniform(-2, 2))
    a2 = np.deg2rad(rng.uniform(80, 100))
    p1 = [0.0, -np.cos(b1), np.sin(b1), 0.0]
    # Rz(-a2) applied to the backward-leaning normal (0, -cos b2, -sin b2)
    p2 = [-np.cos(b2) * np.sin(a2), -np.cos(b2) * np.cos(a2), -np.sin(b2), rng.uniform(-0.3, 0.3)]
    return np.array([p1, p2])


def random_network(
    rng: np.random.Generator,
    n_transmitters: int = 6,
    radius_mm=(5000.0, 9000.0),
    height_mm=(800.0, 2200.0),
    speed_rev_s=(25.0, 40.0),
    tilt_deg: float = 2.0,
) -> Network:
    """Floor transmitters on a ring around the GCS origin, heads nearly vertical.

    Parameters
    ----------
    rng : numpy Generator
    n_transmitters : int
    radius_mm, height_mm : (low, high)
        Horizontal distance from the GCS Z axis and height of each LCS origin, mm.
    speed_rev_s : (low, high)
        Nominal head speeds, rev/s.
    tilt_deg : float
        Largest tilt of each head axis from GCS +Z, deg.

    Returns
    -------
    Network with ids ``T1..Tn`` (kind ``floor``).
    """
    txs = []
    az0 = rng.uniform(0, TWO_PI)
    for k in range(n_transmitters):
        az = az0 + TWO_PI * k / n_transmitters + rng.uniform(-0.3, 0.3)
        r = rng.uniform(*radius_mm)
        p = np.array([r * np.cos(az), r * np.sin(az), rng.uniform(*height_mm)])
        tilt = rng.normal(size=3) * np.deg2rad(tilt_deg) / 2
        tilt[2] = rng.uniform(-np.pi, np.pi)  # heading about Z
        R = (
            Rotation.from_rotvec([tilt[0], tilt[1], 0.0]) * Rotation.from_euler("z", tilt[2])
        ).as_matrix()
        txs.append(
            Transmitter(
                id=f"T{k + 1}",
                speed_rev_s=float(rng.uniform(*speed_rev_s)),
                planes_lcs=random_planes_lcs(rng),
                R_lcs2gcs=R,
                p_lcs_in_gcs_mm=p,
                kind="floor",
            )
        )
    return Network(txs)


def random_body(
    rng: np.random.Generator, n_receivers: int = 6, half_extent_mm=(1000.0, 1000.0, 500.0)
) -> Body:
    """Receivers drawn uniformly in a box about the BCS origin (not coplanar).

    Returns
    -------
    Body with ids ``R1..Rm``.
    """
    pos = rng.uniform(-1, 1, size=(n_receivers, 3)) * np.asarray(half_extent_mm)
    return Body([f"R{m + 1}" for m in range(n_receivers)], pos)


def random_pose(
    rng: np.random.Generator,
    centre_mm=(0.0, 0.0, 1500.0),
    half_extent_mm=(1500.0, 1500.0, 300.0),
    max_angle_deg: float = 180.0,
) -> Pose:
    """A random body pose BCS -> GCS: translation in a box, rotation up to ``max_angle_deg``."""
    t = np.asarray(centre_mm) + rng.uniform(-1, 1, 3) * np.asarray(half_extent_mm)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.deg2rad(max_angle_deg) * rng.uniform(0, 1) ** (1 / 3)
    return Pose(Rotation.from_rotvec(axis * ang).as_matrix(), t)


true_head_angles = head_angles_of_points


def static_hits(
    network: Network,
    body: Body,
    pose: Pose,
    rng: np.random.Generator | None = None,
    angle_sigma_rad: float = 0.0,
    visible=None,
    t0_s: float = 0.0,
) -> Hits:
    """One revolution of hits of every transmitter on a static body, angles given directly.

    Parameters
    ----------
    network, body : Network, Body
    pose : Pose
        Body pose BCS -> GCS.
    rng : numpy Generator, optional
        Needed when ``angle_sigma_rad > 0``.
    angle_sigma_rad : float
        Standard deviation of Gaussian head-angle noise, rad.
    visible : array_like of bool, shape (M, N), optional
        Which receiver sees which transmitter (default: all where the fan reaches).
    t0_s : float
        Time of the sync that opens the revolution (all transmitters), s.

    Returns
    -------
    Hits, in time order.
    """
    x_g = pose.apply(body.positions_bcs_mm)
    th = true_head_angles(network, x_g)
    M, N = len(body), len(network)
    vis = np.ones((M, N), bool) if visible is None else np.asarray(visible, bool)
    ok = ~np.isnan(th) & vis[:, :, None]
    m, k, i = np.nonzero(ok)
    theta = th[m, k, i]
    if angle_sigma_rad > 0:
        theta = np.mod(theta + rng.normal(0.0, angle_sigma_rad, len(theta)), TWO_PI)
    period = np.array([tx.period_s for tx in network])[k]
    times = t0_s + theta / TWO_PI * period
    order = np.argsort(times, kind="stable")
    return Hits(
        times[order],
        m[order],
        k[order],
        i[order],
        theta[order],
        np.full(len(order), t0_s),
        period[order],
        body.receiver_ids,
        network.ids,
    )


def static_events(
    network: Network,
    body: Body,
    pose: Pose,
    duration_s: float,
    rng: np.random.Generator,
    angle_sigma_rad: float = 0.0,
    speed_wander_rev_min: float = 0.0,
    drop_probability: float = 0.0,
    visible=None,
) -> tuple[EventTable, Hits]:
    """Raw sync and plane events of a static body over ``duration_s``, and the truth hits.

    Each transmitter starts at a random phase; each revolution ``j`` has its own
    constant speed (nominal + uniform wander of up to ``speed_wander_rev_min``
    rev/min), so the spec's angle rule recovers the head angles exactly when
    ``angle_sigma_rad = 0``.  Every receiver that a transmitter reaches records
    its syncs; plane hits are dropped at random with ``drop_probability``.

    Returns
    -------
    events : EventTable
        Time-ordered rows, as the events file of the spec would give them.
    truth : Hits
        The kept hits with their true (noise-free) head angles and revolution data.
    """
    x_g = pose.apply(body.positions_bcs_mm)
    th = true_head_angles(network, x_g)
    M, N = len(body), len(network)
    vis = np.ones((M, N), bool) if visible is None else np.asarray(visible, bool)
    times, rxs, txs, kinds = [], [], [], []
    h_t, h_m, h_k, h_i, h_th, h_s, h_p = [], [], [], [], [], [], []
    for k, tx in enumerate(network):
        n_rev = int(np.ceil(duration_s * tx.speed_rev_s)) + 2
        speeds = tx.speed_rev_s + rng.uniform(-1, 1, n_rev) * speed_wander_rev_min / 60.0
        periods = 1.0 / speeds
        syncs = -rng.uniform(0, periods[0]) + np.concatenate([[0.0], np.cumsum(periods[:-1])])
        keep = (syncs >= 0) & (syncs < duration_s)
        syncs, periods = syncs[keep], periods[keep]
        for m in range(M):
            if not vis[m, k] or np.all(np.isnan(th[m, k])):
                continue
            times.append(syncs)
            rxs.append(np.full(len(syncs), m))
            txs.append(np.full(len(syncs), k))
            kinds.append(np.full(len(syncs), KIND_SYNC))
            for i in range(2):
                if np.isnan(th[m, k, i]):
                    continue
                theta_true = np.full(len(syncs), th[m, k, i])
                theta = theta_true
                if angle_sigma_rad > 0:
                    theta = np.mod(theta + rng.normal(0, angle_sigma_rad, len(syncs)), TWO_PI)
                t_hit = syncs + theta / TWO_PI * periods
                kept = (rng.uniform(size=len(syncs)) >= drop_probability) & (t_hit < duration_s)
                times.append(t_hit[kept])
                rxs.append(np.full(kept.sum(), m))
                txs.append(np.full(kept.sum(), k))
                kinds.append(np.full(kept.sum(), KIND_PLANE1 if i == 0 else KIND_PLANE2))
                h_t.append(t_hit[kept])
                h_m.append(np.full(kept.sum(), m))
                h_k.append(np.full(kept.sum(), k))
                h_i.append(np.full(kept.sum(), i))
                h_th.append(theta_true[kept])
                h_s.append(syncs[kept])
                h_p.append(periods[kept])
    events = EventTable(*_time_sorted([times, rxs, txs, kinds]), body.receiver_ids, network.ids)
    columns = [h_t, h_m, h_k, h_i, h_th, h_s, h_p]
    truth = Hits(*_time_sorted(columns), body.receiver_ids, network.ids)
    return events, truth


def _time_sorted(columns):
    """Concatenate each column's pieces and sort all rows by the first column (time)."""
    arrays = [np.concatenate(pieces) for pieces in columns]
    order = np.argsort(arrays[0], kind="stable")
    return [a[order] for a in arrays]
