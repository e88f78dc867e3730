"""``make bench`` runs every benchmark's quick form: each must accept its arguments.

A static check (no benchmark is run): every option in ``run_all.QUICK`` for a
script, or ``--quick`` for a script not listed, is declared by that script's
argument parser.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _run_all():
    spec = importlib.util.spec_from_file_location("run_all", BENCH / "run_all.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("script", sorted(p.name for p in BENCH.glob("bench_*.py")))
def test_quick_arguments_are_declared(script):
    quick = _run_all().QUICK.get(script, ["--quick"])
    source = (BENCH / script).read_text()
    declared = set(re.findall(r"add_argument\(\s*\"(--[a-z0-9-]+)\"", source))
    options = [a for a in quick if a.startswith("--")]
    missing = [o for o in options if o not in declared]
    assert not missing, f"{script}: make bench passes {missing}, which its parser does not declare"
