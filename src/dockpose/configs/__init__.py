"""Built-in configuration files: the papers' layouts, bodies and mechanisms.

``config_path("wmps/table1_roof_network.yaml")`` gives the path of a shipped file.
"""

from __future__ import annotations

from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent


def config_path(name: str) -> Path:
    """Path of a built-in configuration file, e.g. ``"wmps/table3_body.yaml"``."""
    path = CONFIG_DIR / name
    if not path.is_file():
        available = sorted(str(p.relative_to(CONFIG_DIR)) for p in CONFIG_DIR.rglob("*.yaml"))
        raise FileNotFoundError(f"no built-in config '{name}'; available: {available}")
    return path
