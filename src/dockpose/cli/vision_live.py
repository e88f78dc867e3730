"""``dockpose vision live``: measure P2A from a folder of frames or a video, publish each pose."""

from __future__ import annotations

from pathlib import Path

import click

from dockpose.cli.viewer_option import rerun_option
from dockpose.cli.vision_measure import measure_options, measure_params
from dockpose.errors import InputError

_FILE = click.Path(dir_okay=False, path_type=Path)


def _frames_file(source: Path) -> Path:
    if source.is_dir():
        path = source / "frames.csv"
        if not path.is_file():
            raise InputError("a frames folder needs its frames.csv", source=str(source))
        return path
    return source


def _on_message(msg, advance, viewer) -> None:
    if msg.kind == "pose":
        advance(1)
    if viewer is not None:
        viewer.message(msg)


@click.command("live")
@click.option("--camera", "camera_path", required=True, type=_FILE, help="Camera file (YAML).")
@click.option("--active", "active_path", required=True, type=_FILE, help="Active mechanism file.")
@click.option(
    "--passive", "passive_path", required=True, type=_FILE, help="Passive mechanism file."
)
@click.option(
    "--source",
    required=True,
    type=click.Path(exists=True, path_type=Path),
    help="A folder with frames.csv and its images, a frames file, or a video file.",
)
@click.option("--rate", type=float, default=None, help="Frames per second (default: as fast).")
@click.option(
    "--commands",
    default=None,
    help="Commanded poses: a frames file (CSV), or a stream address (tcp://...) of A2A_home "
    "messages. Default: the source's frames file.",
)
@click.option("--publish", required=True, help="ZeroMQ endpoint to publish poses on (tcp://...).")
@click.option("--stream-id", default="P2A", show_default=True, help="Stream id of the poses.")
@click.option("--hwm", type=int, default=1000, show_default=True, help="Send high-water mark.")
@click.option(
    "--decoders",
    type=click.IntRange(1, 16),
    default=1,
    show_default=True,
    help="Threads reading and decoding frames ahead (more help compressed PNGs on free cores).",
)
@measure_options
@rerun_option("each pose and its covariance ellipsoid")
def live(
    camera_path, active_path, passive_path, source, rate, commands, publish, stream_id, hwm,
    decoders, rerun_target, **measure_opts,
):  # fmt: skip
    """Measure P2A frame by frame and publish one pose message per frame.

    The measurement's options and defaults are those of ``vision measure``: the
    same frames give the same poses.  Ctrl-C ends it cleanly with one summary line.
    """
    from dockpose.cli.live_signals import stop_on_signals
    from dockpose.io.vision_files import read_camera, read_frames, read_image, read_mechanism
    from dockpose.stream.sources import frames_from_table, frames_from_video
    from dockpose.stream.transport import PosePublisher, check_zmq_address
    from dockpose.stream.vision_engine import VisionLiveEngine
    from dockpose.stream.vision_live import LatestCommand, run_vision_live

    check_zmq_address(publish)
    if rate is not None and not rate > 0:
        raise InputError("must be > 0", key="--rate")
    params = measure_params(passive_path, **measure_opts)
    camera = read_camera(camera_path)
    engine = VisionLiveEngine(
        camera, read_mechanism(active_path), read_mechanism(passive_path), params
    )
    is_video = source.is_file() and source.suffix.lower() not in (".csv",)
    command_sub = None
    table = None
    if commands and commands.startswith(("tcp://", "ipc://")):
        from dockpose.stream.client import Subscription

        command_sub = LatestCommand(Subscription(commands))
    elif commands:
        table = read_frames(commands, check_images=False)
    if is_video:
        if table is None:
            raise InputError("a video source needs --commands (a frames file)", key="--commands")
        frames, load = frames_from_video(source, table), None
    else:
        table_src = read_frames(_frames_file(source))
        frames = frames_from_table(table if table is not None else table_src)
        if table is not None:  # commands from another file, images from the source
            frames = (
                f.__class__(f.frame, f.time_s, img, f.A2A_home, f.P2A_expected)
                for f, img in zip(frames, table_src.images, strict=False)
            )
        load = read_image  # the engine checks each image against the camera

    viewer = None
    if rerun_target:
        from dockpose.viewer import RerunViewer, log_mechanisms

        viewer = RerunViewer(rerun_target, "dockpose vision live")
        log_mechanisms(viewer, engine.active, engine.passive, stream_id)
    publisher = PosePublisher(publish, hwm=hwm)
    click.echo(f"publishing on {publisher.address}; stream {stream_id}", err=True)
    summary: dict = {}
    try:
        from dockpose.cli.progress import stage

        n_frames = len(frames) if hasattr(frames, "__len__") else None
        with (
            stop_on_signals() as stop,
            stage("measuring live", n_frames, "frames") as advance,
        ):
            run_vision_live(
                engine,
                frames,
                load,
                publisher,
                stream_id,
                rate,
                command_sub,
                stop=stop,
                on_message=lambda msg: _on_message(msg, advance, viewer),
                summary_out=summary,
                decoders=decoders,
            )
    finally:
        publisher.close()
        if command_sub is not None:
            command_sub.sub.close()
        if viewer is not None:
            viewer.close()
    poses = ", ".join(f"{k} {v}" for k, v in sorted(summary["poses"].items())) or "none"
    fps = summary["frames"] / max(summary["seconds"], 1e-9)
    click.echo(
        f"frames {summary['frames']} ({poses}); {fps:.1f} frames/s; latency p50 "
        f"{summary['latency_p50_ms']:.1f} ms, p99 {summary['latency_p99_ms']:.1f} ms"
    )
