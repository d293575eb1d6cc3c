"""Opt-in options of the transparent SEA torque loop: the constant-jerk Kalman acceleration
(``accel_estimator="kalman"`` / ``transparent_accel_estimator="kalman"``) and the separate
corner of the torque error's rate (``torque_rate_cutoff_hz``). With the options off (the
``ControllerParams`` defaults) the loop is the filtered-difference law bit for bit
(tests/control/test_control_fast.py and tests/control/test_control_transparent.py check
that); here: the filter design against an independent Riccati recursion and a closed form, the two
implementations (simulator baseline, compiled controller tick) against each other with the
options on, an allocation-free tick, input checks, and the effect on the simulator."""

import math

import numpy as np
import pytest

from exohil.control import ControllerParams, TransparentParams, build_controller
from exohil.control import _kernels as K
from exohil.control._baseline import (
    TransparentController,
    constant_jerk_gains,
    constant_jerk_process_noise,
    constant_jerk_transition,
)
from exohil.dynamics import SEAParams
from exohil.errors import ParameterError
from exohil.interfaces import SensorFrame
from exohil.studies.control.testbed import TwoLinkLeg
from tests._helpers import WalkingFrames, exo_inverse_dynamics, run_transparent_laws

RES = 2.0 * math.pi / 8192
VAR = RES ** 2 * (1.0 / 12.0 + 0.3 ** 2)
KAL = {"accel_estimator": "kalman", "snap_psd": 2e6, "torque_rate_cutoff_hz": 100.0}
KAL_P = {"transparent_accel_estimator": "kalman", "transparent_snap_psd": 2e6,
         "transparent_torque_rate_cutoff_hz": 100.0}


def test_gains_equal_the_riccati_recursion():
    """The DARE gain equals the limit of the plain Kalman covariance recursion, and the
    process noise equals a numerical integral of e^{Ft} G G^T e^{F^T t} (van Loan)."""
    dt, psd = 1e-3, 2e6
    F = constant_jerk_transition(dt)
    Q = constant_jerk_process_noise(dt, psd)
    # Q by the midpoint rule over the period: Phi(s) G G^T Phi(s)^T psd, G = e_4
    m = 4000
    Qn = np.zeros((4, 4))
    for i in range(m):
        s = (i + 0.5) * dt / m
        g = np.array([s ** 3 / 6.0, s * s / 2.0, s, 1.0])
        Qn += np.outer(g, g) * (dt / m) * psd
    np.testing.assert_allclose(Q, Qn, rtol=1e-6, atol=0)
    P = np.eye(4) * 1e-6
    H = np.array([1.0, 0.0, 0.0, 0.0])
    for _ in range(200000):
        k = P[:, 0] / (P[0, 0] + VAR)
        Pn = F @ (P - np.outer(k, H @ P)) @ F.T + Q
        if np.allclose(Pn, P, rtol=1e-13, atol=0):
            break
        P = Pn
    k_rec = P[:, 0] / (P[0, 0] + VAR)
    np.testing.assert_allclose(constant_jerk_gains(dt, psd, VAR), k_rec, rtol=1e-6)
    # a denser model is faster: every gain grows with the snap density
    assert np.all(constant_jerk_gains(dt, 4 * psd, VAR) > k_rec)


def _cubic(t):
    a = (0.3, -1.2, 4.0, -7.5)
    q = a[0] + a[1] * t + a[2] * t ** 2 + a[3] * t ** 3
    qdd = 2 * a[2] + 6 * a[3] * t
    return q, qdd


