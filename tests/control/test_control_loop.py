"""Closed-loop tests of the controller on the SEA leg testbed (exohil.studies.control.testbed):
Theorem 1, bumpless switching, safety-layer fuzzing, allocation-free step."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from exohil.control import (
    FAULT_INVALID,
    FAULT_STALE,
    ConstantReference,
    ControllerParams,
    build_controller,
    closed_loop_metrics,
)
from exohil.interfaces import SensorFrame
from exohil.studies.control.testbed import SEALegTestbed, TwoLinkLeg, WearerSpec, gait_cycle

PH = np.linspace(0, 2 * np.pi, 200, endpoint=False)


def _normative(tb, **kw):
    cyc = gait_cycle(PH, 0.9, (0.02, 0.03))
    return build_controller("normative", tb.dyn, tb.sea(), reference=cyc,
                            cycle_period_s=tb.wearer.period_s, follow_heel_strikes=False,
                            **kw)


# ---------------------------------------------------------------- Theorem 1
def test_theorem1_lyapunov_decreases_outside_bound_and_z_converges():
    # ideal sensors; the wearer stands (intent = a posture) and the robot is sent to another
    # posture, so z starts large; V = z^T (M + B) z / 2 with the true state
    wearer = WearerSpec(amplitude=0.0, K_h=30.0, D_h=2.0)
    tb = SEALegTestbed(quantise=False, wearer=wearer)
    q_target = gait_cycle(np.array([0.0]), 0.0)[0] + np.array([0.25, 0.3])
    ctl = build_controller("normative", tb.dyn, tb.sea(), reference=ConstantReference(q_target),
                           switch_s=0.0, beta=200.0, jerk_psd=1e8, dob_jerk_psd=None)
    log = tb.run(ctl, 3.0)
    T = log["t"].size
    z = log["z"]          # the controller's z (ideal sensors: estimates ~ true state)
    V = np.array([0.5 * z[k] @ ((tb.dyn.M(log["q"][k]) + tb.B * np.eye(2)) @ z[k])
                  for k in range(T)])
    tau_err = np.linalg.norm(log["tau_hat"] - log["tau_e"], axis=1)
    # ultimate bound of Theorem 1: ||z|| <= max||tau_tilde|| / lambda_min(K_z) once the DOB
    # has converged (k_g > 0 only shrinks it)
    late = log["t"] > 0.5
    z_bar = 1.5 * tau_err[late].max() / 25.0
    lam_max = max(np.linalg.eigvalsh(tb.dyn.M(q)).max() for q in log["q"][::50]) + tb.B
    V_bar = 0.5 * lam_max * z_bar ** 2
    # 1) V decreases whenever it is outside the bound (over 20 ms windows)
    k = np.nonzero(late[:-20] & (V[:-20] > V_bar))[0]
    assert np.all(V[k + 20] < V[k])
    # 2) z converges into the bound and stays
    final = log["t"] > 2.5
    assert np.all(np.linalg.norm(z[final], axis=1) <= z_bar)
    assert V[final].max() < 1e-3 * V.max()
    # the posture is reached up to the impedance compromise with the wearer
    assert np.linalg.norm(log["q"][-1] - q_target) < 0.3


# ---------------------------------------------------------------- transparent mode
@pytest.mark.slow
def test_transparent_mode_reduces_interaction_torque_vs_motors_off():
    # the wearer as a stiff motion source (no feedforward): tau_e is what it takes to drag
    # the leg + exo along the intended gait
    tb = SEALegTestbed(wearer=WearerSpec(ff_gain=0.0, K_h=300.0, D_h=10.0))
    ctl = build_controller("transparent", tb.dyn, tb.sea())
    on = tb.run(ctl, 4.0)
    off = tb.run(None, 4.0, motors_off=True)
    k = on["t"] > 2.0
    rms_on = np.sqrt(np.mean(on["tau_e"][k] ** 2))
    rms_off = np.sqrt(np.mean(off["tau_e"][k] ** 2))
    assert rms_on < rms_off / 2.0
    assert on["fault"].max() == 0


# ---------------------------------------------------------------- bumpless switching
def _max_step(u, k0, k1):
    return np.abs(np.diff(u[k0:k1], axis=0)).max()


@pytest.mark.slow
def test_mode_and_reference_switching_is_bumpless():
    tb = SEALegTestbed(quantise=False)
    ctl = _normative(tb)
    other = gait_cycle(PH, 1.1, (-0.05, 0.08))
    events = {2000: ("mode", "transparent"), 2700: ("mode", "normative"),
              3400: ("ref", other)}

    def on_tick(k, t, frame, u):
        if k + 1 in events:
            kind, v = events[k + 1]
            if kind == "mode":
                ctl.set_mode(v)
            else:
                from exohil.control import CycleReference
                ctl.set_reference(CycleReference(v, tb.wearer.period_s, phase0_rad=ctl.
                                                 reference.phase))
    log = tb.run(ctl, 3.8, on_tick=on_tick)
    u = log["u"]
    base = _max_step(u, 1500, 1990)                 # typical tick-to-tick change
    for k in events:
        # the blended torque changes no faster than a few ticks of normal operation
        # (without the ramp these switches jump by 13-73 N*m in one tick)
        assert _max_step(u, k - 2, k + 300) <= 4.0 * base, k
    # without the ramp the same switch is a step: the test can fail
    tb2 = SEALegTestbed(quantise=False)
    ctl2 = _normative(tb2, switch_s=0.0)

    def on_tick2(k, t, frame, u):
        if k + 1 == 2000:
            ctl2.set_mode("transparent")
    log2 = tb2.run(ctl2, 2.05, on_tick=on_tick2)
    assert _max_step(log2["u"], 1997, 2003) > 10.0 * _max_step(log2["u"], 1500, 1990)


# ---------------------------------------------------------------- safety layer fuzz
_vals = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                  st.floats(-3.0, 3.0), st.sampled_from([0.0, 1e300, -1e300, 1e-300]))


_FUZZ_PARAMS = {
    "default": None,
    # the simulator preset: latency prediction, the torque-loop transparent law with its
    # constant-jerk Kalman acceleration (gains re-solved at an odd dt), gap prediction
    "simulator": lambda: ControllerParams.simulator(motor_damping=0.1),
    # with the opt-in SEA-model estimator (its own Kalman state, command ring, envelope)
    "sea_model": lambda: ControllerParams.simulator(motor_damping=0.1,
                                                    velocity_estimator="sea_model"),
}


@pytest.mark.slow
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seq=st.lists(st.tuples(st.lists(_vals, min_size=6, max_size=6),
                              st.sampled_from([1e-3, 1e-3, 0.0, -0.5, 5.0, math.nan]),
                              st.booleans(),
                              st.sampled_from([1e-3, 1e-3, 2e-3, 0.3, 0.0, math.inf])),
                    min_size=1, max_size=25),
       mode=st.sampled_from(["transparent", "normative", "fixed_impedance"]),
       params=st.sampled_from(sorted(_FUZZ_PARAMS)))
def test_fuzz_step_outputs_finite_and_within_limits(seq, mode, params):
    dyn = TwoLinkLeg()
    sea = {"K": 635.0, "B": 0.1, "torque_limit": 40.0, "speed_limit": 10.0}
    ref = None if mode == "transparent" else gait_cycle(PH)
    make = _FUZZ_PARAMS[params]
    ctl = build_controller(mode, dyn, sea, reference=ref,
                           params=None if make is None else make())
    frame = SensorFrame.zeros(2)
    frame.q[:] = [0.2, 0.4]
    ctl.reset(frame)
    ctl.set_score(float("nan"))
    out = np.zeros(2)
    t = 0.0
    for vals, dt_t, valid, dt in seq:
        t = t + dt_t
        frame.t_s = t
        frame.q[:] = vals[0:2]
        frame.theta[:] = vals[2:4]
        frame.tau_spring[:] = vals[4:6]
        frame.valid = valid
        ctl.step(frame, dt, out)
        assert np.all(np.isfinite(out))
        assert np.all(np.abs(out) <= 40.0)
        assert np.all(np.isfinite(ctl.tau_hat)) or ctl.fault


@pytest.mark.parametrize("joint", [0, 1])
def test_a_huge_finite_reading_is_an_invalid_frame(joint):
    """A fuzz case: one frame with an angle of 2.5e305 rad (finite), then an invalid
    frame. Unchecked, the huge reading would enter the filters, whose states overflow to inf,
    and the observer's prediction through the next gap would raise (math.cos(inf)); so a
    reading beyond MAX_READING is an invalid frame: fault, transparent, nothing updated."""
    from exohil.control._kernels import MAX_READING
    ctl = build_controller("transparent", TwoLinkLeg(),
                           {"K": 635.0, "B": 0.1, "torque_limit": 40.0, "speed_limit": 10.0})
    frame = SensorFrame.zeros(2)
    frame.q[:] = [0.2, 0.4]
    ctl.reset(frame)
    out = np.zeros(2)
    for k, (q, valid) in enumerate([(0.0, True), (2.5223163330738653e+305, True),
                                    (0.0, False), (0.0, True)]):
        frame.t_s = 1e-3 * (k + 1)
        frame.q[:] = 0.0
        frame.q[joint] = q
        frame.theta[:] = 0.0
        frame.tau_spring[:] = 0.0
        frame.valid = valid
        ctl.step(frame, 1e-3, out)
        assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 40.0)
        assert np.all(np.isfinite(ctl.tau_hat)) and np.all(np.isfinite(ctl.kf._X))
    assert ctl.fault & FAULT_INVALID
    assert 2.5e305 > MAX_READING


class _FreezeAfter:
    """Wraps a controller; from tick ``k0`` on, the backend's timestamp stops advancing."""

    def __init__(self, ctl, k0):
        self.ctl, self.k0, self.k, self.t_frozen = ctl, k0, 0, None

    def reset(self, frame):
        self.ctl.reset(frame)

    def step(self, frame, dt, out):
        if self.k >= self.k0:
            if self.t_frozen is None:
                self.t_frozen = frame.t_s
            frame.t_s = self.t_frozen
        self.k += 1
        return self.ctl.step(frame, dt, out)

    def __getattr__(self, name):
        return getattr(self.ctl, name)


