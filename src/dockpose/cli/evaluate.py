"""``dockpose evaluate``: compare a poses file with a truth file (paper 000 Table 2)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from dockpose.errors import InputError


def _json_safe(value):
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@click.command("evaluate")
@click.option(
    "--truth",
    "truth_path",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Truth CSV (time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg).",
)
@click.option(
    "--poses",
    "poses_path",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Poses CSV written by a solver (same first seven columns; optional status).",
)
@click.option(
    "--json",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write the summary as JSON here.",
)
@click.option(
    "--errors",
    "errors_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write the per-pose errors (estimate - truth) as CSV here.",
)
@click.option("--digits", type=click.IntRange(1, 12), default=4, show_default=True)
def evaluate(
    truth_path: Path,
    poses_path: Path,
    json_path: Path | None,
    errors_path: Path | None,
    digits: int,
):
    """Errors of measured poses against the truth interpolated to their times.

    Prints per axis the max, min and mean error (estimate - truth; orientation
    in degrees as the wrapped difference of rx, ry, rz; position in mm), RMSE
    and standard deviation, the total position RMSE, and how many poses were
    evaluated, unsolved, or outside the truth's time span.
    """
    from dockpose.cli.progress import summary_line
    from dockpose.evaluate import evaluate_poses, format_summary
    from dockpose.io.common import writing
    from dockpose.io.poses_csv import read_poses, read_truth, write_pose_errors

    truth = read_truth(truth_path).series()
    poses = read_poses(poses_path)
    errors, summary = evaluate_poses(poses.times_s, poses.xyz_euler_deg, poses.ok, truth)
    if summary.n_evaluated == 0:
        raise InputError(
            f"no measured pose to evaluate: {summary.n_unsolved} unsolved, "
            f"{summary.n_outside} outside the truth's time span "
            f"{truth.times_s[0]:.6f}..{truth.times_s[-1]:.6f} s",
            source=str(poses_path),
        )
    click.echo(f"truth: {truth_path}")
    click.echo(f"poses: {poses_path}")
    click.echo(format_summary(summary, digits=digits))
    written = []
    if json_path is not None:
        out = _json_safe(summary.to_dict())
        out["truth"] = str(truth_path)
        out["poses"] = str(poses_path)
        with writing(json_path) as path:
            path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        written.append(str(json_path))
    if errors_path is not None:
        write_pose_errors(errors_path, errors.times_s, errors.d_xyz_mm, errors.d_rxryrz_deg)
        written.append(str(errors_path))
    extra = f"{summary.n_evaluated} evaluated, position RMSE {summary.position_rmse_mm:.4g} mm"
    if written:
        extra += "; wrote " + ", ".join(written)
    click.echo(summary_line("poses", poses.status, extra=extra))
