"""``dockpose vision measure``: measure ``P2A`` in every frame of a frames file."""

from __future__ import annotations

from pathlib import Path

import click

from dockpose.cli.viewer_option import rerun_option

_PATH = click.Path(dir_okay=False, path_type=Path)


def _parse_docking(text):
    """``"25,10,5"`` -> DockingConditions (lateral mm, axial mm, angle deg), or None."""
    if text is None:
        return None
    from dockpose.vision.acquire import DockingConditions

    try:
        vals = [float(v) for v in str(text).split(",")]
        if len(vals) != 3:
            raise ValueError("need three numbers")
        return DockingConditions(*vals)
    except ValueError as exc:
        raise click.BadParameter(
            f"expected LATERAL_MM,AXIAL_MM,ANGLE_DEG (numbers >= 0), got '{text}' ({exc})",
            param_hint="--docking-conditions",
        ) from None


def _parse_max_sd(text):
    """``"0.4,0.1"`` -> (mm, deg), both > 0."""
    try:
        mm, deg = (float(v) for v in str(text).split(","))
        if not (mm > 0 and deg > 0):
            raise ValueError("both must be > 0")
    except ValueError as exc:
        raise click.BadParameter(
            f"expected MM,DEG (two numbers > 0), got '{text}' ({exc})", param_hint="--max-sd"
        ) from None
    return mm, deg


_MEASURE_OPTIONS = (
    click.option(
        "--margin-mm",
        type=float,
        default=None,
        help="ROI margin per side for the error of the commanded poses (default 12 mm).",
    ),
    click.option(
        "--seed",
        type=click.Choice(["track", "hough"]),  # dockpose.vision.measure.SeedSource
        default="track",
        show_default=True,
        help="Seed lines of the sub-pixel fit: tracked from the commanded poses (falls back "
        "to Hough where that fails), or the paper's median/Canny/Hough in every ROI.",
    ),
    click.option(
        "--no-subpixel",
        is_flag=True,
        help="Use the seed lines as they are (with --seed hough: the paper's method).",
    ),
    click.option(
        "--bias-correction",
        # the values of dockpose.vision.measure.BiasCorrection
        type=click.Choice(["commanded", "estimate", "none"]),
        default="estimate",
        show_default=True,
        help="Perspective centre-line correction: predicted from the commanded pose (one PnP), "
        "from a first PnP estimate (two PnPs), or none.",
    ),
    click.option(
        "--docking-conditions",
        "docking_text",
        default=None,
        metavar="LATERAL_MM,AXIAL_MM,ANGLE_DEG",
        help="How far the true P2A may lie from the frames file's p* (half ranges; default: the "
        "passive file's docking_conditions key, else 25,10,5); the passive petals are searched "
        "for over that range when they cannot be tracked.",
    ),
    click.option(
        "--no-acquire", is_flag=True, help="Track from p* only (no search over the docking range)."
    ),
    click.option(
        "--max-sd",
        "max_sd_text",
        default=None,
        metavar="MM,DEG",
        help="Largest P2A sd (position, angle) reported as ok; a less precise frame is "
        "'imprecise' (default 0.4,0.1).",
    ),
    click.option(
        "--no-ramp-correction",
        is_flag=True,
        help="Do not correct the edges for a smooth illumination field across each petal.",
    ),
)


def measure_options(command):
    """The measurement's options, the same (with the same defaults) on ``vision
    measure`` and ``vision live``; :func:`measure_params` turns their values into
    the :class:`~dockpose.vision.measure.MeasureParams` both measure with."""
    for option in reversed(_MEASURE_OPTIONS):
        command = option(command)
    return command


def measure_params(passive_path, **options):
    """The :class:`~dockpose.vision.measure.MeasureParams` of :func:`measure_options`'
    values (keywords: the commands' parameter names), with the docking conditions
    of ``--docking-conditions``, else of the passive mechanism file's key, else the
    defaults."""
    from dataclasses import replace

    from dockpose.io.vision_files import read_docking_conditions
    from dockpose.vision.measure import MeasureParams

    kw = {}
    margin_mm = options["margin_mm"]
    if margin_mm is not None:
        if not margin_mm >= 0:
            raise click.BadParameter("must be >= 0", param_hint="--margin-mm")
        kw["margin_mm"] = margin_mm
    if options["max_sd_text"] is not None:
        kw["max_std_mm"], kw["max_std_deg"] = _parse_max_sd(options["max_sd_text"])
    params = MeasureParams(
        subpixel=not options["no_subpixel"],
        bias_correction=options["bias_correction"],
        seed=options["seed"],
        acquire=not options["no_acquire"],
        illumination_ramps=not options["no_ramp_correction"],
        **kw,
    )
    docking = _parse_docking(options["docking_text"])
    if docking is None and passive_path is not None:
        docking = read_docking_conditions(passive_path)
    return params if docking is None else replace(params, docking=docking)


