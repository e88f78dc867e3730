"""Earlier revisions' modules, imported beside today's for same-process speed ratios.

The benchmarks time today's code against the code it replaced, in one process
on the same data (the machines are shared and noisy: only a ratio measured side
by side means something).  :func:`modules_at` takes the named source files from
git at a revision, writes them into a temporary folder under new module names,
and imports them.  A module loaded earlier in the list is what the later ones
import instead of today's version (``from dockpose.wmps.pipeline import`` in an
old engine then means the old pipeline).  Everything else they import is
today's code; ``renamed`` rewrites spellings that changed since.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def modules_at(rev: str, files, renamed=()) -> dict | None:
    """Import ``files`` of revision ``rev``; None when git or the revision is not there.

    Parameters
    ----------
    rev : str
        A git revision of this repository.
    files : sequence of (name, path)
        ``path`` below ``src/dockpose/`` (e.g. ``"wmps/pipeline.py"``), in import order.
    renamed : sequence of (old, new)
        Text replacements applied to every file (attributes renamed since ``rev``).

    Returns
    -------
    dict of str -> module
        By ``name``.
    """
    folder = Path(tempfile.mkdtemp(prefix="dockpose_baseline_"))
    mods, module_of = {}, {}
    for name, path in files:
        try:
            text = subprocess.run(
                ["git", "-C", str(ROOT), "show", f"{rev}:src/dockpose/{path}"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
        except (OSError, subprocess.CalledProcessError):
            return None
        for old, new in module_of.items():
            text = text.replace(f"from {old} import", f"from {new} import")
        for old, new in renamed:
            text = text.replace(old, new)
        mod_name = f"dockpose_baseline_{name}"
        module_of[f"dockpose.{path[:-3].replace('/', '.')}"] = mod_name
        file = folder / f"{mod_name}.py"
        file.write_text(text)
        spec = importlib.util.spec_from_file_location(mod_name, file)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = mod
        spec.loader.exec_module(mod)
        mods[name] = mod
    return mods
