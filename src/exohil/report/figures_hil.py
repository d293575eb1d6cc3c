"""Figures of the HIL studies: the lambda sweep (Fig. 13 analogue) and the optimiser
benchmark's convergence."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exohil.studies.hil.benchmark import BAND

__all__ = ["plot_lambda_sweep", "plot_convergence"]


def plot_lambda_sweep(results: list[dict], path) -> Path:
    """Fig. 13-like figure: the optimised knee cycle for every lambda, and the wearer's intent.

    lambda = 1 blue, lambda = 0 red, lambdas in between as mean +/- SD (black), as in the
    paper's figure; the wearer's intent dashed.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    pct = np.linspace(0, 100, 101)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for j, ax in enumerate(axes):
        mid = [np.asarray(r["q_d_best_rad"])[:, j] for r in results if 0 < r["lambda"] < 1]
        for r in results:
            q = np.degrees(np.asarray(r["q_d_best_rad"])[:, j])
            if r["lambda"] == 1:
                ax.plot(pct, q, color="tab:blue", label="lambda = 1")
            elif r["lambda"] == 0:
                ax.plot(pct, q, color="tab:red", label="lambda = 0")
        if mid:
            m = np.degrees(np.mean(mid, axis=0))
            sd = np.degrees(np.std(mid, axis=0))
            ax.plot(pct, m, color="k", label="0 < lambda < 1 (mean)")
            ax.fill_between(pct, m - sd, m + sd, color="k", alpha=0.2)
        ax.plot(pct, np.degrees(np.asarray(results[0]["q_h_rad"])[:, j]), "k--", lw=0.8,
                label="wearer intent")
        ax.set_xlabel("gait cycle (%)")
        ax.set_title(("left", "right")[j] + " knee")
    axes[0].set_ylabel("knee flexion (deg)")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"HIL optimisation vs lambda ({results[0]['evaluator']} evaluator)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_convergence(runs: list[dict], summary: dict, path) -> None:
    """Median over runs of deployed cost / best cost vs evaluation, one line per method."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    best = {w: v["best_cost"] for w, v in summary["wearers"].items()}
    fig, ax = plt.subplots(figsize=(6, 4))
    for m in summary["methods"]:
        rs = [r for r in runs if r["method"] == m]
        if not rs:
            continue
        curves = np.array([np.asarray(r["true_deployed"]) / best[r["wearer"]] for r in rs])
        ax.plot(np.arange(1, curves.shape[1] + 1), np.median(curves, axis=0), label=m)
    ax.axhline(1.0 + BAND, color="k", ls="--", lw=0.8, label="5 % band")
    ax.set_xlabel("evaluation (7 strides each)")
    ax.set_ylabel("deployed cost / best found (median)")
    ax.set_yscale("log")
    ax.set_title(f"HIL benchmark ({summary['evaluator']} evaluator)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
