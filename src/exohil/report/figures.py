"""One entry point for every figure a study asks for: :func:`draw` (the ``draw`` callable
of :mod:`exohil.studies.figures`)."""

from __future__ import annotations

from pathlib import Path

from exohil.errors import ParameterError

__all__ = ["draw", "KINDS"]

#: figure kinds :func:`draw` knows, with what ``data`` is
KINDS = {
    "anomaly": "exohil.studies.anomaly.benchmark.figure_data(...) (path: a folder)",
    "cohort": "an exohil.data.Dataset",
    "impedance": "exohil.studies.control.simulated.sim_holding_run(...) or the testbed run",
    "lambda_sweep": "a list of personalisation results, one per lambda",
    "hil_convergence": "(runs, summary) of exohil.studies.hil.benchmark.run_hil_benchmark",
    "modes": "exohil.studies.evaluation.evaluate_modes / evaluate_tasks result",
    "translator": "an exohil.studies.translator.benchmark.TranslatorBenchmark",
}


def draw(kind: str, data, path, **options):
    """Draw figure ``kind`` of ``data`` at ``path``; returns what the figure function does
    (its path, or a list of paths for ``anomaly``, or ``{"path", "caption"}`` for
    ``modes``)."""
    path = Path(path)
    if kind == "anomaly":
        from exohil.report.figures_anomaly import save_anomaly_figures
        return save_anomaly_figures(data, path)
    if kind == "cohort":
        from exohil.report.figures_cohort import save_cohort_figure
        return save_cohort_figure(data, path, **options)
    if kind == "impedance":
        from exohil.report.figures_impedance import plot_impedance_figure
        return plot_impedance_figure(data, path, **options)
    if kind == "lambda_sweep":
        from exohil.report.figures_hil import plot_lambda_sweep
        return plot_lambda_sweep(data, path)
    if kind == "hil_convergence":
        from exohil.report.figures_hil import plot_convergence
        runs, summary = data
        plot_convergence(runs, summary, path)
        return path
    if kind == "modes":
        from exohil.report.figures_modes import save_modes_figure
        return save_modes_figure(data, path, **options)
    if kind == "translator":
        from exohil.report.figures_translator import save_figure
        save_figure(data, path, **options)
        return path
    raise ParameterError(f"unknown figure kind {kind!r}; known: {', '.join(KINDS)}")
