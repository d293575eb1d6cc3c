"""exohil.studies.control.diagnose (the residual's decomposition on the simulator) and the
high-passed form of eq. uf (ControllerParams.uf_highpass_rad_s)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from exohil.control import ConstantReference, ControllerParams, build_controller
from exohil.errors import ParameterError
from exohil.interfaces import SensorFrame
from exohil.studies.control.diagnose import band_rms, format_diagnosis, residual_diagnosis

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cohort():
    from exohil.data.cohort import generate_cohort
    return generate_cohort(1, 11, trials_per_task=2, cycles_per_trial=5)


@pytest.fixture(scope="module")
def diagnosis(cohort):
    return residual_diagnosis(cohort, seconds=4.5, heel_strike_delay_s=0.0)


def test_decomposition_is_an_identity_and_matches_the_metric(diagnosis):
    """The probe's records are aligned with the log: the three terms add up to the residual
    to rounding, and the residual / observer totals equal simulate()'s closed_loop_metrics
    (an independent computation from the session's own log)."""
    d = diagnosis
    assert d["identity_error_nm"] < 1e-9
    m = d["metrics"]
    assert d["terms"]["residual"]["total_pct"] == pytest.approx(
        100 * m["impedance_residual_ratio"], rel=1e-9)
    assert d["terms"]["observer_error"]["total_pct"] == pytest.approx(
        100 * m["dob_error_ratio"], rel=1e-9)
    assert d["terms"]["tau_e"]["total_pct"] == pytest.approx(100.0)
    assert 0.0 <= d["clipped_tick_fraction"] <= 1.0
    assert 0.0 <= d["unsaturated_view"]["excluded_fraction"] <= 1.0
    # the spring torque follows u_s - B qdd to well within u_s's own size
    assert d["terms"]["spring_torque_tracking_error"]["total_pct"] < \
        0.8 * d["terms"]["u_s"]["total_pct"]
    txt = format_diagnosis(d)
    assert "residual" in txt and "clipped ticks" in txt


def test_band_rms_parseval():
    """Bands of a sum of two sines hold their amplitudes / sqrt(2); the squares of all
    bands add up to the variance of white noise."""
    t = np.arange(20000) * 1e-3
    x = 2.0 * np.sin(2 * np.pi * 1.0 * t) + 0.5 * np.sin(2 * np.pi * 17.0 * t)
    b = band_rms(x[:, None])
    assert b[0] == pytest.approx(2.0 / np.sqrt(2), rel=0.03)     # 0-2 Hz
    assert b[4] == pytest.approx(0.5 / np.sqrt(2), rel=0.03)     # 14-22 Hz
    assert b[2] < 0.05 * b[0]
    noise = np.random.default_rng(0).normal(0.0, 1.5, size=(20000, 2))
    assert np.sqrt(np.sum(band_rms(noise) ** 2)) == pytest.approx(1.5, rel=0.03)


def _diagnose(*args):
    """``exohil control diagnose ARGS``: (exit code, the JSON object or None, output)."""
    import json

    from typer.testing import CliRunner

    from exohil.cli import app
    r = CliRunner().invoke(app, ["control", "diagnose", *args])
    lines = r.stdout.strip().splitlines()
    return r.exit_code, json.loads(lines[-1]) if r.exit_code == 0 and lines else None, r.output


def test_cli_json_is_one_object(monkeypatch, cohort):
    import exohil.studies.control.simulated as ss
    monkeypatch.setattr(ss, "default_cohort", lambda: cohort)
    code, d, out = _diagnose("--seconds", "4", "--heel-strike-delay", "0", "--json")
    assert code == 0, out
    assert set(d) >= {"metrics", "terms", "band_edges_hz", "unsaturated_view"}
    assert d["identity_error_nm"] < 1e-9


# ------------------------------------------------------------ eq. uf, high-passed form
def _commands(params, n_ticks=600):
    """Commands of a 2-joint controller (testbed leg) on a synthetic frame sequence with a
    moving knee and a ramping spring deflection."""
    from exohil.studies.control.testbed import TwoLinkLeg
    q0 = np.array([0.2, 0.4])
    ctl = build_controller("normative", TwoLinkLeg(), None, params=params,
                           reference=ConstantReference(q0))
    frame = SensorFrame.zeros(2)
    frame.q[:] = q0
    frame.theta[:] = q0
    ctl.reset(frame)
    out = np.zeros(2)
    U = np.zeros((n_ticks, 2))
    for k in range(n_ticks):
        t = (k + 1) * 1e-3
        frame.t_s = t
        frame.q[:] = q0 + 0.1 * np.sin(2 * np.pi * 1.5 * t) * np.array([0.5, 1.0])
        defl = 2e-3 * np.sin(2 * np.pi * 3.0 * t) + 1e-3 * t
        frame.theta[:] = frame.q + defl
        frame.tau_spring[:] = 635.0 * defl
        ctl.step(frame, 1e-3, out)
        U[k] = out
    return U


def test_uf_highpass_limits_are_the_paper_form_and_no_damping():
    """Corner -> 0: the low-pass never moves, eq. uf as in the paper; corner -> inf: the
    low-pass follows the rate exactly, u_f = 0, i.e. the same commands as K_v = 0."""
    base = ControllerParams().replace(K_v=8.0)
    plain = _commands(base)
    tiny = _commands(base.replace(uf_highpass_rad_s=1e-12))
    np.testing.assert_allclose(tiny, plain, rtol=0, atol=1e-9)
    huge = _commands(base.replace(uf_highpass_rad_s=1e12))
    no_damping = _commands(base.replace(K_v=0.0))
    np.testing.assert_allclose(huge, no_damping, rtol=0, atol=1e-9)
    mid = _commands(base.replace(uf_highpass_rad_s=20.0))
    assert np.max(np.abs(mid - plain)) > 1e-3        # the option does something
    assert np.all(np.isfinite(mid))


def test_uf_highpass_rejects_negative():
    with pytest.raises(ParameterError):
        ControllerParams().replace(uf_highpass_rad_s=-1.0)


# ------------------------------------------------------------ Fig. 12 stand-in score
class _FakeCtl:
    def __init__(self):
        self.tau_hat = np.zeros(4)

        class R:
            phase = 0.0
        self.reference = R()


def test_template_score_is_a_normalised_deviation():
    """Learned on a per-phase pattern plus noise of std sigma: frozen, normal data scores
    ~ the number of joints (chi-square mean), an offset d on both knees adds 2 d^2/sigma^2."""
    from exohil.studies.control.simulated import TemplateScore
    rng = np.random.default_rng(1)
    sc = TemplateScore([1, 3], n_bins=20, window=400, warmup_s=0.0)
    ctl = _FakeCtl()
    sigma, d = 0.8, 1.2

    def feed(n_ticks, t0, offset):
        last = None
        for k in range(n_ticks):
            t = t0 + k * 1e-3
            ph = (2 * np.pi * t / 1.1) % (2 * np.pi)
            ctl.reference.phase = ph
            ctl.tau_hat[[1, 3]] = 5 * np.sin(ph) + offset + rng.normal(0, sigma, 2)
            r = sc(ctl, None, t + 1.0)
            last = r if r is not None else last
        return last

    feed(60000, 0.0, 0.0)
    sc.freeze()
    s0 = feed(8000, 60.0, 0.0)
    assert s0 == pytest.approx(2.0, rel=0.2)
    sc.freeze()
    s1 = feed(8000, 70.0, d)
    assert s1 == pytest.approx(2.0 + 2 * d * d / sigma ** 2, rel=0.2)
    raw = TemplateScore([1, 3], n_bins=20, window=400, normalise=False, warmup_s=0.0)
    assert raw.normalise is False


def test_scale_k_g_with_w_closed_form():
    """On the same open-loop frames the estimators and z do not depend on the command, so
    after the start-up ramp the commands differ by exactly k_g (1 - w/w_nom) sat(z/phi_z)."""
    from exohil.studies.control.testbed import TwoLinkLeg
    base = ControllerParams().replace(K_v=8.0, k_g=2.0, phi_z=0.2, w_tau_s=0.0,
                                      torque_limit=1e6)
    q0 = np.array([0.2, 0.4])
    ctls = [build_controller("normative", TwoLinkLeg(), None, reference=ConstantReference(q0),
                             params=base.replace(scale_k_g_with_w=f))
            for f in (False, True)]
    frame = SensorFrame.zeros(2)
    frame.q[:] = q0
    frame.theta[:] = q0
    outs = [np.zeros(2), np.zeros(2)]
    for c in ctls:
        c.reset(frame)
        c.set_score(c.params.impedance.weight.score_at(1.2))     # w = 1.2 (w_tau_s = 0: at once)
    checked, biggest = 0, 0.0
    for k in range(600):
        t = (k + 1) * 1e-3
        frame.t_s = t
        frame.q[:] = q0 + 0.1 * np.sin(2 * np.pi * 1.5 * t) * np.array([0.5, 1.0])
        defl = 2e-3 * np.sin(2 * np.pi * 3.0 * t)
        frame.theta[:] = frame.q + defl
        frame.tau_spring[:] = 635.0 * defl
        for c, o in zip(ctls, outs, strict=True):
            c.step(frame, 1e-3, o)
        if k > 300:
            c0 = ctls[0]
            assert c0.w == pytest.approx(1.2, rel=1e-12)
            np.testing.assert_allclose(ctls[1].z, c0.z, rtol=0, atol=1e-15)
            sat = np.clip(c0.z / 0.2, -1.0, 1.0)
            expected = 2.0 * (1.0 - 1.2 / c0.params.impedance.weight.w_nominal) * sat
            np.testing.assert_allclose(outs[1] - outs[0], expected, rtol=0, atol=1e-10)
            checked += 1
            biggest = max(biggest, float(np.max(np.abs(expected))))
    assert checked > 250 and biggest > 0.1


def test_bad_inputs_raise_parameter_errors():
    from exohil.studies.control.simulated import TemplateScore, sim_hold_at_weight
    with pytest.raises(ParameterError):
        residual_diagnosis(seconds=3.0, skip_s=2.0)
    with pytest.raises(ParameterError):
        residual_diagnosis(seconds=float("nan"))
    with pytest.raises(ParameterError):
        TemplateScore([1, 3], n_bins=0)
    with pytest.raises(ParameterError):
        TemplateScore([1, 3], std_floor_nm=0.0)
    with pytest.raises(ParameterError):
        sim_hold_at_weight(None, 2.5)


def test_causal_fir_features_are_causal_and_exact_on_a_quadratic():
    """The FIR's rows hold only readings the controller has when it computes tick k (logged
    up to k - 1): a target made of those readings is fitted exactly, one that needs the
    reading of tick k itself is not; and the velocity of a quadratic, the closed form
    2 c t + b at the tick, is reproduced to rounding from its past samples."""
    from exohil.studies.control.diagnose import causal_fir_features
    rng = np.random.default_rng(3)
    x = rng.standard_normal(600)
    X = causal_fir_features(x, taps=4)
    k = np.arange(4, 600)
    ok = np.linalg.lstsq(X, x[k - 1] - x[k - 3], rcond=None)[0]
    assert np.max(np.abs(X @ ok - (x[k - 1] - x[k - 3]))) < 1e-9
    bad = np.linalg.lstsq(X, x[k] - x[k - 1], rcond=None)[0]
    assert np.sqrt(np.mean((X @ bad - (x[k] - x[k - 1])) ** 2)) > 0.5
    dt, c, b = 1e-3, 3.0, -0.7
    t = np.arange(800) * dt
    Xq = causal_fir_features(c * t ** 2 + b * t, rng.standard_normal(800), np.zeros(800),
                             taps=5)
    assert Xq.shape == (795, 4 + 5 + 5 + 1)
    y = 2 * c * t[5:] + b
    coef = np.linalg.lstsq(Xq, y, rcond=None)[0]
    assert np.max(np.abs(Xq @ coef - y)) < 1e-7
    with pytest.raises(ParameterError):
        causal_fir_features(x, taps=1)


def test_velocity_floor_matches_the_diagnosis_alignment():
    """The controller's own velocity error in velocity_floor equals residual_diagnosis's
    (the same run, the same alignment: two code paths); the FIR fitted on another wearer
    scores the evaluated one; the evaluated wearer cannot be a training wearer."""
    from exohil.data.cohort import generate_cohort
    from exohil.studies.control.diagnose import FIR_FEATURES, velocity_floor
    ds = generate_cohort(2, 5, trials_per_task=2, cycles_per_trial=5)
    f = velocity_floor(ds, 0, (1,), taps=20, seconds=4.5)
    d = residual_diagnosis(ds, 0, seconds=4.5)
    assert f["law"]["velocity_error_rms_rad_s"] == pytest.approx(
        d["velocity_error_rms_rad_s"], rel=1e-12)
    assert f["metrics"]["impedance_residual_ratio"] == pytest.approx(
        d["metrics"]["impedance_residual_ratio"], rel=1e-12)
    assert set(f["fir"]) == set(FIR_FEATURES)
    for r in f["fir"].values():
        for view in ("other_wearers", "same_wearer"):
            assert np.isfinite(r[view]["velocity_error_rms_rad_s"])
            assert r[view]["floor_pct"] > 0
    with pytest.raises(ParameterError):
        velocity_floor(ds, 0, (0,), taps=20, seconds=4.5)


def test_encoder_lines_variant(monkeypatch, cohort):
    """``encoder_lines = 2048`` is the simulator's default sensor chain bit for bit; a 4x
    finer encoder (the controller told its resolution; the ``encoder-8192`` preset) lowers
    the law's velocity error; the key excludes the other sensor variants."""
    import exohil.studies.control.simulated as ss
    monkeypatch.setattr(ss, "default_cohort", lambda: cohort)

    def run(*extra):
        code, d, out = _diagnose("--seconds", "4", "--json", *extra)
        assert code == 0, out
        return d

    base, same = run(), run("--set", "encoder_lines=2048")
    fine = run("--config", "encoder-8192")
    assert same["metrics"] == base["metrics"]
    assert same["velocity_error_rms_rad_s"] == base["velocity_error_rms_rad_s"]
    assert fine["velocity_error_rms_rad_s"] < 0.7 * base["velocity_error_rms_rad_s"]
    for bad in (["--set", "encoder_lines=0"],
                ["--set", "encoder_lines=4096", "--config", "ideal-sensors"],
                ["--set", "encoder_lines=4096", "--set", "motor_encoder_on_shaft=true"]):
        code, _, out = _diagnose("--seconds", "4", *bad)
        assert code == 2 and "encoder_lines" in out
