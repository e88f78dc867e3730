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
