"""The impedance figure (like the paper's Fig. 12): score, weight w(s) and impedance vector z
through a holding conflict."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_impedance_figure(log: dict, out, *, stand_in: bool = True,
                          plant: str = "SEA leg testbed",
                          score_name: str = "cycle-to-cycle change of tau_hat") -> Path:
    """Save a 3-panel figure (calibrated score, w(s), z) to ``out`` (PNG); returns the path.

    ``log``: ``t`` (N,), ``score_cal`` (N,), ``w`` (N,), ``z`` (N, k), optional ``hold``
    (onset, end), ``z_labels`` (k names) and ``residual`` (N, k): the impedance residual
    ``w C_d z`` in N*m, drawn as a fourth panel when given (``z`` is that residual over the
    admittance ``w C_d``, so a lower ``w`` shows the same torque error as a larger ``z``)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = log["t"]
    resid = log.get("residual")
    n_ax = 3 if resid is None else 4
    fig, ax = plt.subplots(n_ax, 1, figsize=(7.5, 6.5 if n_ax == 3 else 8.2), sharex=True)
    on, off = log.get("hold", (np.nan, np.nan))
    for a in ax:
        a.axvspan(on, off, color="0.9", label="holding conflict")
    ax[0].plot(t, log["score_cal"], lw=1.0, color="C3")
    ax[0].set_ylabel("score s\n(calibrated)")
    title = f"Variable impedance through a holding conflict ({plant})"
    if stand_in:
        title += f"\nstand-in score ({score_name}), not the VAE detector"
    else:
        title += "\nscore: trained VAE anomaly detector (StreamingScorer)"
    ax[0].set_title(title, fontsize=9)
    ax[1].plot(t, log["w"], lw=1.2, color="C0")
    ax[1].set_ylabel("w(s)")
    ax[1].set_ylim(0, 2.2)
    labels = log.get("z_labels") or ["z hip", "z knee"]
    for i in range(log["z"].shape[1]):
        ax[2].plot(t, log["z"][:, i], lw=0.8, label=labels[i] if i < len(labels) else None)
    ax[2].set_ylabel("z (rad/s)")
    ax[2].legend(loc="upper right", fontsize=8)
    if resid is not None:
        for i in range(resid.shape[1]):
            ax[3].plot(t, resid[:, i], lw=0.8)
        ax[3].set_ylabel("w C_d z (N*m)\nimpedance residual")
    # y range from t >= 1 s: the controller's start-up transient would flatten the traces
    late = t >= min(1.0, 0.5 * float(t[-1]))
    for a, x in ((ax[2], log["z"]), (ax[3] if resid is not None else None, resid)):
        if a is None:
            continue
        xl = np.abs(np.asarray(x)[late])
        xl = xl[np.isfinite(xl)]
        if xl.size:
            lim = 1.15 * float(xl.max())
            if lim > 0:
                a.set_ylim(-lim, lim)
    ax[-1].set_xlabel("time (s)")
    ax[0].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
