"""The poses file of the wMPS pipeline: one writer for every sync mode.

Columns: the spec's seven (``time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg``),
``status``, then :data:`WMPS_POSE_COLUMNS`: the quaternion, the quality of the
node (residual RMS, constraints used and rejected, receivers and transmitters
among them, chi-square statistic against the noise model and its degrees of
freedom, the variance factor the covariance was scaled by), the standard
deviations of the pose in the file's units, and the velocities (empty unless
the mode estimates them).  A row whose status is not ``ok`` keeps its time,
status and quality counts, with empty pose fields.
"""

from __future__ import annotations

import numpy as np

from dockpose.io.poses_csv import write_poses
from dockpose.io.tum import write_tum

WMPS_POSE_COLUMNS = (
    "qw",
    "qx",
    "qy",
    "qz",
    "rms_mm",
    "n_constraints",
    "n_rejected",
    "n_receivers",
    "n_transmitters",
    "chi2",
    "dof",
    "noise_scale",
    "sd_x_mm",
    "sd_y_mm",
    "sd_z_mm",
    "sd_rx_deg",
    "sd_ry_deg",
    "sd_rz_deg",
    "vx_mm_s",
    "vy_mm_s",
    "vz_mm_s",
    "wx_rad_s",
    "wy_rad_s",
    "wz_rad_s",
)


def wmps_pose_columns(poses) -> dict[str, np.ndarray]:
    """The columns ``WMPS_POSE_COLUMNS`` of a :class:`~dockpose.wmps.pipeline.MeasuredPoses`."""
    ok = poses.ok
    q = poses.quat_wxyz()
    sd = poses.std_xyz_mm_euler_rad()
    sd[:, 3:] = np.rad2deg(sd[:, 3:])
    sd[~ok] = np.nan
    cols = {name: q[:, j] for j, name in enumerate(("qw", "qx", "qy", "qz"))}
    cols["rms_mm"] = poses.residual_rms_mm
    cols["n_constraints"] = poses.n_used
    cols["n_rejected"] = poses.n_rejected
    cols["n_receivers"] = poses.n_receivers
    cols["n_transmitters"] = poses.n_transmitters
    cols["chi2"] = poses.chi2
    cols["dof"] = poses.dof
    cols["noise_scale"] = np.where(ok, poses.scale_applied, np.nan)
    for j, name in enumerate(("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")):
        cols["sd_" + name] = sd[:, j]
    for j, name in enumerate(("vx_mm_s", "vy_mm_s", "vz_mm_s")):
        cols[name] = poses.v_mm_s[:, j]
    for j, name in enumerate(("wx_rad_s", "wy_rad_s", "wz_rad_s")):
        cols[name] = poses.omega_rad_s[:, j]
    return cols


def write_wmps_poses(path, poses, tum_path=None) -> None:
    """Write a :class:`~dockpose.wmps.pipeline.MeasuredPoses` as a poses CSV (and TUM).

    Parameters
    ----------
    path : str or Path
        The poses CSV (module docstring).
    poses : MeasuredPoses
    tum_path : str or Path, optional
        Also a TUM trajectory (s, m, quaternion) of the ok rows.
    """
    status = [s.value for s in poses.status]
    write_poses(path, poses.times_s, poses.xyz_euler_deg(), status, extra=wmps_pose_columns(poses))
    if tum_path:
        write_tum(tum_path, poses.times_s, poses.t_mm, poses.quat_wxyz(), ok=poses.ok)


PAIR_COLUMNS = (
    "receiver",
    "transmitter",
    "hits",
    "hits_removed",
    "constraints_used",
    "constraints_rejected",
    "rejected_share",
    "rms_z",
)


def write_pair_diagnostics(path, pairs) -> None:
    """Per receiver-transmitter account of a run (:class:`~dockpose.wmps.pipeline.PairDiagnostics`).

    One row per pair with any hit: hits offered and removed by the hit filter,
    constraints used and rejected by the gate, the rejected share and the RMS
    normalised residual of the used constraints (about 1 for a healthy pair).
    """
    from dockpose.io.common import open_text

    share = pairs.rejected_share()
    with np.errstate(invalid="ignore", divide="ignore"):
        rms_z = np.sqrt(pairs.sum_z2_used / pairs.rows_used)
    with open_text(path, "w") as f:
        f.write(",".join(PAIR_COLUMNS) + "\n")
        for m, rid in enumerate(pairs.receiver_ids):
            for k, tid in enumerate(pairs.transmitter_ids):
                if pairs.hits[m, k] == 0:
                    continue
                vals = [
                    rid,
                    tid,
                    str(int(pairs.hits[m, k])),
                    str(int(pairs.hits_removed[m, k])),
                    str(int(pairs.rows_used[m, k])),
                    str(int(pairs.rows_rejected[m, k])),
                    "" if np.isnan(share[m, k]) else f"{share[m, k]:.4f}",
                    "" if not np.isfinite(rms_z[m, k]) else f"{rms_z[m, k]:.4f}",
                ]
                f.write(",".join(vals) + "\n")
