"""``benchmarks/bench_vision_family.py`` pools several family samples (``--seed 1,2``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(BENCH))
    import bench_vision_family

    return bench_vision_family


def test_pooled_seeds_keep_their_own_folders_and_scores(bench, tmp_path, capsys):
    args = ["--designs", "1", "--cases", "clean", "--keep", str(tmp_path), "--per-design"]
    bench.main([*args, "--seed", "1,2", "--poses-name", "p.csv"])
    out = capsys.readouterr().out
    assert "2 designs x 2 frames x 1 cases = 4 frames (seed 1,2)" in out
    assert "  s1/d00 clean " in out and "  s2/d00 clean " in out
    # each seed's folders sit under seedN: a one-seed run reads the same folder back
    assert (tmp_path / "seed1" / "d00" / "clean" / "p.csv").is_file()
    assert (tmp_path / "seed2" / "d00" / "clean" / "p.csv").is_file()
    bench.main(
        ["--designs", "1", "--cases", "clean", "--keep", str(tmp_path / "seed2"), "--reuse"]
        + ["--score-only", "--poses-name", "p.csv", "--per-design", "--seed", "2"]
    )
    alone = capsys.readouterr().out
    assert "2 frames (seed 2)" in alone and "  d00 clean " in alone
    pooled_row = next(line for line in out.splitlines() if line.startswith("  s2/d00 clean"))
    assert pooled_row.replace("s2/d00", "d00") in alone


@pytest.mark.parametrize("value", ["1,x", "1,1", ","])
def test_a_bad_seed_list_is_refused_with_the_option_named(bench, value, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(["--designs", "1", "--seed", value])
    assert exc.value.code == 2
    assert "--seed" in capsys.readouterr().err
