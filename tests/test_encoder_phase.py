"""The gait phase the detector is trained on is the phase its live consumers push."""

import math

import numpy as np
import pytest

from exohil.control._simstudy import DetectorScore
from exohil.errors import ParameterError
from exohil.learning._anomaly_source import EncoderPhase, oscillator_phase


def _knee(t):
    return 0.6 * np.sin(2 * np.pi * 0.9 * t) + 0.15 * np.sin(2 * np.pi * 1.8 * t + 1.0)


def test_phase_locks_to_the_gait_frequency_and_survives_nan():
    dt = 1e-3
    t = np.arange(0, 20, dt)
    q = _knee(t)
    q[12000:12020] = np.nan
    ph = oscillator_phase(q, dt)
    assert np.all(np.isfinite(ph)) and ph.min() >= 0 and ph.max() < 2 * np.pi
    # after lock-in the unwrapped phase advances at 2 pi * 0.9 rad/s (within 3 %)
    u = np.unwrap(ph)
    rate = (u[19000] - u[14000]) / 5.0
    assert rate == pytest.approx(2 * np.pi * 0.9, rel=0.03)


def test_phase_follows_the_documented_scheme():
    """An independent rendering of the scheme: the oscillator stepped every 5 ms on the latest
    sample, the phase advanced at its frequency in between."""
    from exohil.primitives import AdaptiveOscillator
    dt = 1e-3
    q = _knee(np.arange(0, 3, dt))
    osc = AdaptiveOscillator(1)
    ref = np.empty(q.size)
    for k0 in range(0, q.size, 5):
        phase, omega = osc.step(np.array([q[k0]]), 5 * dt)
        ref[k0:k0 + 5] = phase + omega * dt * np.arange(min(5, q.size - k0))
    np.testing.assert_allclose(oscillator_phase(q, dt), np.mod(ref, 2 * np.pi), rtol=0,
                               atol=1e-12)
    tr = EncoderPhase(dt)
    assert tr.push(float(q[0])) == oscillator_phase(q[:1], dt)[0]
    with pytest.raises(ParameterError):
        EncoderPhase(0.0)


class _Recorder:
    def __init__(self):
        self.phases = []
        self.score = math.nan

    def push(self, tau, q, phase):
        self.phases.append(phase)
        return False


class _Frame:
    def __init__(self, q):
        self.q = q
        self.tau_spring = np.zeros_like(q)


class _Ctrl:
    class reference:  # noqa: N801 - a stand-in whose phase must NOT be used
        phase = 123.0


def test_detector_score_pushes_the_encoder_phase_not_the_reference_phase():
    joints = ("hip_l", "knee_l", "hip_r", "knee_r")
    dt = 1e-3
    q = _knee(np.arange(0, 2, dt))
    ds = DetectorScore.__new__(DetectorScore)
    ds.scorer, ds.phase, ds._i = _Recorder(), EncoderPhase(dt), joints.index("knee_l")
    ds.warmup_s, ds._t0 = 0.0, None
    for k, v in enumerate(q):
        frame = _Frame(np.array([0.1, v, -0.1, 0.0]))
        assert ds(_Ctrl(), frame, k * dt) is None
    assert np.array_equal(np.array(ds.scorer.phases), oscillator_phase(q, dt))


class _Emitter(_Recorder):
    """Emits a score on every push."""

    def push(self, tau, q, phase):
        super().push(tau, q, phase)
        self.score = 0.5
        return True


def test_detector_score_is_silent_during_the_warmup():
    """No score reaches the controller before warmup_s (the detector never saw the
    start-up), but the stream is pushed from the first tick (windows fill meanwhile)."""
    joints = ("hip_l", "knee_l", "hip_r", "knee_r")
    dt = 1e-3
    ds = DetectorScore.__new__(DetectorScore)
    ds.scorer, ds.phase, ds._i = _Emitter(), EncoderPhase(dt), joints.index("knee_l")
    ds.warmup_s, ds._t0 = 0.5, None
    t0 = 10.0
    out = [ds(_Ctrl(), _Frame(np.array([0.1, 0.2, -0.1, 0.0])), t0 + k * dt)
           for k in range(1000)]
    first = next(k for k, v in enumerate(out) if v is not None)
    assert first == 500 and all(v == 0.5 for v in out[first:])
    assert len(ds.scorer.phases) == 1000
