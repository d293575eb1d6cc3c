"""The SEA-model velocity estimator (exohil.control._sea_estimator, ControllerParams
velocity_estimator="sea_model"): closed-form tracking, the steady-state gain against the
covariance recursion, quantised encoders against the kinematic filter on an independently
integrated SEA trajectory, its controller wiring and allocation-free tick."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exohil.control import ControllerParams, KinematicKalman, build_controller
from exohil.control._sea_estimator import (
    H_MEAS,
    SEAKalman,
    discretise,
    sea_kalman_design,
    sea_model,
)
from exohil.errors import ParameterError
from exohil.interfaces import SensorFrame
from exohil.studies.control.testbed import TwoLinkLeg, gait_cycle

K_S, B_R, D_R = 635.0, 0.0526, 0.1
RES = 2.0 * math.pi / 8192


def _closed_form(t, u, M, K, B):  # noqa: N803
    """Undamped two-mass SEA from rest under a constant motor torque u (d = 0):
    deflection ``delta = delta_ss (1 - cos w t)``, ``w^2 = K (M + B) / (M B)``,
    ``delta_ss = u M / (K (M + B))``; ``M qdd = K delta`` gives q and qd."""
    w = math.sqrt(K * (M + B) / (M * B))
    dss = u * M / (K * (M + B))
    a = K * dss / M
    qd = a * (t - np.sin(w * t) / w)
    q = a * (0.5 * t * t - (1.0 - np.cos(w * t)) / (w * w))
    delta = dss * (1.0 - np.cos(w * t))
    return q, qd, q + delta


@pytest.mark.parametrize("delay,horizon", [(0, 0.0), (1, 1e-3), (2, 2.5e-3)])
def test_noise_free_filter_tracks_the_closed_form_velocity(delay, horizon):
    """Exact measurements of the undamped 2-mass system under a constant torque: the
    estimate (predicted over the horizon with the commands since the reading) equals the
    closed-form velocity at the reading's time + horizon."""
    M, u, dt = 0.3, 2.0, 1e-3
    f = SEAKalman(1, dt, inertia_kgm2=M, K=K_S, B=B_R, D=0.0, resolution_q_rad=1e-9,
                  resolution_theta_rad=1e-9, noise_counts=0.0, d_psd=1e-6, motor_psd=0.0,
                  delay_ticks=delay, horizon_s=horizon, envelope=False)
    f.reset(np.zeros(1), np.zeros(1))
    n = 400
    err = []
    for k in range(n):
        t_read = max(k - delay, 0) * dt        # the reading at tick k is `delay` ticks old
        q, _, th = _closed_form(np.array([t_read]), u, M, K_S, B_R)
        u_last = np.array([u if k >= 1 else 0.0])   # torque applied from t = 0 on
        f.step(q, th, u_last, dt)
        if k > 50:
            _, qd_true, _ = _closed_form(np.array([t_read + horizon]), u, M, K_S, B_R)
            err.append(abs(f.qd_hat[0] - qd_true[0]))
    qd_end = _closed_form(np.array([n * dt]), u, M, K_S, B_R)[1][0]
    assert qd_end > 1.0                       # it moved: 2.6 rad/s at 0.4 s
    assert max(err) < 1e-6 * qd_end


def test_discretisation_matches_an_independent_integration():
    """Phi, Gamma against RK4 of the continuous model with many small steps."""
    A, b, _ = sea_model(0.3, K_S, B_R, D_R)
    Phi, Gam, _ = discretise(A, b, np.zeros((5, 5)), 1e-3)
    x0 = np.array([0.1, -0.5, 0.102, 0.3, 1.5])
    u = 4.0
    x = x0.copy()
    h = 1e-3 / 2000

    def f(x):
        return A @ x + b * u

    for _ in range(2000):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(Phi @ x0 + Gam * u, x, rtol=0, atol=1e-10)


