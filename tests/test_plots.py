"""Figures show what they claim: panels, titles, axis labels and the data series given.

Each figure function builds a matplotlib figure, saves it and closes it; the
tests keep the figure (``plt.close`` is recorded instead) and read it back.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from dockpose.errors import InputError
from dockpose.plots import layout_figures, vision_figures, wmps_figures


@pytest.fixture
def closed(monkeypatch):
    """Figures passed to plt.close, kept open for inspection."""
    figs = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    yield figs
    monkeypatch.undo()
    for f in figs:
        plt.close(f)


def _png(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000


def test_fig10_has_six_panels_with_one_curve_per_mode(tmp_path, closed, rng):
    t = np.linspace(0, 10, 201)
    curves = {
        lab: (t, rng.normal(0, s, (201, 3)), rng.normal(0, 10 * s, (201, 3)))
        for lab, s in (("none", 0.05), ("motion", 0.001))
    }
    p = wmps_figures.fig10_error_curves(tmp_path / "f" / "fig10.png", curves, "Paper 000 fig. 10")
    _png(p)
    fig = closed[-1]
    axes = fig.axes
    assert len(axes) == 6
    assert [a.get_title() for a in axes][:3] == [
        "(a) Orientation in X (deg)",
        "(b) Orientation in Y (deg)",
        "(c) Orientation in Z (deg)",
    ]
    assert fig._suptitle.get_text() == "Paper 000 fig. 10"
    for j, ax in enumerate(axes):
        lines = ax.get_lines()
        assert [ln.get_label() for ln in lines] == ["none", "motion"]
        for ln, (_, dang, dxyz) in zip(lines, curves.values(), strict=True):
            np.testing.assert_array_equal(ln.get_xdata(), t)
            np.testing.assert_array_equal(ln.get_ydata(), dang[:, j] if j < 3 else dxyz[:, j - 3])
    assert axes[3].get_xlabel() == "time (s)"


def test_speed_sweep_is_log_with_static_levels(tmp_path, closed):
    v = np.array([50.0, 200.0, 1000.0])
    pos = np.array([[0.5, 0.02], [2.0, 0.03], [10.0, 0.05]])
    ang = pos / 100
    wmps_figures.speed_sweep_figure(
        tmp_path / "s.png", v, ["none", "motion"], pos, ang, [0.01, 0.01]
    )
    a1, a2 = closed[-1].axes
    assert a1.get_yscale() == "log" and a1.get_ylabel() == "total position RMSE (mm)"
    data = [ln for ln in a1.get_lines() if ln.get_label() in ("none", "motion")]
    np.testing.assert_allclose(data[0].get_xdata(), v / 1000)
    np.testing.assert_allclose(data[1].get_ydata(), pos[:, 1])
    # two dotted static levels (horizontal lines) besides the two curves
    assert len(a1.get_lines()) == 4


def test_fig12_trajectory_and_docking_mark(tmp_path, closed):
    t = np.linspace(0, 60, 50)
    xy = np.column_stack([39000 - 600 * t, 15000 + 0 * t])
    wmps_figures.fig12_docking(
        tmp_path / "d.png", t, np.zeros((50, 3)), xy, xy, np.array([1000.0, 15000]), xy[-1]
    )
    a1, a2 = closed[-1].axes
    assert [ln.get_label() for ln in a1.get_lines()] == ["rx", "ry", "rz"]
    labels = [ln.get_label() for ln in a2.get_lines()]
    assert labels == ["true", "measured", "target", "docking command"]
    assert a2.get_xlim() == (0, 40000)


def test_fig11_one_series_per_group_and_paper_range_in_titles(tmp_path, closed, rng):
    groups = np.repeat([1, 2, 3], 5)
    errors = rng.normal(0, 0.01, (15, 6))
    errors[4] = np.nan
    ranges = [(-0.1, 0.1)] * 6
    vision_figures.fig11_errors(tmp_path / "v.png", groups, errors, ranges, "fig 11")
    axes = closed[-1].axes
    assert len(axes) == 6
    assert axes[0].get_ylabel() == "E_X (mm)" and axes[1].get_ylabel() == "E_Rx (deg)"
    assert "paper 001 fig. 11: [-0.1, +0.1]" == axes[0].get_title()
    lines = axes[0].get_lines()
    assert [ln.get_label() for ln in lines] == ["group 1", "group 2", "group 3"]
    assert len(lines[0].get_ydata()) == 4  # the NaN row is not drawn
    np.testing.assert_array_equal(lines[1].get_ydata(), errors[5:10, 0])


def test_noise_sweep_and_layout_figures(tmp_path, closed):
    std = np.arange(18, dtype=float).reshape(3, 6) / 100
    vision_figures.noise_sweep_figure(tmp_path / "n.png", ["a", "b", "c"], std, [1, 1, 0.5])
    a1, a2 = closed[-1].axes
    assert [t.get_text() for t in a1.get_xticklabels()] == ["a", "b", "c"]
    np.testing.assert_allclose(a2.get_lines()[2].get_ydata(), std[:, 5])
    assert "50%" in [t.get_text() for t in a1.texts]
    from dockpose.configs import config_path
    from dockpose.io.wmps_files import read_network

    net = read_network(config_path("wmps/accuracy_8x8_network.yaml"))
    layout_figures.plot_layouts({"a": net}, (0, 8000, 0, 8000), tmp_path / "l.png")
    ax = closed[-1].axes[0]
    (ln,) = ax.get_lines()
    np.testing.assert_allclose(
        np.column_stack([ln.get_xdata(), ln.get_ydata()]),
        np.array([t.p_lcs_in_gcs_mm[:2] for t in net]) / 1000,
    )


def test_unwritable_figure_is_one_line(tmp_path, closed):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="cannot write"):
        vision_figures.noise_sweep_figure(tmp_path / "file" / "n.png", ["a"], np.zeros((1, 6)))
