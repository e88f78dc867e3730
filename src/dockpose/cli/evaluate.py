"""``dockpose evaluate``: compare a poses file with a truth file (paper 000 Table 2)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click
import numpy as np

from dockpose.errors import InputError


def _json_safe(value):
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _lever_text(arm, position_only: bool, digits: int) -> str:
    def vec(v, sd):
        if not np.all(np.isfinite(sd)):
            return "(" + ", ".join(f"{x:.{digits}f}" for x in v) + ")"
        return (
            "("
            + ", ".join(f"{x:.{digits}f} +- {s:.{digits}f}" for x, s in zip(v, sd, strict=True))
            + ")"
        )

    what = "position-only reference" if position_only else "reference point on the true pose"
    fitted = " (fitted)" if arm.estimated else ""
    return (
        f"{what}: orientation not evaluated; lever arm (BCS, mm){fitted} "
        f"{vec(arm.lever_bcs_mm, arm.sd_lever_mm)}, offset (mm) "
        f"{vec(arm.offset_gcs_mm, arm.sd_offset_mm)}, point RMS {arm.rms_mm:.{digits}f} mm"
    )


@click.command("evaluate")
@click.option(
    "--truth",
    "truth_path",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Truth CSV (time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg); rx/ry/rz empty in every "
    "row for a position-only reference (a motion-capture marker).",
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
@click.option(
    "--lever-mm",
    "lever_mm",
    type=float,
    nargs=3,
    default=None,
    help="Reference point in the body frame (BCS), mm: the truth is compared at "
    "R @ lever + t (e.g. a marker away from the body origin).",
)
@click.option(
    "--estimate-lever",
    is_flag=True,
    help="Fit the lever arm and a fixed offset of the reference frame by least squares "
    "(needs attitude changes about two axes); printed with their sds.",
)
@click.option(
    "--estimate-offset",
    is_flag=True,
    help="Fit only a fixed offset of the reference frame (with --lever-mm or the origin).",
)
@click.option("--digits", type=click.IntRange(1, 12), default=4, show_default=True)
def evaluate(
    truth_path: Path,
    poses_path: Path,
    json_path: Path | None,
    errors_path: Path | None,
    lever_mm,
    estimate_lever: bool,
    estimate_offset: bool,
    digits: int,
):
    """Errors of measured poses against the truth interpolated to their times.

    Prints per axis the max, min and mean error (estimate - truth; orientation
    in degrees as the wrapped difference of rx, ry, rz; position in mm), RMSE
    and standard deviation, the total position RMSE, and how many poses were
    evaluated, unsolved, or outside the truth's time span.

    A truth without attitude (rx/ry/rz empty), or any of --lever-mm,
    --estimate-lever, --estimate-offset, compares one point: the measured
    pose's image of the lever arm against the reference point (orientation is
    then not evaluated).
    """
    from dockpose.cli.progress import summary_line
    from dockpose.evaluate import evaluate_poses, format_summary, point_errors, summarize
    from dockpose.geometry.series import PoseSeries
    from dockpose.io.common import writing
    from dockpose.io.poses_csv import read_poses, read_reference, write_pose_errors

    ref_t, ref_xyz, ref_euler = read_reference(truth_path)
    poses = read_poses(poses_path)
    if estimate_lever and lever_mm:
        raise InputError("give --lever-mm or --estimate-lever, not both", key="--lever-mm")
    arm = None
    if ref_euler is None or lever_mm or estimate_lever or estimate_offset:
        ref_points = ref_xyz
        if ref_euler is not None:  # a full truth: the reference point rides on the true pose
            truth = PoseSeries.from_xyz_euler_deg(ref_t, np.column_stack([ref_xyz, ref_euler]))
            lever = np.zeros(3) if not lever_mm else np.asarray(lever_mm, float)
            ref_points = truth.t_mm + truth.R @ lever
        try:
            errors, arm = point_errors(
                poses.times_s,
                poses.xyz_euler_deg,
                poses.ok,
                ref_t,
                ref_points,
                lever_bcs_mm=lever_mm or None,
                estimate_lever=estimate_lever,
                estimate_offset=estimate_offset,
            )
        except ValueError as exc:
            msg = str(exc).removeprefix("point_errors: ")
            raise InputError(msg, source=str(poses_path)) from None
        summary = summarize(errors)
    else:
        truth = PoseSeries.from_xyz_euler_deg(ref_t, np.column_stack([ref_xyz, ref_euler]))
        errors, summary = evaluate_poses(poses.times_s, poses.xyz_euler_deg, poses.ok, truth)
    if summary.n_evaluated == 0:
        raise InputError(
            f"no measured pose to evaluate: {summary.n_unsolved} unsolved, "
            f"{summary.n_outside} outside the truth's time span "
            f"{ref_t[0]:.6f}..{ref_t[-1]:.6f} s",
            source=str(poses_path),
        )
    click.echo(f"truth: {truth_path}")
    click.echo(f"poses: {poses_path}")
    click.echo(format_summary(summary, digits=digits))
    if arm is not None:
        click.echo(_lever_text(arm, ref_euler is None, digits))
    written = []
    if json_path is not None:
        out = _json_safe(summary.to_dict())
        if arm is not None:
            out["lever_arm"] = _json_safe(
                {
                    "lever_bcs_mm": arm.lever_bcs_mm.tolist(),
                    "offset_gcs_mm": arm.offset_gcs_mm.tolist(),
                    "estimated": arm.estimated,
                    "sd_lever_mm": arm.sd_lever_mm.tolist(),
                    "sd_offset_mm": arm.sd_offset_mm.tolist(),
                    "rms_mm": arm.rms_mm,
                }
            )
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