def test_kalman_acceleration_of_a_cubic_is_exact_in_both_implementations():
    """A cubic is a noise-free path of the constant-jerk model: the steady-state filter's
    acceleration converges to 2 a2 + 6 a3 t exactly (the filtered differences lag it)."""
    n = 2
    sea = SEAParams()
    joints = ("a", "b")
    base = TransparentController(sea, joints, joints, exo_gravity=None, **KAL)
    diff = TransparentController(sea, joints, joints, exo_gravity=None)
    ctl = build_controller("transparent", TwoLinkLeg(legs=1), sea,
                           params=ControllerParams(transparent=TransparentParams(
                               transparent_law="torque_loop", **KAL_P)))
    f = SensorFrame.zeros(n)
    out = np.zeros(n)
    for k in range(3000):
        t = k * 1e-3
        q, qdd = _cubic(t)
        f.t_s = t
        f.q[:] = q
        f.theta[:] = q
        f.valid = True
        if k == 0:
            for c in (base, diff, ctl):
                c.reset(f)
            continue
        for c in (base, diff, ctl):
            c.step(f, 1e-3, out)
    assert base._X[2] == pytest.approx([qdd, qdd], rel=1e-6)
    assert ctl._W[K.W_TKA] == pytest.approx([qdd, qdd], rel=1e-6)
    assert ctl._W[K.W_TAQ] == pytest.approx([qdd, qdd], rel=1e-6)   # the law uses it
    assert abs(diff._xi[6 * n] - qdd) > 1e-3 * abs(qdd)


def test_options_on_the_two_implementations_agree():
    """With the options on, the compiled torque loop and TransparentController give the
    same commands within the bounds of the default law's comparison; the options change
    the command (so the comparison is not of two copies of the default)."""
    U1, U2, umax = run_transparent_laws(KAL, KAL_P)
    inside = np.abs(U2) < umax
    assert inside.mean() > 0.8
    rms = math.sqrt(np.mean(U2[inside] ** 2))
    err = np.abs(U1 - U2)[inside]
    assert np.median(err) < 0.005 * rms, (np.median(err), rms)
    assert np.max(err) < 0.05 * rms, (np.max(err), rms)
    D1, D2, _ = run_transparent_laws({}, {})
    ok = inside & (np.abs(D2) < umax)
    assert np.median(np.abs(D2 - U2)[ok]) > 0.02 * rms


def test_interpreted_torque_loop_equals_the_compiled_one(monkeypatch):
    """Without numba the same kernel runs as Python: with the options on, the same
    commands (the Kalman branch is the same code in both)."""
    if not K.HAVE_NUMBA:
        pytest.skip("numba not installed: the kernels already run interpreted")
    U1, _, _ = run_transparent_laws(KAL, KAL_P, 800)
    monkeypatch.setattr(K, "transparent_loop", K.transparent_loop.py_func)
    U2, _, _ = run_transparent_laws(KAL, KAL_P, 800)
    np.testing.assert_allclose(U2, U1, rtol=0, atol=1e-11)


def test_explicit_default_values_are_the_default_law():
    """``torque_rate_cutoff_hz`` equal to the velocity corner and ``accel_estimator=
    "difference"`` are the default law, bit for bit."""
    U0, B0, _ = run_transparent_laws({}, {}, 800)
    U1, B1, _ = run_transparent_laws(
        {"torque_rate_cutoff_hz": 40.0, "accel_estimator": "difference"},
        {"transparent_torque_rate_cutoff_hz": 40.0, "transparent_accel_estimator": "difference"},
        800)
    np.testing.assert_array_equal(U0, U1)
    np.testing.assert_array_equal(B0, B1)


def test_tick_with_the_options_is_allocation_free(traced_growth):
    dyn = TwoLinkLeg(legs=2)
    n = dyn.n
    sea = SEAParams()
    joints = tuple(f"j{i}" for i in range(n))
    ctl = build_controller("transparent", dyn, sea,
                           params=ControllerParams(transparent=TransparentParams(
                               transparent_law="torque_loop", **KAL_P)))
    base = TransparentController(sea, joints, joints,
                                 exo_gravity=lambda q, out: dyn.g(q, out=out),
                                 exo_inverse_dynamics=exo_inverse_dynamics(dyn), **KAL)
    w = WalkingFrames(2400, n, sea.K)
    frame = w.fill(0)
    ctl.reset(frame)
    base.reset(frame)
    out = np.zeros(n)
    for c in (ctl, base):
        def tick(k, c=c):
            w.fill(1 + k % 2300)
            c.step(frame, 1e-3, out)
        grown, peak = traced_growth(tick, 300, 2000)
        assert grown < 512, type(c).__name__
        assert np.all(np.isfinite(out))
    # the controller's tick allocates nothing transient either (the baseline's numpy
    # exo model above builds temporaries: only its retained growth is checked)
    grown, peak = traced_growth(lambda k: (w.fill(1 + k % 2300), ctl.step(frame, 1e-3, out)),
                                300, 2000)
    assert peak < 2048


