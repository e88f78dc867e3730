"""Progress and run summaries for every long command: one helper, one look.

On a terminal (stderr is a TTY) a stage shows a rich progress bar with the
count, the rate and the time left; elsewhere (a log file, a pipe, CI) it
prints one line per stage when the stage ends.  Progress goes to stderr, so
the results on stdout stay machine-readable.  Every command ends with one
summary line (:func:`summary_line`) that counts the statuses.

Usage::

    from dockpose.cli.progress import stage, summary_line

    with stage("measuring", total=len(frames), unit="frames") as advance:
        for f in frames:
            ...
            advance()                      # or advance(n)
    click.echo(summary_line("measured", statuses, elapsed_s))

Library functions take a ``progress`` callback ``progress(n_done_increment)``;
the command passes ``advance`` to them.  :func:`compiling` wraps the first call
of numba kernels so that the wait is announced and measured.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator

import click

#: Environment variable that forces the plain (one line per stage) form.
PLAIN_ENV = "DOCKPOSE_PLAIN_PROGRESS"


def _interactive() -> bool:
    if os.environ.get(PLAIN_ENV):
        return False
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def _fmt_duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s:02d} s"


def stage_line(label: str, done: int, total: int | None, unit: str, elapsed_s: float) -> str:
    """The one line that ends a stage: ``"<label>: 240/240 frames in 12.3 s (19.5 frames/s)"``."""
    if total is None and not done:
        return f"{label}: done in {_fmt_duration(elapsed_s)}"
    count = f"{done}/{total}" if total is not None else f"{done}"
    rate = f" ({done / elapsed_s:.3g} {unit}/s)" if elapsed_s > 0 and done else ""
    return f"{label}: {count} {unit} in {_fmt_duration(elapsed_s)}{rate}"


@contextlib.contextmanager
def stage(
    label: str,
    total: int | None,
    unit: str = "items",
    quiet: bool = False,
    first_note: str | None = None,
) -> Iterator[Callable[[int], None]]:
    """A stage of a command with a known (or unknown) amount of work.

    Parameters
    ----------
    label : str
        What the stage does, e.g. ``"rendering"``.
    total : int or None
        Units of work; None when unknown (the bar then shows a count only).
    unit : str
        Name of a unit, plural (``"frames"``, ``"epochs"``, ``"evaluations"``).
    quiet : bool
        Show nothing.
    first_note : str, optional
        Shown until the first unit is done (e.g. :func:`compile_note`); off a
        terminal it is printed at the start, and the time of the first unit
        is printed when it ends.

    Yields
    ------
    advance : callable
        ``advance(n=1)``: n more units done.
    """
    done = 0
    t0 = time.perf_counter()
    if quiet:

        def advance_quiet(n: int = 1) -> None:
            pass

        yield advance_quiet
        return
    if not _interactive():
        if first_note:
            click.echo(f"{label}: {first_note}", err=True)

        def advance_plain(n: int = 1) -> None:
            nonlocal done
            if first_note and not done and n:
                took = _fmt_duration(time.perf_counter() - t0)
                click.echo(f"{label}: first {unit[:-1] or unit} done after {took}", err=True)
            done += int(n)

        yield advance_plain
        click.echo(stage_line(label, done, total, unit, time.perf_counter() - t0), err=True)
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = [
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn(unit),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
    ]
    bar = Progress(*columns, console=Console(stderr=True), transient=True)
    task = bar.add_task(f"{label} ({first_note})" if first_note else label, total=total, rate="")

    def advance_bar(n: int = 1) -> None:
        nonlocal done
        done += int(n)
        dt = time.perf_counter() - t0
        rate = f"{done / dt:.3g}/s" if dt > 0 else ""
        bar.update(task, advance=int(n), rate=rate, description=label)

    with bar:
        yield advance_bar
    click.echo(stage_line(label, done, total, unit, time.perf_counter() - t0), err=True)


def track(items: Iterable, label: str, total: int | None = None, unit: str = "items"):
    """Iterate over ``items`` inside a :func:`stage` (one unit per item)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)
    with stage(label, total, unit) as advance:
        for item in items:
            yield item
            advance(1)


def status_counts(statuses: Iterable) -> str:
    """``"ok 238, too_few_vertices_active 2"``: the statuses by count, ``ok`` first."""
    counts = Counter(str(s) for s in statuses)
    order = sorted(counts, key=lambda s: (s != "ok", -counts[s], s))
    return ", ".join(f"{s} {counts[s]}" for s in order) if counts else "none"


def summary_line(what: str, statuses: Iterable, elapsed_s: float | None = None, extra="") -> str:
    """The one line that ends a command: counts, statuses by count, time.

    ``"done: 240 frames measured (ok 238, pnp_failed_active 2) in 12.3 s; wrote out/poses.csv"``
    """
    statuses = list(statuses)
    took = f" in {_fmt_duration(elapsed_s)}" if elapsed_s is not None else ""
    tail = f"; {extra}" if extra else ""
    return f"done: {len(statuses)} {what} ({status_counts(statuses)}){took}{tail}"


#: CPU time of the one-off compilation of a package's numba kernels, s (measured on
#: a cold cache, BENCHMARKS.md); the wall time is longer on a busy machine.
COMPILE_ESTIMATE_S = {"vision": 70.0}


@contextlib.contextmanager
def compiling(what: str, needed: bool, estimate_s: float | None = None) -> Iterator[None]:
    """Announce and time a one-off compilation of numba kernels.

    Parameters
    ----------
    what : str
        Which kernels (``"vision"``, ``"wmps"``): the message names them.
    needed : bool
        False when the kernels are already cached: then nothing is printed.
    estimate_s : float, optional
        Expected duration; defaults to :data:`COMPILE_ESTIMATE_S`.
    """
    if not needed:
        yield
        return
    est = estimate_s if estimate_s is not None else COMPILE_ESTIMATE_S.get(what)
    about = f" (about {_fmt_duration(est)} of CPU time)" if est else ""
    click.echo(
        f"first run: compiling the {what} kernels to machine code{about}; "
        "they are cached for later runs",
        err=True,
    )
    t0 = time.perf_counter()
    yield
    click.echo(
        f"compiled the {what} kernels in {_fmt_duration(time.perf_counter() - t0)}", err=True
    )


def kernels_cached(package: str) -> bool:
    """Whether numba has cached compiled kernels of ``dockpose.<package>`` on this machine.

    Looks for numba's index files (``*.nbi``) beside the package's modules;
    a changed source recompiles anyway, so this is the common case, not a promise.
    """
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec(f"dockpose.{package}")
    if spec is None or not spec.submodule_search_locations:
        return False
    folder = Path(next(iter(spec.submodule_search_locations))) / "__pycache__"
    return folder.is_dir() and any(folder.glob("*.nbi"))


def compile_note(package: str, estimate_s: float | None = None) -> str | None:
    """The first-run note for :func:`stage` when the kernels of ``package`` are not cached."""
    if kernels_cached(package):
        return None
    est = estimate_s if estimate_s is not None else COMPILE_ESTIMATE_S.get(package)
    about = f", about {_fmt_duration(est)} of CPU time" if est else ""
    return f"first run: compiling the {package} kernels to machine code{about}; cached afterwards"


def fit_table(lines: list[str], width: int = 100, wide: bool = False) -> list[str]:
    """Lines of a table cut to ``width`` columns (with a marker) unless ``wide``."""
    if wide:
        return lines
    return [ln if len(ln) <= width else ln[: width - 1] + "…" for ln in lines]
