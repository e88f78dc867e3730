"""``dockpose export tum``: poses and truth of either chain as TUM files for evo.

evo pairs an estimate with a reference by the nearest time stamp; against a
truth sampled at another rate that pairing compares poses up to half a truth
interval apart.  So the truth is written at the times of the measured poses
(interpolated exactly as ``dockpose evaluate`` does), and ``evo_ape tum
truth.tum poses.tum`` then pairs the same poses as ``dockpose evaluate``.
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from dockpose.errors import InputError

_IN = click.Path(dir_okay=False, path_type=Path)


@click.group("export")
def export():
    """Write dockpose files in other tools' formats."""


@export.command("tum")
@click.option("--poses", "poses_path", type=_IN, help="Poses CSV (either chain).")
@click.option("--truth", "truth_path", type=_IN, help="Truth CSV (either chain).")
@click.option(
    "--out-dir",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder for poses.tum and truth.tum (created if missing).",
)
def tum(poses_path: Path | None, truth_path: Path | None, out_dir: Path):
    """TUM files (s, m, qx qy qz qw) of the measured poses and of the truth at their times.

    With --poses and --truth: poses.tum holds the measured (status ok) poses that
    the truth spans and truth.tum the truth interpolated at exactly those times,
    so that `evo_ape tum truth.tum poses.tum` evaluates the pairs of
    `dockpose evaluate`.  With one of them: that file as it is.
    """
    from dockpose.evaluate import truth_at
    from dockpose.geometry.rotations import quat_wxyz_from_R
    from dockpose.io.poses_csv import read_poses, read_truth
    from dockpose.io.tum import write_tum

    if poses_path is None and truth_path is None:
        raise click.UsageError("give --poses, --truth or both")
    truth = read_truth(truth_path).series() if truth_path else None
    written = []
    if poses_path is not None:
        table = read_poses(poses_path)
        series_ok = table.ok
        if truth is not None:
            idx, ref, inverse = truth_at(table.times_s, series_ok, truth)
            if ref is None:
                raise InputError(
                    "no measured pose inside the truth's time span", source=str(poses_path)
                )
            keep = idx
        else:
            keep = series_ok.nonzero()[0]
        poses = [table.pose(i) for i in keep]
        t_mm = np.array([p.t_mm for p in poses]).reshape(-1, 3)
        q = quat_wxyz_from_R(np.array([p.R for p in poses]).reshape(-1, 3, 3)).reshape(-1, 4)
        n = write_tum(out_dir / "poses.tum", table.times_s[keep], t_mm, q)
        written.append(f"{out_dir / 'poses.tum'} ({n} of {len(table)} poses)")
        if truth is not None:
            q_ref = quat_wxyz_from_R(ref.R).reshape(-1, 4)
            m = write_tum(
                out_dir / "truth.tum", table.times_s[keep], ref.t_mm[inverse], q_ref[inverse]
            )
            written.append(f"{out_dir / 'truth.tum'} ({m} truth poses at the pose times)")
    elif truth is not None:
        q_ref = quat_wxyz_from_R(truth.R).reshape(-1, 4)
        m = write_tum(out_dir / "truth.tum", truth.times_s, truth.t_mm, q_ref)
        written.append(f"{out_dir / 'truth.tum'} ({m} truth poses)")
    click.echo("done: wrote " + "; ".join(written))
