"""Figure: a dataset's curves over the reference bands, per task and joint (like paper Fig. 6).

Rows are the tasks present (walking, stair ascent, stair descent, squat, sit-to-stand), columns
hip and knee. Each panel shows the reference mean +/- 1 SD band (Bovi et al. 2011 adult for
the gait tasks, the approximate published-range template for squat and sit-to-stand), the
wearers' mean curves (thin lines), and the dataset's mean +/- 1 SD (between wearers).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exohil.data import Dataset
from exohil.data.reference import REFERENCE_JOINTS
from exohil.data.stats import cohort_stats
from exohil.errors import ParameterError
from exohil.storage import atomic_path

FORMATS = ("png", "pdf", "svg", "jpg")

_TITLES = {"walking": "Walking", "stair_ascent": "Stair ascent",
           "stair_descent": "Stair descent", "squat": "Squat", "sit_to_stand": "Sit-to-stand"}


def plot_cohort(dataset: Dataset, *, title: str | None = None, stats: dict | None = None):
    """Build the figure; returns ``(matplotlib Figure, stats dict with curves)``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    st = stats if stats is not None else cohort_stats(dataset, include_curves=True)
    tasks = [t for t in st["tasks"] if st["tasks"][t]["joints"]]
    fig, axes = plt.subplots(len(tasks), 2, figsize=(9.0, 2.3 * len(tasks) + 0.8),
                             squeeze=False, sharex=True)
    pct = np.linspace(0.0, 100.0, 101)
    for r, task in enumerate(tasks):
        info = st["tasks"][task]
        for c, joint in enumerate(REFERENCE_JOINTS):
            ax = axes[r, c]
            if joint not in info["joints"]:
                ax.set_axis_off()
                continue
            cur = info["joints"][joint]["curves"]
            x = np.linspace(0.0, 100.0, cur["mean_deg"].size)
            rm, rs = cur["ref_mean_deg"], cur["ref_sd_deg"]
            ax.fill_between(x, rm - rs, rm + rs, color="0.8", label="reference mean +/- SD")
            ax.plot(x, rm, color="k", lw=1.2, label="reference mean")
            for wm in cur["wearer_means_deg"]:
                ax.plot(x, wm, color="tab:blue", lw=0.5, alpha=0.35)
            m, s = cur["mean_deg"], cur["sd_deg"]
            ax.plot(x, m, color="tab:red", lw=1.5, label="dataset mean")
            ax.plot(x, m - s, color="tab:red", lw=0.8, ls="--")
            ax.plot(x, m + s, color="tab:red", lw=0.8, ls="--", label="dataset mean +/- SD")
            mf = info["joints"][joint]["match_fraction"]
            ax.set_title(f"{_TITLES.get(task, task)}, {joint} (match {mf:.2f})", fontsize=9)
            ax.set_ylabel("flexion (deg)", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.set_xlim(0, 100)
        axes[r, 0].set_xlim(pct[0], pct[-1])
    for c in range(2):
        axes[-1, c].set_xlabel("% gait cycle / % movement", fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, frameon=False)
    kind = str(st.get("kind", "dataset"))
    if title is None:
        if kind.startswith("virtual cohort"):
            title = (f"VIRTUAL cohort ({st['n_wearers']} generated wearers, not recordings) "
                     f"over reference bands")
        else:
            title = f"Dataset ({st['n_wearers']} wearers) over reference bands"
    mf = st.get("match_fraction")
    sub = ("Bovi et al. 2011 adult (gait) and published-range templates (squat, sit-to-stand)"
           + (f"; match_fraction {mf:.3f}" if mf is not None else ""))
    fig.suptitle(f"{title}\n{sub}", fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 0.95))
    return fig, st


def save_cohort_figure(dataset: Dataset, out, *, title: str | None = None, dpi: int = 120
                       ) -> dict:
    """Save the figure to ``out`` (format from the suffix: .png, .pdf, .svg), atomically.

    Returns the stats dict (without curves) used for the figure.
    """
    import matplotlib.pyplot as plt

    out = Path(out)
    fmt = out.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ParameterError(f"{out}: unsupported figure format {out.suffix!r}; "
                             f"fix: use one of {', '.join('.' + f for f in FORMATS)}")
    fig, st = plot_cohort(dataset, title=title)
    try:
        with atomic_path(out, suffix=out.suffix) as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt)
    finally:
        plt.close(fig)
    for t in st["tasks"].values():
        for j in t["joints"].values():
            j.pop("curves", None)
    return st


__all__ = ["plot_cohort", "save_cohort_figure"]
