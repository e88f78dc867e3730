"""Shared test helpers: domain asserts, seeded RNGs, the CLI runner and vision test cases."""

from __future__ import annotations

import os

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")


def assert_pose_close(estimate, truth, atol_mm=1e-6, atol_deg=1e-7, msg=""):
    """Assert two :class:`dockpose.geometry.Pose` agree in translation (mm) and angle (deg)."""
    from dockpose.geometry.transforms import pose_error

    dt_mm, dang_rad = pose_error(estimate, truth)
    dang_deg = np.rad2deg(dang_rad)
    assert dt_mm <= atol_mm and dang_deg <= atol_deg, (
        f"{msg} pose differs: |dt| = {dt_mm:.3g} mm (tol {atol_mm:g}), "
        f"angle = {dang_deg:.3g} deg (tol {atol_deg:g})"
    )


@pytest.fixture
def rng():
    """A seeded generator: every test that draws random numbers is repeatable."""
    return np.random.default_rng(20180228)


def run_cli(argv, capsys):
    """Run ``dockpose`` in-process; returns (exit code, stdout, stderr)."""
    from dockpose.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def half_paper_camera():
    """The paper's camera at half its resolution (1024 x 1024 px, same field of view).

    Vision tests use it: a quarter of the pixels to render and measure, and not the
    built-in default, so nothing depends on the default by accident.
    """
    from dockpose.vision.camera import Camera

    f_px = 0.5 * 8.0 / 0.0055
    return Camera(1024, 1024, [[f_px, 0, 511.5], [0, f_px, 511.5], [0, 0, 1]])


def table3_case(group=1, i=7):
    """Pose ``i`` of Table 3 group ``group``: ``(A2A_home, P2A)`` as commanded."""
    from dockpose.vision.grid import A2A_home_from_P2A, table3_grid

    P2A = table3_grid([group])[i][1]
    return A2A_home_from_P2A(P2A), P2A


def lit_bars(bars, field, size=160, bg=20.0, fg=200.0, ss=8, blur=0.8):
    """A float32 image (size, size) of bright bars on a dark ground, both lit by ``field``.

    Parameters
    ----------
    bars : sequence of (theta_rad, c_lo_px, c_hi_px)
        Each bar is the strip ``c_lo < u cos(theta) + v sin(theta) < c_hi`` (pixel
        centres at integers), its cover integrated over ``ss x ss`` sub-pixels.
    field : callable (u_px, v_px) -> ndarray
        The relative light at each pixel (1: the nominal levels ``bg`` and ``fg``).
    blur : float
        Gaussian blur sigma of the optics, px.
    """
    import cv2

    off = (np.arange(ss) + 0.5) / ss - 0.5
    g = np.arange(size)
    u = (g[None, :, None, None] + off[None, None, None, :]).repeat(size, 0)
    v = (g[:, None, None, None] + off[None, None, :, None]).repeat(size, 1)
    cover = np.zeros((size, size))
    for theta, c_lo, c_hi in bars:
        d = np.cos(theta) * u + np.sin(theta) * v
        cover = np.maximum(cover, ((d > c_lo) & (d < c_hi)).mean(axis=(2, 3)))
    uc, vc = np.meshgrid(g.astype(float), g.astype(float))
    img = (field(uc, vc) * (bg + (fg - bg) * cover)).astype(np.float32)
    return cv2.GaussianBlur(img, (0, 0), blur)


def bar_edge_guesses(bars, centre_px=(80.0, 80.0), half_length_px=30.0, error_px=0.1):
    """Each bar's two edges as the edge fit's first guess, and their true offsets.

    Returns ``(normals (E, 2), offsets_px (E,), ranges_px (E, 2), truth_px (E,))``,
    ``E = 2 len(bars)``: each edge's unit normal, its offset guessed ``error_px``
    off, the range along it centred on ``centre_px``.
    """
    normals, offsets, ranges, truth = [], [], [], []
    for theta, c_lo, c_hi in bars:
        n = np.array([np.cos(theta), np.sin(theta)])
        tc = np.asarray(centre_px) @ np.array([-n[1], n[0]])
        for c in (c_lo, c_hi):
            normals.append(n)
            offsets.append(c + error_px)
            ranges.append([tc - half_length_px, tc + half_length_px])
            truth.append(c)
    return np.array(normals), np.array(offsets), np.array(ranges), np.array(truth)
