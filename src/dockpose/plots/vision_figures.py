"""Figures of the vision experiment: paper 001 fig. 11 and the noise sweep (PNG, Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dockpose.plots.figure_file import save_figure  # noqa: E402

#: fig. 11 panel order (a)-(f): E_X, E_Rx, E_Y, E_Ry, E_Z, E_Rz
_PANELS = (
    (0, "E_X (mm)"),
    (3, "E_Rx (deg)"),
    (1, "E_Y (mm)"),
    (4, "E_Ry (deg)"),
    (2, "E_Z (mm)"),
    (5, "E_Rz (deg)"),
)


def fig11_errors(path, groups, errors, paper_ranges=None, title: str | None = None) -> Path:
    """Measurement errors per group, laid out as paper 001 fig. 11.

    Parameters
    ----------
    path : path-like
        PNG to write.
    groups : array_like of int, shape (N,)
        Table 3 group of each frame.
    errors : ndarray, shape (N, 6)
        ``measured - true`` (x, y, z mm, rx, ry, rz deg); NaN rows are skipped.
    paper_ranges : sequence of 6 (lo, hi), optional
        The paper's error ranges per axis (x, y, z, rx, ry, rz), given in each
        panel's title (the axes are scaled to the errors plotted).
    title : str, optional

    Returns
    -------
    Path
    """
    groups = np.asarray(groups, dtype=int)
    errors = np.asarray(errors, dtype=float).reshape(-1, 6)
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), constrained_layout=True)
    ug = sorted(set(groups.tolist()))
    for ax, (j, label) in zip(axes.flat, _PANELS, strict=True):
        x0 = 0
        for g in ug:
            e = errors[groups == g, j]
            e = e[np.isfinite(e)]
            xs = x0 + np.arange(len(e))
            ax.plot(xs, e, ".", ms=2.5, label=f"group {g}")
            x0 += max(len(e), 1)
        if paper_ranges is not None:
            # the paper's range is stated, not drawn: it would hide ours (much smaller)
            lo, hi = paper_ranges[j]
            ax.set_title(f"paper 001 fig. 11: [{lo:+g}, {hi:+g}]", fontsize=9)
        ax.set_ylabel(label)
        ax.set_xlabel("frame (groups 1-8 in turn)")
        ax.grid(True, lw=0.3)
    axes.flat[0].legend(fontsize=7, ncol=4, markerscale=3)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def noise_sweep_figure(path, labels, std, measured_share=None) -> Path:
    """Error size (RMS or 1 sigma) per axis against the sweep level.

    Parameters
    ----------
    path : path-like
    labels : sequence of str, shape (L,)
    std : ndarray, shape (L, 6)
        RMS (or standard deviation) of the errors (x, y, z mm, rx, ry, rz deg).
    measured_share : array_like, shape (L,), optional
        Share of frames measured, annotated above the bars.

    Returns
    -------
    Path
    """
    std = np.asarray(std, dtype=float).reshape(-1, 6)
    x = np.arange(len(labels))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    for j, name in enumerate(("x", "y", "z")):
        a1.plot(x, std[:, j], "o-", label=f"E_{name}")
    for j, name in enumerate(("rx", "ry", "rz")):
        a2.plot(x, std[:, 3 + j], "o-", label=f"E_{name}")
    a1.set_ylabel("position error RMS (mm)")
    a2.set_ylabel("attitude error RMS (deg)")
    for a in (a1, a2):
        a.set_xticks(x)
        a.set_xticklabels(labels, rotation=30, ha="right", fontsize=8)
        a.grid(True, lw=0.3)
        a.legend(fontsize=8)
    if measured_share is not None:
        for xi, s in zip(x, measured_share, strict=True):
            a1.annotate(
                f"{100 * s:.0f}%", (xi, a1.get_ylim()[1]), fontsize=7, ha="center", va="top"
            )
    return save_figure(fig, path)
