"""Figures: effort and exo power by mode, like the paper's Fig. 14 (walking) and Fig. 16
(stair ascent, stair descent, squat + sit-to-stand).

Each task is a row of three panels, as in the paper: (a) flexor-like effort (the stand-in
for the paper's tibialis-anterior EMG RMS), (b) extensor-like effort (quadriceps-femoris EMG
RMS), (c) the exo's mean transferred power per step. Bars are the mean over strides /
repetitions, whiskers +/- 1 SD, one bar per mode (transparent, normative, optimised, no exo).
The inputs are the dicts returned by :func:`exohil.studies.evaluation.evaluate_modes`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from exohil.errors import ParameterError
from exohil.storage import atomic_path
from exohil.studies.evaluation import MODE_LABELS, TASK_TITLES, caption_modes, fell_back
from exohil.studies.evaluation import mode_results as _as_results

__all__ = ["plot_modes", "save_modes_figure", "caption_modes", "FORMATS", "MODE_LABELS",
           "TASK_TITLES"]

FORMATS = ("png", "pdf", "svg")
_COLORS = {"transparent": "#9e9e9e", "normative": "#4c72b0", "optimised": "#dd8452",
           "noexo": "#55a868"}
_PANELS = (("flexor_rms_nm", "flexor-like effort RMS (N*m)", "TA EMG stand-in"),
           ("extensor_rms_nm", "extensor-like effort RMS (N*m)", "QF EMG stand-in"),
           ("power_per_step_w", "exo power per step (W)", "power transferred"))


def plot_modes(results, *, title: str | None = None, modes: Sequence[str] | None = None):
    """Bar charts with SD whiskers, one row per task, three panels per row.

    Parameters
    ----------
    results : an :func:`~exohil.studies.evaluation.evaluate_modes` result (one task, Fig. 14)
        or a mapping task -> result (several rows, Fig. 16).
    title : str, optional
    modes : sequence of str, optional
        Bar order (default: the modes of each result, in the paper's order).

    Returns
    -------
    matplotlib Figure
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    res = _as_results(results)
    order = ("transparent", "normative", "optimised", "noexo")
    fig, axes = plt.subplots(len(res), 3, figsize=(10.0, 2.9 * len(res) + 0.9),
                             squeeze=False)
    letters = "abcdefghijklmnopqrstuvwxyz"
    for r, (task, result) in enumerate(res.items()):
        ms = [m for m in (modes or order) if m in result["modes"]]
        if not ms:
            raise ParameterError(f"no modes to plot for {task}")
        for c, (key, ylabel, what) in enumerate(_PANELS):
            ax = axes[r, c]
            mean = np.array([result["modes"][m][key]["mean"] for m in ms], dtype=float)
            sd = np.array([result["modes"][m][key]["sd"] for m in ms], dtype=float)
            x = np.arange(len(ms))
            bars = ax.bar(x, mean, yerr=np.nan_to_num(sd), capsize=4,
                          color=[_COLORS.get(m, "0.5") for m in ms], edgecolor="k",
                          linewidth=0.6)
            for bar, m in zip(bars, ms, strict=True):
                if fell_back(m, result["modes"][m]):
                    bar.set_hatch("//")  # the controller faulted: ran transparent after it
            ax.set_xticks(x)
            ax.set_xticklabels([MODE_LABELS.get(m, m) for m in ms], fontsize=8, rotation=15)
            ax.set_ylabel(ylabel, fontsize=8)
            ax.tick_params(axis="y", labelsize=7)
            if key == "power_per_step_w":
                ax.axhline(0.0, color="k", lw=0.6)
            ax.set_title(f"({letters[3 * r + c]}) {TASK_TITLES.get(task, task)}: {what}",
                         fontsize=9)
    if title is None:
        r0 = next(iter(res.values()))
        title = (f"Modes compared on a VIRTUAL wearer ({r0['wearer_id']}; cohort built on "
                 "group-level reference data)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def save_modes_figure(results, out, *, title: str | None = None, dpi: int = 120,
                      figure: str = "Fig. 14") -> dict:
    """Save :func:`plot_modes` to ``out`` (.png, .pdf or .svg, atomically).

    Returns {"path": str, "caption": str}.
    """
    import matplotlib.pyplot as plt

    out = Path(out)
    fmt = out.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ParameterError(f"{out}: unsupported figure format {out.suffix!r}; "
                             f"fix: use one of {', '.join('.' + f for f in FORMATS)}")
    fig = plot_modes(results, title=title)
    try:
        with atomic_path(out, suffix=out.suffix) as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt)
    finally:
        plt.close(fig)
    return {"path": str(out), "caption": caption_modes(results, figure=figure)}
