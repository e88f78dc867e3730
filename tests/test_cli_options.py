"""Every CLI choice option offers exactly the values of the enum the solver takes.

The CLI modules name their choices as literals (so that ``--help`` stays fast and
does not import the solvers); this test keeps them equal to the enums, which are
the one place an option's values are defined.
"""

from __future__ import annotations

import click
import numpy as np
import pytest

from dockpose.cli.main import cli
from dockpose.vision.measure import BiasCorrection, MeasureParams, SeedSource
from dockpose.vision.pnp import PnPRefine, solve_pnp
from dockpose.wmps.layout import LayoutObjective, LayoutProblem, layout_objective_from
from dockpose.wmps.pipeline import NoiseScale, RefineMethod
from dockpose.wmps.sync import SyncMode
from dockpose.wmps.transmitter import CoverageModel, MountKind, Transmitter


def _option(path: str, name: str) -> click.Option:
    ctx = click.Context(cli)
    cmd = cli
    for part in path.split():
        cmd = cmd.get_command(ctx, part)
        assert cmd is not None, f"no command {path!r}"
    for p in cmd.params:
        if p.name == name:
            return p
    raise AssertionError(f"{path}: no option {name}")


@pytest.mark.parametrize(
    ("path", "name", "values"),
    [
        ("vision measure", "seed", {m.value for m in SeedSource}),
        ("vision measure", "bias_correction", {m.value for m in BiasCorrection}),
        ("layout optimise", "kind", {m.value for m in MountKind}),
        ("wmps solve", "sync", {m.value for m in SyncMode}),
        ("wmps solve", "noise_scale", {m.value for m in NoiseScale}),
        # the CLI offers the two refinements worth a user's choice; scipy is a test oracle
        ("wmps solve", "method", {RefineMethod.MANIFOLD.value, RefineMethod.PAPER.value}),
        ("wmps live", "sync", {SyncMode.MOTION.value, SyncMode.LAGRANGE1.value}),
    ],
)
def test_cli_choices_are_the_enum_values(path, name, values):
    opt = _option(path, name)
    assert isinstance(opt.type, click.Choice)
    assert set(opt.type.choices) == values


def test_measure_params_convert_strings_and_booleans_to_members():
    p = MeasureParams(seed="hough", bias_correction="none", pnp_refine=None)
    assert p.seed is SeedSource.HOUGH
    assert p.bias_correction is BiasCorrection.NONE
    assert p.pnp_refine is PnPRefine.NONE
    assert MeasureParams(bias_correction=True).bias_correction is BiasCorrection.ESTIMATE
    assert MeasureParams(bias_correction=False).bias_correction is BiasCorrection.NONE
    assert MeasureParams().bias_correction is BiasCorrection.COMMANDED


@pytest.mark.parametrize(
    ("kw", "field"),
    [({"seed": "canny"}, "seed"), ({"bias_correction": "yes"}, "bias_correction")],
)
def test_an_unknown_measure_option_names_its_field(kw, field):
    with pytest.raises(ValueError, match=f"MeasureParams.{field} must be one of"):
        MeasureParams(**kw)


def test_solve_pnp_rejects_an_unknown_refinement():
    with pytest.raises(ValueError, match="refine must be one of"):
        solve_pnp(np.zeros((4, 3)), np.zeros((4, 2)), refine="newton")


def test_mount_kind_and_objective_are_checked_where_they_enter():
    assert CoverageModel(kind="floor").kind is MountKind.FLOOR
    t = Transmitter("T1", 30.0, [[0, 1, 0, 0], [1, 0, 0, 0]], np.eye(3), [0, 0, 0], kind="roof")
    assert t.kind is MountKind.ROOF and t.coverage.kind is MountKind.ROOF
    assert LayoutProblem((0, 1, 0, 1), (0,), 2, kind="floor").kind is MountKind.FLOOR
    assert layout_objective_from("percentile") is LayoutObjective.PERCENTILE
    with pytest.raises(ValueError, match="mount kind must be one of roof, floor"):
        LayoutProblem((0, 1, 0, 1), (0,), 2, kind="wall")
    with pytest.raises(ValueError, match="objective must be one of worst, percentile"):
        layout_objective_from("mean")


def test_wmps_settings_name_a_wrong_option():
    from dockpose.wmps.pipeline import MeasureSettings

    with pytest.raises(ValueError, match="sync mode must be one of none, lagrange1, lagrange2"):
        MeasureSettings(mode="lagrange3")


def test_vision_precision_limits_and_ramp_switch_from_the_command_line():
    from dockpose.cli.vision_measure import _parse_max_sd

    assert _parse_max_sd("1.0,0.25") == (1.0, 0.25)
    for bad in ("0,0.1", "1", "a,b", "1,2,3"):
        with pytest.raises(click.BadParameter, match="--max-sd|MM,DEG"):
            _parse_max_sd(bad)
    opt = _option("vision measure", "no_ramp_correction")
    assert opt.is_flag
    assert MeasureParams(illumination_ramps=False).illumination_ramps is False
