"""Options added for the assisted protocol: disturbance-observer torque channels, per-wearer
calibration, recording modes of the benchmark (its checks and the simulator source)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from exohil.cli import app
from exohil.errors import ModelMismatchError, ParameterError
from exohil.learning.anomaly import (
    VAEDetector,
    WindowSpec,
    build_features,
    load_detector,
    make_windows,
)
from exohil.studies.anomaly import benchmark as anomaly_bench

torch.set_num_threads(1)

# 100 Hz stream, 20 Hz inside 0.5 s windows (10 points), both torque sources
SPEC2 = WindowSpec(window_s=0.5, stride_s=0.1, sample_rate_hz=100.0, feature_rate_hz=20.0,
                   torque="spring+dob")
FAST = {"hidden": 16, "latent": 3, "epochs": 8, "batch_size": 64}


def signals(n, seed=0, gain=1.0):
    """Gait-like (tau_spring, tau_hat, q, phase); tau_hat = a lagged, scaled tau_spring."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    ph = np.mod(2 * np.pi * 0.9 * t + rng.uniform(0, 6.28), 2 * np.pi)
    tau = gain * np.c_[4 * np.sin(ph), 4 * np.sin(ph + np.pi)] + rng.normal(0, 0.1, (n, 2))
    th = 1.1 * np.roll(tau, 2, axis=0) + rng.normal(0, 0.2, (n, 2))
    q = np.c_[0.4 - 0.3 * np.sin(ph), 0.4 - 0.3 * np.sin(ph + np.pi)] + rng.normal(0, .01, (n, 2))
    return tau, th, q, ph


def windows(spec, n=2000, seed=0, gain=1.0):
    tau, th, q, ph = signals(n, seed, gain)
    return make_windows(build_features(tau, q, ph, spec, tau_hat=th), spec)


@pytest.fixture(scope="module")
def det2():
    X = np.concatenate([windows(SPEC2, seed=s) for s in range(3)])
    return VAEDetector(SPEC2, seed=0, **FAST).fit(X)


@pytest.fixture(scope="module")
def det2_path(det2, tmp_path_factory):
    """det2 saved once: load it for an independent copy to calibrate."""
    p = tmp_path_factory.mktemp("det2") / "det2.npz"
    det2.save(p)
    return p


# --- torque sources ------------------------------------------------------------------------
def test_torque_sources_layout_and_columns():
    tau, th, q, ph = signals(50)
    assert SPEC2.channels == ("tau_spring_knee_l", "tau_spring_knee_r", "tau_hat_knee_l",
                              "tau_hat_knee_r", "q_knee_l", "q_knee_r", "phase_sin",
                              "phase_cos")
    F = build_features(tau, q, ph, SPEC2, tau_hat=th)
    np.testing.assert_array_equal(F[:, :2], tau)
    np.testing.assert_array_equal(F[:, 2:4], th)
    np.testing.assert_array_equal(F[:, 4:6], q)
    dob = replace(SPEC2, torque="dob", inputs="torque")
    assert dob.channels == ("tau_hat_knee_l", "tau_hat_knee_r")
    # tau_spring is not read by a dob layout; tau_hat is required by one
    np.testing.assert_array_equal(build_features(None, q, ph, dob, tau_hat=th), th)
    with pytest.raises(ParameterError, match="tau_hat"):
        build_features(tau, q, ph, SPEC2)
    with pytest.raises(ParameterError):
        build_features(tau, q, ph, SPEC2, tau_hat=th[:-1])
    # the encoder layout has no torque, whatever the source
    enc = SPEC2.with_inputs("encoder")
    assert enc.torque == "spring+dob" and not enc.uses_dob
    assert build_features(tau, q, ph, enc).shape == (50, 4)
    with pytest.raises(ParameterError, match="torque"):
        WindowSpec(torque="emg")


def test_spec_without_torque_key_reads_as_spring():
    d = WindowSpec().to_dict()
    assert d["torque"] == "spring"
    del d["torque"]                                    # a model file without the field
    assert WindowSpec.from_dict(d) == WindowSpec()


