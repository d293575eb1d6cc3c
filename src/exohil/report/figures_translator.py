"""Figure of the translator benchmark: the Fig. 10 analogue."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from exohil.data import RHYTHMIC_TASKS
from exohil.errors import ParameterError
from exohil.learning.translator import TARGET_TASKS
from exohil.storage import atomic_path
from exohil.studies.translator.benchmark import TranslatorBenchmark

__all__ = ["save_figure"]


def save_figure(bench: TranslatorBenchmark, path, model: str = "nn",
                kernels: Mapping[str, int] | None = None, joint: str | None = None) -> None:
    """Fig. 10 analogue: per task, true mean +/- SD (red) vs predicted mean +/- SD (black).

    ``kernels`` maps task -> J to plot (default J = 20 for rhythmic tasks, J_d = 15 for
    discrete ones, else the first encoded). ``joint`` defaults to ``knee_l`` (the actuated
    joint) when encoded. Bands: SD over wearers (true) and over held-out predictions.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in TARGET_TASKS if t in bench.traj]
    if not tasks:
        raise ParameterError("nothing to plot")
    joints = list(bench.joints)
    if joint is None:
        joint = "knee_l" if "knee_l" in joints else (joints[-1] if joints else None)
    ji = joints.index(joint) if joint in joints else 0
    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5), squeeze=False)
    default = {t: (20 if t in RHYTHMIC_TASKS else 15) for t in tasks}
    default.update(dict(kernels or {}))
    for ax, task in zip(axes.ravel(), tasks, strict=False):
        js = sorted(bench.traj[task])
        j = default[task] if default[task] in js else js[0]
        true = np.degrees(bench.true_traj[task][:, :, ji])
        pred = np.degrees(bench.traj[task][j][model][:, :, ji])
        x = np.linspace(0, 100, true.shape[1])
        for arr, color, label in ((true, "tab:red", "true"),
                                  (pred, "black", f"{model} (LOWO)")):
            mu, sd = arr.mean(0), arr.std(0)
            ax.plot(x, mu, color=color, lw=1.8, label=label)
            ax.fill_between(x, mu - sd, mu + sd, color=color, alpha=0.2, lw=0)
        r = bench.rmse_deg[task][j][model]
        ax.set_title(f"{task.replace('_', ' ')} ({'J' if task in RHYTHMIC_TASKS else 'J_d'}"
                     f"={j}): RMSE {np.mean(r):.2f} deg")
        ax.set_xlabel("% cycle" if task in RHYTHMIC_TASKS else "% movement")
        ax.set_ylabel(f"{joint} flexion (deg)")
        ax.legend(fontsize=8)
    for ax in axes.ravel()[len(tasks):]:
        ax.axis("off")
    fig.suptitle("Task translation, leave-one-wearer-out (virtual cohort unless stated)",
                 fontsize=10)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
