"""Scores of a vision measurement against the truth, from the documented files.

Reads a poses file and the matching truth file with the ``dockpose.io``
readers (the interface under test) and gives per-frame errors and per-case
statistics: share measured, position / angle errors, RMS(error) / RMS(sd) per
axis, 95 % interval coverage, worst sd-normalised error and confident-wrong
frames (``ok`` with an axis more than :data:`WRONG_SD` of its sd off).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from dockpose.io.poses_csv import read_poses, read_truth

SD_COLUMNS = ("std_x_mm", "std_y_mm", "std_z_mm", "std_rx_deg", "std_ry_deg", "std_rz_deg")
WRONG_SD = 5.0
Z95 = 1.959964


@dataclass
class FrameScores:
    """Per-frame scores of one poses file, shape (N,) or (N, 6).

    Attributes
    ----------
    status : list of str
    error : ndarray (N, 6)
        Measured minus true ``x, y, z`` (mm) and ``rx, ry, rz`` (deg, wrapped); NaN
        where not measured.
    sd : ndarray (N, 6)
        Reported standard deviations (same units); NaN where absent.
    position_mm, angle_deg : ndarray (N,)
        Translation error norm and rotation error angle; NaN where not measured.
    """

    status: list
    error: np.ndarray
    sd: np.ndarray
    position_mm: np.ndarray
    angle_deg: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return np.array([s == "ok" for s in self.status], dtype=bool)

    @property
    def z(self) -> np.ndarray:
        """``|error| / sd`` per axis, (N, 6)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.abs(self.error) / self.sd

    @classmethod
    def concat(cls, parts) -> FrameScores:
        parts = list(parts)
        return cls(
            [s for p in parts for s in p.status],
            np.concatenate([p.error for p in parts]).reshape(-1, 6),
            np.concatenate([p.sd for p in parts]).reshape(-1, 6),
            np.concatenate([p.position_mm for p in parts]),
            np.concatenate([p.angle_deg for p in parts]),
        )


def score_files(poses_path, truth_path) -> FrameScores:
    """Scores of a poses file against a truth file (frames must match, in order)."""
    poses = read_poses(poses_path)
    truth = read_truth(truth_path)
    if poses.frames is None or truth.frames is None or list(poses.frames) != list(truth.frames):
        raise ValueError(f"{poses_path}: frames differ from those of {truth_path}")
    true_rows = truth.xyz_euler_deg
    e = poses.xyz_euler_deg - true_rows
    e[:, 3:] = (e[:, 3:] + 180.0) % 360.0 - 180.0
    n = len(e)
    sd = np.stack(
        [np.asarray(poses.extra.get(c, np.full(n, np.nan)), dtype=float) for c in SD_COLUMNS],
        axis=1,
    ).reshape(n, 6)
    ang = np.full(n, np.nan)
    measured = np.all(np.isfinite(poses.xyz_euler_deg), axis=1)
    for k in np.nonzero(measured)[0]:
        Rm = Rotation.from_euler("ZYX", poses.xyz_euler_deg[k, 3:][::-1], degrees=True)
        Rt = Rotation.from_euler("ZYX", true_rows[k, 3:][::-1], degrees=True)
        ang[k] = np.degrees((Rm * Rt.inv()).magnitude())
    status = [str(x) for x in poses.status]
    return FrameScores(status, e, sd, np.linalg.norm(e[:, :3], axis=1), ang)


def summarise(s: FrameScores) -> dict:
    """Statistics of a set of frames (see the module docstring); keys as the table's columns."""
    ok = s.ok
    res = {"n": len(s.status), "ok": int(ok.sum()), "status": Counter(s.status)}
    if ok.any():
        eo, so, z = s.error[ok], s.sd[ok], s.z[ok]
        res.update(
            pos_rms=float(np.sqrt(np.mean(s.position_mm[ok] ** 2))),
            pos_max=float(s.position_mm[ok].max()),
            ang_rms=float(np.sqrt(np.mean(s.angle_deg[ok] ** 2))),
            ang_max=float(s.angle_deg[ok].max()),
            ratio=np.sqrt(np.mean(eo**2, axis=0)) / np.sqrt(np.mean(so**2, axis=0)),
            cover=np.mean(z <= Z95, axis=0),
            zmax=float(np.nanmax(z)),
            wrong=int(np.sum(~np.all(z <= WRONG_SD, axis=1))),
        )
    return res
