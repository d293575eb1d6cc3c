"""Figures of the anomaly benchmark: the ROC curves (Fig. 9 analogue) and the streaming score
through a conflict (Figs. 7-8 analogues), from
:func:`exohil.studies.anomaly.benchmark.figure_data`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["save_anomaly_figures"]


def save_anomaly_figures(data: dict, out) -> list[Path]:
    """Write ``anomaly_roc.png`` and one ``anomaly_trace_SCENARIO.png`` per scenario with a
    trace into the folder ``out``; returns the paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    scen = data["scenarios"]
    fig, axes = plt.subplots(1, len(scen), figsize=(4.2 * len(scen), 4), squeeze=False)
    for ax, sc in zip(axes[0], scen, strict=True):
        for inputs, style in zip(data["names"], ("-", "--", ":", "-."), strict=True):
            if inputs in data["roc"][sc]:
                fpr, tpr = data["roc"][sc][inputs]
                a = np.trapezoid(tpr, fpr)
                ax.plot(fpr, tpr, style, label=f"{inputs} (AUC {a:.2f})")
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.8)
        ax.set(title=f"{sc} (medium)", xlabel="false positive rate",
               ylabel="true positive rate", xlim=(0, 1), ylim=(0, 1.01))
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    p = out / "anomaly_roc.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    paths.append(p)
    for sc in scen:
        tr = data["traces"].get(sc)
        if tr is None:
            continue
        t, lab = tr["time_s"], tr["label"]
        fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        for a in ax:
            a.fill_between(t, 0, 1, where=lab, color="tab:red", alpha=0.15,
                           transform=a.get_xaxis_transform(), label="conflict")
        ax[0].plot(t, tr["tau_spring_knee_l"], lw=0.7, label="tau_spring knee_l")
        ax[0].set_ylabel("N*m")
        ax[0].legend(loc="upper right", fontsize=8)
        if not tr["calibrated"]:
            ax[1].plot(tr["score_t"], tr["score"], lw=1.0, label="score s (both)")
            ax[1].axhline(tr["threshold"], color="k", ls="--", lw=0.8, label="normal q99")
            ax[1].set(xlabel="time (s)", ylabel="s")
        else:
            ax[1].plot(tr["score_t"], tr["score"], lw=1.0,
                       label="s / wearer's normal median (both)")
            ax[1].axhline(1.0, color="k", ls="--", lw=0.8, label="wearer's normal median")
            ax[1].set(xlabel="time (s)", ylabel="calibrated s")
        ax[1].legend(loc="upper right", fontsize=8)
        ax[0].set_title(f"anomaly score during {sc} (medium), held-out wearer walking "
                        f"({tr['mode']})")
        fig.tight_layout()
        p = out / f"anomaly_trace_{sc}.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)
    return paths
