"""Shared pieces of the command layer: JSON output, progress bars, error reporting.

Conventions of every command that measures something:

- ``--json`` prints exactly one JSON object on stdout; human text goes to stderr;
- long work shows a rich progress bar on stderr unless ``--json`` is given or stderr is not
  a TTY;
- an :class:`exohil.errors.ExohilError` becomes a one-line message on stderr and exit code 2.
"""

from __future__ import annotations

import contextlib
import functools
import sys
from collections.abc import Callable, Iterator

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from exohil.errors import ExohilError
from exohil.jsonutil import to_json

err_console = Console(stderr=True, highlight=False)


def emit_json(obj) -> None:
    """Print ``obj`` as the one JSON object of a ``--json`` command."""
    sys.stdout.write(to_json(obj) + "\n")
    sys.stdout.flush()


def say(msg: str) -> None:
    """Human-readable text, always on stderr."""
    err_console.print(msg)


def show_progress(json_mode: bool) -> bool:
    return (not json_mode) and sys.stderr.isatty()


@contextlib.contextmanager
def progress_bar(description: str, total: float | None, enabled: bool
                 ) -> Iterator[Callable[[float], None]]:
    """Context yielding ``advance(n)``; draws a bar on stderr when ``enabled``."""
    if not enabled:
        yield lambda n=1: None
        return
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=err_console,
                  transient=False) as prog:
        task = prog.add_task(description, total=total)
        yield lambda n=1: prog.advance(task, n)


def handle_errors(fn):
    """Decorator: turn exohil errors (and missing files) into a message and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (ExohilError, FileNotFoundError) as exc:
            err_console.print(f"[bold red]error:[/] {exc}")
            raise typer.Exit(2) from None

    return wrapper
