"""``dockpose vision render`` and ``dockpose vision calibrate``.

``render`` writes, in ``--out``: ``images/frame_NNNNNN.png``, ``frames.csv``
(commanded poses, as a platform would report them), ``truth.csv`` (true
``P2A``, ``A2C``, ``P2C``), byte copies of the camera and mechanism files
(``camera.yaml``, ``active.yaml``, ``passive.yaml``) and ``render.yaml`` (the
settings used).

Platform-kinematics error: the commanded pose ``P2A_cmd`` (grid or ``--poses``)
goes into ``frames.csv`` (``p*``, with ``a* = A2A_home_from_P2A(P2A_cmd)``);
the true pose is ``P2A_true = P2A_cmd @ dT`` with ``dT`` drawn per frame from
a normal distribution: ``--platform-error-mm`` (default 0.5 mm) per axis and
``--platform-error-deg`` (default 0.1 deg) per Euler angle.  The passive
mechanism is fixed (see :mod:`dockpose.vision.grid`), so the true active pose is
``A2A_home_true = P_fixed2A_home @ inverse(P2A_true)``.
"""

from __future__ import annotations

import glob as globlib
import shutil
from dataclasses import asdict, replace
from pathlib import Path

import click
import numpy as np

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
@click.option("--limit", type=int, default=None, help="Render only the first N poses.")
@click.option(
    "--noise",
    type=click.Choice(["default", "none"]),
    default="default",
    help="Sensor noise (shot + read) or none.",
)
@click.option("--bits", type=click.Choice(["8", "16"]), default="8", help="PNG bit depth.")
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
    blur_px,
    platform_error_mm,
    platform_error_deg,
    dt_s,
    seed,
    out_dir,
):
    """Render petal images with frames.csv and truth.csv (vision-data spec)."""
    from dockpose.configs import config_path
    from dockpose.geometry.transforms import Pose
    from dockpose.io import vision_files as vf
    from dockpose.io.common import dump_yaml, output_dir, writing
    from dockpose.io.poses_csv import pose_columns, read_poses, write_truth
    from dockpose.vision.grid import A2A_home_from_P2A, table3_rows
    from dockpose.vision.render import RenderParams, render_frame, scene_poses

    if (poses_path is None) == (grid is None):
        raise click.UsageError("give exactly one of --poses or --grid")
    camera_path = Path(camera_path or config_path("vision/paper_camera.yaml"))
    active_path = Path(active_path or config_path("vision/default_active.yaml"))
    passive_path = Path(passive_path or config_path("vision/default_passive.yaml"))
    camera = vf.read_camera(camera_path)
    active = vf.read_mechanism(active_path)
    passive = vf.read_mechanism(passive_path)

    if grid is not None:
        try:
            rows = table3_rows(_parse_groups(groups))
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--groups") from None
        frame_ids = list(range(len(rows)))
        times = [i * dt_s for i in frame_ids]
        cmd = np.array([r for _, r in rows]).reshape(-1, 6)
        group_of = [g for g, _ in rows]
    else:
        table = read_poses(poses_path)
        ids = table.frames if table.frames is not None else np.arange(len(table))
        bad = np.nonzero(~table.ok)[0]
        if len(bad):
            raise InputError(f"frame {ids[bad[0]]} has no pose", source=str(poses_path), key="x_mm")
        frame_ids = [int(f) for f in ids]
        times = [float(t) for t in table.times_s]
        cmd = table.xyz_euler_deg
        group_of = [0] * len(frame_ids)
    if limit is not None:
        frame_ids, times, cmd, group_of = (
            frame_ids[:limit],
            times[:limit],
            cmd[:limit],
            group_of[:limit],
        )
    if not frame_ids:
        raise InputError("no poses to render", source=str(poses_path or "--grid"))

    params = RenderParams(bits=int(bits), noise=(noise == "default"))
    if blur_px is not None:
        params = replace(params, blur_sigma_px=float(blur_px))
    out = Path(out_dir)
    output_dir(out / "images")
    err_rng = np.random.default_rng([seed, 1])

    images, a_cmd, p_cmd, p_true, a2c_true, p2c_true = [], [], [], [], [], []
    with click.progressbar(range(len(frame_ids)), label="rendering", file=None) as bar:
        for i in bar:
            P2A_cmd = Pose.from_xyz_euler_deg(cmd[i])
            dT = Pose.from_euler_deg(
                err_rng.normal(0.0, platform_error_mm, 3),
                err_rng.normal(0.0, platform_error_deg, 3),
            )
            P2A_true = P2A_cmd @ dT
            A_true = A2A_home_from_P2A(P2A_true)
            img = render_frame(
                camera,
                active,
                passive,
                A_true,
                P2A_true,
                params,
                np.random.default_rng([seed, 2, frame_ids[i]]),
            )
            name = f"images/frame_{frame_ids[i]:06d}.png"
            vf.write_image(out / name, img)
            A2C, P2C = scene_poses(camera, A_true, P2A_true)
            images.append(name)
            a_cmd.append(A2A_home_from_P2A(P2A_cmd))
            p_cmd.append(P2A_cmd)
            p_true.append(P2A_true)
            a2c_true.append(A2C)
            p2c_true.append(P2C)
    vf.write_frames(out / "frames.csv", frame_ids, times, images, a_cmd, p_cmd)
    write_truth(
        out / "truth.csv",
        times,
        p_true,
        extra={
            **pose_columns(vf.TRUTH_A2C_PREFIX, a2c_true),
            **pose_columns(vf.TRUTH_P2C_PREFIX, p2c_true),
        },
        frames=frame_ids,
    )
    # byte copies of the inputs (comments kept), unless they already are the outputs
    for src, name in (
        (camera_path, "camera.yaml"),
        (active_path, "active.yaml"),
        (passive_path, "passive.yaml"),
    ):
        dst = out / name
        if not (dst.exists() and dst.resolve() == src.resolve()):
            with writing(dst):
                shutil.copyfile(src, dst)
    settings = {
        "renderer": "dockpose.vision.render",
        "seed": seed,
        "source": str(poses_path) if poses_path else f"grid {grid} groups {groups or 'all'}",
        "groups_per_frame": group_of if grid else None,
        "platform_error_mm": platform_error_mm,
        "platform_error_deg": platform_error_deg,
        "params": asdict(params),
    }
    dump_yaml(out / "render.yaml", settings)
    click.echo(f"wrote {len(frame_ids)} frames to {out} (frames.csv, truth.csv, images/)")


@click.command("calibrate")
@click.option(
    "--images", "images_glob", required=True, help="Glob of chessboard images, e.g. 'dir/*.png'."
)
@click.option("--pattern", default="9x6", show_default=True, help="Inner corners, columns x rows.")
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
    from dockpose.io import vision_files as vf
    from dockpose.vision.calibrate import calibrate_chessboard, parse_pattern

    try:
        pat = parse_pattern(pattern)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--pattern") from None
    if not square_mm > 0:
        raise click.BadParameter("must be positive", param_hint="--square-mm")
    paths = sorted(globlib.glob(images_glob))
    if not paths:
        raise InputError("no image files match", source=images_glob)
    mount = vf.read_camera(mount_path).A_home2C if mount_path else None
    result = calibrate_chessboard(
        ((p, vf.read_image(p)) for p in paths),
        pat,
        square_mm,
        fix_k3=not free_k3,
        source=images_glob,
    )
    vf.write_camera(out_path, result.camera(mount))
    K = result.K
    click.echo(
        f"board found in {len(result.used)} of {len(paths)} images; RMS {result.rms_px:.3f} px; "
        f"fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f}; wrote {out_path}"
    )
