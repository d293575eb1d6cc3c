"""Adaptive oscillator on a virtual-cohort walking signal: convergence, frequency step,
stop-then-start, eq. omega over active joints, allocation-free step, errors."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from exohil.errors import DataError, ParameterError
from exohil.primitives import AdaptiveOscillator, PeriodicityWarning, RhythmicDMP

TWO_PI = 2.0 * math.pi
DT = 1e-3
NOISE_RAD = math.radians(0.5)       # encoder + soft-tissue noise on the joint angle


@pytest.fixture(scope="module")
def gait_cycle():
    """One hip/knee gait cycle of a virtual wearer, as a fitted DMP (the signal source)."""
    cohort = pytest.importorskip("exohil.data.cohort")
    ds = cohort.generate_cohort(1, seed=11, tasks=("walking",), trials_per_task=1)
    tr = ds.trials[0]
    hs = tr.events["heel_strike_l"]
    t0, t1 = float(hs[1]), float(hs[2])
    q = tr.angles(["hip_l", "knee_l"])
    tt = np.linspace(t0, t1, 101)
    cyc = np.column_stack([np.interp(tt, tr.time_s, q[:, j]) for j in range(2)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PeriodicityWarning)
        return RhythmicDMP(2).fit(cyc)


def _signal(dmp, freq_hz, rng, hold=None):
    """Angles (n, 2) walking at the frequency profile ``freq_hz`` (n,), plus noise; where
    ``hold`` (n,) is True the wearer stands still at the posture reached."""
    phase = np.cumsum(TWO_PI * freq_hz) * DT
    q = dmp.evaluate(phase % TWO_PI)
    if hold is not None:
        idx = np.arange(len(q))
        last = np.maximum.accumulate(np.where(hold, 0, idx))
        q = q[last]
    return q + NOISE_RAD * rng.normal(size=q.shape), phase


def _run(osc, q):
    n = len(q)
    om = np.empty(n)
    ph = np.empty(n)
    moving = np.empty((n, osc.n_joints), dtype=bool)
    for i in range(n):
        ph[i], om[i] = osc.step(q[i], DT)
        moving[i] = osc.moving_
    return ph, om, moving


def test_converges_to_1hz_within_10s_from_30_percent_off(gait_cycle):
    rng = np.random.default_rng(0)
    t = np.arange(int(16 / DT)) * DT
    q, true_phase = _signal(gait_cycle, np.full(t.size, 1.0), rng)
    osc = AdaptiveOscillator(2, omega0_rad_s=TWO_PI * 1.3)
    osc.set_phase_reference(gait_cycle.trajectory(101))
    ph, om, _ = _run(osc, q)
    err = np.abs(om / TWO_PI - 1.0)
    assert err[0] == pytest.approx(0.3)
    assert err[t >= 10.0].max() < 0.02
    # the phase is usable by the DMP: aligned with the true gait phase
    dphi = np.angle(np.exp(1j * (ph - true_phase)))
    assert np.degrees(np.abs(dphi[t >= 12.0])).max() < 10.0


def test_reconverges_within_10s_after_step_to_0p8hz(gait_cycle):
    rng = np.random.default_rng(1)
    t = np.arange(int(23 / DT)) * DT
    f = np.where(t < 12.0, 1.0, 0.8)
    q, _ = _signal(gait_cycle, f, rng)
    osc = AdaptiveOscillator(2)
    _, om, _ = _run(osc, q)
    err = np.abs(om / TWO_PI - f) / f
    assert err[(t >= 8.0) & (t < 12.0)].max() < 0.02
    assert err[(t > 12.0) & (t < 12.5)].max() > 0.05        # it did see the step
    assert err[t >= 22.0].max() < 0.02


def test_stop_then_start_neither_diverges_nor_nans(gait_cycle):
    rng = np.random.default_rng(2)
    t = np.arange(int(26 / DT)) * DT
    hold = (t >= 8.0) & (t < 14.0)
    q, _ = _signal(gait_cycle, np.full(t.size, 1.0), rng, hold=hold)
    osc = AdaptiveOscillator(2)
    ph, om, moving = _run(osc, q)
    assert np.all(np.isfinite(ph)) and np.all(np.isfinite(om))
    assert np.all(np.isfinite(osc.A_)) and np.all(np.isfinite(osc.phi_))
    assert np.all((om >= osc.omega_min_rad_s) & (om <= osc.omega_max_rad_s))
    assert np.all((ph >= 0.0) & (ph < TWO_PI))
    # the guard noticed the stop and froze adaptation; it releases on restart
    assert not moving[(t > 11.0) & (t < 14.0)].any()
    assert moving[t > 16.0].all()
    frozen = om[(t > 11.0) & (t < 14.0)]
    assert np.ptp(frozen) == 0.0
    # Omega drifts at most ~20 % before the stop is detected and is back within 2 % in 10 s
    assert np.abs(om[hold] / TWO_PI - 1.0).max() < 0.25
    assert np.abs(om[t >= 24.0] / TWO_PI - 1.0).max() < 0.02


def test_omega_c_is_mean_over_active_joints():
    rng = np.random.default_rng(3)
    t = np.arange(int(12 / DT)) * DT
    q = np.column_stack([0.4 * np.cos(TWO_PI * 1.0 * t) + 0.2,
                         0.4 * np.cos(TWO_PI * 1.2 * t) - 0.3])
    q += NOISE_RAD * rng.normal(size=q.shape)
    both = AdaptiveOscillator(2)
    first = AdaptiveOscillator(2, active=[True, False])
    for i in range(t.size):
        _, om_both = both.step(q[i], DT)
        _, om_first = first.step(q[i], DT)
    assert both.omega_[0] / TWO_PI == pytest.approx(1.0, rel=0.01)
    assert both.omega_[1] / TWO_PI == pytest.approx(1.2, rel=0.01)
    assert om_both == pytest.approx(both.omega_.mean(), rel=1e-12)
    assert om_first == pytest.approx(first.omega_[0], rel=1e-12)


def test_step_is_allocation_free(traced_growth):
    rng = np.random.default_rng(4)
    osc = AdaptiveOscillator(4)
    qs = [0.4 * np.cos(TWO_PI * i * DT + np.arange(4)) + 0.01 * rng.normal(size=4)
          for i in range(1000)]
    # two unmeasured passes (the interpreter's free lists filled), then one traced
    grown, peak = traced_growth(lambda k: osc.step(qs[k % 1000], DT), warm=2000, n=1000)
    assert grown <= 64
    assert peak < 512, peak


def test_bad_inputs():
    osc = AdaptiveOscillator(2)
    with pytest.raises(DataError, match="NaN or inf"):
        osc.step(np.array([0.1, np.nan]), DT)
    with pytest.raises(DataError, match="NaN or inf"):
        osc.step(np.array([np.inf, 0.0]), DT)
    with pytest.raises(DataError, match="shape"):
        osc.step(np.zeros(3), DT)
    for dt in (0.0, -DT, math.nan):
        with pytest.raises(ParameterError):
            osc.step(np.zeros(2), dt)
    with pytest.raises(ParameterError):
        AdaptiveOscillator(2, omega0_rad_s=-1.0)
    with pytest.raises(ParameterError):
        AdaptiveOscillator(2, omega0_rad_s=100.0)        # outside the band
    with pytest.raises(ParameterError):
        AdaptiveOscillator(2, active=[False, False])
    with pytest.raises(ParameterError):
        AdaptiveOscillator(2, n_harmonics=0)


def test_two_knees_in_antiphase_need_and_use_the_phase_reference():
    """Without a reference the phase is joint 0's; with one, both knees agree on it."""
    rng = np.random.default_rng(5)
    t = np.arange(int(12 / DT)) * DT
    true_phase = (TWO_PI * 1.0 * t) % TWO_PI
    cyc_phase = np.linspace(0, TWO_PI, 101)
    ref = np.column_stack([0.5 * np.cos(cyc_phase - 0.4), 0.5 * np.cos(cyc_phase - 0.4 + np.pi)])
    q = np.column_stack([0.5 * np.cos(true_phase - 0.4), 0.5 * np.cos(true_phase - 0.4 + np.pi)])
    q += NOISE_RAD * rng.normal(size=q.shape)
    plain = AdaptiveOscillator(2)
    aligned = AdaptiveOscillator(2).set_phase_reference(ref)
    np.testing.assert_allclose(aligned.phase_offset_rad, [0.4, 0.4 - np.pi], atol=1e-6)
    for i in range(t.size):
        p_plain, _ = plain.step(q[i], DT)
        p_aligned, _ = aligned.step(q[i], DT)
    err_aligned = np.angle(np.exp(1j * (p_aligned - true_phase[-1])))
    err_plain = np.angle(np.exp(1j * (p_plain - (true_phase[-1] - 0.4))))   # joint 0's phase
    assert abs(math.degrees(err_aligned)) < 3.0
    assert abs(math.degrees(err_plain)) < 3.0
