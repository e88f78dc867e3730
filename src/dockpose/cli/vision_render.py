"""``dockpose vision render``: a vision data set from the paper's grid or a poses file.

Parses the options, reads the files, calls
:func:`dockpose.experiments.render_dataset.render_dataset` and prints the
summary; the platform-error model and what is written are documented there.
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from dockpose.errors import InputError


def _parse_groups(text):
    if text is None:
        return None
    try:
        return [int(g) for g in str(text).split(",") if g.strip()]
    except ValueError:
        raise click.BadParameter(f"expected e.g. 1,2 got '{text}'", param_hint="--groups") from None


@click.command("render")
@click.option(
    "--camera",
    "camera_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Camera file (YAML); default: the paper camera.",
)
@click.option(
    "--active",
    "active_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Active mechanism file; default: the built-in design.",
)
@click.option(
    "--passive",
    "passive_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Passive mechanism file; default: the built-in design.",
)
@click.option(
    "--poses",
    "poses_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Commanded P2A poses: CSV frame,time_s,x_mm,y_mm,z_mm,rx_deg,ry_deg,rz_deg.",
)
@click.option(
    "--grid",
    type=click.Choice(["table3"]),
    default=None,
    help="Render the paper's Table 3 grid instead of --poses.",
)
@click.option("--groups", default=None, help="Table 3 groups, e.g. 1,2 (default: all 8).")
@click.option(
    "--limit",
    type=int,
    default=None,
    help="Render only the first N frames of the whole list (experiment vision: N per group).",
)
@click.option(
    "--noise",
    type=click.Choice(["default", "none"]),
    default="default",
    help="Sensor noise (shot + read) or none.",
)
@click.option("--bits", type=click.Choice(["8", "16"]), default="8", help="PNG bit depth.")
@click.option(
    "--image-format",
    type=click.Choice(["png", "pgm", "tiff"]),  # dockpose.io.vision_files.ImageFormat
    default="png",
    show_default=True,
    help="Image files: PNG (the spec), or uncompressed PGM / TIFF (fast to decode, for vision "
    "live).",
)
@click.option("--blur-px", type=float, default=None, help="Gaussian PSF sigma, px (default 0.8).")
@click.option(
    "--platform-error-mm",
    type=float,
    default=0.5,
    show_default=True,
    help="Std of the platform's position error per axis (truth vs frames).",
)
@click.option(
    "--platform-error-deg",
    type=float,
    default=0.1,
    show_default=True,
    help="Std of the platform's angle error per Euler angle.",
)
@click.option(
    "--dt", "dt_s", type=float, default=0.1, show_default=True, help="Time between grid frames, s."
)
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True)
def render(
    camera_path,
    active_path,
    passive_path,
    poses_path,
    grid,
    groups,
    limit,
    noise,
    bits,
    image_format,
    blur_px,
    platform_error_mm,
    platform_error_deg,
    dt_s,
    seed,
    out_dir,
):
    """Render petal images with frames.csv and truth.csv (vision data spec).

    --limit N renders the first N frames of the whole list (grid or poses file).
    """
    from dataclasses import replace

    from dockpose.cli.progress import stage
    from dockpose.configs import config_path
    from dockpose.experiments.render_dataset import plan_from_grid, plan_from_poses, render_dataset
    from dockpose.io import vision_files as vf
    from dockpose.io.poses_csv import read_poses
    from dockpose.vision.render import RenderParams

    if (poses_path is None) == (grid is None):
        raise click.UsageError("give exactly one of --poses or --grid")
    if limit is not None and limit < 1:
        raise click.BadParameter("must be >= 1", param_hint="--limit")
    camera_path = Path(camera_path or config_path("vision/paper_camera.yaml"))
    active_path = Path(active_path or config_path("vision/default_active.yaml"))
    passive_path = Path(passive_path or config_path("vision/default_passive.yaml"))
    camera = vf.read_camera(camera_path)
    active = vf.read_mechanism(active_path)
    passive = vf.read_mechanism(passive_path)
    if grid is not None:
        try:
            plan = plan_from_grid(_parse_groups(groups), dt_s)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--groups") from None
    else:
        plan = plan_from_poses(read_poses(poses_path), str(poses_path))
    plan = plan.first(limit)
    if not len(plan):
        raise InputError("no poses to render", source=str(poses_path or "--grid"))
    params = RenderParams(bits=int(bits), noise=(noise == "default"))
    if blur_px is not None:
        params = replace(params, blur_sigma_px=float(blur_px))
    inputs = {"camera.yaml": camera_path, "active.yaml": active_path, "passive.yaml": passive_path}
    t0 = time.perf_counter()
    with stage("rendering", len(plan), "frames") as advance:
        out = render_dataset(
            out_dir, plan, camera, active, passive, params, platform_error_mm,
            platform_error_deg, seed, inputs, progress=advance,
            image_format=image_format,
        )  # fmt: skip
    click.echo(
        f"done: {len(plan)} frames rendered in {time.perf_counter() - t0:.1f} s; "
        f"wrote {out} (frames.csv, truth.csv, images/)"
    )
