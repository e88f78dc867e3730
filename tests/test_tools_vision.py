"""The vision diagnosis tools under ``tools/`` run on a family frame (they rot unseen otherwise)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_frame_redraws_measures_noise_draws_and_prints_shifted_edges(tmp_path, capsys):
    tool = _load("vision_frame_redraws")
    tool.main(
        [str(tmp_path), "--seed", "1", "--design", "0", "--case", "clean", "--draws", "3"]
        + ["--shifts", "0,0.5"]
    )
    out = capsys.readouterr().out
    assert "quiet: 1 of 1 ok" in out
    assert "noisy: 3 of 3 ok" in out and "RMS(e)/RMS(sd)" in out
    # one line of fitted-edge errors per shift, each edge against its true line
    shifted = [line for line in out.splitlines() if line.startswith("shift ")]
    assert len(shifted) == 2 and all(" s0" in line for line in shifted)
    # the redraws are the bench's own frame: the same true poses as the bench's case folder
    import dataclasses
    import sys

    import numpy as np

    from dockpose.io.poses_csv import read_truth
    from dockpose.vision.family import FamilyRanges

    sys.path.insert(0, str(TOOLS.parent / "benchmarks"))
    import bench_vision_family as bench

    ranges = dataclasses.replace(FamilyRanges(), image_sizes=bench.SMALL_SIZES)
    ((_, _, paths),) = bench.make_cases(tmp_path / "bench", 1, 2, 1, ["clean"], ranges)
    ours = read_truth(tmp_path / "noisy" / "truth.csv")
    theirs = read_truth(paths["truth"])
    for pre in ("a2c_", "p2c_"):
        np.testing.assert_array_equal(ours.columns6(pre)[0], theirs.columns6(pre)[0])
