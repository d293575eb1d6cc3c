"""Evaluation variants of the benchmark: per-wearer log-normal calibration (log_z), the
fusion rules (fuse_z), the multi-scale alignment (max_over_short) and the new options
(short_window_s, --held-out)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.stats import norm
from typer.testing import CliRunner

from exohil.cli import app
from exohil.errors import ParameterError
from exohil.learning.anomaly import WindowSpec, make_windows
from exohil.studies.anomaly import benchmark as anomaly_bench
from exohil.studies.anomaly.benchmark import fuse_z, log_z, max_over_short

torch.set_num_threads(1)


def test_log_z_against_the_closed_form():
    # log c = m + d * (-1, +1): mean m, (population) SD d exactly
    m, d = math.log(0.02), 0.5
    normal = np.exp([m - d, m + d])
    s = np.exp(m + d * np.array([-2.0, 0.0, 1.5, 3.0]))
    np.testing.assert_allclose(log_z(s, normal), [-2.0, 0.0, 1.5, 3.0], atol=1e-12)
    # invariant to a common scale of scores and normal scores (a per-wearer gain cancels)
    np.testing.assert_allclose(log_z(7 * s, 7 * normal), log_z(s, normal), atol=1e-12)
    # NaN stays NaN (an invalid window), non-finite normal scores are ignored
    z = log_z(np.array([np.nan, s[1]]), np.r_[normal, np.nan, np.inf])
    assert math.isnan(z[0]) and z[1] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("normal, match", [([0.1], "at least 2"), ([0.1, 0.1], "spread"),
                                           ([0.1, -1.0, np.nan], "at least 2")])
def test_log_z_refuses_unusable_normal_scores(normal, match):
    with pytest.raises(ParameterError, match=match):
        log_z(np.array([0.2]), np.array(normal))


def test_fuse_z_rules():
    a = np.array([-1.0, 0.0, 2.0, 0.5])
    b = np.array([1.0, 0.0, -3.0, 0.5])
    np.testing.assert_array_equal(fuse_z([a, b], "max"), [1.0, 0.0, 2.0, 0.5])
    poe = fuse_z([a, b], "poe")
    # z = 0 is the normal median: tail probability 1/2 per part, log 2 each
    assert poe[1] == pytest.approx(2 * math.log(2.0), rel=1e-12)
    # independent tails multiply: the joint tail probability of (2, -3)
    assert poe[2] == pytest.approx(-math.log(norm.sf(2.0) * norm.sf(-3.0)), rel=1e-12)
    # monotone in each part (an anomaly in either modality raises the fused score)
    assert np.all(np.diff(fuse_z([np.linspace(-3, 3, 13), np.zeros(13)], "poe")) > 0)
    with pytest.raises(ParameterError, match="fusion rule"):
        fuse_z([a, b], "mean")


def test_max_over_short_matches_the_window_geometry():
    """Short windows k .. k + n_sub - 1 are exactly the sub-windows of long window k."""
    long_spec = WindowSpec(window_s=1.0, stride_s=0.1, sample_rate_hz=100.0,
                           feature_rate_hz=20.0)
    short_spec, n_sub = anomaly_bench._short_spec(long_spec, 0.4)
    assert n_sub == 7
    rng = np.random.default_rng(3)
    F = rng.normal(size=(437, long_spec.n_channels))
    XL, XS = make_windows(F, long_spec), make_windows(F, short_spec)
    assert XS.shape[0] == XL.shape[0] + n_sub - 1
    sb, ps = long_spec.stride_blocks, short_spec.n_points
    for k in range(XL.shape[0]):
        for j in range(n_sub):
            np.testing.assert_array_equal(XS[k + j], XL[k, j * sb:j * sb + ps])
    # the aggregation against a loop, and NaN propagation (an invalid short window)
    s = rng.uniform(size=XS.shape[0])
    s[10] = np.nan
    got = max_over_short(s, n_sub)
    ref = np.array([np.max(s[k:k + n_sub]) for k in range(XL.shape[0])])
    np.testing.assert_array_equal(got, ref)
    assert np.isnan(got[4:11]).all() and np.isfinite(got[:4]).all()
    assert max_over_short(s[:3], n_sub).size == 0


@pytest.mark.parametrize("short", [1.0, 1.5, 0.42, 0.0, -0.3, float("nan")])
def test_bad_short_window_is_refused(short):
    with pytest.raises(ParameterError):
        anomaly_bench.check_config(replace(anomaly_bench.QUICK, short_window_s=short))


def test_bad_wearer_counts_are_refused():
    with pytest.raises(ParameterError, match="n_test"):
        anomaly_bench.check_config(replace(anomaly_bench.QUICK, n_test=0))


def test_multiscale_and_fusion_variants_are_reported():
    cfg = replace(anomaly_bench.QUICK, n_train=3, n_test=1, seconds_train=6.0,
                  seconds_test=12.0, epochs=2, source="synthetic", scenarios=("imbalance",),
                  severities=("medium",), short_window_s=0.4, iforest_trees=5,
                  timing_reps=5)
    want = {"log_z", "modality_fusion_max", "modality_fusion_poe", "late_fusion_max",
            "late_fusion_poe", "short_only", "multiscale_max", "multiscale_poe",
            "vae_feature_z_max"}
    val = anomaly_bench.run_validation(replace(cfg, supervised_ceiling=True), folds=3)
    bench = anomaly_bench.run_benchmark(cfg)
    detectors = {"both", "torque", "encoder", "both_channels"}
    for model in ("gbm", "cnn"):
        assert set(val["supervised_ceiling"][model]["imbalance"]) == detectors
    for res in (val, bench):
        assert want <= set(res["variants"])
        for name in want:
            for v in res["variants"][name]["imbalance"].values():
                assert math.isnan(v) or 0.0 <= v <= 1.0
        assert set(res["variants"]["multiscale_max"]["imbalance"]) == detectors
        # the modality split is of the model with both modalities as channels
        assert set(res["variants"]["modality_fusion_max"]["imbalance"]) == {"both_channels"}
    # the headline is unchanged by the variant: the same run without it
    plain = anomaly_bench.run_validation(replace(cfg, short_window_s=None), folds=3)
    assert plain["auc"] == val["auc"] and "multiscale_max" not in plain["variants"]
    assert "supervised_ceiling" not in plain
    assert plain["variants"]["log_z"] == val["variants"]["log_z"]


def test_held_out_wearers_are_refused_with_validate():
    r = CliRunner().invoke(app, ["anomaly", "benchmark", "--config", "validate", "--config",
                                 "held-out-12", "--json"])
    assert r.exit_code == 2 and "n_test" in r.output and "preset held-out-12" in r.output


def test_modality_split_of_the_both_model_picks_the_torque_and_encoder_channels():
    """With the "both" errors built from the single-input ones, the modality fusion of the
    "both" model must equal the late fusion of the two single-input models."""
    spec = WindowSpec(template="torque")
    names = spec.channels                     # dev_tau_spring_* first, then q_*, phase
    tau = np.array([c.startswith("dev_tau") for c in names])
    assert tau.sum() == 2 and names[-2:] == ("phase_sin", "phase_cos")
    rng = np.random.default_rng(1)
    n, wid = 200, np.repeat([0, 1], 100)
    y = rng.uniform(size=n) < 0.2

    def errors(m, k):
        return rng.lognormal(0.0, 0.5, size=(m, k))

    A = errors(n, 2) * np.where(y, 3.0, 1.0)[:, None]        # torque: raised in a conflict
    B = errors(n, 4)                                           # encoder: noise
    both = np.empty((n, len(names)))
    both[:, tau], both[:, ~tau] = A, B
    calA = {w: errors(80, 2) for w in (0, 1)}
    calB = {w: errors(80, 4) for w in (0, 1)}
    calboth = {}
    for w in (0, 1):
        c = np.empty((80, len(names)))
        c[:, tau], c[:, ~tau] = calA[w], calB[w]
        calboth[w] = c
    specs = {i: spec.with_inputs(i) for i in ("both", "torque", "encoder")}
    res = anomaly_bench._fusion_variants({"both": both, "torque": A, "encoder": B},
                                         {"both": calboth, "torque": calA, "encoder": calB},
                                         y, wid, specs)
    for rule in ("max", "poe"):
        assert res[f"modality_fusion_{rule}"]["both"] == pytest.approx(
            res[f"late_fusion_{rule}"]["both"], abs=1e-12)
    # the informative torque part ranks well, the noise part near chance
    assert res["log_z"]["torque"] > 0.9 and abs(res["log_z"]["encoder"] - 0.5) < 0.15


def test_vae_keywords_of_a_config_can_override_seed_and_epochs():
    """``extra={"vae": {...}}`` reaches the VAE and overrides the config's seed (one value
    per keyword, no duplicate)."""
    from dataclasses import replace

    from exohil.studies.anomaly.benchmark import QUICK, _vae_kwargs
    pool = {"score_pool_s": QUICK.score_pool_s}
    assert _vae_kwargs(QUICK) == {"epochs": QUICK.epochs, "seed": QUICK.seed, **pool}
    kw = _vae_kwargs(replace(QUICK, extra={"vae": {"seed": 7, "beta": 0.01}}))
    assert kw == {"epochs": QUICK.epochs, "seed": 7, "beta": 0.01, **pool}
    # the multi-scale variant's short-window models keep the window MSE
    assert "score_pool_s" not in _vae_kwargs(QUICK, short=True)


def test_window_summary_features_closed_forms():
    """A 3 Hz sine of amplitude 2 on a 1 s window at 50 Hz: mean 0, SD = RMS = 2 / sqrt(2),
    max |x| = 2, mean |diff| = the closed form, and all the spectral power in the 2-3 Hz
    band (bins 2-3 of the 5 bands 1 / 2-3 / 4-7 / 8-13 / 14+)."""
    from exohil.studies.anomaly.benchmark import window_summary_features
    t = np.arange(50) / 50.0
    x = 2.0 * np.sin(2 * np.pi * 3.0 * t + 0.3)
    f = window_summary_features(np.stack([x, 0.5 + 0 * x], axis=1)[None])  # (1, T, 2 ch)
    f = f.reshape(10, 2)                                   # feature kind x channel
    assert f[0, 0] == pytest.approx(0.0, abs=1e-12) and f[0, 1] == pytest.approx(0.5)
    assert f[1, 0] == pytest.approx(2 / np.sqrt(2), rel=1e-9) == f[2, 0]
    assert f[3, 0] == pytest.approx(np.abs(x).max())
    assert f[4, 0] == pytest.approx(np.mean(np.abs(np.diff(x))))
    assert f[5 + 1, 0] == pytest.approx(f[5:, 0].sum(), rel=1e-12)   # all in 2-3 Hz
    assert np.allclose(f[5:, 1], 0.0) and f[1, 1] == pytest.approx(0.0, abs=1e-12)


def test_supervised_ceiling_learns_a_feature_and_never_sees_the_scored_labels():
    """A conflict that raises one channel's variance is found (AUC ~1); with labels that are
    pure noise the fold-out AUC stays near 0.5, which it would not if a fold's own labels
    reached its classifier (the boosting would memorise them)."""
    from exohil.studies.anomaly.benchmark import supervised_ceiling
    rng = np.random.default_rng(0)
    W = range(6)
    cal = {w: rng.normal(size=(60, 50, 2)) for w in W}
    test, noise = {}, {}
    for w in W:
        X = rng.normal(size=(80, 50, 2))
        y = np.zeros(80, bool)
        y[30:55] = True
        X[y, :, 0] *= 2.0
        test[w] = (X, y)
        noise[w] = (rng.normal(size=(80, 50, 2)), rng.random(80) < 0.4)
    groups = [[0, 1], [2, 3], [4, 5]]
    assert supervised_ceiling(test, cal, groups) > 0.97
    assert abs(supervised_ceiling(noise, cal, groups) - 0.5) < 0.07
    from exohil.studies.anomaly.benchmark import supervised_ceiling_cnn  # the same for the CNN
    assert supervised_ceiling_cnn(test, cal, groups, epochs=10) > 0.9
    assert abs(supervised_ceiling_cnn(noise, cal, groups, epochs=10) - 0.5) < 0.07


def test_supervised_ceiling_needs_validate():
    r = CliRunner().invoke(app, ["anomaly", "benchmark", "--quick", "--source", "synthetic",
                                 "--set", "supervised_ceiling=true"])
    assert r.exit_code == 2 and "validate = true" in r.output


def test_feature_z_scores_invariants():
    """The calibration walk scores itself at median 1; a wearer-level gain on every channel
    (a heavier wearer, a differently scaled sensor) leaves the scores unchanged (every
    summary feature scales by the gain or its square, its z-score not at all); a window
    with a NaN scores NaN; a window unlike the walk scores high."""
    from exohil.studies.anomaly.benchmark import feature_z_scores
    rng = np.random.default_rng(1)
    cal = {0: rng.normal(size=(50, 50, 2)), 1: 3.0 + rng.normal(size=(60, 50, 2))}
    X = np.concatenate([rng.normal(size=(5, 50, 2)), 3.0 + rng.normal(size=(5, 50, 2))])
    wid = np.array([0] * 5 + [1] * 5)
    X[2] *= 4.0                                         # one abnormal window of wearer 0
    X[7, 3, 1] = np.nan
    s = feature_z_scores(X, wid, cal)
    assert np.median(feature_z_scores(cal[0], np.zeros(50, int), cal)) == pytest.approx(1.0)
    assert np.isnan(s[7]) and np.isfinite(np.delete(s, 7)).all()
    assert s[2] > 5 * np.median(s[:5])
    scaled = feature_z_scores(np.where(wid[:, None, None] == 1, 2.5 * X, X), wid,
                              {0: cal[0], 1: 2.5 * cal[1]})
    np.testing.assert_allclose(scaled, s, rtol=1e-6)      # (the SD floor 1e-9 aside)
