"""Phase-template deviation channels (eq. phase_template): the template against a second
implementation, the deviation's invariants, features, streaming = batch, no allocation per
update, model files with and without a template, refusals, and the per-wearer calibration."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from exohil.errors import FormatError, ModelMismatchError, ParameterError
from exohil.learning.anomaly import (
    TEMPLATE_STD_FLOOR_NM,
    TEMPLATE_STD_FLOOR_RAD,
    PCADetector,
    PhaseTemplate,
    StreamingScorer,
    VAEDetector,
    WindowSpec,
    build_features,
    fit_template,
    load_detector,
    make_windows,
    phase_bins,
    window_end_index,
)
from tests._helpers import push_stream

torch.set_num_threads(1)


SPEC = WindowSpec(window_s=0.5, stride_s=0.2, sample_rate_hz=100.0, feature_rate_hz=20.0,
                  template="torque", template_bins=20)


def stream(n, seed=0, f_hz=0.9):
    """Two knees in anti-phase; the torque's noise grows with the phase (so S varies)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    ph = 2 * np.pi * f_hz * t + 0.3                     # unwrapped on purpose (any branch)
    q = np.c_[0.4 - 0.3 * np.sin(ph), 0.4 - 0.3 * np.sin(ph + np.pi)] + rng.normal(0, .01, (n, 2))
    sd = 0.2 + 1.0 * (np.mod(ph, 2 * np.pi) / (2 * np.pi))
    tau = np.c_[4 * np.sin(ph), 4 * np.sin(ph + np.pi)] + rng.normal(0, 1, (n, 2)) * sd[:, None]
    return tau, q, ph


def loop_template(x, ph, nb, floors):
    """Second implementation: per-bin mean / population SD by an explicit loop."""
    mean = np.zeros((nb, x.shape[1]))
    std = np.zeros((nb, x.shape[1]))
    for k in range(nb):
        lo, hi = 2 * np.pi * k / nb, 2 * np.pi * (k + 1) / nb
        m = (np.mod(ph, 2 * np.pi) >= lo) & (np.mod(ph, 2 * np.pi) < hi)
        mean[k] = x[m].mean(axis=0)
        std[k] = np.maximum(x[m].std(axis=0), floors)
    return mean, std


def test_template_matches_a_loop_and_its_own_deviation_is_standard():
    tau, q, ph = stream(6000)
    t = fit_template(tau, q, ph, SPEC)
    assert t.channels == ("tau_spring_knee_l", "tau_spring_knee_r") == SPEC.template_channels
    assert t.n_bins == 20 and t.kind == "wearer" and t.n_samples == 6000
    mean, std = loop_template(tau, ph, 20, TEMPLATE_STD_FLOOR_NM)
    np.testing.assert_allclose(t.mean, mean, atol=1e-10)
    np.testing.assert_allclose(t.std, std, atol=1e-10)
    # the closed form it estimates: the mean of 4 sin over a bin [a, b) of uniform phase,
    # 4 (cos a - cos b) / (b - a) (noise SD <= 1.2 N*m over ~300 samples per bin)
    edges = 2 * np.pi * np.arange(21) / 20
    want = 4 * (np.cos(edges[:-1]) - np.cos(edges[1:])) / (edges[1:] - edges[:-1])
    np.testing.assert_allclose(t.mean[:, 0], want, atol=0.2)
    np.testing.assert_allclose(t.mean[:, 1], -want, atol=0.2)
    # invariant: on its own samples the deviation has mean 0 and SD 1 in every bin
    d = t.deviation(tau, ph)
    b = phase_bins(ph, 20)
    for k in range(20):
        np.testing.assert_allclose(d[b == k].mean(axis=0), 0.0, atol=1e-9)
        np.testing.assert_allclose(d[b == k].std(axis=0), 1.0, rtol=1e-9)


def test_angle_template_and_floors():
    spec = replace(SPEC, template="torque+angle")
    assert spec.channels == ("dev_tau_spring_knee_l", "dev_tau_spring_knee_r",
                             "dev_q_knee_l", "dev_q_knee_r", "phase_sin", "phase_cos")
    tau, q, ph = stream(3000)
    q = np.round(q, 1)                                   # coarse encoder: tiny per-bin SDs
    t = fit_template(tau, q, ph, spec)
    assert np.all(t.std[:, 2:] >= TEMPLATE_STD_FLOOR_RAD)
    mean, std = loop_template(q, ph, 20, TEMPLATE_STD_FLOOR_RAD)
    np.testing.assert_allclose(t.mean[:, 2:], mean, atol=1e-10)
    np.testing.assert_allclose(t.std[:, 2:], std, atol=1e-10)
    # the encoder-only layout of a "torque" template has nothing to template
    assert SPEC.with_inputs("encoder").template_channels == ()
    assert SPEC.with_inputs("encoder").channels == ("q_knee_l", "q_knee_r", "phase_sin",
                                                    "phase_cos")


