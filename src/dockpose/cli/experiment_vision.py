"""``dockpose experiment vision``: paper 001's 8 groups x 243 poses, rendered and measured."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import click


def _parse_groups(text: str) -> tuple[int, ...]:
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise click.BadParameter(f"not a group list: {text!r}", param_hint="--groups") from None
    if not out or any(g < 1 or g > 8 for g in out):
        raise click.BadParameter("groups are 1..8, e.g. 1-8 or 1,3,5", param_hint="--groups")
    return tuple(sorted(set(out)))


def _json_safe(v):
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


@click.command("vision")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("out/experiment_vision"),
    show_default=True,
    help="Folder for the poses, truth, summary and figures.",
)
@click.option("--groups", default="1-8", show_default=True, help="Table 3 groups, e.g. 1-8 or 1,4.")
@click.option("--limit", type=int, default=None, help="At most N poses per group (evenly spread).")
@click.option("--seed", type=int, default=1, show_default=True)
@click.option(
    "--sweep-frames",
    type=int,
    default=16,
    show_default=True,
    help="Frames per noise-sweep level (0: no sweep).",
)
@click.option("--quiet", is_flag=True)
def vision(out_dir, groups, limit, seed, sweep_frames, quiet):
    """Render the Table 3 poses and measure them; compare with paper fig. 11."""
    from dockpose.cli.progress import compile_note, stage, summary_line
    from dockpose.experiments.vision_experiment import (
        PAPER_RATE_HZ,
        VisionExperimentConfig,
        experiment_frames,
        run_vision_experiment,
    )
    from dockpose.io.common import output_dir, writing

    if limit is not None and limit < 1:
        raise click.BadParameter("must be >= 1", param_hint="--limit")
    if sweep_frames < 0:
        raise click.BadParameter("must be >= 0", param_hint="--sweep-frames")
    config = VisionExperimentConfig(groups=_parse_groups(groups), limit=limit, seed=seed)
    n = len(experiment_frames(config))
    t_start = time.perf_counter()
    note = compile_note("vision")
    with stage("rendering and measuring", n, "frames", quiet, first_note=note) as advance:
        res = run_vision_experiment(config, progress=advance)
    output_dir(out_dir)
    status = _write_results(out_dir, res)
    table = res.group_table()
    n_ok = int(res.ok.sum())
    rate = n / res.measure_time_s if res.measure_time_s > 0 else float("nan")
    summary = _summary(n, n_ok, rate, table)
    if not quiet:
        click.echo(
            f"{n_ok}/{n} frames measured; measurement {rate:.1f} frames/s (wall, "
            f"this machine; paper {PAPER_RATE_HZ} Hz)"
        )
        _print_ranges(table)
    if sweep_frames:
        summary["noise_sweep"] = _noise_sweep(config, sweep_frames, out_dir, quiet)
    with writing(out_dir / "summary.json") as path:
        path.write_text(json.dumps(_json_safe(summary), indent=2))
    click.echo(
        summary_line(
            "frames measured",
            status,
            time.perf_counter() - t_start,
            f"wrote {out_dir}/poses.csv, truth.csv, summary.json, figures",
        )
    )


def _write_results(out_dir, res) -> list:
    """truth.csv, poses.csv and the fig. 11 figure of a run; returns the frame statuses."""
    from dockpose.experiments.vision_experiment import AXES, PAPER_RANGES, PAPER_RATE_HZ
    from dockpose.io.poses_csv import write_poses, write_truth
    from dockpose.plots.vision_figures import fig11_errors
    from dockpose.vision.measure import measurement_columns

    ids = [f.frame for f in res.frames]
    times = [0.0 + i / PAPER_RATE_HZ for i in range(len(ids))]
    write_truth(out_dir / "truth.csv", times, [f.P2A_true for f in res.frames], frames=ids)
    poses, status, extra = measurement_columns(res.measurements)
    extra = {"group": [f.group for f in res.frames], **extra}
    write_poses(out_dir / "poses.csv", times, poses, status, extra=extra, frames=ids)
    fig11_errors(
        out_dir / "fig11_errors.png",
        res.groups,
        res.errors,
        [PAPER_RANGES[a] for a in AXES],
        "Measurement errors (measured - true P2A) per Table 3 group",
    )
    return status


def _summary(n, n_ok, rate, table) -> dict:
    """The run's summary.json content (without the noise sweep)."""
    from dockpose.experiments.vision_experiment import PAPER_RANGES, PAPER_RATE_HZ

    return {
        "frames": n,
        "measured": n_ok,
        "measured_share": n_ok / max(n, 1),
        "measure_rate_hz_wall": rate,
        "paper_rate_hz": PAPER_RATE_HZ,
        "paper_ranges": PAPER_RANGES,
        "groups": table,
    }


def _print_ranges(table) -> None:
    """The error ranges over all groups against paper fig. 11, then per group."""
    from dockpose.experiments.vision_experiment import AXES, PAPER_RANGES

    click.echo("error ranges over all groups [min, max] (ours | paper fig. 11):")
    allrow = table[-1]
    for a in AXES:
        lo, hi = allrow[a]["min"], allrow[a]["max"]
        plo, phi = PAPER_RANGES[a]
        click.echo(f"  E_{a:7s} [{lo:+8.3f}, {hi:+8.3f}]   | [{plo:+.2f}, {phi:+.2f}]")
    for axes in (AXES[:3], AXES[3:]):  # two tables of three axes: each fits 100 columns
        click.echo("per group [min, max]:")
        click.echo("  group  n_ok/n  " + "  ".join(f"{a:>17s}" for a in axes))
        for row in table[:-1]:
            cells = "  ".join(f"[{row[a]['min']:+7.3f},{row[a]['max']:+7.3f}]" for a in axes)
            click.echo(f"  {row['group']:>5}  {row['measured']:>3}/{row['frames']:<3}  {cells}")


def _noise_sweep(config, sweep_frames, out_dir, quiet) -> list[dict]:
    """Run the noise and blur sweep, draw its figure, print it; its summary rows."""
    from dockpose.cli.progress import stage
    from dockpose.experiments.vision_experiment import AXES, BLUR_LEVELS, NOISE_LEVELS, noise_sweep
    from dockpose.plots.vision_figures import noise_sweep_figure

    levels = NOISE_LEVELS + BLUR_LEVELS
    with stage("noise sweep", sweep_frames * len(levels), "frames", quiet) as advance:
        rows = noise_sweep(config, sweep_frames, levels, progress=advance)
    noise_sweep_figure(
        out_dir / "noise_sweep.png",
        [r.label for r in rows],
        [r.rms for r in rows],
        [r.measured / max(r.frames, 1) for r in rows],
    )
    if not quiet:
        click.echo("noise sweep: RMS error per axis (x y z mm, rx ry rz deg)")
        for r in rows:
            cells = " ".join(f"{v:8.4f}" for v in r.rms)
            click.echo(f"  {r.label:12s} {r.measured:>3}/{r.frames:<3} {cells}")
    return [
        {
            "label": r.label,
            "read_noise_e": r.read_noise_e,
            "full_well_e": r.full_well_e,
            "blur_sigma_px": r.blur_sigma_px,
            "frames": r.frames,
            "measured": r.measured,
            "std": dict(zip(AXES, map(float, r.std), strict=True)),
            "rms": dict(zip(AXES, map(float, r.rms), strict=True)),
            "max_abs": dict(zip(AXES, map(float, r.max_abs), strict=True)),
        }
        for r in rows
    ]
