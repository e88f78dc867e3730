"""Figures of paper 000's experiments (fig. 10, the speed sweep, fig. 12), as PNG.

Matplotlib with the Agg backend; every function writes one file and returns its path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dockpose.evaluate import AXES, AXIS_LABELS  # noqa: E402
from dockpose.plots.figure_file import save_figure  # noqa: E402

_AX = AXES
# the paper's panel letters before the evaluation's axis labels
_TITLE = {ax: f"({'abcdef'[i]}) {AXIS_LABELS[ax]}" for i, ax in enumerate(AXES)}
_STYLE = {
    "none": dict(marker="D", ms=3, lw=0.6, color="tab:red"),
    "lagrange1": dict(marker="*", ms=4, lw=0.6, color="tab:blue"),
    "lagrange2": dict(marker="*", ms=4, lw=0.6, color="tab:cyan"),
    "motion": dict(lw=1.0, color="tab:green"),
}


def fig10_error_curves(path, curves: dict, title: str) -> Path:
    """Paper fig. 10: per-axis error against time, one curve per mode.

    Parameters
    ----------
    path : str or Path
    curves : dict label -> (times_s (K,), d_rxryrz_deg (K, 3), d_xyz_mm (K, 3))
    title : str
    """
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for j, ax_name in enumerate(_AX):
        ax = axes.flat[j]
        for label, (t, dang, dxyz) in curves.items():
            e = dang[:, j] if j < 3 else dxyz[:, j - 3]
            style = _STYLE.get(label.split("-")[0], dict(lw=0.8))
            ax.plot(t, e, label=label, markevery=max(1, len(t) // 60), **style)
        ax.set_title(_TITLE[ax_name], fontsize=10)
        ax.grid(alpha=0.3)
        if j >= 3:
            ax.set_xlabel("time (s)")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def speed_sweep_figure(path, speeds_mm_s, labels, pos_rmse_mm, ang_rmse_deg, static_pos) -> Path:
    """Dynamic error against speed per mode (paper section 4: linear in speed).

    Parameters
    ----------
    speeds_mm_s : ndarray, shape (S,)
    labels : list of str, length L
    pos_rmse_mm, ang_rmse_deg : ndarray, shape (S, L)
    static_pos : ndarray, shape (L,)
        Static total position RMSE per mode (dashed levels).
    """
    v = np.asarray(speeds_mm_s) / 1000.0
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.6))
    for k, lab in enumerate(labels):
        style = _STYLE.get(lab.split("-")[0], {})
        style = {kk: vv for kk, vv in style.items() if kk != "markevery"}
        style.setdefault("marker", "o")
        a1.plot(v, pos_rmse_mm[:, k], label=lab, **style)
        a1.axhline(static_pos[k], color=style.get("color", "k"), ls=":", lw=0.8)
        a2.plot(v, ang_rmse_deg[:, k], label=lab, **style)
    a1.set_xlabel("AGV speed (m/s)")
    a1.set_ylabel("total position RMSE (mm)")
    a1.set_title("position error vs speed (dotted: static)")
    a2.set_xlabel("AGV speed (m/s)")
    a2.set_ylabel("orientation RMSE (deg)")
    a2.set_title("orientation error vs speed")
    for a in (a1, a2):
        a.set_yscale("log")  # none is ~100x the others
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def fig12_docking(path, times_s, rxryrz_deg, xy_mm, true_xy_mm, target_xy_mm, dock_xy=None):
    """Paper fig. 12: (a) measured orientation against time, (b) trajectory in X-Y.

    Parameters
    ----------
    times_s : ndarray, shape (K,)
    rxryrz_deg : ndarray, shape (K, 3)
        Measured orientation (of the tracker relative to the target), deg.
    xy_mm : ndarray, shape (K, 2)
        Measured tracker position (GCS X, Y), mm.
    true_xy_mm : ndarray, shape (K, 2)
    target_xy_mm : ndarray, shape (2,)
    dock_xy : ndarray, shape (2,), optional
        Where the docking command was issued.
    """
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.8))
    for j, name in enumerate(("rx", "ry", "rz")):
        a1.plot(times_s, rxryrz_deg[:, j], lw=0.8, label=name)
    a1.set_xlabel("time (s)")
    a1.set_ylabel("angle (deg)")
    a1.set_title("(a) orientation of the tracker relative to the target")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    a2.plot(true_xy_mm[:, 0], true_xy_mm[:, 1], color="0.6", lw=3, label="true")
    a2.plot(xy_mm[:, 0], xy_mm[:, 1], color="tab:blue", lw=0.8, label="measured")
    a2.plot(*target_xy_mm, "r*", ms=12, label="target")
    if dock_xy is not None:
        a2.plot(*dock_xy, "kx", ms=9, label="docking command")
    a2.set_xlim(0, 40000)
    a2.set_ylim(0, 30000)
    a2.set_aspect("equal")
    a2.set_xlabel("X (mm)")
    a2.set_ylabel("Y (mm)")
    a2.set_title("(b) trajectory of the tracker (GCS, 40 m x 30 m platform)")
    a2.grid(alpha=0.3)
    a2.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def coverage_figure(path, bins_s, counts, receiver_ids) -> Path:
    """Transmitters seen by each receiver against time (docking coverage).

    Parameters
    ----------
    bins_s : ndarray, shape (B,)
        Start of each time bin, s.
    counts : ndarray, shape (B, M), int
        Distinct transmitters whose hits a receiver recorded in the bin.
    receiver_ids : sequence of str, length M
    """
    fig, ax = plt.subplots(figsize=(10, 3.6))
    for m, rid in enumerate(receiver_ids):
        ax.step(bins_s, counts[:, m] + 0.04 * (m - len(receiver_ids) / 2), where="post", label=rid)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("transmitters seen")
    ax.set_title("coverage: transmitters seen per receiver (1 s bins)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=len(receiver_ids))
    fig.tight_layout()
    return save_figure(fig, path)