def test_steady_state_gain_equals_the_iterated_covariance_recursion():
    mv = RES ** 2 * (1 / 12 + 0.09)
    kw = dict(d_psd=6400.0, motor_psd=1e-4, joint_psd=0.0, meas_var_q=mv, meas_var_theta=mv)
    Phi, Gam, L, P = sea_kalman_design(1e-3, 0.8, K_S, B_R, D_R, **kw)
    A, b, E = sea_model(0.8, K_S, B_R, D_R)
    Qc = E @ np.diag([1e-4, 0.0, 6400.0]) @ E.T
    _, _, Qd = discretise(A, b, Qc, 1e-3)
    R = np.diag([mv, mv])
    H = H_MEAS
    Pk = np.eye(5)                               # prior covariance, iterated to convergence
    for _ in range(20000):
        S = H @ Pk @ H.T + R
        Lk = Pk @ H.T @ np.linalg.inv(S)
        Pk = Phi @ (Pk - Lk @ H @ Pk) @ Phi.T + Qd
    S = H @ Pk @ H.T + R
    Lk = Pk @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(L, Lk, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(P, Pk, rtol=1e-6, atol=1e-14)
    # the filter is stable: spectral radius of (I - L H) Phi below 1
    assert np.max(np.abs(np.linalg.eigvals((np.eye(5) - L @ H) @ Phi))) < 1.0


def _sea_trajectory(seconds=4.0, dt=1e-3, sub=20, seed=0, M=0.3):  # noqa: N803
    """An SEA joint (inertia M, the rotor, spring, motor damping) coupled to a 'wearer'
    (impedance K_h, D_h around a two-tone intent), driven by a known ZOH motor torque,
    integrated by RK4 with ``sub`` steps per tick. Returns the true state at the tick
    boundaries (n + 1, 4) [q, qd, theta, theta_dot] and the torques (n,)."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    u = (4.0 * np.sin(2 * np.pi * 1.1 * t) + 2.0 * np.sin(2 * np.pi * 3.7 * t + 1.0)
         + np.repeat(rng.normal(0.0, 1.5, n // 50 + 1), 50)[:n])
    kh, dh = 30.0, 1.0

    def f(tt, x, ui):
        q, qd, th, thd = x
        qh = 0.5 * math.sin(2 * math.pi * 1.0 * tt) + 0.2 * math.sin(2 * math.pi * 2.3 * tt)
        qdh = (0.5 * 2 * math.pi * math.cos(2 * math.pi * tt)
               + 0.2 * 2 * math.pi * 2.3 * math.cos(2 * math.pi * 2.3 * tt))
        ts = K_S * (th - q)
        return np.array([qd, (ts + kh * (qh - q) + dh * (qdh - qd)) / M, thd,
                         (ui - D_R * thd - ts) / B_R])

    X = np.zeros((n + 1, 4))
    x = np.zeros(4)
    h = dt / sub
    for k in range(n):
        for s in range(sub):
            tt = k * dt + s * h
            k1 = f(tt, x, u[k])
            k2 = f(tt + h / 2, x + h / 2 * k1, u[k])
            k3 = f(tt + h / 2, x + h / 2 * k2, u[k])
            k4 = f(tt + h, x + h * k3, u[k])
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        X[k + 1] = x
    return X, u


def test_quantised_encoders_beat_the_kinematic_filter_on_a_synthetic_sea():
    """2048-line encoders (0.3 counts of noise before rounding, 1 tick latency): the
    SEA-model velocity at the current tick against the kinematic filter's (same noise
    model, its latency prediction ``v + a L``, at the best of the white-jerk densities 1e3 /
    1e4 / 1e5, 1e4). This test measures 0.044 vs 0.053 rad/s (0.84x; asserted below 0.9x):
    even with the exact model the gain is modest, since the spring deflection is quantised
    as coarsely as the joint (docs/guide/control.md)."""
    dt = 1e-3
    X, u = _sea_trajectory()
    n = u.size
    rng = np.random.default_rng(1)
    meas = np.rint(X[:, [0, 2]] / RES + rng.normal(0.0, 0.3, (n + 1, 2))) * RES
    sea = SEAKalman(1, dt, inertia_kgm2=0.3, K=K_S, B=B_R, D=D_R, resolution_q_rad=RES,
                    resolution_theta_rad=RES, noise_counts=0.3, d_psd=1e4 * 0.3 ** 2,
                    motor_psd=1e-4, delay_ticks=1, horizon_s=dt, envelope=False)
    kin = KinematicKalman(1, dt, resolution_rad=RES, jerk_psd=1e4, noise_rad=0.3 * RES)
    sea.reset(np.zeros(1), np.zeros(1))
    kin.reset(np.zeros(1))
    e_sea, e_kin = [], []
    for k in range(1, n):
        r = k - 1                                  # the reading at tick k is of tick k - 1
        q_m, th_m = meas[r, :1], meas[r, 1:]
        sea.step(q_m, th_m, u[k - 1:k], dt)        # u[k - 1]: applied over the last tick
        kin.step(q_m, dt)
        if k * dt > 0.5:
            e_sea.append(sea.qd_hat[0] - X[k, 1])
            e_kin.append(kin.vel[0] + kin.acc[0] * dt - X[k, 1])
    rs, rk = np.sqrt(np.mean(np.square(e_sea))), np.sqrt(np.mean(np.square(e_kin)))
    assert np.std(X[:, 1]) > 2.0                   # a real motion, rad/s
    assert rs < 0.9 * rk, (rs, rk)


def test_controller_option_default_is_kinematic_and_refuses_bad_values():
    assert ControllerParams().estimators.velocity_estimator == "kinematic"
    assert ControllerParams.simulator().estimators.velocity_estimator == "kinematic"
    with pytest.raises(ParameterError):
        ControllerParams().replace(velocity_estimator="magic")
    with pytest.raises(ParameterError):
        ControllerParams().replace(sea_d_psd=0.0)
    with pytest.raises(ParameterError):
        ControllerParams().replace(sea_joint_inertia_kgm2=-1.0)
    with pytest.raises(ParameterError):
        ControllerParams().replace(sea_delay_ticks=-1)
    with pytest.raises(ParameterError):
        SEAKalman(1, 1e-3, inertia_kgm2=0.3, K=K_S, B=B_R, resolution_q_rad=0.0,
                  resolution_theta_rad=RES)
    with pytest.raises(ParameterError):
        sea_kalman_design(1e-3, 0.0, K_S, B_R, d_psd=1.0, motor_psd=0.0, joint_psd=0.0,
                          meas_var_q=1e-8, meas_var_theta=1e-8)


def _controller(**kw):
    dyn = TwoLinkLeg(legs=2)
    cyc = np.tile(gait_cycle(np.linspace(0, 2 * np.pi, 200, endpoint=False)), (1, 2))
    p = ControllerParams.simulator(motor_damping=0.1, velocity_estimator="sea_model", **kw)
    return build_controller("normative", dyn, {"K": K_S, "B": B_R, "torque_limit": 30.0,
                                               "speed_limit": 8.9},
                            reference=cyc, cycle_period_s=1.1, params=p,
                            actuated=("knee_l", "knee_r"))


def _frames(n_ticks=600, seed=3):
    rng = np.random.default_rng(seed)
    t = np.arange(n_ticks) * 1e-3
    q = np.stack([0.5 + 0.3 * np.sin(2 * np.pi * t / 1.1 + i) for i in range(4)], axis=1)
    q = np.rint((q + rng.normal(0, 2e-4, q.shape)) / RES) * RES
    th = q + np.rint(0.01 * np.sin(2 * np.pi * t / 1.1)[:, None] / RES) * RES
    return q, th


def _started(**kw):
    """:func:`_controller` reset on the first of :func:`_frames`: (ctl, q, theta, frame, out)."""
    ctl = _controller(**kw)
    q, th = _frames()
    frame = SensorFrame.zeros(4)
    frame.q[:] = q[0]
    frame.theta[:] = th[0]
    ctl.reset(frame)
    return ctl, q, th, frame, np.zeros(4)


def test_controller_uses_the_sea_estimate_at_the_sea_joints_only():
    ctl, q, th, frame, out = _started()
    assert ctl.sea_kf is not None and list(ctl.sea_kf.idx) == [1, 3]
    for k in range(1, 300):
        frame.t_s = k * 1e-3
        frame.q[:] = q[k]
        frame.theta[:] = th[k]
        frame.tau_spring[:] = K_S * (th[k] - q[k])
        frame.tau_spring[[0, 2]] = 0.0
        ctl.step(frame, 1e-3, out)
        assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 30.0)
    np.testing.assert_array_equal(ctl._vl[[1, 3]], ctl.sea_kf.Xl[:, 1])
    np.testing.assert_array_equal(ctl._ql[[1, 3]], ctl.sea_kf.Xl[:, 0])
    # the hips keep the kinematic filter's latency-predicted velocity
    L = ctl.params.estimators.latency_s
    kv = ctl.kf._X[1, [0, 2]] + ctl.kf._X[2, [0, 2]] * L
    np.testing.assert_allclose(ctl._vl[[0, 2]], kv, rtol=0, atol=1e-12)
    # the ring holds the last two emitted commands (newest first) of the knees
    assert ctl.sea_kf.ring.shape == (2, 2)
    assert not ctl.fault


def test_sea_model_tick_is_allocation_free(traced_growth):
    ctl, q, th, frame, out = _started(sea_deflection_rate=True)

    def tick(k):
        i = k % q.shape[0]
        frame.t_s = (k + 1) * 1e-3
        frame.q[:] = q[i]
        frame.theta[:] = th[i]
        frame.tau_spring[:] = K_S * (th[i] - q[i])
        frame.heel_strike[0] = (k % 1100) == 0
        ctl.step(frame, 1e-3, out)

    grown, peak = traced_growth(tick, 300, 2000)
    assert grown < 512, grown          # the thresholds of tests/control/test_control_fast.py
    assert peak < 2048, peak
    assert np.all(np.isfinite(out))


def test_sea_model_predicts_through_a_short_stale_gap():
    """A 5-tick stale gap (SafetyParams.predict_through_gaps): the SEA model propagates
    its state with the held command instead of freezing, and the loop resumes unfaulted
    with finite commands within the limit."""
    ctl, q, th, frame, out = _started()

    def feed(k):
        frame.q[:] = q[k]
        frame.theta[:] = th[k]
        frame.tau_spring[:] = K_S * (th[k] - q[k])
        frame.tau_spring[[0, 2]] = 0.0

    t = 0.0
    for k in range(1, 200):
        t = k * 1e-3
        frame.t_s = t
        feed(k)
        ctl.step(frame, 1e-3, out)
    x_before = ctl.sea_kf.X.copy()
    for _ in range(5):                         # the same timestamp: stale, not yet a fault
        ctl.step(frame, 1e-3, out)
    moved = np.abs(ctl.sea_kf.X[:, 0] - x_before[:, 0])
    np.testing.assert_allclose(moved, np.abs(x_before[:, 1]) * 5e-3, rtol=0.2)
    for k in range(205, 260):
        frame.t_s = k * 1e-3
        feed(k)
        ctl.step(frame, 1e-3, out)
        assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 30.0)
    assert not ctl.fault


def test_interpreted_sea_kernels_equal_the_compiled_ones(monkeypatch):
    """Without numba the SEA kernels run as plain Python: the same commands (the fallback
    is the same code, not a second implementation)."""
    from exohil.control import _kernels
    if not _kernels.HAVE_NUMBA:
        pytest.skip("numba not installed: the kernels already run interpreted")
    q, th = _frames()

    def run():
        ctl = _controller(sea_deflection_rate=True)
        frame = SensorFrame.zeros(4)
        frame.q[:] = q[0]
        frame.theta[:] = th[0]
        ctl.reset(frame)
        out = np.zeros(4)
        U = np.zeros((300, 4))
        for k in range(1, 301):
            frame.t_s = k * 1e-3
            frame.q[:] = q[k]
            frame.theta[:] = th[k]
            frame.tau_spring[:] = K_S * (th[k] - q[k])
            U[k - 1] = ctl.step(frame, 1e-3, out)
        return U

    U = run()
    for name in ("sea_estimate", "sea_push_command", "sea_kalman_update",
                 "sea_kalman_predict", "sea_latency_predict", "sea_law_state"):
        monkeypatch.setattr(_kernels, name, getattr(_kernels, name).py_func)
    np.testing.assert_allclose(run(), U, rtol=0, atol=1e-11)
    assert np.max(np.abs(U)) > 0.1


def test_closed_loop_on_the_simulator_with_the_sea_model():
    """4.5 s of normative walking with ``velocity_estimator="sea_model"``: the residual's
    decomposition (with the law's SEA-model ``q_hat, qd_hat``) stays an identity, no fault,
    no NaN command, and the law's velocity error against the true state stays at the
    kinematic filter's level (bound 0.15 rad/s)."""
    from exohil.data.cohort import generate_cohort
    from exohil.dynamics import SEAParams
    from exohil.studies.control.diagnose import residual_diagnosis
    sea = SEAParams()
    cohort = generate_cohort(1, 11, trials_per_task=2, cycles_per_trial=5)
    p = ControllerParams.simulator(motor_damping=sea.damping_nms_per_rad,
                                   velocity_estimator="sea_model")
    d = residual_diagnosis(cohort, seconds=4.5, heel_strike_delay_s=0.0, params=p, sea=sea)
    assert d["velocity_estimator"] == "sea_model"
    assert d["identity_error_nm"] < 1e-9
    m = d["metrics"]
    assert m["faults"] == [] and m["nan_commands"] == 0
    assert 0.0 < d["velocity_error_rms_rad_s"] < 0.15
    assert d["terms"]["residual"]["total_pct"] == pytest.approx(
        100 * m["impedance_residual_ratio"], rel=1e-9)
