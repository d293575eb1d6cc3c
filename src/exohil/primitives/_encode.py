"""Encode named columns of a recording as DMP weights (library side of ``exohil dmp encode``)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from exohil.errors import DataError, MissingColumnError, TimeAxisError
from exohil.primitives._checks import check_finite_array
from exohil.primitives._discrete import DiscreteDMP
from exohil.primitives._rhythmic import RhythmicDMP
from exohil.units import DEG_PER_RAD


def encode_columns(time_s, columns: Mapping[str, np.ndarray], names: Sequence[str],
                   n_kernels: int | None = None, discrete: bool = False,
                   convention: str = "paper", progress=None) -> dict:
    """Fit DMP weights to each named column (one cycle, or one movement if ``discrete``).

    Parameters
    ----------
    time_s : array (n,)
        Strictly increasing sample times (s). A rhythmic demonstration is one cycle from
        ``time_s[0]`` (phase 0) to ``time_s[-1]`` (phase 2 pi); a discrete one is one movement.
    columns : mapping name -> array (n,) rad
    names : the columns to encode, in order
    n_kernels : J (default 20 rhythmic, 15 discrete)
    discrete : use :class:`DiscreteDMP` instead of :class:`RhythmicDMP`
    convention : rhythmic convention ("paper" or "authors")
    progress : callable(int) or None, called with 1 per column

    Returns
    -------
    dict ``{"columns": {name: {"rmse_deg", "weights", ...}}, "kernels": J, "kind": ...,
    "warnings": [...]}``. The RMSE compares the demonstration with the DMP's own output
    after transients at the demonstration's sample times (the converged cycle for rhythmic
    encoding, the movement from the demonstration's start for discrete), in degrees.
    """
    t = check_finite_array("time_s", time_s, ndim=1)
    if t.size < 2 or np.any(np.diff(t) <= 0.0):
        raise TimeAxisError("time must be strictly increasing with at least 2 samples")
    names = list(names)
    if not names:
        raise MissingColumnError("no columns to encode")
    missing = [n for n in names if n not in columns]
    if missing:
        raise MissingColumnError(f"no column {missing[0]!r}; available: "
                                 f"{', '.join(sorted(columns))}")
    q = np.column_stack([check_finite_array(f"column {n!r}", columns[n], ndim=1)
                         for n in names])
    if q.shape[0] != t.size:
        raise DataError(f"columns have {q.shape[0]} samples, time has {t.size}")
    kind = "discrete" if discrete else "rhythmic"
    j = n_kernels if n_kernels is not None else (15 if discrete else 20)
    s = (t - t[0]) / (t[-1] - t[0])
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if discrete:
            dmp = DiscreteDMP(q.shape[1], n_kernels=j).fit(t, q)
            pred = dmp.evaluate(s)
            extra = [{"y0_rad": float(dmp.y0_[i]), "g_rad": float(dmp.g_[i])}
                     for i in range(q.shape[1])]
        else:
            dmp = RhythmicDMP(q.shape[1], n_kernels=j, convention=convention)
            # resample the cycle onto uniform phase (the fit's grid), same number of samples
            grid = np.linspace(0.0, 1.0, t.size)
            q_uniform = np.column_stack([np.interp(grid, s, q[:, i])
                                         for i in range(q.shape[1])])
            dmp.fit(q_uniform)
            pred = dmp.evaluate(2.0 * math.pi * s)
            extra = [{} for _ in range(q.shape[1])]
    notes.extend(str(w.message) for w in caught)
    rmse = np.sqrt(np.mean((pred - q) ** 2, axis=0)) * DEG_PER_RAD
    out_cols = {}
    for i, name in enumerate(names):
        out_cols[name] = {"rmse_deg": float(rmse[i]),
                          "weights": [float(w) for w in dmp.weights_[i]], **extra[i]}
        if progress is not None:
            progress(1)
    result = {"columns": out_cols, "kernels": int(j), "kind": kind,
              "duration_s": float(t[-1] - t[0]), "n_samples": int(t.size),
              "warnings": notes}
    if not discrete:
        result["convention"] = convention
        result["alpha_z"] = dmp.alpha_z
    return result