def test_empty_bins_fall_back_to_the_channel_and_too_few_samples_refused():
    tau, q, ph = stream(3000)
    half = np.mod(ph, 2 * np.pi) < np.pi                 # bins of the second half never seen
    t = fit_template(tau[half], q[half], ph[half], SPEC)
    np.testing.assert_allclose(t.mean[15], tau[half].mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(t.std[15], tau[half].std(axis=0), atol=1e-12)
    with pytest.raises(ParameterError, match="at least 40"):
        fit_template(tau[:39], q[:39], ph[:39], SPEC)
    with pytest.raises(ParameterError):
        fit_template(tau, q, ph, SPEC.raw_layout())


def test_features_hold_the_deviation_and_raw_encoder_channels():
    tau, q, ph = stream(2000)
    t = fit_template(tau, q, ph, SPEC)
    F = build_features(tau, q, ph, SPEC, template=t)
    raw = build_features(tau, q, ph, SPEC.raw_layout())
    assert SPEC.channels[:2] == ("dev_tau_spring_knee_l", "dev_tau_spring_knee_r")
    b = phase_bins(ph, 20)
    np.testing.assert_allclose(F[:, :2], (tau - t.mean[b]) / t.std[b], rtol=1e-12)
    np.testing.assert_array_equal(F[:, 2:], raw[:, 2:])
    # bin of any phase branch, and NaN for a non-finite phase
    np.testing.assert_array_equal(phase_bins(ph, 20), phase_bins(ph - 4 * np.pi, 20))
    ph2 = ph.copy()
    ph2[5] = np.nan
    F2 = build_features(tau, q, ph2, SPEC, template=t)
    assert np.isnan(F2[5]).tolist() == [True, True, False, False, True, True]  # q raw
    assert np.all(np.isfinite(F2[6]))
    with pytest.raises(ParameterError, match="no template"):
        build_features(tau, q, ph, SPEC)
    with pytest.raises(ModelMismatchError, match="bins"):
        build_features(tau, q, ph, replace(SPEC, template_bins=10), template=t)


@pytest.fixture(scope="module")
def det():
    tau, q, ph = stream(3000)
    X = make_windows(build_features(tau, q, ph, SPEC, template=fit_template(tau, q, ph, SPEC)),
                     SPEC)
    d = VAEDetector(SPEC, hidden=16, latent=3, epochs=10, batch_size=64).fit(X)
    tau2, q2, ph2 = stream(1500, seed=9)                  # the new wearer's normal walking
    return d.calibrate_wearer_stream(tau2, q2, ph2)


def test_calibrate_wearer_stream_learns_template_and_scale(det):
    tau2, q2, ph2 = stream(1500, seed=9)
    assert det.template_.kind == "wearer"
    np.testing.assert_allclose(det.template_.mean, fit_template(tau2, q2, ph2, SPEC).mean)
    s = det.score_samples(make_windows(det.features(tau2, q2, ph2), SPEC))
    assert np.median(s) == pytest.approx(1.0, rel=1e-12)


def test_stream_equals_batch_with_template_and_nan_phase(det):
    tau, q, ph = stream(437, seed=1)
    ph = ph.copy()
    ph[200] = np.inf
    got = push_stream(det.streaming_scorer(0.01), tau, q, ph)
    want = det.score_samples(make_windows(det.features(tau, q, ph), SPEC))
    assert [k for k, _, _ in got] == list(window_end_index(437, SPEC))
    np.testing.assert_allclose([s for _, s, _ in got], want, rtol=1e-9)
    bad = [k for k, _, v in got if not v]
    assert bad and all(k - SPEC.window_samples < 200 <= k for k in bad)
    # the torque-only model needs the phase for its template: a NaN phase marks it too
    tor = SPEC.with_inputs("torque")
    tau0, q0, ph0 = stream(2000)
    X = make_windows(build_features(tau0, q0, ph0, tor, template=fit_template(
        tau0, q0, ph0, tor)), tor)
    dt = VAEDetector(tor, hidden=8, latent=2, epochs=2).fit(X)
    dt.set_template(det.template_)
    got = push_stream(dt.streaming_scorer(0.01), tau, q, ph)
    want = dt.score_samples(make_windows(dt.features(tau, q, ph), tor))
    np.testing.assert_allclose([s for _, s, _ in got], want, rtol=1e-9)
    assert any(not v for _, _, v in got)


def test_score_grows_with_a_phase_localised_torque_bump(det):
    tau, q, ph = stream(1500, seed=11)
    local = (np.mod(ph, 2 * np.pi) > 1.0) & (np.mod(ph, 2 * np.pi) < 1.6)
    med = []
    for a in (0.0, 1.0, 3.0, 9.0):                        # N*m added in 10 % of the cycle
        t2 = tau.copy()
        t2[local, 0] += a
        med.append(np.median(det.score_samples(make_windows(det.features(t2, q, ph), SPEC))))
    assert all(b > a for a, b in zip(med, med[1:], strict=False)), med


def test_no_allocation_per_update_with_template(traced_growth):
    # a window of 50 points x 6 channels (2400 B), as in test_anomaly_stream.py
    spec = replace(SPEC, window_s=1.0, feature_rate_hz=50.0)
    tau, q, ph = stream(2400, seed=4)
    t = fit_template(tau, q, ph, spec)
    d = VAEDetector(spec, hidden=16, latent=3, epochs=2).fit(
        make_windows(build_features(tau, q, ph, spec, template=t), spec))
    sc = d.set_template(t).streaming_scorer(0.01)
    rows = [(tau[k].copy(), q[k].copy(), float(ph[k])) for k in range(2400)]
    grown, peak = traced_growth(lambda k: sc.push(*rows[k]), warm=400, n=2000)
    assert sc.n_scores == 2400 // 20 - 4                # every 0.2 s after the first 1 s
    assert grown < 1024, grown                          # see test_anomaly_stream.py
    assert peak < spec.n_inputs * 8, peak


def test_save_load_round_trip_with_template(det, tmp_path):
    p = tmp_path / "m.npz"
    det.save(p)
    d2 = load_detector(p, expect=SPEC)
    np.testing.assert_array_equal(d2.template_.mean, det.template_.mean)
    np.testing.assert_array_equal(d2.template_.std, det.template_.std)
    assert d2.template_.kind == "wearer" and d2.template_.channels == SPEC.template_channels
    tau, q, ph = stream(400, seed=3)
    got = push_stream(d2.streaming_scorer(0.01), tau, q, ph)
    want = push_stream(det.streaming_scorer(0.01), tau, q, ph)
    np.testing.assert_allclose([s for _, s, _ in got], [s for _, s, _ in want], rtol=1e-12)
    with np.load(p, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    # a template for other channels than the layout's is refused
    bad = dict(arrays, meta=np.array(json.dumps({**meta, "template": {
        **meta["template"], "channels": ["tau_spring_knee_r", "tau_spring_knee_l_x"]}})))
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(ModelMismatchError):
        load_detector(tmp_path / "bad.npz")
    # named but missing arrays: a format error
    missing = {k: v for k, v in arrays.items() if k != "template_std"}
    np.savez(tmp_path / "missing.npz", **missing)
    with pytest.raises(FormatError):
        load_detector(tmp_path / "missing.npz")
    # a raw-layout model does not match a template stream
    with pytest.raises(ModelMismatchError, match="template"):
        d2.check_matches(SPEC.raw_layout())


def test_model_without_template_keeps_working_and_template_model_needs_one(tmp_path):
    raw = SPEC.raw_layout()
    tau, q, ph = stream(1200)
    d = VAEDetector(raw, hidden=8, latent=2, epochs=2).fit(
        make_windows(build_features(tau, q, ph, raw), raw))
    d.save(tmp_path / "raw.npz")
    with np.load(tmp_path / "raw.npz", allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        assert "template_mean" not in z.files and "template" not in meta
    # a model file without the template keys in its spec
    for k in ("template", "template_bins"):
        meta["spec"].pop(k)
    with np.load(tmp_path / "raw.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "old.npz", **arrays)
    old = load_detector(tmp_path / "old.npz", expect=raw)   # bins do not matter for "none"
    assert old.template_ is None and old.spec == replace(raw, template_bins=50)
    assert push_stream(old.streaming_scorer(0.01), tau[:300], q[:300], ph[:300])
    # a template layout without a template: refused with a fix, not a silent raw score
    dt = VAEDetector(SPEC, hidden=8, latent=2, epochs=2).fit(
        make_windows(build_features(tau, q, ph, SPEC, template=fit_template(tau, q, ph, SPEC)),
                     SPEC))
    assert dt.template_ is None
    with pytest.raises(ParameterError, match="no template"):
        StreamingScorer(dt, 0.01)
    with pytest.raises(ParameterError):
        dt.set_template("not a template")
    with pytest.raises(ModelMismatchError):
        dt.set_template(fit_template(tau, q, ph, replace(SPEC, template_bins=10)))
    # the baselines take the same windows and template
    pca = PCADetector(SPEC).fit(make_windows(build_features(
        tau, q, ph, SPEC, template=fit_template(tau, q, ph, SPEC)), SPEC))
    pca.calibrate_wearer_stream(tau, q, ph)
    assert pca.template_ is not None and math.isfinite(pca.score_scale_)


def test_spec_and_template_validation():
    with pytest.raises(ParameterError):
        WindowSpec(template="emg")
    for bad in (0, 2.5, True):
        with pytest.raises(ParameterError):
            WindowSpec(template_bins=bad)
    d = WindowSpec(template="torque").to_dict()
    assert WindowSpec.from_dict(d) == WindowSpec(template="torque")
    with pytest.raises(ParameterError):
        PhaseTemplate(("a",), np.zeros((3, 1)), np.zeros((3, 1)))      # std 0
    with pytest.raises(ParameterError):
        PhaseTemplate(("a", "b"), np.zeros((3, 1)), np.ones((3, 1)))
    t = PhaseTemplate(("a", "b"), np.zeros((3, 2)), np.ones((3, 2)))
    with pytest.raises(ModelMismatchError):
        t.subset(("c",))
    with pytest.raises(ParameterError):
        t.deviation(np.zeros((4, 3)), np.zeros(4))


def test_modalities_of_a_layout():
    """A torque layout with a template depends on the encoders through the phase."""
    assert SPEC.modalities == ("torque", "encoder")
    assert SPEC.with_inputs("torque").modalities == ("torque", "encoder")
    assert SPEC.with_inputs("torque").raw_layout().modalities == ("torque",)
    assert SPEC.with_inputs("encoder").modalities == ("encoder",)
    assert SPEC.raw_layout().modalities == ("torque", "encoder")


def test_detector_specs_of_both_ablations():
    from exohil.studies.anomaly.benchmark import detector_specs
    mod = detector_specs(SPEC)
    assert set(mod) == {"both", "torque", "encoder", "both_channels"}
    assert mod["both"].channels == ("dev_tau_spring_knee_l", "dev_tau_spring_knee_r")
    assert mod["torque"].channels == ("tau_spring_knee_l", "tau_spring_knee_r")
    assert mod["torque"].template_channels == ()
    assert mod["both_channels"] == SPEC
    ch = detector_specs(SPEC, "channels")
    assert ch == {i: SPEC.with_inputs(i) for i in ("both", "torque", "encoder")}
    raw = SPEC.raw_layout()                       # without a template the two agree
    assert detector_specs(raw) == detector_specs(raw, "channels")
    with pytest.raises(ParameterError, match="ablation"):
        detector_specs(SPEC, "sensors")


def test_benchmark_layout_holds_every_detectors_channels():
    """The combined windows: the template layout's channels, then the raw torque, each
    column equal to the windows of that detector's own layout."""
    from exohil.studies.anomaly.benchmark import _Layout, detector_specs, windows_of
    tau, q, ph = stream(3000, seed=2)
    rec = {"tau_spring": tau, "q": q, "phase": np.mod(ph, 2 * np.pi),
           "label": np.zeros(len(ph), bool), "time_s": np.arange(len(ph)) / 100.0}
    specs = detector_specs(SPEC)
    lay = _Layout(specs, SPEC)
    tpl = fit_template(tau, q, ph, SPEC)
    X, y, t_end = lay.windows(rec, template=tpl)
    for name, spec in specs.items():
        own = windows_of(rec, spec, template=tpl if spec.template_channels else None)[0]
        np.testing.assert_array_equal(X[:, :, lay.index[name]], own)
    assert X.shape[2] == SPEC.n_channels + 2
    short, n_sub = lay.short(0.3)
    assert n_sub == 2 and short.specs["torque"].window_s == 0.3
    assert _Layout(detector_specs(SPEC, "channels"), SPEC).extra is None
