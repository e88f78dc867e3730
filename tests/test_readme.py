"""The README's examples run as written, and print the figures the README shows.

Every ``sh`` block is run command by command (``dockpose`` in-process, ``evo_ape``
when evo is installed, ``make`` skipped: it is the set-up), in one scratch
folder, in README order; a ``text`` block right after an ``sh`` block lists lines
that the commands print: the same words and integers, and numbers within 10 %
(the README is refreshed when a solver change moves a figure by more). The
``python`` block runs too. The demo run (``out/accuracy``) is made by a short
accuracy experiment (4 s instead of 60 s), on which the evo recipe must give
the figure of ``dockpose evaluate``.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import run_cli

README = Path(__file__).resolve().parents[1] / "README.md"
_NUM = re.compile(r"[-+]?\d+\.?\d*(?:e[-+]?\d+)?")


def _blocks(text: str) -> list[tuple[str, str]]:
    return re.findall(r"```(\w+)\n(.*?)```", text, flags=re.S)


def _commands(block: str) -> list[str]:
    joined = block.replace("\\\n", " ")
    out = []
    for line in joined.splitlines():
        line = line.split(" #", 1)[0].strip()
        if line and not line.startswith("#"):
            out.append(line)
    return out


def _evo_ape() -> str | None:
    beside = Path(sys.executable).parent / "evo_ape"
    return str(beside) if beside.is_file() else shutil.which("evo_ape")


def _matches(expected: str, printed: list[str]) -> bool:
    label = _NUM.sub("#", expected).split()
    want = [float(x) for x in _NUM.findall(expected)]
    for line in printed:
        if _NUM.sub("#", line).split() != label:
            continue
        got = [float(x) for x in _NUM.findall(line)]
        if all(
            (g == w) if float(w).is_integer() and abs(w) >= 1 else abs(g - w) <= 0.1 * abs(w) + 1e-4
            for g, w in zip(got, want, strict=True)
        ):
            return True
    return False


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("readme")


def test_readme_is_a_front_door():
    text = README.read_text()
    assert len(text.splitlines()) < 200
    # no path outside the repository: neither relative nor the folder it sits in
    assert "../" not in text and str(README.resolve().parent.parent) + "/" not in text
    for link in re.findall(r"\]\(([^)#:]+)", text):  # every link resolves
        assert (README.parent / link).exists(), link


def test_readme_examples_run_as_written(workdir, capsys, monkeypatch):
    monkeypatch.chdir(workdir)
    code, _, err = run_cli(
        ["experiment", "accuracy", "--duration", "4", "--no-sweep", "--out", "out/accuracy"], capsys
    )
    assert code == 0, err
    blocks = _blocks(README.read_text())
    printed: list[str] = []
    ran_python = False
    evaluate_rmse = []
    for i, (lang, body) in enumerate(blocks):
        if lang == "sh":
            printed = []
            for cmd in _commands(body):
                argv = shlex.split(cmd)
                if argv[0] == "make":
                    continue
                if argv[0] == "evo_ape":
                    if _evo_ape() is None:
                        continue
                    res = subprocess.run(
                        [_evo_ape(), *argv[1:], "--no_warnings"],
                        capture_output=True,
                        text=True,
                        timeout=300,
                    )
                    assert res.returncode == 0, res.stderr
                    rmse_m = float(re.search(r"rmse\s+([\d.e-]+)", res.stdout).group(1))
                    assert rmse_m * 1000 == pytest.approx(evaluate_rmse[-1], abs=1e-3), res.stdout
                    continue
                assert argv[0] == "dockpose", cmd
                code, out, err = run_cli(argv[1:], capsys)
                assert code == 0, f"{cmd}\n{err}"
                printed += out.splitlines()
                if argv[1] == "evaluate":
                    line = next(x for x in out.splitlines() if x.startswith("Total position RMSE"))
                    evaluate_rmse.append(float(line.split(":")[1]))
        elif lang == "text" and i > 0 and blocks[i - 1][0] == "sh":
            for expected in body.strip().splitlines():
                assert _matches(expected, printed), (
                    f"README shows {expected!r}; printed:\n" + "\n".join(printed)
                )
        elif lang == "python":
            exec(compile(body, "README.md", "exec"), {})
            out = capsys.readouterr().out
            assert re.search(r"\d+ poses, position RMSE \d+\.\d+ mm", out), out
            ran_python = True
    assert ran_python and evaluate_rmse
