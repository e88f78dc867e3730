"""Shared test helpers: domain asserts and seeded RNGs."""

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