def test_dob_stream_equals_batch_and_needs_tau_hat(det2):
    tau, th, q, ph = signals(333, seed=7)
    sc = det2.streaming_scorer(0.01)
    got = [sc.score for k in range(ph.size) if sc.push(tau[k], q[k], ph[k], th[k])]
    want = det2.score_samples(make_windows(build_features(tau, q, ph, SPEC2, tau_hat=th), SPEC2))
    assert len(got) == len(want) > 0
    np.testing.assert_allclose(got, want, rtol=1e-9)
    with pytest.raises(ParameterError, match="tau_hat"):
        det2.streaming_scorer(0.01).push(tau[0], q[0], ph[0])


def test_torque_source_mismatch_is_refused(det2, tmp_path):
    det2.save(tmp_path / "m.npz")
    with pytest.raises(ModelMismatchError, match="torque"):
        load_detector(tmp_path / "m.npz", expect=replace(SPEC2, torque="spring"))
    assert load_detector(tmp_path / "m.npz", expect=SPEC2).spec == SPEC2


# --- per-wearer calibration ----------------------------------------------------------------
def test_calibrate_wearer_divides_by_the_normal_median(det2_path, tmp_path):
    det = VAEDetector.load(det2_path)                   # a copy; det2 stays uncalibrated
    Xcal = windows(SPEC2, n=1500, seed=11, gain=1.3)    # this wearer's normal walking
    Xtest = windows(SPEC2, n=800, seed=12, gain=1.6)
    raw_cal = det.score_samples(Xcal)
    raw = det.score_samples(Xtest)
    assert det.calibrate_wearer(Xcal) is det
    med = np.median(raw_cal)
    assert det.score_scale_ == pytest.approx(1.0 / med, rel=1e-12)
    np.testing.assert_allclose(det.score_samples(Xtest), raw / med, rtol=1e-12)
    assert np.median(det.score_samples(Xcal)) == pytest.approx(1.0, rel=1e-12)
    assert det.normal_score_quantiles_[0.5] == pytest.approx(1.0, rel=1e-12)
    assert det.threshold_ == pytest.approx(np.quantile(raw_cal / med, 0.99), rel=1e-12)
    np.testing.assert_allclose(det.normal_scores_, np.sort(raw_cal / med), rtol=1e-12)
    # channel_errors stays raw; a second calibration is relative to the raw score again
    np.testing.assert_allclose(det.channel_errors(Xtest).mean(1), raw, rtol=1e-10)
    det.calibrate_wearer(Xtest)
    assert det.score_scale_ == pytest.approx(1.0 / np.median(raw), rel=1e-12)
    # the streaming scorer made after calibration emits calibrated scores
    tau, th, q, ph = signals(300, seed=13)
    sc = det.streaming_scorer(0.01)
    got = [sc.score for k in range(ph.size) if sc.push(tau[k], q[k], ph[k], th[k])]
    want = det.score_samples(make_windows(build_features(tau, q, ph, SPEC2, tau_hat=th), SPEC2))
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # the calibration survives save/load
    det.save(tmp_path / "cal.npz")
    back = load_detector(tmp_path / "cal.npz")
    assert back.score_scale_ == det.score_scale_
    np.testing.assert_array_equal(back.score_samples(Xtest), det.score_samples(Xtest))


def test_calibrate_wearer_needs_enough_finite_windows(det2_path):
    det = VAEDetector.load(det2_path)
    X = windows(SPEC2, n=200, seed=3)
    X[1:] = np.nan                                     # one finite window left
    with pytest.raises(ParameterError, match="at least 10"):
        det.calibrate_wearer(X)
    assert det.score_scale_ == 1.0                      # a failed calibration leaves it raw


