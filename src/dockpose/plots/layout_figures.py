"""Figures of wMPS network design: coverage and accuracy heat maps, layouts.

Each function writes one PNG (matplotlib, Agg) and returns its path.  A
multi-layer grid (``--box``) is shown as its worst layer per (x, y) column:
the fewest transmitters and the largest uncertainty over z.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dockpose.io.common import output_dir  # noqa: E402
from dockpose.plots.figure_file import save_figure  # noqa: E402
from dockpose.wmps.layout import AccuracyMap  # noqa: E402
from dockpose.wmps.network import Network  # noqa: E402


def _columns(amap: AccuracyMap, values, worst: str) -> np.ndarray:
    v = np.asarray(values, dtype=float).reshape(amap.shape)
    return v.min(axis=0) if worst == "min" else v.max(axis=0)


def _draw_transmitters(ax, network: Network, scale: float) -> None:
    for tx in network:
        x, y = tx.p_lcs_in_gcs_mm[:2] / scale
        ax.plot(x, y, marker="^", ms=8, mfc="white", mec="black", ls="none")
        ax.annotate(tx.id, (x, y), xytext=(4, 4), textcoords="offset points", fontsize=7)


def _heat(ax, amap, grid, network, cmap, vmin, vmax, label, title, discrete=False):
    xs, ys, _ = amap.axes
    scale = 1000.0
    extent = [xs[0] / scale, xs[-1] / scale, ys[0] / scale, ys[-1] / scale]
    cm = plt.get_cmap(cmap, int(vmax - vmin + 1) if discrete else None)
    cm = cm.with_extremes(bad="0.75", over="black")
    im = ax.imshow(
        np.ma.masked_invalid(grid),
        origin="lower",
        extent=extent,
        cmap=cm,
        vmin=vmin - (0.5 if discrete else 0.0),
        vmax=vmax + (0.5 if discrete else 0.0),
        aspect="equal",
        interpolation="nearest",
    )
    cb = plt.colorbar(im, ax=ax, shrink=0.85, extend="neither" if discrete else "max")
    cb.set_label(label)
    _draw_transmitters(ax, network, scale)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)


def plot_coverage(amap: AccuracyMap, network: Network, path, title="") -> Path:
    """Number of transmitters reaching a receiver (fewest over z)."""
    fig, ax = plt.subplots(figsize=(7, 4.6), dpi=90)
    grid = _columns(amap, amap.n_tx, "min")
    vmax = max(4, int(np.nanmax(grid)) if grid.size else 4)
    _heat(ax, amap, grid, network, "viridis", 0, vmax, "transmitters", title or "Coverage", True)
    fig.tight_layout()
    return save_figure(fig, path, dpi=None)


def plot_sigma(
    amap: AccuracyMap,
    network: Network,
    values,
    path,
    label: str,
    title: str,
    vmax: float | None = None,
) -> Path:
    """Heat map of an uncertainty (largest over z); grey = not determined,
    black = above the colour range."""
    fig, ax = plt.subplots(figsize=(7, 4.6), dpi=90)
    grid = _columns(amap, np.where(np.isfinite(values), values, np.nan), "max")
    fin = grid[np.isfinite(grid)]
    if vmax is None:
        vmax = float(np.percentile(fin, 95)) if fin.size else 1.0
    _heat(ax, amap, grid, network, "turbo", 0.0, vmax, label, title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=None)


def plot_layouts(networks: dict, area_mm, path, title="Transmitter layouts") -> Path:
    """Plan view of one or more layouts (name -> Network) over the area."""
    fig, ax = plt.subplots(figsize=(7, 5), dpi=90)
    x0, x1, y0, y1 = (v / 1000.0 for v in area_mm)
    ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="0.4", ls="--"))
    markers = ["^", "o", "s", "D"]
    for j, (name, net) in enumerate(networks.items()):
        xy = np.array([t.p_lcs_in_gcs_mm[:2] for t in net]) / 1000.0
        ax.plot(xy[:, 0], xy[:, 1], markers[j % 4], ms=8, label=name, mfc="none", mew=1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=None)


def write_map_figures(
    amap: AccuracyMap, network: Network, out_dir, point_vmax_mm: float | None = 0.3
) -> list[Path]:
    """All heat maps of an :class:`AccuracyMap` into ``out_dir``.

    Files: ``coverage.png``, ``point_sigma.png`` and, with a body,
    ``pose_position_sigma.png``, ``pose_orientation_sigma.png``.
    """
    out = output_dir(out_dir)
    sig = np.rad2deg(amap.angle_sigma_rad) * 3600.0
    paths = [plot_coverage(amap, network, out / "coverage.png", "Transmitters reaching a receiver")]
    paths.append(
        plot_sigma(
            amap,
            network,
            amap.point_sigma_mm,
            out / "point_sigma.png",
            "RSS 3-D sigma (mm)",
            f"Single receiver, predicted 3-D sigma ({sig:g} arcsec angle noise)",
            point_vmax_mm,
        )
    )
    if amap.pose_pos_sigma_mm is not None:
        paths.append(
            plot_sigma(
                amap,
                network,
                amap.pose_pos_sigma_mm,
                out / "pose_position_sigma.png",
                "RSS position sigma (mm)",
                "Body pose: predicted position sigma",
            )
        )
        paths.append(
            plot_sigma(
                amap,
                network,
                np.rad2deg(amap.pose_rot_sigma_rad),
                out / "pose_orientation_sigma.png",
                "RSS orientation sigma (deg)",
                "Body pose: predicted orientation sigma",
            )
        )
    return paths
