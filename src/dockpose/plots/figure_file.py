"""Writing a matplotlib figure to a PNG file by the rules of every output of dockpose."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from dockpose.io.common import writing  # noqa: E402


def save_figure(fig, path, dpi: int | None = 110) -> Path:
    """Save ``fig`` as ``path`` (folders created, failure an InputError naming it); close it."""
    try:
        with writing(path) as p:
            fig.savefig(p, dpi=dpi)
    finally:
        plt.close(fig)
    return p
