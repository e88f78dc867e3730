"""``dockpose`` command-line entry point.

Sub-commands live in their own modules and are imported lazily
(:mod:`dockpose.cli.lazy`).  Known failures
(:class:`dockpose.errors.DockposeError`) print one line on stderr and exit 1;
so does an ``OSError`` that a writer did not already name (a safety net).
"""

from __future__ import annotations

import sys

import click

from dockpose import __version__
from dockpose.cli.lazy import LazyGroup
from dockpose.errors import DockposeError

_C = "dockpose.cli."
COMMANDS = {
    "wmps": (_C + "wmps", "wmps", "wMPS: simulate raw events, solve poses, locate receivers."),
    "vision": (_C + "vision", "vision", "Petal vision: render, measure, calibrate the camera."),
    "experiment": (_C + "experiment", "experiment", "The papers' experiments."),
    "layout": (_C + "layout", "layout", "wMPS network design: coverage maps, optimisation."),
    "body": (_C + "calibrate", "body", "Body-frame construction from tracker data."),
    "network": (_C + "calibrate", "network", "Network calibration with a scale bar."),
    "evaluate": (_C + "evaluate", "evaluate", "Compare measured poses with truth."),
    "export": (_C + "export", "export", "Poses and truth in other tools' formats (TUM for evo)."),
    "stream": (_C + "stream", "stream", "Live pose stream: echo it, record it."),
}


@click.group(cls=LazyGroup, lazy_commands=COMMANDS)
@click.version_option(__version__, prog_name="dockpose")
def cli():
    """dockpose: dynamic 6-DOF measurement for rendezvous-and-docking labs."""


def main(argv=None):
    """Run the CLI; known errors become one line on stderr and exit code 1."""
    try:
        cli.main(args=argv, prog_name="dockpose", standalone_mode=False)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(1)
    except DockposeError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except OSError as exc:  # the environment, not the data: a file that vanished, a full disk
        where = f"{exc.filename}: " if exc.filename else ""
        click.echo(f"error: {where}{exc.strerror or exc}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        sys.exit(130)
    sys.exit(0)


if __name__ == "__main__":  # pragma: no cover
    main()
