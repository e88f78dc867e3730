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


def write_motion_poses(hits, network, body, nodes, out_path, latency_s=None, tum_path=None) -> str:
    """``wmps solve --sync motion``: pose + twist per node, written as a poses CSV.

    ``latency_s`` None is smoothing (window centred on the node); a number is the
    causal path with that look-ahead.  ``tum_path``: also a TUM trajectory.
    Returns the one-line summary.
    """
    import numpy as np

    from dockpose.geometry.rotations import euler_zyx_from_R, quat_wxyz_from_R
    from dockpose.io.poses_csv import write_poses
    from dockpose.wmps.motion import SyncSettings, measure_synced

    st = SyncSettings.default(causal=latency_s is not None, latency_s=latency_s or 0.0)
    s = measure_synced(hits, network, body, nodes, st)
    ok = s.ok
    X = np.full((len(nodes), 6), np.nan)
    q = np.full((len(nodes), 4), np.nan)
    if ok.any():
        X[ok, :3] = s.t_mm[ok]
        X[ok, 3:] = np.rad2deg(euler_zyx_from_R(s.R[ok])).reshape(-1, 3)
        q[ok] = quat_wxyz_from_R(s.R[ok]).reshape(-1, 4)
    sd = s.sd_user()
    extra = {"qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]}
    extra["rms_mm"] = s.residual_rms_mm
    extra["n_constraints"] = s.n_constraints
    extra["n_receivers"] = s.n_receivers
    extra["n_transmitters"] = s.n_transmitters
    for j, name in enumerate(("x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg")):
        extra["sd_" + name] = sd[:, j]
    for j, name in enumerate(("vx_mm_s", "vy_mm_s", "vz_mm_s")):
        extra[name] = np.where(ok, s.v_mm_s[:, j], np.nan)
    for j, name in enumerate(("wx_rad_s", "wy_rad_s", "wz_rad_s")):
        extra[name] = np.where(ok, s.omega_rad_s[:, j], np.nan)
    write_poses(out_path, nodes, X, s.status, extra=extra)
    if tum_path:
        from dockpose.io.tum import write_tum

        write_tum(tum_path, nodes, s.t_mm, q, ok=ok)
    lat = "smoothing" if latency_s is None else f"causal latency {latency_s:g} s"
    return (
        f"solved {int(ok.sum())}/{len(nodes)} epochs; sync motion ({st.model}, window "
        f"{st.window_s:g} s, {lat}, largest look-ahead used {s.max_lookahead_s:.4f} s); "
        f"wrote {out_path}"
    )
