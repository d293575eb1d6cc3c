"""Closed-loop metrics of the impedance controller (the acceptance numbers of
docs/guide/control.md).

``closed_loop_metrics(log)`` reads a simulation log (a mapping or an object with attributes)
holding time-major arrays:

- ``tau_ext`` (T, n), preferred, or ``tau_e``: the true torque the DOB estimates, i.e. every
  external torque on the robot side of eq. dynRobot (``M qdd + C qd + g - K (theta - q)``).
  A simulator that splits it (wearer impedance part, feed-forward, ground reaction, a holder)
  must log the sum as ``tau_ext``; ``tau_e`` is used when ``tau_ext`` is absent;
- ``tau_hat`` (T, n): the controller's DOB estimate;
- ``q``, ``qd`` (T, n): true joint angle and velocity (falls back to ``q_hat``, ``qd_hat``);
- ``q_d``, ``qd_d`` (T, n): the controller's reference;
- ``w`` (T,): the weight ``w(s)`` used on each tick;
- ``u`` (T, n): the commanded motor torques;
- ``t`` (T,), optional: time (s), used to skip the first ``skip_s`` (observer and filters
  converging, soft start); without it ``dt`` is assumed.
"""

from __future__ import annotations

import math

import numpy as np

from exohil.errors import DataError


def _get(log, name, default=None):
    if isinstance(log, dict):
        v = log.get(name, default)
    else:
        v = getattr(log, name, default)
    return default if v is None else v


def _rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(math.sqrt(np.mean(x * x))) if x.size else math.nan


def closed_loop_metrics(log, *, C_d=15.0, K_d=13.0, skip_s: float = 2.0,
                        dt: float = 1e-3, joints=None) -> dict:
    """Impedance-model residual, observer error, minimum weight and NaN commands.

    .. math::
        r_{imp} = \\frac{\\mathrm{RMS}(w C_d(\\dot q - \\dot q_d) + w K_d(q - q_d)
                  - \\hat\\tau_e)}{\\mathrm{RMS}(\\tau_e)},\\qquad
        r_{dob} = \\frac{\\mathrm{RMS}(\\hat\\tau_e - \\tau_e)}{\\mathrm{RMS}(\\tau_e)}

    (the first is ``RMS(w C_d z) / RMS(tau_e)`` for the true state: zero when the variable
    impedance model, eq. model2, holds with the estimated torque).

    Parameters
    ----------
    log : mapping or object with the arrays listed in the module docstring.
    C_d, K_d : float or array (n,)
        The controller's desired damping and stiffness (diagonals); if ``log`` has
        ``C_d``/``K_d`` entries those are used.
    skip_s : float
        Initial time excluded.
    joints : sequence of int, optional
        Columns to evaluate (e.g. the actuated knees); default all.

    Returns
    -------
    dict with ``impedance_residual_ratio``, ``dob_error_ratio``, ``w_min``, ``nan_commands``
    (count of non-finite entries of ``u`` over the whole log), ``tau_e_rms`` (N*m) and
    ``n_samples``.
    """
    tau_e = _get(log, "tau_ext", _get(log, "tau_e"))
    tau_hat = _get(log, "tau_hat")
    if tau_e is None or tau_hat is None:
        raise DataError("closed_loop_metrics needs 'tau_e' and 'tau_hat' in the log")
    tau_e = np.atleast_2d(np.asarray(tau_e, dtype=float))
    tau_hat = np.atleast_2d(np.asarray(tau_hat, dtype=float))
    q = _get(log, "q", _get(log, "q_hat"))
    qd = _get(log, "qd", _get(log, "qd_hat"))
    q_d, qd_d = _get(log, "q_d"), _get(log, "qd_d")
    w = _get(log, "w")
    u = _get(log, "u")
    if any(x is None for x in (q, qd, q_d, qd_d, w)):
        raise DataError("closed_loop_metrics needs q, qd, q_d, qd_d and w in the log")
    q, qd, q_d, qd_d = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, q_d, qd_d))
    w = np.asarray(w, dtype=float).reshape(-1)
    T = tau_e.shape[0]
    for name, a in (("tau_hat", tau_hat), ("q", q), ("qd", qd), ("q_d", q_d), ("qd_d", qd_d)):
        if a.shape != tau_e.shape:
            raise DataError(f"closed_loop_metrics: {name} has shape {a.shape}, tau_e "
                            f"{tau_e.shape}")
    if w.shape[0] != T:
        raise DataError(f"closed_loop_metrics: w has {w.shape[0]} samples, tau_e {T}")
    C_d = np.asarray(_get(log, "C_d", C_d), dtype=float)
    K_d = np.asarray(_get(log, "K_d", K_d), dtype=float)
    t = _get(log, "t")
    t = np.arange(T) * dt if t is None else np.asarray(t, dtype=float)
    keep = t >= t[0] + skip_s
    if not np.any(keep):
        raise DataError(f"closed_loop_metrics: the log is shorter than skip_s={skip_s} s")
    if joints is not None:
        cols = np.asarray(joints, dtype=int)
        tau_e, tau_hat, q, qd, q_d, qd_d = (a[:, cols] for a in
                                             (tau_e, tau_hat, q, qd, q_d, qd_d))
        C_d = C_d if C_d.ndim == 0 else C_d[cols]
        K_d = K_d if K_d.ndim == 0 else K_d[cols]
    wk = w[keep, None]
    resid = (wk * C_d * (qd[keep] - qd_d[keep]) + wk * K_d * (q[keep] - q_d[keep])
             - tau_hat[keep])
    den = _rms(tau_e[keep])
    nan_cmd = 0 if u is None else int(np.count_nonzero(~np.isfinite(np.asarray(u, float))))
    return {
        "impedance_residual_ratio": _rms(resid) / den if den > 0 else math.nan,
        "dob_error_ratio": _rms(tau_hat[keep] - tau_e[keep]) / den if den > 0 else math.nan,
        "w_min": float(np.min(w[keep])),
        "nan_commands": nan_cmd,
        "tau_e_rms": den,
        "n_samples": int(np.count_nonzero(keep)),
    }
