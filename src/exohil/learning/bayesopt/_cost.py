"""The human-in-the-loop cost J_HIL (paper eq. cost_function).

Units (a deliberate departure from the authors' code, see ``docs/decisions/index.md``): exohil
evaluates the tracking term in **radians** (SI inside), so it is in rad^2, and the anomaly term
in the unit of the anomaly score ``s`` (dimensionless reconstruction error of the VAE). The
authors' ROS node uses degrees and ``100 * s^2`` with their lambda = 0.5; the relative weight of
the two terms therefore differs by a constant factor ((180/pi)^2 on the tracking term): a lambda
tuned for the authors' cost is not the same lambda here. We keep SI because lambda then has the
same meaning for every consumer of the cost, and the trade-off is explored by the lambda sweep
anyway. :func:`authors_cost` gives the authors' variant for comparisons.

NaN handling: a sample whose desired or measured angle (any active joint) or anomaly score is
NaN is dropped, and ``T`` is the number of *valid* samples. If fewer than ``min_valid`` of the
samples are valid (default one half), the window cannot be trusted and the cost is NaN; the
optimiser then marks the evaluation as missing instead of learning a number from it.
"""

from __future__ import annotations

import numpy as np

from exohil.errors import ParameterError
from exohil.units import DEG_PER_RAD

__all__ = ["hil_cost", "hil_cost_terms", "authors_cost", "check_lambda"]


def check_lambda(lam: float) -> float:
    """Return ``lam`` as float if it lies in [0, 1], else raise :class:`ParameterError`."""
    lam = float(lam)
    if not 0.0 <= lam <= 1.0:
        raise ParameterError(f"lambda must lie in [0, 1], got {lam}")
    return lam


def _check_window(q_d, q, s):
    q_d = np.asarray(q_d, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    if q_d.ndim == 1:
        q_d = q_d[:, None]
    if q.ndim == 1:
        q = q[:, None]
    if q_d.shape != q.shape or q_d.ndim != 2:
        raise ParameterError(f"q_d {q_d.shape} and q {q.shape} must both be "
                             f"(n_steps, n_active_joints)")
    if s.shape[0] != q.shape[0]:
        raise ParameterError(f"s has {s.shape[0]} samples, q has {q.shape[0]}")
    if q.shape[0] == 0:
        raise ParameterError("empty evaluation window")
    return q_d, q, s


def hil_cost_terms(q_d, q, s, *, min_valid: float = 0.5) -> tuple[float, float, int]:
    """The two terms of J_HIL before weighting by lambda.

    Parameters
    ----------
    q_d, q : array (n_steps, n_active_joints)
        Desired and measured joint angles of the active joints, rad.
    s : array (n_steps,)
        Anomaly score per sample.
    min_valid : float
        Fraction of valid samples below which the terms are NaN.

    Returns
    -------
    tracking : float
        :math:`\\frac{1}{T}\\sum_i\\sum_j (q_{di}^{(j)} - q_i^{(j)})^2`, rad^2.
    anomaly : float
        :math:`\\frac{1}{T}\\sum_j s^{(j)}`.
    n_valid : int
        T, the number of samples used.
    """
    q_d, q, s = _check_window(q_d, q, s)
    err2 = (q_d - q) ** 2
    valid = np.all(np.isfinite(err2), axis=1) & np.isfinite(s)
    n_valid = int(valid.sum())
    if n_valid == 0 or n_valid < min_valid * q.shape[0]:
        return float("nan"), float("nan"), n_valid
    tracking = float(err2[valid].sum() / n_valid)
    anomaly = float(s[valid].sum() / n_valid)
    return tracking, anomaly, n_valid


def hil_cost(q_d, q, s, lam: float, *, min_valid: float = 0.5) -> float:
    """J_HIL of one evaluation window (paper eq. cost_function).

    .. math::

        \\mathcal{J}_{HIL}(s, q, W) = \\frac{\\lambda}{T}\\sum_i^{N_a}\\sum_j^T
            (q_{di}^{(j)} - q_i^{(j)})^2 + \\frac{1-\\lambda}{T}\\sum_j^T s^{(j)}

    The joint sum runs over the active joints (the columns given), the time sum over the
    valid samples of the window (see the module docstring for NaN handling). Angles in rad.

    Parameters
    ----------
    q_d, q : array (n_steps, n_active_joints) or (n_steps,)
        Desired and measured angles, rad.
    s : array (n_steps,)
        Anomaly score per sample (dimensionless).
    lam : float in [0, 1]
        Weight of the tracking term.

    Returns
    -------
    float
        The cost, or NaN if the window has too few valid samples.
    """
    lam = check_lambda(lam)
    tracking, anomaly, _ = hil_cost_terms(q_d, q, s, min_valid=min_valid)
    return lam * tracking + (1.0 - lam) * anomaly


def authors_cost(q_d, q, s, lam: float = 0.5) -> float:
    """The cost the authors' ROS node accumulates, for comparison only.

    .. math::

        \\frac{1}{T}\\sum_j \\Big[\\sum_i (q_i^{(j)} - q_{di}^{(j)})^2_{\\text{deg}}
            + 100\\,\\lambda\\,(s^{(j)})^2\\Big]

    (angles in degrees, NaN samples dropped). Not eq. cost_function: no (1 - lambda) and a
    squared score; see ``reference/authors-code/NOTES.md``.
    """
    q_d, q, s = _check_window(q_d, q, s)
    e = (q_d - q) * DEG_PER_RAD
    per = (e ** 2).sum(axis=1) + float(lam) * 100.0 * s ** 2
    per = per[np.isfinite(per)]
    return float(per.mean()) if per.size else float("nan")