def default_measure_params(passive_path=None):
    """What ``vision measure`` and ``vision live`` measure with when given no option
    (the library's ``MeasureParams()`` differs: the commanded-pose bias correction);
    ``passive_path``: the passive mechanism file whose docking conditions to take."""
    command = click.command()(measure_options(lambda **_: None))
    with command.make_context("defaults", []) as ctx:  # the values of no option given
        return measure_params(passive_path, **ctx.params)


def run_measure(
    camera_path, active_path, passive_path, frames_path, out_path, params, progress, rerun=None
):  # fmt: skip
    """Read the files, measure every frame with ``params`` (:func:`measure_params`:
    the docking conditions in them), write the poses file; returns the results.

    ``rerun`` (a target, :mod:`dockpose.viewer`) also logs the poses to a rerun viewer.
    """
    from dockpose.io.poses_csv import write_poses
    from dockpose.io.vision_files import read_camera, read_frames, read_image, read_mechanism
    from dockpose.vision.measure import FrameInput, measure_frames, measurement_columns

    camera = read_camera(camera_path)
    active = read_mechanism(active_path)
    passive = read_mechanism(passive_path)
    table = read_frames(frames_path)
    frames = [
        FrameInput(int(f), float(t), img, a, p)
        for f, t, img, a, p in zip(
            table.frames, table.times_s, table.images, table.A2A_home, table.P2A, strict=True
        )
    ]

    def load(path):
        img = read_image(path)
        if img.shape != (camera.height, camera.width):
            from dockpose.errors import InputError

            raise InputError(
                f"image is {img.shape[1]}x{img.shape[0]} px, the camera file says "
                f"{camera.width}x{camera.height}",
                source=str(path),
            )
        return img

    from dockpose.cli.progress import compile_note, stage
    from dockpose.io.common import check_writable

    check_writable(out_path)
    viewer = None
    if rerun:
        from dockpose.viewer import RerunViewer

        viewer = RerunViewer(rerun, "dockpose vision measure")

    with stage(
        "measuring", len(frames), "frames", quiet=not progress, first_note=compile_note("vision")
    ) as advance:
        results = measure_frames(frames, camera, active, passive, load, params, progress=advance)
    meas = [m for _, m in results]
    poses, status, extra = measurement_columns(meas)
    write_poses(
        out_path,
        [fr.time_s for fr in frames],
        poses,
        status,
        extra=extra,
        frames=[fr.frame for fr in frames],
    )
    if viewer is not None:
        from dockpose.viewer import log_vision

        log_vision(viewer, results, active, passive)
        viewer.close()
    return meas


@click.command("measure")
@click.option("--camera", "camera_path", required=True, type=_PATH, help="Camera file (YAML).")
@click.option("--active", "active_path", required=True, type=_PATH, help="Active mechanism file.")
@click.option(
    "--passive", "passive_path", required=True, type=_PATH, help="Passive mechanism file."
)
@click.option("--frames", "frames_path", required=True, type=_PATH, help="Frames file (CSV).")
@click.option("--out", "out_path", required=True, type=_PATH, help="Poses file to write (CSV).")
@measure_options
@click.option("--quiet", is_flag=True, help="No progress bar or summary.")
@rerun_option("the poses and covariance ellipsoids")
def measure(
    camera_path, active_path, passive_path, frames_path, out_path, quiet, rerun_target,
    **measure_opts,
):  # fmt: skip
    """Measure P2A (passive mechanism in the active frame) in every frame.

    One output row per frame: the spec's pose columns, then status, vertices used
    per mechanism, reprojection RMS (px) and standard deviations.  A frame that
    cannot be measured keeps its row with its status and empty pose fields.
    """
    params = measure_params(passive_path, **measure_opts)
    meas = run_measure(
        camera_path, active_path, passive_path, frames_path, out_path, params, not quiet,
        rerun=rerun_target,
    )  # fmt: skip
    if not quiet:
        from dockpose.cli.progress import summary_line

        click.echo(summary_line("frames", [m.status for m in meas], extra=f"wrote {out_path}"))
