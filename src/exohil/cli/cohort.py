"""``exohil cohort generate|stats|plot``: the virtual cohort."""

from __future__ import annotations

from pathlib import Path

import typer

from exohil.cli import cohort_app
from exohil.cli._common import emit_json, handle_errors, progress_bar, say, show_progress
from exohil.data import TASKS


@cohort_app.command("generate")
@handle_errors
def cohort_generate(
    subjects: int = typer.Option(10, "--subjects", "-n", help="Number of wearers (>= 1)."),
    seed: int = typer.Option(0, "--seed", help="Random seed (same seed -> identical file)."),
    out: Path = typer.Option(..., "--out", help="Dataset file to write (.h5)."),
    trials: int = typer.Option(3, "--trials", help="Trials per wearer and task."),
    cycles: int = typer.Option(8, "--cycles", help="Gait cycles per walking/stair trial."),
    fs_hz: float = typer.Option(100.0, "--fs", help="Sample rate (Hz)."),
    tasks: str = typer.Option(",".join(TASKS), "--tasks",
                              help="Comma-separated tasks to generate."),
    null: bool = typer.Option(False, "--null", help="Null cohort: each wearer's tasks drawn "
                                                    "independently (no cross-task relation)."),
    iid: bool = typer.Option(False, "--iid", help="Independent wearers (no moment matching "
                                                  "of the cohort's draws)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON summary on stdout."),
):
    """Generate a VIRTUAL cohort around Bovi 2011 and published squat/sit-to-stand data."""
    from exohil.data.cohort import generate_cohort

    with progress_bar("generating wearers", subjects if subjects > 0 else None,
                      enabled=show_progress(json_out)) as advance:
        ds = generate_cohort(subjects, seed, trials_per_task=trials, fs_hz=fs_hz,
                             cycles_per_trial=cycles, independent_tasks=null,
                             tasks=tuple(t.strip() for t in tasks.split(",") if t.strip()),
                             moment_match=not iid, progress=advance)
    ds.save(out)
    summary = {"out": str(out), "kind": ds.meta["kind"], "wearers": len(ds.wearer_ids),
               "trials": len(ds), "seed": seed,
               "tasks": {t: len(ds.select(task=t)) for t in ds.tasks}}
    if json_out:
        emit_json(summary)
    else:
        say(f"wrote {out}: {summary['kind']}, {summary['wearers']} wearers, "
            f"{summary['trials']} trials (generated, not recordings)")


@cohort_app.command("stats")
@handle_errors
def cohort_stats_cmd(
    file: Path = typer.Argument(..., help="Dataset file (cohort generate or data import)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
):
    """Compare a dataset with Bovi 2011 (gait) and the squat/sit-to-stand templates."""
    from exohil.data import Dataset
    from exohil.data.stats import cohort_stats

    st = cohort_stats(Dataset.load(file))
    st = {"file": str(file), **st}
    if json_out:
        emit_json(st)
        return
    mf, mt = st["match_fraction"], st["match_fraction_templates"]
    say(f"{file}: {st['kind']}, {st['n_wearers']} wearers")
    say(f"match_fraction (Bovi tasks): {'n/a' if mf is None else f'{mf:.3f}'}   "
        f"templates: {'n/a' if mt is None else f'{mt:.3f}'}")
    for task, t in st["tasks"].items():
        for joint, j in t["joints"].items():
            say(f"  {task:14s} {joint:5s} match {j['match_fraction']:.2f}  mean-ok "
                f"{j['mean_ok_fraction']:.2f}  sd-ok {j['sd_ok_fraction']:.2f}  "
                f"rmse {j['rmse_mean_deg']:.1f} deg  ({t['n_cycles']} cycles, "
                f"{t['n_rejected']} rejected)")


@cohort_app.command("plot")
@handle_errors
def cohort_plot(
    file: Path = typer.Argument(..., help="Dataset file."),
    out: Path = typer.Option(..., "--out", help="Image to write (.png, .pdf, .svg)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON summary on stdout."),
):
    """Cohort curves over the reference bands for each task and joint (like paper Fig. 6)."""
    from exohil.data import Dataset
    from exohil.report.figures_cohort import save_cohort_figure

    st = save_cohort_figure(Dataset.load(file), out)
    if json_out:
        emit_json({"out": str(out), "match_fraction": st["match_fraction"],
                   "match_fraction_templates": st["match_fraction_templates"]})
    else:
        say(f"wrote {out}")
