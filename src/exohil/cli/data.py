"""``exohil data import``: bring your own recordings."""

from __future__ import annotations

from pathlib import Path

import typer

from exohil.cli import data_app
from exohil.cli._common import emit_json, handle_errors, say


@data_app.command("import")
@handle_errors
def data_import(
    source: Path = typer.Argument(..., help="Manifest CSV (file,wearer,task,trial[,height_m,"
                                            "mass_kg,age_y,sex]) or a LocoHub .parquet file."),
    out: Path = typer.Option(..., "--out", help="Dataset file to write (.h5)."),
    radians: bool = typer.Option(False, "--radians", help="CSV angles are in radians "
                                                          "(default: degrees)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON summary on stdout."),
):
    """Build a dataset file (the format `exohil cohort generate` writes) from recordings."""
    from exohil.data.importer import import_any

    ds = import_any(source, radians=radians) if source.suffix.lower() != ".parquet" \
        else import_any(source)
    ds.save(out)
    summary = {"out": str(out), "wearers": len(ds.wearer_ids), "trials": len(ds),
               "tasks": {t: len(ds.select(task=t)) for t in ds.tasks}}
    if json_out:
        emit_json(summary)
    else:
        say(f"wrote {out}: {summary['wearers']} wearers, {summary['trials']} trials "
            f"({', '.join(f'{k}: {v}' for k, v in summary['tasks'].items())})")
