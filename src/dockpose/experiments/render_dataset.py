"""A rendered vision data set as a lab would record it: images, frames.csv, truth.csv.

The commanded pose ``P2A_cmd`` of each frame (from the paper's Table 3 grid or
a poses file) goes into ``frames.csv`` (``p*``, with
``a* = A2A_home_from_P2A(P2A_cmd)``), as a motion platform would report it.
The platform is not exact: the true pose is ``P2A_true = P2A_cmd @ dT`` with
``dT`` drawn per frame from a normal distribution (``platform_error_mm`` per
axis, ``platform_error_deg`` per Euler angle).  The passive mechanism is fixed
(:mod:`dockpose.vision.grid`), so the true active pose is
``A2A_home_true = P_fixed2A_home @ inverse(P2A_true)``.  ``truth.csv`` holds the
true ``P2A`` and, in ``a2c_*`` / ``p2c_*`` columns, the true ``A2C`` and ``P2C``.
"""

from __future__ import annotations

import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dockpose.choices import member_of
from dockpose.errors import InputError
from dockpose.geometry.transforms import Pose
from dockpose.io import vision_files as vf
from dockpose.io.common import dump_yaml, output_dir, writing
from dockpose.io.poses_csv import PosesTable, pose_columns, write_truth
from dockpose.vision.camera import Camera
from dockpose.vision.grid import A2A_home_from_P2A, table3_rows
from dockpose.vision.mechanism import Mechanism
from dockpose.vision.render import RenderParams, render_frame, scene_poses


@dataclass
class RenderPlan:
    """The frames to render.

    Attributes
    ----------
    frame_ids : list of int
    times_s : list of float
    P2A_cmd_rows : ndarray, shape (N, 6)
        Commanded ``P2A`` (x, y, z mm, rx, ry, rz deg).
    groups : list of int
        Table 3 group of each frame (0 when not from the grid).
    source : str
        Where the poses came from (for the provenance file).
    """

    frame_ids: list
    times_s: list
    P2A_cmd_rows: np.ndarray
    groups: list
    source: str

    def __len__(self) -> int:
        return len(self.frame_ids)

    def first(self, n: int | None) -> RenderPlan:
        """The first ``n`` frames (all when None)."""
        if n is None:
            return self
        return RenderPlan(
            self.frame_ids[:n],
            self.times_s[:n],
            self.P2A_cmd_rows[:n],
            self.groups[:n],
            self.source,
        )


def plan_from_grid(groups, dt_s: float) -> RenderPlan:
    """Table 3 poses of ``groups`` (None: all eight), one frame every ``dt_s`` s.

    Raises
    ------
    ValueError
        An unknown group.
    """
    rows = table3_rows(groups)
    ids = list(range(len(rows)))
    return RenderPlan(
        ids,
        [i * dt_s for i in ids],
        np.array([r for _, r in rows]).reshape(-1, 6),
        [g for g, _ in rows],
        f"grid table3 groups {groups or 'all'}",
    )


def plan_from_poses(table: PosesTable, source: str) -> RenderPlan:
    """The poses of a poses file (frames numbered from 0 when it has no ``frame`` column).

    Raises
    ------
    InputError
        A row without a pose.
    """
    ids = table.frames if table.frames is not None else np.arange(len(table))
    bad = np.nonzero(~table.ok)[0]
    if len(bad):
        raise InputError(f"frame {ids[bad[0]]} has no pose", source=source, key="x_mm")
    return RenderPlan(
        [int(f) for f in ids],
        [float(t) for t in table.times_s],
        table.xyz_euler_deg.copy(),
        [0] * len(ids),
        source,
    )


def render_dataset(
    out_dir,
    plan: RenderPlan,
    camera: Camera,
    active: Mechanism,
    passive: Mechanism,
    params: RenderParams,
    platform_error_mm: float,
    platform_error_deg: float,
    seed: int,
    inputs: dict[str, Path],
    progress=None,
    image_format: str = "png",
) -> Path:
    """Render every frame of ``plan`` into ``out_dir`` as a vision data set.

    Parameters
    ----------
    out_dir : path-like
        Gets ``images/frame_NNNNNN.png`` (or ``image_format``), ``frames.csv``, ``truth.csv``, byte
        copies of the input files and ``render.yaml`` (the settings used).
    plan : RenderPlan
    camera, active, passive
        The scene.
    params : RenderParams
    platform_error_mm, platform_error_deg : float
        Standard deviations of the platform's error (truth vs frames).
    seed : int
        Seeds the platform errors and each frame's sensor noise.
    inputs : dict of str -> Path
        ``{"camera.yaml": path, "active.yaml": path, "passive.yaml": path}``: copied.
    progress : callable, optional
        ``progress(1)`` after each frame.
    image_format : dockpose.io.vision_files.ImageFormat or str
        The spec's ``png``, or an uncompressed ``pgm`` / ``tiff`` that a live
        folder source decodes several times faster (``docs/live.md``).

    Returns
    -------
    Path
        ``out_dir``.
    """
    if not len(plan):
        raise InputError("no poses to render", source=plan.source)
    suffix = member_of(vf.ImageFormat, image_format, "image_format").suffix
    out = Path(out_dir)
    output_dir(out / "images")
    err_rng = np.random.default_rng([seed, 1])
    images, a_cmd, p_cmd, p_true, a2c_true, p2c_true = [], [], [], [], [], []
    for i, fid in enumerate(plan.frame_ids):
        P2A_cmd = Pose.from_xyz_euler_deg(plan.P2A_cmd_rows[i])
        dT = Pose.from_euler_deg(
            err_rng.normal(0.0, platform_error_mm, 3), err_rng.normal(0.0, platform_error_deg, 3)
        )
        P2A_true = P2A_cmd @ dT
        A_true = A2A_home_from_P2A(P2A_true)
        rng = np.random.default_rng([seed, 2, fid])
        img = render_frame(camera, active, passive, A_true, P2A_true, params, rng)
        name = f"images/frame_{fid:06d}{suffix}"
        vf.write_image(out / name, img)
        A2C, P2C = scene_poses(camera, A_true, P2A_true)
        images.append(name)
        a_cmd.append(A2A_home_from_P2A(P2A_cmd))
        p_cmd.append(P2A_cmd)
        p_true.append(P2A_true)
        a2c_true.append(A2C)
        p2c_true.append(P2C)
        if progress is not None:
            progress(1)
    vf.write_frames(out / "frames.csv", plan.frame_ids, plan.times_s, images, a_cmd, p_cmd)
    extra = {
        **pose_columns(vf.TRUTH_A2C_PREFIX, a2c_true),
        **pose_columns(vf.TRUTH_P2C_PREFIX, p2c_true),
    }
    write_truth(out / "truth.csv", plan.times_s, p_true, extra=extra, frames=plan.frame_ids)
    # byte copies of the inputs (comments kept), unless they already are the outputs
    for name, src in inputs.items():
        dst = out / name
        if not (dst.exists() and dst.resolve() == Path(src).resolve()):
            with writing(dst):
                shutil.copyfile(src, dst)
    settings = {
        "renderer": "dockpose.vision.render",
        "seed": seed,
        "source": plan.source,
        "groups_per_frame": plan.groups if any(plan.groups) else None,
        "platform_error_mm": platform_error_mm,
        "platform_error_deg": platform_error_deg,
        "params": asdict(params),
    }
    dump_yaml(out / "render.yaml", settings)
    return out
