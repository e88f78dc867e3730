"""Body-frame construction from laser-tracker measurements (paper 000, 3.1).

The receivers fixed on the body are measured by a laser tracker at S >= 2
(paper: four) positions ("stations") of the body.  The receivers' coordinates
in the body frame (BCS) follow from a bundle adjustment over all stations:

    unknowns   b_m (BCS, mm) for every receiver, and the pose body -> tracker
               (R_s, t_s) of every station s >= 2;
    residual   y_sm - (R_s b_m + t_s), whitened by the point's covariance.

Because every station is a rigid copy of the same body, this fits the
distance constraints (receiver-to-receiver distances) and the angle
constraints (the directions between receivers) of all stations together.

Datum (the 6 free degrees of the body frame)
-------------------------------------------
``"station1"`` (default, as the paper's Table 3): the BCS is the tracker frame
at the first station, i.e. ``R_1 = I, t_1 = 0``; the coordinates are what the
tracker would read at station 1, improved by the other stations.

``"triad:A,B,C"``: origin at receiver A, +X towards B, the X-Y plane through
C (C on the +Y side), +Z = X x Y.  The covariance is propagated to it.

Tracker noise model
-------------------
The tracker stands at the origin of its frame.  For a point at range r
(metres) the 1-sigma error along the line of sight is
``sigma0 + ppm * r`` (default 15 um + 6 um/m, the usual specification) and
across it ``angle_sigma * r`` with ``angle_sigma`` given in micro-radians; by
default the angle-equivalent noise equals the distance noise (``None``).  A
tracker file's ``sigma_mm`` column replaces the model for that point
(isotropic).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dockpose.errors import InputError, SolveError
from dockpose.geometry import Pose
from dockpose.wmps.body import Body


@dataclass(frozen=True)
class TrackerData:
    """Laser-tracker measurements of receivers at several body stations.

    Attributes
    ----------
    station_ids : tuple of str
        In order of first appearance.
    receiver_ids : tuple of str
        In order of first appearance.
    station_index, receiver_index : ndarray of int, shape (P,)
    points_tracker_mm : ndarray, shape (P, 3)
        Measured coordinates in the tracker frame, mm.
    sigma_mm : ndarray, shape (P,) or None
        Isotropic 1-sigma per point, mm, when the file gives it.
    """

    station_ids: tuple
    receiver_ids: tuple
    station_index: np.ndarray
    receiver_index: np.ndarray
    points_tracker_mm: np.ndarray
    sigma_mm: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.station_index)


@dataclass(frozen=True)
class TrackerNoise:
    """Laser-tracker 1-sigma noise (see the module docstring).

    Attributes
    ----------
    sigma0_mm : float
        Constant part of the line-of-sight sigma, mm (default 0.015).
    ppm_mm_per_m : float
        Range-proportional part, mm per metre of range (default 0.006).
    angle_sigma_urad : float or None
        Cross-line-of-sight sigma as an angle, micro-radians; None: the same
        as the line-of-sight sigma at that range.
    """

    sigma0_mm: float = 0.015
    ppm_mm_per_m: float = 0.006
    angle_sigma_urad: float | None = None

    def covariance(self, points_tracker_mm) -> np.ndarray:
        """Covariance of each measured point, shape (P, 3, 3), mm^2."""
        p = np.asarray(points_tracker_mm, dtype=float).reshape(-1, 3)
        r = np.linalg.norm(p, axis=1)
        u = p / np.where(r > 0, r, 1.0)[:, None]
        s_r = self.sigma0_mm + self.ppm_mm_per_m * r / 1000.0
        if self.angle_sigma_urad is None:
            s_l = s_r
        else:
            s_l = self.angle_sigma_urad * 1e-6 * r
        uu = u[:, :, None] * u[:, None, :]
        eye = np.eye(3)[None]
        return (s_r**2)[:, None, None] * uu + (s_l**2)[:, None, None] * (eye - uu)


def simulate_tracker(
    body: Body,
    station_poses: list[Pose],
    noise: TrackerNoise | None = None,
    rng: np.random.Generator | None = None,
    visible: np.ndarray | None = None,
    write_sigma: bool = False,
    add_noise: bool = True,
) -> TrackerData:
    """Tracker measurements of a body's receivers at several stations.

    Parameters
    ----------
    body : Body
        True receiver positions (BCS, mm).
    station_poses : list of Pose
        Body -> tracker pose of each station.
    noise : TrackerNoise, optional
        Default :class:`TrackerNoise`; the error of each point is drawn from
        its covariance.
    rng : numpy Generator, optional
    visible : ndarray of bool, shape (S, M), optional
        Which receivers the tracker measures at each station (default all).
    write_sigma : bool
        Also fill ``sigma_mm`` (the RMS per-axis sigma of each point).
    add_noise : bool
        False: exact coordinates (noise-free round trips).

    Returns
    -------
    TrackerData
        Station ids ``S1..``, the body's receiver ids.
    """
    noise = noise or TrackerNoise()
    rng = np.random.default_rng() if rng is None else rng
    S, M = len(station_poses), len(body)
    vis = np.ones((S, M), dtype=bool) if visible is None else np.asarray(visible, dtype=bool)
    si, ri, pts = [], [], []
    for s, pose in enumerate(station_poses):
        x = pose.apply(body.positions_bcs_mm)
        for m in range(M):
            if vis[s, m]:
                si.append(s)
                ri.append(m)
                pts.append(x[m])
    pts = np.array(pts)
    cov = noise.covariance(pts)
    noisy = pts.copy()
    if add_noise:
        L = np.linalg.cholesky(cov)
        noisy += np.einsum("pij,pj->pi", L, rng.standard_normal(pts.shape))
    sig = np.sqrt(np.einsum("pii->p", cov) / 3.0) if write_sigma else None
    return TrackerData(
        station_ids=tuple(f"S{s + 1}" for s in range(S)),
        receiver_ids=tuple(body.receiver_ids),
        station_index=np.array(si, dtype=int),
        receiver_index=np.array(ri, dtype=int),
        points_tracker_mm=noisy,
        sigma_mm=sig,
    )


def default_station_poses(n_stations: int = 4, rng: np.random.Generator | None = None):
    """Body stations like the paper's fig. 5: station 1 = identity, then turns
    about the vertical (tracker y) by about 90 deg each, with shifts of ~1 m and
    tilts of a few degrees.

    Returns
    -------
    list of Pose (body -> tracker)
    """
    rng = np.random.default_rng(0) if rng is None else rng
    poses = [Pose.identity()]
    for s in range(1, n_stations):
        rv = np.array([0.0, np.deg2rad(90.0 * s), 0.0]) + rng.normal(0.0, np.deg2rad(3.0), 3)
        t = rng.uniform(-1000.0, 1000.0, 3) * [1.0, 0.2, 1.0]
        poses.append(Pose(Rotation.from_rotvec(rv).as_matrix(), t))
    return poses


@dataclass
class BodyCalibration:
    """Result of :func:`calibrate_body`.

    Attributes
    ----------
    body : Body
        Receiver positions in the BCS (datum applied) with ``sigma_bcs_mm``
        (1-sigma per coordinate, mm).
    covariance_mm2 : ndarray, shape (3M, 3M)
        Full covariance of the receiver coordinates, ``[x1 y1 z1 x2 ...]``.
    station_poses : list of Pose
        Estimated body -> tracker pose of each station (in the datum's BCS).
    residuals_mm : ndarray, shape (P, 3)
        Measured minus fitted tracker points.
    chi2_per_dof : float
        Sum of squared whitened residuals / degrees of freedom (about 1 when
        the noise model is right).
    datum : str
    scaled : bool
        Whether the covariance was multiplied by ``chi2_per_dof``.
    """

    body: Body
    covariance_mm2: np.ndarray
    station_poses: list
    residuals_mm: np.ndarray
    chi2_per_dof: float
    datum: str
    scaled: bool


def _kabsch(a, b):
    """Pose P with b ~= P.apply(a) (least squares), a, b shape (n, 3)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    H = (a - ca).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return Pose(R, cb - R @ ca)


def _initial_values(data: TrackerData, source: str):
    S, M = len(data.station_ids), len(data.receiver_ids)
    meas = {}
    for p in range(len(data)):
        meas[(data.station_index[p], data.receiver_index[p])] = data.points_tracker_mm[p]
    b = np.full((M, 3), np.nan)
    for m in range(M):
        if (0, m) in meas:
            b[m] = meas[(0, m)]
    if np.sum(np.isfinite(b[:, 0])) < 3:
        raise InputError(
            f"station '{data.station_ids[0]}' must measure at least 3 receivers", source=source
        )
    poses = [Pose.identity()] + [None] * (S - 1)
    pending = list(range(1, S))
    while pending:
        progress = False
        for s in list(pending):
            common = [m for m in range(M) if (s, m) in meas and np.isfinite(b[m, 0])]
            if len(common) < 3:
                continue
            P = _kabsch(b[common], np.array([meas[(s, m)] for m in common]))
            poses[s] = P
            for m in range(M):
                if (s, m) in meas and not np.isfinite(b[m, 0]):
                    b[m] = P.inverse().apply(meas[(s, m)])
            pending.remove(s)
            progress = True
        if not progress:
            bad = ", ".join(data.station_ids[s] for s in pending)
            raise InputError(
                f"station(s) {bad} share fewer than 3 receivers with the others", source=source
            )
    return b, poses


def _whiteners(data: TrackerData, noise: TrackerNoise) -> np.ndarray:
    if data.sigma_mm is not None:
        cov = (data.sigma_mm**2)[:, None, None] * np.eye(3)[None]
    else:
        cov = noise.covariance(data.points_tracker_mm)
    # W with W^T W = cov^-1: W = L^-1 for cov = L L^T
    L = np.linalg.cholesky(cov)
    return np.linalg.inv(L)


def _parse_datum(datum: str, receiver_ids, source):
    if datum == "station1":
        return None
    if datum.startswith("triad:"):
        ids = [v.strip() for v in datum[len("triad:") :].split(",")]
        if len(ids) != 3 or len(set(ids)) != 3:
            raise InputError(f"datum {datum!r}: give three different receiver ids", key="datum")
        idx = []
        for rid in ids:
            if rid not in receiver_ids:
                raise InputError(f"datum {datum!r}: unknown receiver '{rid}'", source=source)
            idx.append(receiver_ids.index(rid))
        return idx
    raise InputError(f"unknown datum {datum!r} (station1 or triad:A,B,C)", key="datum")


def triad_pose(b_mm, idx) -> Pose:
    """BCS(station 1) -> triad frame for receivers ``idx = (A, B, C)`` of ``b``."""
    a, bb, c = (np.asarray(b_mm)[i] for i in idx)
    ex = bb - a
    ex = ex / np.linalg.norm(ex)
    ez = np.cross(ex, c - a)
    nz = np.linalg.norm(ez)
    if nz < 1e-9 * np.linalg.norm(c - a):
        raise SolveError("datum triad receivers are collinear")
    ez = ez / nz
    ey = np.cross(ez, ex)
    R_old2new = np.stack([ex, ey, ez])  # rows: new axes in old coordinates
    return Pose(R_old2new, -R_old2new @ a)


class _BodyProblem:
    """The least-squares problem of a body calibration.

    Unknowns: the receivers in the body frame (3 per receiver, mm), then the
    pose of every station after the first as a left increment ``(omega rad,
    dt mm)`` of its initial value (station 1 is the datum).  Rows: the tracker
    points, whitened by their noise (``W`` per point).
    """

    def __init__(self, data, W, poses0):
        self.si, self.ri = data.station_index, data.receiver_index
        self.y, self.W = data.points_tracker_mm, W
        self.R0 = np.stack([p.R for p in poses0])
        self.t0 = np.stack([p.t_mm for p in poses0])
        self.S, self.M = len(data.station_ids), len(data.receiver_ids)
        self.n_b = 3 * self.M
        self.n_par = self.n_b + 6 * (self.S - 1)

    def unpack(self, x):
        """Receivers (M, 3) mm and station rotations (S, 3, 3) and translations (S, 3) mm."""
        b = x[: self.n_b].reshape(self.M, 3)
        R, t = self.R0.copy(), self.t0.copy()
        if self.S > 1:
            q = x[self.n_b :].reshape(self.S - 1, 6)
            R[1:] = Rotation.from_rotvec(q[:, :3]).as_matrix() @ self.R0[1:]
            t[1:] = self.t0[1:] + q[:, 3:]
        return b, R, t

    def predicted(self, b, R, t):
        """Each tracker point as the model predicts it, (P, 3) mm."""
        return np.einsum("pij,pj->pi", R[self.si], b[self.ri]) + t[self.si]

    def residuals(self, x):
        b, R, t = self.unpack(x)
        return np.einsum("pij,pj->pi", self.W, self.predicted(b, R, t) - self.y).ravel()

    def jacobian(self, x):
        b, R, _ = self.unpack(x)
        si, ri, W, n_b = self.si, self.ri, self.W, self.n_b
        rb = np.einsum("pij,pj->pi", R[si], b[ri])
        P = len(si)
        J = np.zeros((P, 3, self.n_par))
        for p in range(P):
            J[p, :, 3 * ri[p] : 3 * ri[p] + 3] = W[p] @ R[si[p]]
            if si[p] > 0:
                c = n_b + 6 * (si[p] - 1)
                r = rb[p]
                skew = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
                J[p, :, c : c + 3] = -W[p] @ skew
                J[p, :, c + 3 : c + 6] = W[p]
        return J.reshape(3 * P, self.n_par)


def _in_triad_datum(b, cov_b, station_poses, triad):
    """Receivers, their covariance and the station poses in the frame of a receiver triad.

    The covariance goes through the numerical Jacobian of the whole map (the
    triad frame moves with the receivers that define it).
    """
    M = len(b)
    T = triad_pose(b, triad)

    def transformed(bflat):
        bb = bflat.reshape(M, 3)
        return triad_pose(bb, triad).apply(bb).ravel()

    n_b = 3 * M
    G = np.zeros((n_b, n_b))
    h = 1e-4
    for j in range(n_b):
        e = np.zeros(n_b)
        e[j] = h
        G[:, j] = (transformed(b.ravel() + e) - transformed(b.ravel() - e)) / (2 * h)
    Tinv = T.inverse()
    return T.apply(b), G @ cov_b @ G.T, [P_s @ Tinv for P_s in station_poses]


def calibrate_body(
    data: TrackerData,
    noise: TrackerNoise | None = None,
    datum: str = "station1",
    scale_by_residuals: bool = False,
    source: str = "tracker data",
) -> BodyCalibration:
    """Receiver coordinates in the body frame from tracker data (bundle adjustment).

    Parameters
    ----------
    data : TrackerData
        At least 2 stations; every station shares >= 3 receivers with the
        stations before it (the first station measures >= 3).
    noise : TrackerNoise, optional
        Weights of points without a ``sigma_mm`` (default :class:`TrackerNoise`).
    datum : str
        ``"station1"`` or ``"triad:A,B,C"`` (module docstring).
    scale_by_residuals : bool
        Multiply the covariance by the a-posteriori variance factor.
    source : str
        Name of the data for error messages.

    Returns
    -------
    BodyCalibration
    """
    noise = noise or TrackerNoise()
    S, M = len(data.station_ids), len(data.receiver_ids)
    if S < 2:
        raise InputError("need at least 2 stations", source=source)
    triad = _parse_datum(datum, list(data.receiver_ids), source)
    b0, poses0 = _initial_values(data, source)
    problem = _BodyProblem(data, _whiteners(data, noise), poses0)
    x0 = np.concatenate([b0.ravel(), np.zeros(6 * (S - 1))])
    dof = 3 * len(data) - problem.n_par
    if dof < 0:
        raise InputError(
            f"too few measurements: {3 * len(data)} coordinates for {problem.n_par} unknowns",
            source=source,
        )
    res = least_squares(
        problem.residuals, x0, jac=problem.jacobian, method="lm", xtol=1e-15, ftol=1e-15,
        gtol=1e-15,
    )  # fmt: skip
    J = problem.jacobian(res.x)
    try:
        cov_all = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        raise SolveError("body calibration is singular (degenerate station poses?)") from None
    chi2 = float(res.fun @ res.fun)
    chi2_dof = chi2 / dof if dof > 0 else float("nan")
    scaled = bool(scale_by_residuals and dof > 0)
    if scaled:
        cov_all = cov_all * chi2_dof
    b, R, t = problem.unpack(res.x)
    cov_b = cov_all[: problem.n_b, : problem.n_b]
    pred = problem.predicted(b, R, t)
    station_poses = [Pose(R[s], t[s]) for s in range(S)]
    if triad is not None:
        b, cov_b, station_poses = _in_triad_datum(b, cov_b, station_poses, triad)
    sig = np.sqrt(np.clip(np.diag(cov_b), 0.0, None)).reshape(M, 3)
    return BodyCalibration(
        body=Body(data.receiver_ids, b, sig),
        covariance_mm2=cov_b,
        station_poses=station_poses,
        residuals_mm=data.points_tracker_mm - pred,
        chi2_per_dof=chi2_dof,
        datum=datum,
        scaled=scaled,
    )
