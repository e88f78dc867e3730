"""The ``--rerun TARGET`` option of the commands that measure poses (:mod:`dockpose.viewer`)."""

from __future__ import annotations

import click


def rerun_option(what: str):
    """``--rerun spawn|FILE.rrd|rerun+http://...`` into the parameter ``rerun_target``.

    ``what`` completes the help text: what the command logs to the viewer.
    """
    return click.option(
        "--rerun",
        "rerun_target",
        default=None,
        metavar="spawn|FILE.rrd|rerun+http://...",
        help=f"Also log {what} to a rerun viewer (optional extra dockpose[viewer]).",
    )
