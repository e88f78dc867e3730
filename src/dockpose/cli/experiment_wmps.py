"""``dockpose experiment accuracy|docking``: paper 000's two experiments (5.1, 5.2)."""

from __future__ import annotations

import click


@click.command("accuracy")
@click.option("--out", "out_dir", default="out/accuracy", show_default=True, help="Output folder.")
@click.option("--seed", default=1, show_default=True, help="Seed of every random draw.")
@click.option("--duration", default=60.0, show_default=True, help="Main run length, s.")
@click.option("--speed", default=0.2, show_default=True, help="AGV speed, m/s.")
@click.option(
    "--sweep/--no-sweep", default=True, show_default=True, help="Run the 0.05-2 m/s speed sweep."
)
@click.option("--wide", is_flag=True, help="One wide table per kind (else tables fit 100 columns).")
def accuracy(out_dir, seed, duration, speed, sweep, wide):
    """Paper 000 5.1: 8 m x 8 m field, four floor transmitters, AGV, reference instrument."""
    from dockpose.cli.progress import stage, summary_line
    from dockpose.errors import InputError
    from dockpose.experiments.accuracy import (
        DEFAULT_MODE,
        accuracy_work,
        format_accuracy,
        run_accuracy,
        save_accuracy_outputs,
    )

    if duration < 2.0:
        raise InputError("must be at least 2 s (0.5 s margins at both ends)", key="--duration")
    if not speed > 0:
        raise InputError("must be positive", key="--speed")
    speeds = (50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0) if sweep else None
    with stage("measuring", accuracy_work(speeds), "mode runs") as advance:
        result = run_accuracy(
            seed=seed,
            duration_s=duration,
            speed_mm_s=speed * 1000.0,
            sweep_speeds_mm_s=speeds,
            progress=advance,
        )
    click.echo(format_accuracy(result, width=None if wide else 100))
    for p in save_accuracy_outputs(result, out_dir):
        click.echo(f"wrote {p}")
    main = result.modes[DEFAULT_MODE]
    click.echo(
        summary_line(
            f"epochs ({DEFAULT_MODE})",
            main.series.status,
            result.seconds,
            f"position RMSE {main.summary_truth.position_rmse_mm:.4f} mm against the truth",
        )
    )


@click.command("docking")
@click.option("--out", "out_dir", default="out/docking", show_default=True, help="Output folder.")
@click.option("--seed", default=1, show_default=True, help="Seed of every random draw.")
@click.option(
    "--start-distance",
    default=39.5,
    show_default=True,
    help="Initial tracker-target distance, m (the platform fits 39.5; shorter for quick checks).",
)
@click.option("--causal/--smoothing", default=True, show_default=True, help="Real-time path.")
def docking(out_dir, seed, start_distance, causal):
    """Paper 000 5.2: 40 m approach under the ten roof transmitters, docking at 0.45 m."""
    from dockpose.cli.progress import stage, summary_line
    from dockpose.errors import InputError
    from dockpose.experiments.docking import (
        docking_work,
        format_docking,
        run_docking,
        save_docking_outputs,
    )

    if not 1.0 <= start_distance <= 40.0:
        raise InputError("must lie in 1..40 m", key="--start-distance")
    with stage("simulating and measuring", docking_work(causal), "steps") as advance:
        result = run_docking(
            seed=seed, start_distance_mm=start_distance * 1000.0, causal=causal, progress=advance
        )
    click.echo(format_docking(result))
    for p in save_docking_outputs(result, out_dir):
        click.echo(f"wrote {p}")
    click.echo(summary_line(f"epochs ({result.primary})", result.series[result.primary].status))