def test_model_file_without_score_scale_reads_as_uncalibrated(det2, tmp_path):
    p = tmp_path / "old.npz"
    det2.save(p)
    with np.load(p, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    del meta["score_scale"]
    del meta["spec"]["torque"]
    meta["spec"]["inputs"] = "encoder"                  # a spring encoder model, no torque key
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(p, **arrays)
    with pytest.raises(ModelMismatchError):             # the channels do not match the weights
        load_detector(p)
    meta["spec"]["inputs"] = "both"
    meta["spec"]["torque"] = "spring+dob"
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(p, **arrays)
    assert load_detector(p).score_scale_ == 1.0


# --- benchmark configuration and sources ----------------------------------------------------
@pytest.mark.parametrize("changes, match", [
    ({"mode": "motors_off"}, "recording mode"),
    ({"train_mode": "bogus"}, "recording mode"),
    ({"torque": "emg"}, "torque"),
    ({"calibration": "global"}, "calibration"),
    ({"torque": "dob", "mode": "transparent"}, "observer"),
    ({"torque": "spring+dob", "train_mode": "transparent"}, "observer"),
])
def test_bad_benchmark_configuration_is_refused(changes, match):
    with pytest.raises(ParameterError, match=match):
        anomaly_bench.check_config(replace(anomaly_bench.QUICK, **changes))
    anomaly_bench.check_config(anomaly_bench.QUICK)     # the defaults are valid


def test_stand_in_has_no_observer():
    cfg = replace(anomaly_bench.QUICK, source="synthetic", torque="dob")
    with pytest.raises(ParameterError, match="stand-in"):
        anomaly_bench.run_benchmark(cfg)


def test_benchmark_cli_refuses_bad_mode():
    r = CliRunner().invoke(app, ["anomaly", "benchmark", "--quick", "--set", "mode=assist",
                                 "--json"])
    assert r.exit_code == 2 and "mode" in r.output


def test_sim_source_modes_log_what_the_robot_measures():
    """The simulator source in normative mode carries the observer torque; transparent none."""
    pytest.importorskip("exohil.sim.session")
    from exohil.data.cohort import generate_cohort
    from exohil.studies.anomaly.source import make_source
    src = make_source("sim", n_wearers=1, seed=0, dataset=generate_cohort(1, 0,
                                                                          tasks=("walking",)),
                      warmup_s=0.5, mode="normative")
    assert src.name == "exohil.sim (normative mode)"
    rec = src.recording(0, "walking", seconds=1.0, seed=1)
    assert rec["source"] == "exohil.sim (normative mode)"
    assert rec["tau_hat"].shape == rec["tau_spring"].shape == (1000, 2)
    assert np.all(np.isfinite(rec["tau_hat"]))
    # the observer estimates the cuff torque M_exo qdd + C qd + g - K (theta - q) (see
    # SimulationLog.tau_int): mostly minus the spring torque, not an unrelated signal
    corr = np.corrcoef(rec["tau_hat"][:, 0], rec["tau_spring"][:, 0])[0, 1]
    assert corr < -0.5
    tr = src.recording(0, "walking", seconds=1.0, seed=1, mode="transparent")
    assert tr["tau_hat"] is None and tr["source"] == "exohil.sim (transparent mode)"
    spec = WindowSpec(window_s=0.5, torque="dob")
    X, y, _ = anomaly_bench.windows_of(rec, spec)
    assert X.shape == (6, 25, spec.n_channels) and not y.any()     # 1 s: 0.5 s + 5 strides
    with pytest.raises(ParameterError, match="observer"):
        anomaly_bench.windows_of(tr, spec)
    assert not math.isnan(float(X.sum()))


def test_validation_uses_only_the_training_wearers():
    cfg = replace(anomaly_bench.QUICK, n_train=3, n_test=2, seconds_train=6.0,
                  seconds_test=12.0, epochs=2, source="synthetic", scenarios=("imbalance",))
    res = anomaly_bench.run_validation(cfg, folds=3)
    ids = res["validation_wearers"]
    assert len(ids) == 3 and sorted(sum(res["folds"], [])) == sorted(ids)
    assert all(len(f) == 1 for f in res["folds"])
    # run_benchmark holds out the wearers after the first n_train: never validated on here
    assert ids == [f"S{k:02d}" for k in range(3)]
    for inputs in ("both", "torque", "encoder"):
        for key in ("auc", "auc_uncalibrated"):
            v = res[key]["imbalance"][inputs]
            assert math.isnan(v) or 0.0 <= v <= 1.0
        assert len(res["auc_per_wearer"]["imbalance"][inputs]) == 3
    assert res["auc"] == res["auc_wearer_calibrated"]
    with pytest.raises(ParameterError, match="folds"):
        anomaly_bench.run_validation(cfg, folds=1)


def test_benchmark_timing_runs_an_observer_model(det2):
    """The benchmark's timing pushes tau_hat too (an observer model needs it)."""
    X = windows(SPEC2, n=300, seed=5)
    t = anomaly_bench._timing(det2, X[:1], reps=3)
    assert set(t) == {"score_window_numpy_us", "score_window_torch_us", "push_us"}
    assert all(math.isfinite(v) for d in t.values() for v in d.values())
