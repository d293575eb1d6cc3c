"""Hidden commands for verb-first spellings: each exits 2 with one line naming the command to
use (CHANGELOG.md maps every spelling and option)."""

from __future__ import annotations

import typer

from exohil.cli import app
from exohil.cli._common import error_line

#: command -> its spelling, or {subcommand: spelling} for a group.
SPELLINGS: dict[str, str | dict[str, str]] = {
    "simulate": "exohil sim run",
    "personalize": "exohil hil run",
    "encode": "exohil dmp encode",
    "screenshot": "exohil report screenshot",
    "train": {"anomaly": "exohil anomaly train", "translator": "exohil translator train"},
    "benchmark": {"anomaly": "exohil anomaly benchmark",
                  "translator": "exohil translator benchmark",
                  "hil": "exohil hil benchmark"},
    "figure": {"cohort": "exohil cohort plot", "impedance": "exohil control holding"},
}


def spelling(command: str, args: list[str]) -> str:
    """The one-line message for ``exohil COMMAND ARGS...``."""
    target = SPELLINGS[command]
    if isinstance(target, str):
        return f"`exohil {command}` is spelled `{target}` (same options)"
    sub = args[0] if args else None
    if sub in target:
        note = ("; research options are --config / --set keys"
                if command == "benchmark" and sub in ("anomaly", "translator", "hil") else "")
        return f"`exohil {command} {sub}` is spelled `{target[sub]}`{note}"
    return (f"`exohil {command}` is not a command; use "
            + " or ".join(f"`{t}`" for t in target.values()))


def _register(command: str) -> None:
    @app.command(command, hidden=True, add_help_option=False,
                 context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
    def _old(ctx: typer.Context):
        error_line(spelling(command, list(ctx.args)))
        raise typer.Exit(2)


for _name in SPELLINGS:
    _register(_name)
