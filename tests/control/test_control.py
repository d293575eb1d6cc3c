"""Unit tests of exohil.control: weighting, calibration, filters, DOB (Proposition 1),
boundary layer, references, parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exohil.control import (
    ConstantReference,
    ControllerParams,
    CycleReference,
    DisturbanceObserver,
    FilteredDerivative,
    KinematicKalman,
    ScoreScaling,
    WeightParams,
    boundary_layer_eigenvalues,
    build_controller,
    calibrate_score_scaling,
    closed_loop_metrics,
    damping_ratio,
    observer_gain_scalar,
    proposition1_radius,
    sea_spec,
    weight,
)
from exohil.errors import DataError, ParameterError
from exohil.interfaces import SensorFrame
from exohil.studies.control.testbed import TwoLinkLeg, gait_cycle


# ---------------------------------------------------------------- weighting function
def test_weight_matches_closed_form_and_floor():
    p = WeightParams()
    s = np.array([0.0, 60.0, 120.0, 130.0, 500.0])
    expected = np.tanh(-s / 10.0 + 12.0) + 1.0
    expected = np.maximum(expected, p.w_floor)
    np.testing.assert_allclose(weight(s, p), expected, rtol=1e-12)
    assert weight(120.0, p) == pytest.approx(1.0)          # tanh midpoint: w = lambda_2
    assert weight(1e6, p) == p.w_floor                     # floor of 1/w
    assert p.w_nominal == pytest.approx(1.0 + math.tanh(12.0))


def test_score_at_inverts_weight():
    p = WeightParams(lambda_1=0.8, chi_1=5.0, chi_2=3.0, lambda_2=1.0, w_floor=0.05)
    for w in (0.4, 1.0, 1.7):
        assert weight(p.score_at(w), p) == pytest.approx(w, rel=1e-10)
    with pytest.raises(ParameterError):
        p.score_at(2.5)


def test_calibration_keeps_normal_nominal_and_lowers_conflict():
    rng = np.random.default_rng(0)
    normal = rng.gamma(2.0, 0.01, size=5000)           # raw MSE-like scores in [0, 0.1]
    conflict = rng.gamma(2.0, 0.01, size=500) + 0.25
    p = WeightParams()
    # uncalibrated: raw scores never move w
    assert np.min(weight(conflict, p)) > 0.999 * p.w_nominal
    sc = calibrate_score_scaling(normal, p)
    w_norm = weight(sc.apply(normal), p)
    assert np.quantile(w_norm, 0.99) >= 0.99 * p.w_nominal - 1e-9
    assert np.mean(w_norm >= 0.99 * p.w_nominal - 1e-9) >= 0.985
    q99 = np.quantile(normal, 0.99)
    assert weight(sc.apply(3 * q99), p) == pytest.approx(p.lambda_2, abs=1e-9)
    assert np.median(weight(sc.apply(conflict), p)) < 0.5 * p.w_nominal
    # with labelled conflicts their median maps to the midpoint
    sc2 = calibrate_score_scaling(normal, p, conflict_scores=conflict)
    assert weight(sc2.apply(np.median(conflict)), p) == pytest.approx(1.0, abs=1e-9)


def test_calibration_rejects_bad_input():
    with pytest.raises(ParameterError):
        calibrate_score_scaling([0.1, 0.2])
    with pytest.raises(ParameterError):
        calibrate_score_scaling(np.ones(100), conflict_scores=np.full(10, 0.5))
    with pytest.raises(ParameterError):
        ScoreScaling(gain=-1.0)
    assert ScoreScaling().apply_scalar(float("nan")) == math.inf


# ---------------------------------------------------------------- filters
def test_kalman_tracks_cubic_with_small_error():
    dt = 1e-3
    t = np.arange(0, 2, dt)
    q = 0.5 * np.sin(2 * np.pi * 1.0 * t)
    v = 0.5 * 2 * np.pi * np.cos(2 * np.pi * t)
    res = 2 * np.pi / 8192
    kf = KinematicKalman(1, dt, resolution_rad=res, jerk_psd=1e4)
    kf.reset(q[:1], v[:1])
    est = np.array([kf.step(np.floor(x / res) * res * np.ones(1), dt)[0] for x in q])
    err = est[500:] - v[500:]
    assert np.sqrt(np.mean(err ** 2)) < 0.05            # vs 0.77 rad/s for a raw difference
    raw = np.diff(np.floor(q / res) * res) / dt
    assert np.sqrt(np.mean((raw[500:] - v[501:]) ** 2)) > 0.2


def test_filtered_derivative_of_ramp_and_sine():
    dt, T = 1e-3, 0.01
    f = FilteredDerivative(1, T)
    f.reset(np.zeros(1))
    for k in range(1, 200):
        d = f.step(np.array([3.0 * k * dt]), dt)[0]
    assert d == pytest.approx(3.0, rel=1e-3)            # exact for a ramp after transients
    # sine at 2 rad/s: gain 1/sqrt(1 + (wT)^2) close to 1
    f.reset(np.zeros(1))
    t = np.arange(0, 5, dt)
    out = np.array([f.step(np.array([math.sin(2 * x)]), dt)[0] for x in t])
    assert np.max(np.abs(out[2000:] - 2 * np.cos(2 * t[2000:]))) < 0.05


# ---------------------------------------------------------------- DOB, Proposition 1
def _dob_run(beta, zeta, seconds=2.0, dt=1e-3):
    dyn = TwoLinkLeg()
    t = np.arange(0.0, seconds, dt)
    w = 2 * math.pi
    # joint motion and an interaction torque with ||d tau_e/dt|| <= zeta
    tau_amp = zeta / (w * math.sqrt(2.0))
    dob = DisturbanceObserver(dyn, beta=beta)
    q0 = np.array([0.2, 0.5])
    dob.reset(q0, np.array([0.0, 1.0]))
    err = np.zeros(t.size)
    lam_max = 0.0
    for k, tk in enumerate(t):
        q = q0 + np.array([0.3 * math.sin(w * tk), 0.4 * math.sin(w * tk)])
        qd = np.array([0.3 * w * math.cos(w * tk), 0.4 * w * math.cos(w * tk)])
        qdd = np.array([-0.3 * w * w * math.sin(w * tk), -0.4 * w * w * math.sin(w * tk)])
        tau_e = 5.0 + tau_amp * np.array([math.sin(w * tk), math.cos(w * tk)])
        # the spring torque that produces this motion under tau_e (eq. dynRobot)
        tau_o = dyn.M(q) @ qdd + dyn.C(q, qd) @ qd + dyn.g(q) - tau_e
        err[k] = np.linalg.norm(dob.step(q, qd, tau_o, dt) - tau_e)
        lam_max = max(lam_max, np.linalg.eigvalsh(dyn.M(q)).max())
    return dyn, err, lam_max


@pytest.mark.parametrize("beta", [50.0, 200.0])
def test_proposition1_error_enters_and_stays_in_ball(beta):
    zeta = 40.0
    dyn, err, lam_max = _dob_run(beta, zeta)
    r = proposition1_radius(zeta, dyn.sigma_1, dyn.sigma_2, beta, lambda_max_M=lam_max,
                            rho=0.9)
    assert err[0] > r                                  # starts outside the ball (tau_hat = 0)
    inside = np.nonzero(err <= r)[0]
    assert inside.size > 0
    first = inside[0]
    assert first < 0.5 * err.size                      # it enters ...
    assert np.all(err[first:] <= r)                    # ... and stays
    # the bound is not vacuous: the error really is of the order of the ball late on
    assert err[-500:].max() > 0.02 * r


def test_observer_gain_closed_form():
    assert observer_gain_scalar(2.0, 3.0, 100.0) == pytest.approx(0.5 * (2.0 + 600.0))
    with pytest.raises(ParameterError):
        observer_gain_scalar(1.0, 0.0, 1.0)


def test_dob_constant_disturbance_at_rest_is_exact():
    dyn = TwoLinkLeg()
    dob = DisturbanceObserver(dyn, beta=100.0)
    q, qd = np.array([0.1, 0.4]), np.zeros(2)
    tau_e = np.array([3.0, -2.0])
    tau_o = dyn.g(q) - tau_e                           # static balance
    dob.reset(q, qd)
    for _ in range(3000):
        est = dob.step(q, qd, tau_o, 1e-3)
    np.testing.assert_allclose(est, tau_e, atol=1e-9)


# ---------------------------------------------------------------- boundary layer
def test_boundary_layer_eigenvalues_closed_form_and_paper_kv():
    K, B = 635.0, 0.1
    lam = boundary_layer_eigenvalues(K, B, 1e-3)[0]
    # the paper's K_v: |lambda| = sqrt(K/B) ~ 80 rad/s, real part -K_v/(2B): undamped
    np.testing.assert_allclose(np.abs(lam), math.sqrt(K / B), rtol=1e-9)
    np.testing.assert_allclose(lam.real, -1e-3 / (2 * B), rtol=1e-9)
    assert damping_ratio(K, B, 1e-3) < 1e-4
    kv = ControllerParams().sea_loop.kv_vector(sea_spec({"K": K, "B": B}, 1))[0]
    assert kv == pytest.approx(2 * 0.7 * math.sqrt(K * B))
    lam2 = boundary_layer_eigenvalues(K, B, kv)[0]
    assert np.all(lam2.real < -50.0)
    np.testing.assert_allclose(np.poly1d([B, kv, K])(lam2), 0.0, atol=1e-8)
    with pytest.raises(ParameterError):
        boundary_layer_eigenvalues(-1.0, B, 1.0)


# ---------------------------------------------------------------- references
def test_cycle_reference_derivatives_are_analytic():
    ph = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    ref = CycleReference(gait_cycle(ph), period_s=1.25)
    frame = SensorFrame.zeros(2)
    ref.reset(frame)
    out = np.zeros((3, 2))
    w = 2 * np.pi / 1.25
    for _ in range(7):
        ref.evaluate(frame, 0.01, out)
    p, e = ref.phase, 1e-5
    g = gait_cycle(np.array([p - e, p, p + e]))
    np.testing.assert_allclose(out[0], g[1], atol=1e-9)
    np.testing.assert_allclose(out[1], (g[2] - g[0]) / (2 * e) * w, rtol=1e-6)
    np.testing.assert_allclose(out[2], (g[2] - 2 * g[1] + g[0]) / e ** 2 * w * w, rtol=1e-4)


def test_cycle_reference_locks_to_heel_strikes():
    ph = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    ref = CycleReference(gait_cycle(ph), period_s=1.0, follow_heel_strikes=True,
                         phase0_rad=2.0)
    frame = SensorFrame.zeros(2)
    ref.reset(frame)
    out = np.zeros((3, 2))
    dt, T_true = 1e-3, 1.2
    max_jump = 0.0
    last = None
    for k in range(int(8 / dt)):
        frame.heel_strike[0] = (k % int(T_true / dt)) == 0
        ref.evaluate(frame, dt, out)
        if last is not None:
            max_jump = max(max_jump, abs(math.remainder(ref.phase - last, 2 * math.pi)))
        last = ref.phase
    assert 2 * math.pi / ref.omega == pytest.approx(T_true, rel=0.02)
    assert max_jump < 0.05                              # no phase (hence torque) jump
    # just after a heel strike the phase is near 0
    assert abs(math.remainder(ref.phase - 2 * math.pi * ((8 / dt) % 1200) / 1200,
                              2 * math.pi)) < 0.2


def test_constant_reference_and_bad_inputs():
    r = ConstantReference([0.1, 0.2])
    out = np.ones((3, 2))
    r.evaluate(SensorFrame.zeros(2), 1e-3, out)
    np.testing.assert_array_equal(out, [[0.1, 0.2], [0, 0], [0, 0]])
    with pytest.raises(ParameterError):
        ConstantReference([np.nan])
    with pytest.raises(ParameterError):
        CycleReference(np.zeros((3, 2)), 1.0)


# ---------------------------------------------------------------- parameters / factory
def test_build_controller_validates():
    dyn = TwoLinkLeg()
    with pytest.raises(ParameterError):
        build_controller("walking", dyn, None)
    with pytest.raises(ParameterError):
        build_controller("normative", dyn, None)           # needs a reference
    with pytest.raises(ParameterError):
        build_controller("normative", dyn, None, reference=np.zeros((10, 3)))
    with pytest.raises(ParameterError):
        build_controller("transparent", dyn, None, not_a_gain=1.0)
    with pytest.raises(ParameterError):
        ControllerParams().replace(C_d=-1.0)
    c = build_controller("transparent", dyn, {"stiffness_nm_per_rad": 500.0, "B": 0.05},
                         beta=50.0)
    assert c.sea.K[0] == 500.0 and c.sea.B[1] == 0.05 and c.dob.beta == 50.0
    p = ControllerParams.paper()
    assert p.sea_loop.K_v == 1e-3 and p.impedance.phi_z == 0.0 and p.impedance.K_z == 25.0


def test_metrics_closed_form():
    T, n = 3000, 2
    rng = np.random.default_rng(1)
    tau_e = rng.normal(size=(T, n))
    log = {"tau_e": tau_e, "tau_hat": tau_e + 0.1, "q": np.zeros((T, n)),
           "qd": np.full((T, n), 0.01), "q_d": np.zeros((T, n)), "qd_d": np.zeros((T, n)),
           "w": np.full(T, 2.0), "u": np.zeros((T, n))}
    m = closed_loop_metrics(log, skip_s=0.0)
    rms = np.sqrt(np.mean(tau_e ** 2))
    assert m["dob_error_ratio"] == pytest.approx(0.1 / rms)
    resid = 2.0 * 15.0 * 0.01 - (tau_e + 0.1)
    assert m["impedance_residual_ratio"] == pytest.approx(np.sqrt(np.mean(resid ** 2)) / rms)
    assert m["w_min"] == 2.0 and m["nan_commands"] == 0
    log["u"][5, 1] = np.nan
    assert closed_loop_metrics(log, skip_s=0.0)["nan_commands"] == 1
    with pytest.raises(DataError):
        closed_loop_metrics({"tau_e": tau_e})


# ---------------------------------------------------------------- CLI and figure
def test_cli_boundary_layer_json_matches_closed_form():
    import json

    from typer.testing import CliRunner

    from exohil.cli import app
    res = CliRunner().invoke(app, ["control", "boundary-layer", "--B", "0.1", "--json"])
    assert res.exit_code == 0, res.output
    obj = json.loads(res.stdout.strip().splitlines()[-1])
    paper, chosen = obj["rows"]
    assert paper["max_real_part"] == pytest.approx(-1e-3 / 0.2)
    assert chosen["damping_ratio"] == pytest.approx(0.7)
    bad = CliRunner().invoke(app, ["control", "boundary-layer", "--B", "x"])
    assert bad.exit_code == 2


def test_impedance_figure_written(tmp_path):
    from exohil.report.figures_impedance import plot_impedance_figure
    t = np.arange(0, 2, 0.01)
    log = {"t": t, "score_cal": 100 + 50 * (t > 1), "w": 2 - (t > 1),
           "z": np.zeros((t.size, 2)), "hold": (1.0, 1.5)}
    out = plot_impedance_figure(log, tmp_path / "f" / "imp.png")
    assert out.exists() and out.stat().st_size > 10_000


def test_unactuated_joints_get_no_torque():
    dyn = TwoLinkLeg()
    ctl = build_controller("normative", dyn, None, reference=gait_cycle(
        np.linspace(0, 2 * np.pi, 50, endpoint=False)), actuated=("knee_l",))
    frame = SensorFrame.zeros(2)
    frame.q[:] = [0.3, 0.6]
    ctl.reset(frame)
    out = np.zeros(2)
    for k in range(300):
        frame.t_s = (k + 1) * 1e-3
        frame.q[:] = [0.3 + 0.1 * math.sin(k * 1e-2), 0.6]
        frame.tau_spring[:] = [0.0, 2.0]
        ctl.step(frame, 1e-3, out)
        assert out[0] == 0.0
    assert abs(out[1]) > 0.1 and ctl.z[0] == 0.0
    with pytest.raises(ParameterError):
        build_controller("transparent", dyn, None, actuated=("ankle",))


def test_phase_reference_drives_a_dmp_with_the_oscillator():
    prim = pytest.importorskip("exohil.primitives")
    from exohil.control import PhaseReference
    ph = np.linspace(0, 2 * np.pi, 101)
    dmp = prim.RhythmicDMP(2).fit(gait_cycle(ph))
    osc = prim.AdaptiveOscillator(2)
    ref = PhaseReference(dmp, 2, phase_source=osc)
    dyn = TwoLinkLeg()
    ctl = build_controller("optimised", dyn, None, reference=ref)
    frame = SensorFrame.zeros(2)
    dt, w = 1e-3, 2 * np.pi / 1.1
    frame.q[:] = gait_cycle(np.array([0.0]))[0]
    ctl.reset(frame)
    out = np.zeros(2)
    for k in range(4000):
        frame.t_s = (k + 1) * dt
        frame.q[:] = gait_cycle(np.array([w * frame.t_s]))[0]
        ctl.step(frame, dt, out)
    assert ctl.fault == 0 and np.all(np.isfinite(out))
    assert 2 * np.pi / ref.omega == pytest.approx(1.1, rel=0.1)     # the oscillator locked
    # q_d is the DMP's output at the oscillator's phase
    buf = np.zeros((3, 2))
    dmp.step(ref.phase, ref.omega, dt, buf)
    np.testing.assert_allclose(ctl.q_d, buf[0], atol=1e-9)


def test_gain_of_the_wrong_length_is_a_parameter_error():
    from exohil.control._params import _diag
    from exohil.errors import ParameterError
    assert np.array_equal(_diag((1.0, 2.0), 2, "C_d"), [1.0, 2.0])
    with pytest.raises(ParameterError, match="one value per joint"):
        _diag((1.0, 2.0, 3.0), 2, "C_d")


def test_polynomial_model_is_the_constant_acceleration_model_for_three_states():
    """The one Kalman design of the loop (3 states: the impedance law's filter, 4: the
    transparent torque loop's) against the constant-acceleration model written out."""
    from exohil.control._filters import polynomial_kalman_gains, polynomial_model
    from exohil.errors import ParameterError
    dt, q = 1e-3, 1e4
    F, Q = polynomial_model(dt, q, 3)
    np.testing.assert_array_equal(F, [[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt],
                                      [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(Q, q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                                                [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                                                [dt**3 / 6, dt**2 / 2, dt]]), rtol=1e-14)
    F4, _ = polynomial_model(dt, q, 4)
    assert F4[0, 3] == pytest.approx(dt**3 / 6) and F4[1, 3] == pytest.approx(dt**2 / 2)
    with pytest.raises(ParameterError):
        polynomial_kalman_gains(dt, q, 1e-8, 1)
    with pytest.raises(ParameterError):
        polynomial_kalman_gains(math.inf, q, 1e-8, 3)
