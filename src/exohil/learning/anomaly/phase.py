"""The gait phase the robot observes from its encoders, sample by sample."""

from __future__ import annotations

import math

import numpy as np

from exohil.errors import ParameterError

__all__ = ["EncoderPhase", "oscillator_phase"]


class EncoderPhase:
    """The gait phase the robot can observe, one sample at a time (for the control loop).

    The paper derives the phase from the encoders (eq. omega, canonical system); exohil's
    :class:`~exohil.primitives.AdaptiveOscillator` runs causally on one measured angle (one
    joint: the two knees are in anti-phase, their circular mean would cancel). It is stepped
    every ``osc_dt`` (5 ms, the limit its docs give for the paper's gains; the authors' encoder
    loop ran at 100 Hz) on the latest sample, and between steps the phase advances at the
    estimated frequency. A non-finite sample is replaced by the previous finite one for the
    oscillator. This is the phase the anomaly detector is trained on
    (:func:`oscillator_phase` runs this class over a recording), so a consumer that scores
    the live stream (the Fig. 12 study, the HIL simulator evaluator) must use it too, not the
    controller's reference phase.
    """

    def __init__(self, dt: float, osc_dt: float = 0.005):
        from exohil.primitives import AdaptiveOscillator
        if not (0.0 < dt < math.inf and 0.0 < osc_dt < math.inf):
            raise ParameterError(f"dt and osc_dt must be finite and > 0, got {dt}, {osc_dt}")
        self.dt = float(dt)
        self.osc = AdaptiveOscillator(1)
        self.every = max(1, int(round(osc_dt / dt)))
        self._h = self.every * self.dt
        self._buf = np.zeros(1)
        self._phase, self._omega = 0.0, self.osc.omega0_rad_s
        self._k = 0

    def push(self, q: float) -> float:
        """Feed the angle (rad) of this tick; returns the phase (rad) in [0, 2 pi)."""
        j = self._k % self.every
        if j == 0:
            if -math.inf < q < math.inf:
                self._buf[0] = q
            self._phase, self._omega = self.osc.step(self._buf, self._h)
        self._k += 1
        return (self._phase + self._omega * self.dt * j) % (2.0 * math.pi)


def oscillator_phase(q: np.ndarray, dt: float, osc_dt: float = 0.005) -> np.ndarray:
    """:class:`EncoderPhase` over a recording: ``q`` (n,) rad sampled every ``dt`` s.
    Returns (n,) in [0, 2 pi)."""
    tracker = EncoderPhase(dt, osc_dt)
    q = np.asarray(q, dtype=float)
    return np.array([tracker.push(float(v)) for v in q], dtype=float)