def test_stale_sensor_watchdog_faults_to_transparent_and_decays():
    tb = SEALegTestbed(quantise=False)
    ctl = _normative(tb)
    log = tb.run(_FreezeAfter(ctl, 2000), 2.2)
    assert ctl.fault & FAULT_STALE
    assert ctl.active_mode == "transparent" and ctl.mode == "normative"
    u = log["u"]
    # held for stale_timeout_s (10 ms), then decays with off_tau_s = 20 ms
    np.testing.assert_allclose(u[2008], u[2000], rtol=1e-12)
    assert np.abs(u[-1]).max() < 1e-3 * max(np.abs(u[2000]).max(), 1.0)
    assert np.all(np.isfinite(u))
    ctl.clear_faults()
    assert ctl.fault == 0 and ctl.active_mode == "normative"


# ---------------------------------------------------------------- allocation-free step
def test_step_is_allocation_free():
    tb = SEALegTestbed(quantise=False)
    ctl = _normative(tb)
    frame = SensorFrame.zeros(2)
    frame.q[:] = [0.2, 0.4]
    ctl.reset(frame)
    out = np.zeros(2)
    for k in range(300):                           # warm-up (gain computation, caches)
        frame.t_s = (k + 1) * 1e-3
        frame.q[:] = [0.2 + 1e-4 * k, 0.4]
        ctl.step(frame, 1e-3, out)
    tracemalloc.start()
    try:
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for k in range(300, 2300):
            frame.t_s = (k + 1) * 1e-3
            frame.q[0] = 0.2 + 1e-4 * (k % 1000)
            ctl.step(frame, 1e-3, out)
        cur, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert cur - base < 512          # nothing kept per tick
    assert peak - base < 2048        # no array temporaries (one 2x2 array alone is ~150 B)


# ---------------------------------------------------------------- metrics on the testbed
@pytest.mark.slow
def test_normative_closed_loop_metrics_on_testbed():
    tb = SEALegTestbed()
    ctl = _normative(tb)
    log = tb.run(ctl, 5.0)
    m = closed_loop_metrics(log)
    assert m["nan_commands"] == 0
    assert log["fault"].max() == 0
    # testbed numbers (quantised 2048-line encoders); the sweep: docs/results/control.md
    assert m["dob_error_ratio"] < 0.5
    assert m["impedance_residual_ratio"] < 0.5
