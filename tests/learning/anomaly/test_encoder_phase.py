"""The gait phase the detector is trained on is the phase its live consumers push."""

import math

import numpy as np
import pytest

from exohil.errors import ParameterError
from exohil.learning.anomaly import EncoderPhase, oscillator_phase
from exohil.studies.control.simulated import DetectorScore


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
    ds.warmup_s, ds.first_score_s, ds._t0 = 0.0, 0.0, None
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
    """No score reaches the controller before the first window wholly after warmup_s (the
    detector never saw the start-up), but the stream is pushed from the first tick
    (windows fill meanwhile)."""
    joints = ("hip_l", "knee_l", "hip_r", "knee_r")
    dt = 1e-3
    ds = DetectorScore.__new__(DetectorScore)
    ds.scorer, ds.phase, ds._i = _Emitter(), EncoderPhase(dt), joints.index("knee_l")
    ds.warmup_s, ds.first_score_s, ds._t0 = 0.3, 0.5, None
    t0 = 10.0
    out = [ds(_Ctrl(), _Frame(np.array([0.1, 0.2, -0.1, 0.0])), t0 + k * dt)
           for k in range(1000)]
    first = next(k for k, v in enumerate(out) if v is not None)
    assert first == 500 and all(v == 0.5 for v in out[first:])
    assert len(ds.scorer.phases) == 1000


def test_detector_score_waits_for_a_window_wholly_after_the_warmup():
    """The first score comes at warmup_s + the detector's window length: a window ending
    earlier holds start-up samples its training recordings never had."""
    from exohil.learning.anomaly import VAEDetector, WindowSpec
    spec = WindowSpec(0.4, 0.1, 1000.0, 50.0, ("knee_l", "knee_r"), "both", "spring", "none")
    X = np.random.default_rng(0).normal(size=(40, spec.n_points, spec.n_channels))
    det = VAEDetector(spec, epochs=1, seed=0).fit(X)
    ds = DetectorScore(det, ("hip_l", "knee_l", "hip_r", "knee_r"), warmup_s=0.5)
    assert ds.first_score_s == pytest.approx(0.9)


def test_calibrated_to_wearer_is_the_benchmarks_step_on_a_copy():
    """calibrated_to_wearer simulates the wearer's normal walk, drops the start-up and
    calibrates a *copy* the way calibrate_wearer_stream does on that recording (same
    template, same scale); the given detector is unchanged; bad input is refused."""
    from exohil.data.cohort import generate_cohort
    from exohil.learning.anomaly import VAEDetector, WindowSpec
    from exohil.sim import SimConfig
    from exohil.studies.anomaly.source import recording_from_log
    from exohil.studies.control.simulated import calibrated_to_wearer
    from exohil.studies.session import simulate
    ds = generate_cohort(1, 11, trials_per_task=2, cycles_per_trial=5)
    spec = WindowSpec(1.0, 0.1, 1000.0, 50.0, ("knee_l", "knee_r"), "both", "spring",
                      "torque")
    X = np.random.default_rng(0).normal(size=(40, spec.n_points, spec.n_channels))
    det = VAEDetector(spec, epochs=1, seed=0).fit(X)
    scale0 = det.score_scale_
    cal = calibrated_to_wearer(det, ds, 0, 3.0, seed=5)
    assert cal is not det and det.score_scale_ == scale0
    assert getattr(det, "template_", None) is None and cal.template_ is not None
    # the same step by hand on the same recording
    log = simulate(ds, SimConfig(wearer=0, task="walking", seconds=6.0, seed=5), "normative")
    rec = recording_from_log(log, spec.joints, "x", warmup_s=3.0)
    ref = VAEDetector(spec, epochs=1, seed=0).fit(X)
    ref.calibrate_wearer_stream(rec["tau_spring"], rec["q"], rec["phase"], rec["tau_hat"])
    assert cal.score_scale_ == pytest.approx(ref.score_scale_, rel=1e-12)
    with pytest.raises(ParameterError):
        calibrated_to_wearer(None, ds, 0, 3.0)
    with pytest.raises(ParameterError):
        calibrated_to_wearer(det, ds, 0, 0.0)