@pytest.mark.parametrize("kw, match", [
    ({"accel_estimator": "fast"}, "accel_estimator"),
    ({"snap_psd": 0.0}, "snap_psd"),
    ({"snap_psd": math.inf}, "snap_psd"),
    ({"torque_rate_cutoff_hz": -5.0}, "torque_rate_cutoff_hz"),
    ({"noise_counts": -0.1}, "noise_counts"),
    ({"resolution_rad": 0.0}, "resolution_rad"),
])
def test_baseline_options_are_checked(kw, match):
    with pytest.raises(ParameterError, match=match):
        TransparentController(SEAParams(), ("a",), ("a",), **kw)


@pytest.mark.parametrize("kw, match", [
    ({"transparent_accel_estimator": "fast"}, "transparent_accel_estimator"),
    ({"transparent_snap_psd": 0.0}, "transparent_snap_psd"),
    ({"transparent_torque_rate_cutoff_hz": 0.0}, "transparent_torque_rate_cutoff_hz"),
    ({"transparent_torque_rate_cutoff_hz": math.nan}, "transparent_torque_rate_cutoff_hz"),
    ({"transparent_noise_counts": -1.0}, "transparent_noise_counts"),
])
def test_controller_options_are_checked(kw, match):
    with pytest.raises(ParameterError, match=match):
        ControllerParams().replace(**kw)


def test_gain_function_refuses_bad_input():
    for args in ((0.0, 1e6, VAR), (1e-3, -1.0, VAR), (1e-3, 1e6, math.nan)):
        with pytest.raises(ParameterError):
            constant_jerk_gains(*args)


def test_options_lower_the_cuff_torque_on_the_simulator():
    """(~3 s) Wearer 1 of a 2-wearer cohort, 8 s walking: the simulator preset's transparent
    law (the options on, ``ControllerParams.simulator()``) against the filtered-difference law
    (``transparent="difference"``) and the motors off (``tau_int_ratio``: motors-off over
    transparent cuff torque at the knees); then the fault fallback of the controller with
    each law: lower cuff torque, nothing at the torque limit, a smoother command."""
    from exohil.data.cohort import generate_cohort
    from exohil.studies.control.simulated import fault_fallback, transparency, transparent_variant
    from exohil.studies.session import TRANSPARENT_OPTIONS
    ds = generate_cohort(2, 0, trials_per_task=1, cycles_per_trial=4)
    # the simulator's default is the options this file tests
    assert TRANSPARENT_OPTIONS == {"accel_estimator": "kalman", "torque_rate_cutoff_hz": 100.0}
    assert transparent_variant("kalman")[1].items() <= KAL_P.items()
    p = ControllerParams.simulator()
    assert (p.transparent.transparent_accel_estimator,
            p.transparent.transparent_torque_rate_cutoff_hz) == ("kalman", 100.0)
    # the class default
    assert ControllerParams().transparent.transparent_accel_estimator == "difference"
    new = transparency(ds, 1, seconds=8.0, seed=0)
    old = transparency(ds, 1, seconds=8.0, seed=0, transparent="difference")
    assert new["motors_off"] == old["motors_off"]
    assert new["tau_int_ratio"] > 1.2 * old["tau_int_ratio"], (new, old)
    r1 = fault_fallback(ds, 1, seconds=8.0, fault_at_s=3.0)
    r0 = fault_fallback(ds, 1, seconds=8.0, fault_at_s=3.0, transparent="difference")
    assert r1["transparent_accel_estimator"] == "kalman"
    assert r0["transparent_accel_estimator"] == "difference"
    r0, r1 = r0["after_fault"], r1["after_fault"]
    assert r1["faults"] == ["invalid_frame"]
    assert r1["limit_share"] < 0.005
    assert r1["cuff_rms_nm"] < 0.9 * r0["cuff_rms_nm"], (r0, r1)
    assert r1["du_p99_nm"] < 0.6 * r0["du_p99_nm"], (r0, r1)


# (the safety fuzz with the options on is tests/control/test_control_loop.py's: its "simulator"
# parameters are this law, and its time steps include odd ones, 2 ms and 0.3 s)
