"""CLI and benchmark of the conflict detector, on a tiny configuration."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from exohil.cli import app
from exohil.data.cohort import generate_cohort
from exohil.errors import ParameterError
from exohil.learning.anomaly import WindowSpec, load_detector
from exohil.studies.anomaly import benchmark as anomaly_bench

torch.set_num_threads(1)

TINY = replace(anomaly_bench.QUICK, n_train=2, n_test=1, seconds_train=8.0, seconds_test=16.0,
               epochs=3, severities=("medium",), test_tasks=("walking",), iforest_trees=10,
               timing_reps=50, source="synthetic")


@pytest.fixture(scope="module")
def cohort_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("coh") / "cohort.h5"
    generate_cohort(2, 0, tasks=("walking", "squat")).save(p)
    return p


def test_train_anomaly_cli_writes_a_loadable_model(cohort_file, tmp_path):
    out = tmp_path / "vae.npz"
    base = ["anomaly", "train", "--cohort", str(cohort_file), "--out", str(out), "--seconds",
            "6", "--epochs", "2", "--source", "synthetic", "--json"]
    r = CliRunner().invoke(app, base)
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    # default: the benchmark's multimodal detector, the torque deviations from the phase
    # template (the encoders enter through the phase), the cohort's pooled template in the file
    assert res["channels"] == ["dev_tau_spring_knee_l", "dev_tau_spring_knee_r"]
    assert res["detector"] == "both" and res["modalities"] == ["torque", "encoder"]
    assert "stand-in" in res["source"] and res["template"] == "population"
    det = load_detector(out, expect=WindowSpec(inputs="torque", template="torque"))
    assert det.threshold_ == pytest.approx(res["threshold"])
    assert det.template_.kind == "population"
    assert det.template_.channels == ("tau_spring_knee_l", "tau_spring_knee_r")
    det.streaming_scorer(1e-3)                     # usable without a per-wearer step
    # the interaction torque alone: raw torque windows, no phase, no template
    for extra in (["--inputs", "torque"], ["--inputs", "torque", "--template", "none"],
                  ["--inputs", "torque", "--template", "none", "--ablation", "channels"]):
        r = CliRunner().invoke(app, base + extra)
        assert r.exit_code == 0, r.output
        res = json.loads(r.stdout.strip().splitlines()[-1])
        assert res["channels"] == ["tau_spring_knee_l", "tau_spring_knee_r"]
        assert res["template"] is None and res["modalities"] == ["torque"]
        assert load_detector(out, expect=WindowSpec(inputs="torque")).template_ is None
    # the channels ablation's "torque" model (channel subset: the template at the encoder phase)
    r = CliRunner().invoke(app, base + ["--inputs", "torque", "--ablation", "channels"])
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["channels"] == ["dev_tau_spring_knee_l", "dev_tau_spring_knee_r"]
    assert res["modalities"] == ["torque", "encoder"]
    r = CliRunner().invoke(app, base + ["--inputs", "both_channels"])
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["channels"] == ["dev_tau_spring_knee_l", "dev_tau_spring_knee_r", "q_knee_l",
                               "q_knee_r", "phase_sin", "phase_cos"]


def test_train_anomaly_cli_bad_input_is_an_error(cohort_file, tmp_path):
    r = CliRunner().invoke(app, ["anomaly", "train", "--cohort", str(cohort_file), "--out",
                                 str(tmp_path / "m.npz"), "--inputs", "emg", "--source",
                                 "synthetic"])
    assert r.exit_code == 2 and "inputs" in r.output
    r = CliRunner().invoke(app, ["anomaly", "train", "--cohort", str(cohort_file), "--out",
                                 str(tmp_path / "m.npz"), "--ablation", "sensors", "--source",
                                 "synthetic"])
    assert r.exit_code == 2 and "ablation" in r.output
    r = CliRunner().invoke(app, ["anomaly", "train", "--cohort", str(tmp_path / "none.h5"),
                                 "--out", str(tmp_path / "m.npz")])
    assert r.exit_code == 2


@pytest.mark.slow
def test_benchmark_cli_json_layout(monkeypatch, tmp_path):
    monkeypatch.setattr(anomaly_bench, "QUICK", TINY)
    r = CliRunner().invoke(app, ["anomaly", "benchmark", "--quick", "--source", "synthetic",
                                 "--out", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["benchmark"] == "anomaly"
    # the stand-in has no recording modes; the default calibration is per wearer
    assert res["protocol"] == {"train_mode": None, "mode": None, "torque": "spring",
                               "calibration": "wearer", "template": "torque",
                               "score_pool_s": anomaly_bench.SCORE_POOL_S,
                               "ablation": "modalities"}
    # every detector uses exactly the modalities its name says
    assert {n: d["modalities"] for n, d in res["detectors"].items()} == {
        "both": ["torque", "encoder"], "torque": ["torque"], "encoder": ["encoder"],
        "both_channels": ["torque", "encoder"]}
    assert res["variants"]["wearer_calibrated"] == res["auc"]
    for sc, ci in res["auc_ci95"].items():       # the wearer bootstrap of the headline
        assert set(ci) == {"both", "torque", "encoder", "both_channels"}
        assert set(res["auc_difference"][sc]) == {"both_minus_torque", "both_minus_encoder",
                                                  "both_minus_both_channels"}
        d = res["auc_difference"][sc]["both_minus_torque"]
        if d["difference"] is not None and res["auc"][sc]["both"] is not None:
            assert d["difference"] == pytest.approx(res["auc"][sc]["both"]
                                                    - res["auc"][sc]["torque"], abs=1e-9)
    assert set(res["variants"]) >= {"uncalibrated", "residual_weighted",
                                    "wearer_calibrated_two_sided",
                                    "population_template_uncalibrated"}
    for sc in ("asynchronisation", "imbalance", "holding"):
        assert set(res["auc"][sc]) == {"both", "torque", "encoder", "both_channels"}
        assert set(res["auc_by_severity"][sc]) == {"medium"}
        assert res["auc_by_severity"][sc]["medium"] == res["auc"][sc]
        for b in ("pca", "iforest"):
            assert set(res["baselines"][b][sc]) == set(res["auc"][sc])
        assert set(res["baselines"]["template_energy"][sc]) == {"both"}
        assert set(res["baselines"]["feature_z"][sc]) == set(res["auc"][sc])
        for v in res["auc"][sc].values():
            assert v is None or 0.0 <= v <= 1.0
    case = res["cases"][0]
    assert set(case) == {"name", "metric", "unit", "value", "baseline", "baseline_value",
                         "speedup"}
    assert case["speedup"] == pytest.approx(case["baseline_value"] / case["value"])
    assert res["config"]["train_wearers"] != res["config"]["test_wearers"]
    assert not set(res["config"]["train_wearers"]) & set(res["config"]["test_wearers"])
    names = sorted(p.name for p in tmp_path.iterdir())
    assert "anomaly_roc.png" in names and "anomaly_trace_asynchronisation.png" in names


def test_auc_helper_against_rank_formula():
    rng = np.random.default_rng(0)
    s = rng.standard_normal(200)
    y = rng.random(200) < 0.3
    s[y] += 1.0
    # Mann-Whitney: P(score_pos > score_neg)
    want = np.mean(s[y][:, None] > s[~y][None, :])
    assert anomaly_bench.auc(s, y) == pytest.approx(want)
    s[:5] = np.nan                                            # NaN scores are left out
    ok = np.isfinite(s)
    want = np.mean(s[ok & y][:, None] > s[ok & ~y][None, :])
    assert anomaly_bench.auc(s, y) == pytest.approx(want)
    assert np.isnan(anomaly_bench.auc(s, np.zeros(200, bool)))


def test_score_pool_s_options(cohort_file, tmp_path):
    """--score-pool-s reaches the model file (0 = the window MSE, eq. (s)); the default is
    the benchmark's SCORE_POOL_S; a duration that is not a whole number of 20 ms blocks is
    refused before anything is simulated."""
    out = tmp_path / "vae.npz"
    args = ["anomaly", "train", "--cohort", str(cohort_file), "--out", str(out), "--seconds",
            "6", "--epochs", "2", "--inputs", "torque", "--source", "synthetic", "--json"]
    for opt, want in ((["--score-pool-s", "0.04"], 0.04), (["--score-pool-s", "0"], None),
                      ([], anomaly_bench.SCORE_POOL_S)):
        r = CliRunner().invoke(app, args + opt)
        assert r.exit_code == 0, r.output
        assert load_detector(out).score_pool_s == want
        assert json.loads(r.stdout.strip().splitlines()[-1])["score_pool_s"] == want
    r = CliRunner().invoke(app, ["anomaly", "benchmark", "--quick", "--source", "synthetic",
                                 "--set", "score_pool_s=0.015"])
    assert r.exit_code == 2 and "score_pool_s" in r.output


def test_wearer_bootstrap_auc_against_sklearn_on_the_resamples():
    """The pair-count formula gives, for every resample, exactly sklearn's AUC of the
    resampled wearers' pooled windows (ties included); the paired difference uses the same
    resamples; the interval contains the point estimate."""
    from sklearn.metrics import roc_auc_score
    rng = np.random.default_rng(3)
    n = 600
    g = rng.integers(0, 5, n)
    y = rng.random(n) < 0.35
    s = np.round(rng.normal(size=n) + 0.9 * y + 0.4 * g, 1)       # rounding makes ties
    r = rng.normal(size=n) + 0.5 * y
    s[:3] = np.nan                                                 # NaN windows left out
    r[10:12] = np.nan                                  # the difference: windows both scored
    keys = list(dict.fromkeys(g.tolist()))
    n_boot = 40
    out = anomaly_bench.wearer_bootstrap_auc(s, y, g, n_boot=n_boot, seed=7, reference=r)
    ok = np.isfinite(s)
    assert out["auc"] == pytest.approx(roc_auc_score(y[ok], s[ok]), abs=1e-12)
    # replay the resamples: the same generator calls as the function
    rs = np.random.default_rng(7)
    draws = [rs.integers(0, len(keys), len(keys)) for _ in range(n_boot)]
    a, d = [], []
    for idx in draws:
        rows = np.concatenate([np.flatnonzero((g == keys[i]) & ok) for i in idx])
        if y[rows].all() or not y[rows].any():
            continue
        a.append(roc_auc_score(y[rows], s[rows]))
        rows = rows[np.isfinite(r[rows])]
        d.append(roc_auc_score(y[rows], s[rows]) - roc_auc_score(y[rows], r[rows]))
    assert out["n_boot"] == len(a)
    assert out["ci95"] == pytest.approx([np.percentile(a, 2.5), np.percentile(a, 97.5)],
                                        abs=1e-12)
    assert out["difference_ci95"] == pytest.approx(
        [np.percentile(d, 2.5), np.percentile(d, 97.5)], abs=1e-12)
    assert out["p_not_above"] == pytest.approx(np.mean(np.array(d) <= 0))
    assert out["ci95"][0] <= out["auc"] <= out["ci95"][1]
    one = anomaly_bench.wearer_bootstrap_auc(s[g == 0], y[g == 0], g[g == 0], n_boot=20,
                                             reference=r[g == 0])
    assert np.isfinite(one["auc"]) and np.isnan(one["ci95"]).all()
    assert np.isnan(one["difference_ci95"]).all()
    with pytest.raises(ParameterError):
        anomaly_bench.wearer_bootstrap_auc(s, y, g, n_boot=0)
    with pytest.raises(ParameterError):
        anomaly_bench.wearer_bootstrap_auc(s, y, g, n_boot=True)
