"""``dockpose wmps simulate``: raw sync/plane events of a simulated wMPS network."""

from __future__ import annotations

import shutil
from pathlib import Path

import click
import numpy as np

from dockpose.configs import config_path
from dockpose.errors import InputError

DEFAULT_NETWORK = "wmps/accuracy_8x8_network.yaml"
DEFAULT_BODY = "wmps/agv_body.yaml"


def parse_pose(text: str):
    """``"x,y,z,rx,ry,rz"`` (mm, deg, ``R = Rz Ry Rx``) -> Pose; InputError naming --pose."""
    from dockpose.geometry.transforms import Pose

    parts = [p.strip() for p in text.split(",")]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        values = None
    if values is None or len(values) != 6 or not np.all(np.isfinite(values)):
        raise InputError(
            f"expected 6 comma-separated numbers 'x,y,z,rx,ry,rz' (mm, deg), got '{text}'",
            key="--pose",
        )
    return Pose.from_xyz_euler_deg(values)


@click.command("simulate")
@click.option(
    "--network",
    "network_path",
    type=click.Path(dir_okay=False),
    default=None,
    help=f"Network YAML (default: built-in {DEFAULT_NETWORK}).",
)
@click.option(
    "--body",
    "body_path",
    type=click.Path(dir_okay=False),
    default=None,
    help=f"Body YAML (default: built-in {DEFAULT_BODY}).",
)
@click.option(
    "--pose",
    "pose_text",
    default=None,
    help='Static body pose "x,y,z,rx,ry,rz" (mm, deg; R = Rz Ry Rx).',
)
@click.option(
    "--path",
    "path_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Truth-format CSV of body poses, interpolated smoothly.",
)
@click.option(
    "--duration",
    type=click.FloatRange(min=0, min_open=True),
    default=2.0,
    show_default=True,
    help="Recording length, s.",
)
@click.option(
    "--start", type=float, default=None, help="Start time, s (default 0, or the path's first time)."
)
@click.option("--seed", type=int, default=1, show_default=True, help="Random seed.")
@click.option("--no-noise", is_flag=True, help="Exact data (phases stay random).")
@click.option(
    "--angle-noise-arcsec",
    type=click.FloatRange(min=0),
    default=2.0,
    show_default=True,
    help="1-sigma hit angle noise, arcsec.",
)
@click.option(
    "--sync-jitter-ns",
    type=click.FloatRange(min=0),
    default=10.0,
    show_default=True,
    help="1-sigma sync time jitter, ns.",
)
@click.option(
    "--dropout",
    type=click.FloatRange(0, 1),
    default=0.001,
    show_default=True,
    help="Probability that a plane hit is lost.",
)
@click.option(
    "--speed-wander-rpm",
    type=click.FloatRange(min=0),
    default=1.0,
    show_default=True,
    help="Head speed wander bound, rev/min.",
)
@click.option(
    "--truth-rate-hz",
    type=click.FloatRange(min=0, min_open=True),
    default=100.0,
    show_default=True,
    help="Truth sample rate.",
)
@click.option(
    "--truth-at-events", is_flag=True, help="Sample the truth at every distinct event time instead."
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["csv", "parquet"]),
    default="csv",
    show_default=True,
    help="Events file format.",
)
@click.option(
    "--out", "out_dir", type=click.Path(file_okay=False), required=True, help="Output directory."
)
def simulate(
    network_path,
    body_path,
    pose_text,
    path_file,
    duration,
    start,
    seed,
    no_noise,
    angle_noise_arcsec,
    sync_jitter_ns,
    dropout,
    speed_wander_rpm,
    truth_rate_hz,
    truth_at_events,
    fmt,
    out_dir,
):
    """Simulate what a wMPS network records for a static or moving body.

    Writes DIR/events.csv (or .parquet), DIR/truth.csv, DIR/network.yaml and
    DIR/body.yaml, and prints a one-line summary.
    """
    from dockpose.cli.progress import stage
    from dockpose.io.common import output_dir, writing
    from dockpose.io.poses_csv import read_truth, write_truth
    from dockpose.io.wmps_files import read_body, read_network, write_events
    from dockpose.wmps.noise import NoiseModel
    from dockpose.wmps.simulate import simulate_events
    from dockpose.wmps.trajectory import SeriesTrajectory, StaticTrajectory

    if (pose_text is None) == (path_file is None):
        raise InputError("give exactly one of --pose and --path", key="--pose/--path")
    net_src = Path(network_path) if network_path else config_path(DEFAULT_NETWORK)
    body_src = Path(body_path) if body_path else config_path(DEFAULT_BODY)
    network = read_network(net_src)
    body = read_body(body_src)
    if pose_text is not None:
        trajectory = StaticTrajectory(parse_pose(pose_text))
        t0 = 0.0 if start is None else start
    else:
        series = read_truth(path_file).series()
        trajectory = SeriesTrajectory(series)
        t0 = float(series.times_s[0]) if start is None else start
    t1 = t0 + duration
    try:
        trajectory.check_covers(t0, t1)
    except ValueError as exc:
        raise InputError(str(exc), source=str(path_file)) from None
    if no_noise:
        noise = NoiseModel.none()
    else:
        noise = NoiseModel(
            angle_sigma_arcsec=angle_noise_arcsec,
            sync_sigma_s=sync_jitter_ns * 1e-9,
            speed_wander_rpm=speed_wander_rpm,
            hit_dropout_prob=dropout,
        )
    for tx in network:
        if speed_wander_rpm / 60.0 >= tx.speed_rev_s and not no_noise:
            raise InputError(
                f"speed wander exceeds transmitter {tx.id}'s speed", key="--speed-wander-rpm"
            )
    out = output_dir(out_dir)  # before the work: a bad output place fails at once
    with stage(f"simulating {duration:g} s", None):
        result = simulate_events(
            network,
            body,
            trajectory,
            t0,
            t1,
            noise,
            np.random.default_rng(seed),
            None if truth_at_events else truth_rate_hz,
        )
    events_path = out / f"events.{fmt}"
    write_events(events_path, result.events)
    write_truth(out / "truth.csv", result.truth.times_s, result.truth)
    for src, name in ((net_src, "network.yaml"), (body_src, "body.yaml")):
        dst = out / name
        if not (dst.exists() and dst.resolve() == Path(src).resolve()):
            with writing(dst):
                shutil.copyfile(src, dst)
    st = result.stats
    per_rcv = " ".join(f"{r}={n}" for r, n in zip(body.receiver_ids, st.hits.sum(1), strict=True))
    per_tx = " ".join(f"{t}={n}" for t, n in zip(network.ids, st.hits.sum(0), strict=True))
    click.echo(
        f"done: {len(result.events)} events ({int(st.syncs.sum())} syncs, "
        f"{int(st.hits.sum())} hits, "
        f"{st.hits_dropped} dropped, {st.occluded} occluded) in {t0:g}..{t1:g} s -> {out}; "
        f"hits per receiver: {per_rcv}; per transmitter: {per_tx}"
    )
