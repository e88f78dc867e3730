"""``dockpose vision chessboard`` and ``dockpose vision calibrate``: camera intrinsics.

``chessboard`` renders calibration views of a chessboard through a camera
file, so the calibration workflow can be tried end to end without a lab;
``calibrate`` finds the board in each image (giving up on an image within a
fraction of a second when it shows none, with the reason) and writes a camera
file.
"""

from __future__ import annotations

import glob as globlib
import time
from pathlib import Path

import click

from dockpose.errors import InputError

_PATTERN_HELP = "Inner corners, columns x rows."


def _pattern(text: str) -> tuple[int, int]:
    from dockpose.vision.calibrate import parse_pattern

    try:
        return parse_pattern(text)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--pattern") from None


@click.command("chessboard")
@click.option(
    "--camera",
    "camera_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Camera file whose intrinsics to image through (default: the paper camera).",
)
@click.option("--pattern", default="9x6", show_default=True, help=_PATTERN_HELP)
@click.option("--square-mm", type=float, default=25.0, show_default=True, help="Square side, mm.")
@click.option("--views", type=click.IntRange(1, 200), default=12, show_default=True)
@click.option("--distance-mm", type=float, default=400.0, show_default=True, help="Board distance.")
@click.option("--bits", type=click.Choice(["8", "16"]), default="8", help="PNG bit depth.")
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True)
def chessboard(camera_path, pattern, square_mm, views, distance_mm, bits, seed, out_dir):
    """Render chessboard calibration views (PNG) through a camera, with their true poses."""
    import numpy as np

    from dockpose.cli.progress import stage
    from dockpose.configs import config_path
    from dockpose.io import vision_files as vf
    from dockpose.io.common import dump_yaml, output_dir
    from dockpose.vision.calibrate import synthetic_views
    from dockpose.vision.render import RenderParams

    pat = _pattern(pattern)
    if not square_mm > 0 or not distance_mm > 0:
        raise click.BadParameter("--square-mm and --distance-mm must be positive")
    camera = vf.read_camera(camera_path or config_path("vision/paper_camera.yaml"))
    out = output_dir(out_dir)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    poses = []
    with stage("rendering", views, "views") as advance:
        for i in range(views):
            imgs, board2C = synthetic_views(
                camera, pat, square_mm, 1, rng, distance_mm, RenderParams(bits=int(bits))
            )
            vf.write_image(out / f"view_{i:03d}.png", imgs[0])
            poses.append(board2C[0])
            advance(1)
    dump_yaml(
        out / "views.yaml",
        {
            "pattern": f"{pat[0]}x{pat[1]}",
            "square_mm": float(square_mm),
            "board2C": [{"xyz_euler_deg": p.xyz_euler_deg().tolist()} for p in poses],
        },
        header="True board poses of the views (board frame: corners at (i s, j s, 0) mm)",
    )
    click.echo(
        f"done: {views} views rendered in {time.perf_counter() - t0:.1f} s; wrote {out} "
        f"(view_NNN.png, views.yaml); next: dockpose vision calibrate --images '{out}/*.png' "
        f"--pattern {pattern} --square-mm {square_mm:g} --out camera.yaml"
    )


@click.command("calibrate")
@click.option(
    "--images", "images_glob", required=True, help="Glob of chessboard images, e.g. 'dir/*.png'."
)
@click.option("--pattern", default="9x6", show_default=True, help=_PATTERN_HELP)
@click.option("--square-mm", type=float, required=True, help="Side of a chessboard square, mm.")
@click.option(
    "--mount",
    "mount_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Camera file whose A_home2C to keep (default: the paper mounting).",
)
@click.option("--free-k3/--fix-k3", default=False, show_default=True, help="Estimate k3 too.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True)
def calibrate(images_glob, pattern, square_mm, mount_path, free_k3, out_path):
    """Camera intrinsics from chessboard images; writes a camera file."""
    from dockpose.cli.progress import stage
    from dockpose.io import vision_files as vf
    from dockpose.vision.calibrate import calibrate_chessboard

    pat = _pattern(pattern)
    if not square_mm > 0:
        raise click.BadParameter("must be positive", param_hint="--square-mm")
    paths = sorted(globlib.glob(images_glob))
    if not paths:
        raise InputError("no image files match", source=images_glob)
    mount = vf.read_camera(mount_path).A_home2C if mount_path else None
    t0 = time.perf_counter()
    with stage("searching the board", len(paths), "images") as advance:
        result = calibrate_chessboard(
            ((p, vf.read_image(p)) for p in paths),
            pat,
            square_mm,
            fix_k3=not free_k3,
            source=images_glob,
            progress=advance,
        )
    for name in result.skipped[:5]:
        click.echo(f"  not used: {Path(name).name}: {result.reasons[name]}")
    if len(result.skipped) > 5:
        click.echo(f"  ... and {len(result.skipped) - 5} more not used")
    vf.write_camera(out_path, result.camera(mount))
    K = result.K
    click.echo(
        f"board found in {len(result.used)} of {len(paths)} images; RMS {result.rms_px:.3f} px; "
        f"fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f}"
    )
    click.echo(
        f"done: {len(paths)} images (used {len(result.used)}, no board {len(result.skipped)}) "
        f"in {time.perf_counter() - t0:.1f} s; wrote {out_path}"
    )
