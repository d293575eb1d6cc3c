"""Weighting function of the variable impedance model and the calibration of the score.

The anomaly score ``s`` of the conflict detector is mapped into a weight ``w(s)`` that scales
the desired damping and stiffness (paper section VII, eqs. weight_fun, model, model2).

Calibration (departure from the paper, docs/decisions/index.md): with the paper's
``chi_1 = 10, chi_2 = 12`` the weight only moves for scores around ``chi_1 * chi_2 = 120``; a
raw reconstruction error in ``[0, 1]`` would never move ``w``. :func:`calibrate_score_scaling`
therefore fits an affine map ``s = gain * s_raw + offset`` from the detector's score
distribution on *normal* walking so that

- the ``quantile`` (default 99 %) of the normal scores maps to the score at which ``w`` has
  fallen by ``nominal_tolerance`` (default 1 %) from its nominal value
  ``w_nom = lambda_1 tanh(chi_2) + lambda_2``: normal walking keeps ``w`` at nominal;
- ``conflict_ratio`` times that quantile (default 3x), or the median of given conflict scores,
  maps to the midpoint ``s = chi_1 chi_2`` where ``w = lambda_2``: conflicts lower ``w``.

The mapped score is clipped at 0 from below (the paper's score is non-negative).

``1/w(s)`` enters the impedance vector (eq. vectorz); ``w`` is floored at ``w_floor``
(default 0.6, i.e. 1/w <= 1.67) so the reference velocity stays bounded when ``w -> 0``
(with the paper's values ``w`` tends to 0 for large scores). The floor is a departure from the
paper, which does not bound ``1/w``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exohil.errors import ParameterError


@dataclass(frozen=True)
class WeightParams:
    """Parameters of eq. weight_fun (paper values as defaults) and the floor of ``w``.

    Attributes
    ----------
    lambda_1, lambda_2 : float
        Range and median of ``w`` (both > 0).
    chi_1 : float
        Score normalisation (> 0).
    chi_2 : float
        Offset of the tanh along the score axis.
    w_floor : float
        Lower bound applied to ``w`` before ``1/w`` is formed (> 0).
    """

    lambda_1: float = 1.0
    chi_1: float = 10.0
    chi_2: float = 12.0
    lambda_2: float = 1.0
    w_floor: float = 0.6

    def __post_init__(self):
        for name in ("lambda_1", "chi_1", "lambda_2", "w_floor"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0.0:
                raise ParameterError(f"WeightParams.{name} must be finite and > 0, got {v}")
        if not math.isfinite(self.chi_2):
            raise ParameterError(f"WeightParams.chi_2 must be finite, got {self.chi_2}")
        if self.w_floor >= self.w_nominal:
            raise ParameterError(
                f"WeightParams.w_floor={self.w_floor} must be below the nominal weight "
                f"{self.w_nominal:.3g}")

    @property
    def w_nominal(self) -> float:
        """Weight at score 0: ``lambda_1 tanh(chi_2) + lambda_2``."""
        return self.lambda_1 * math.tanh(self.chi_2) + self.lambda_2

    @property
    def s_mid(self) -> float:
        """Score at the midpoint of the tanh (``w = lambda_2``): ``chi_1 chi_2``."""
        return self.chi_1 * self.chi_2

    def score_at(self, w: float) -> float:
        """Inverse of eq. weight_fun: the score ``s`` at which ``w(s) = w``."""
        x = (w - self.lambda_2) / self.lambda_1
        if not -1.0 < x < 1.0:
            raise ParameterError(f"w={w} is outside the range of the weighting function "
                                 f"({self.lambda_2 - self.lambda_1:.3g}, "
                                 f"{self.lambda_2 + self.lambda_1:.3g})")
        return self.chi_1 * (self.chi_2 - math.atanh(x))


def weight(s, params: WeightParams = WeightParams()):
    """Weighting function (paper eq. weight_fun), floored at ``params.w_floor``.

    .. math:: w(s) = \\max\\left(\\lambda_1 \\tanh\\left(-\\frac{s}{\\chi_1} + \\chi_2\\right)
              + \\lambda_2,\\; w_{floor}\\right)

    Parameters
    ----------
    s : float or array
        Calibrated anomaly score (any shape).

    Returns
    -------
    float or array, same shape as ``s``.
    """
    p = params
    w = p.lambda_1 * np.tanh(-np.asarray(s, dtype=float) / p.chi_1 + p.chi_2) + p.lambda_2
    w = np.maximum(w, p.w_floor)
    return float(w) if np.ndim(w) == 0 else w


def weight_scalar(s: float, p: WeightParams) -> float:
    """Allocation-light scalar version of :func:`weight` for the 1 kHz loop (unchecked)."""
    w = p.lambda_1 * math.tanh(-s / p.chi_1 + p.chi_2) + p.lambda_2
    return w if w > p.w_floor else p.w_floor


@dataclass(frozen=True)
class ScoreScaling:
    """Affine map from the detector's raw score to the score of eq. weight_fun.

    ``s = max(gain * s_raw + offset, 0)``. The identity (gain 1, offset 0) is the paper's
    uncalibrated use.
    """

    gain: float = 1.0
    offset: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.gain) and self.gain > 0.0 and math.isfinite(self.offset)):
            raise ParameterError(f"ScoreScaling needs a finite gain > 0 and a finite offset, "
                                 f"got gain={self.gain}, offset={self.offset}")

    def apply(self, s_raw):
        """Calibrated score (scalar or array). Non-finite raw scores give the midpoint-free
        worst case: they are returned as ``inf`` (so ``w`` falls to its floor)."""
        s = self.gain * np.asarray(s_raw, dtype=float) + self.offset
        s = np.where(np.isnan(s), np.inf, np.maximum(s, 0.0))
        return float(s) if np.ndim(s) == 0 else s

    def apply_scalar(self, s_raw: float) -> float:
        """Scalar :meth:`apply` for the 1 kHz loop."""
        s = self.gain * s_raw + self.offset
        if s != s:  # NaN -> treat as a strong conflict (w at its floor)
            return math.inf
        return s if s > 0.0 else 0.0


def calibrate_score_scaling(normal_scores, params: WeightParams = WeightParams(), *,
                            quantile: float = 0.99, nominal_tolerance: float = 0.01,
                            conflict_ratio: float = 3.0,
                            conflict_scores=None) -> ScoreScaling:
    """Fit the score map so ``w`` stays nominal in normal walking and falls in conflicts.

    Parameters
    ----------
    normal_scores : array, any shape
        Raw detector scores on normal (conflict-free) data; at least 10 finite values.
    params : WeightParams
        The weighting function the calibrated score feeds.
    quantile : float in (0.5, 1)
        Quantile of the normal scores mapped to ``s_keep`` where
        ``w(s_keep) = (1 - nominal_tolerance) * w_nominal``.
    nominal_tolerance : float in (0, 0.5)
        Fractional drop of ``w`` tolerated on normal data.
    conflict_ratio : float > 1
        Without ``conflict_scores``: the raw score ``conflict_ratio * q`` (``q`` the quantile)
        is mapped to the midpoint ``chi_1 chi_2`` of the tanh (``w = lambda_2``).
    conflict_scores : array, optional
        Raw scores during labelled conflicts; their median is mapped to the midpoint instead.

    Returns
    -------
    ScoreScaling
        ``gain, offset`` with ``gain * q + offset = s_keep`` and
        ``gain * r + offset = chi_1 chi_2``, ``r`` the conflict reference.
    """
    x = np.asarray(normal_scores, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if x.size < 10:
        raise ParameterError(f"calibrate_score_scaling needs >= 10 finite normal scores, "
                             f"got {x.size}")
    if not 0.5 < quantile < 1.0:
        raise ParameterError(f"quantile must be in (0.5, 1), got {quantile}")
    if not 0.0 < nominal_tolerance < 0.5:
        raise ParameterError(f"nominal_tolerance must be in (0, 0.5), got {nominal_tolerance}")
    q = float(np.quantile(x, quantile))
    if conflict_scores is not None:
        c = np.asarray(conflict_scores, dtype=float).ravel()
        c = c[np.isfinite(c)]
        if c.size == 0:
            raise ParameterError("conflict_scores has no finite value")
        r = float(np.median(c))
    else:
        if not conflict_ratio > 1.0:
            raise ParameterError(f"conflict_ratio must be > 1, got {conflict_ratio}")
        r = conflict_ratio * q if q > 0 else conflict_ratio * float(np.std(x) + 1e-12)
    if not r > q:
        raise ParameterError(
            f"the conflict reference score {r:.4g} must exceed the normal {quantile:.0%} "
            f"quantile {q:.4g}: the detector does not separate conflicts from normal data",
            )
    s_keep = params.score_at((1.0 - nominal_tolerance) * params.w_nominal)
    gain = (params.s_mid - s_keep) / (r - q)
    offset = s_keep - gain * q
    return ScoreScaling(gain=gain, offset=offset)
