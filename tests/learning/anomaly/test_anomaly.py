"""Conflict detector: VAE equations, windows, detectors, model files, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from exohil.errors import FormatError, ModelMismatchError, ParameterError
from exohil.learning.anomaly import (
    IsolationForestDetector,
    PCADetector,
    VAEDetector,
    WindowSpec,
    build_features,
    load_detector,
    make_windows,
    window_end_index,
    window_labels,
)
from exohil.learning.anomaly._vae import (
    NumpyVAE,
    VAENet,
    export_weights,
    kl_std_normal,
    reparameterise,
    vae_loss,
)

torch.set_num_threads(1)

# Small geometry for fast tests: 100 Hz stream, 20 Hz inside windows of 0.5 s (10 points).
SPEC = WindowSpec(window_s=0.5, stride_s=0.1, sample_rate_hz=100.0, feature_rate_hz=20.0)
FAST = {"hidden": 24, "latent": 3, "epochs": 40, "batch_size": 64, "lr": 3e-3, "beta": 1.0}


def gait(seconds=40.0, rate=100.0, *, seed=0, shift=0.0, amp=1.0, offset=0.0,
         distort_from=0.0):
    """Gait-like knee angles / torques of two legs; distortions apply after ``distort_from`` s.

    ``shift``: wearer phase lead (rad) seen in the torque; ``amp``: intent amplitude factor;
    ``offset``: torque offset (N*m).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    f = 0.9 + 0.05 * rng.standard_normal()
    phi = 2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)
    on = t >= distort_from
    q = np.empty((t.size, 2))
    tau = np.empty((t.size, 2))
    for j, leg in enumerate((0.0, np.pi)):
        p = phi + leg
        a = np.where(on, amp, 1.0)
        q[:, j] = 0.45 + a * (-0.3 * np.sin(p) - 0.17 * np.cos(2 * p))
        ps = p + np.where(on, shift, 0.0)
        tau[:, j] = 4.0 * np.sin(ps) + 1.5 * np.cos(2 * ps) + np.where(on, offset, 0.0)
    q += rng.normal(0, 0.003, q.shape)
    tau += rng.normal(0, 0.1, tau.shape)
    return tau, q, np.mod(phi, 2 * np.pi)


def windows(spec, **kw):
    tau, q, ph = gait(**kw)
    return make_windows(build_features(tau, q, ph, spec), spec)


@pytest.fixture(scope="module")
def trained():
    X = np.concatenate([windows(SPEC, seed=s, seconds=30) for s in range(4)])
    return VAEDetector(SPEC, seed=0, **FAST).fit(X)


# --- equations ---------------------------------------------------------------------------
def test_kl_closed_form_values():
    mu = torch.tensor([[0.0, 0.0], [1.0, 2.0], [0.0, 0.0]])
    ls = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    got = kl_std_normal(mu, ls).numpy()
    want = [0.0, 0.5 * (1 + 4), 0.5 * (math.e ** 2 - 1 - 2)]
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(1)
    mu = torch.randn(50, 4, generator=g, dtype=torch.float64)
    ls = 0.5 * torch.randn(50, 4, generator=g, dtype=torch.float64)
    q = torch.distributions.Normal(mu, torch.exp(ls))
    p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    want = torch.distributions.kl_divergence(q, p).sum(-1)
    torch.testing.assert_close(kl_std_normal(mu, ls), want, rtol=1e-10, atol=1e-12)


def test_reparameterisation_value_gradient_and_moments():
    mu = torch.tensor([[0.5, -1.0]], requires_grad=True)
    ls = torch.tensor([[0.2, -0.7]], requires_grad=True)
    eps = torch.tensor([[1.3, -0.4]])
    rho = reparameterise(mu, ls, eps)
    torch.testing.assert_close(rho, mu + torch.exp(ls) * eps)
    rho.sum().backward()
    torch.testing.assert_close(mu.grad, torch.ones_like(mu))            # d rho / d mu = 1
    torch.testing.assert_close(ls.grad, (torch.exp(ls) * eps).detach())  # = sigma * eps
    g = torch.Generator().manual_seed(0)
    e = torch.randn(200_000, 2, generator=g, dtype=torch.float64)
    m = torch.tensor([0.5, -1.0], dtype=torch.float64)
    s = torch.tensor([0.2, -0.7], dtype=torch.float64)
    r = reparameterise(m, s, e)
    np.testing.assert_allclose(r.mean(0).numpy(), m.numpy(), atol=0.01)
    np.testing.assert_allclose(r.std(0).numpy(), np.exp(s.numpy()), rtol=0.01)


def test_vae_loss_is_squared_error_sum_plus_kl():
    x = torch.tensor([[1.0, 2.0, 3.0]])
    xh = torch.tensor([[1.5, 2.0, 1.0]])
    mu = torch.tensor([[1.0]])
    ls = torch.tensor([[0.0]])
    assert float(vae_loss(x, xh, mu, ls)) == pytest.approx(0.25 + 4.0 + 0.5)
    assert float(vae_loss(x, xh, mu, ls, beta=0.0)) == pytest.approx(4.25)


def test_numpy_path_matches_torch_posterior_mean_decode():
    torch.manual_seed(3)
    net = VAENet(12, 8, 2)
    x = np.random.default_rng(0).random((5, 12))
    with torch.no_grad():
        xt = torch.as_tensor(x, dtype=torch.float32)
        mu, _ = net.encode(xt)
        want = ((net.decode(mu) - xt) ** 2).mean(1).numpy()
    npv = NumpyVAE(export_weights(net))
    np.testing.assert_allclose(npv.score_batch(x), want, rtol=1e-5)
    np.testing.assert_allclose([npv.score(row) for row in x], want, rtol=1e-5)


# --- windows -----------------------------------------------------------------------------
def test_windows_match_a_direct_loop():
    spec = SPEC
    rng = np.random.default_rng(0)
    f = rng.standard_normal((173, spec.n_channels))
    W = make_windows(f, spec)
    d, P, S = spec.decimation, spec.n_points, spec.stride_blocks * spec.decimation
    starts = list(range(0, f.shape[0] - P * d + 1, S))
    assert W.shape == (len(starts), P, spec.n_channels)
    for k, s0 in enumerate(starts):
        blocks = f[s0:s0 + P * d].reshape(P, d, -1).mean(axis=1)
        np.testing.assert_allclose(W[k], blocks)
    np.testing.assert_array_equal(window_end_index(173, spec), np.array(starts) + P * d - 1)


def test_short_stream_gives_no_window():
    f = np.zeros((SPEC.window_samples - 1, SPEC.n_channels))
    assert make_windows(f, SPEC).shape == (0, SPEC.n_points, SPEC.n_channels)
    assert window_end_index(f.shape[0], SPEC).size == 0


def test_window_labels_majority():
    lab = np.zeros(200, dtype=bool)
    lab[100:] = True
    y = window_labels(lab, SPEC)
    ends = window_end_index(200, SPEC)
    frac = np.array([lab[e + 1 - SPEC.window_samples:e + 1].mean() for e in ends])
    np.testing.assert_array_equal(y, frac >= 0.5)
    assert y.any() and not y.all()
    # a short episode (0.1 s in 0.5 s windows) labels the windows that hold all of it
    short = np.zeros(200, dtype=bool)
    short[120:130] = True
    ys = window_labels(short, SPEC)
    holds = np.array([(e + 1 - SPEC.window_samples <= 120) and (e >= 129) for e in ends])
    np.testing.assert_array_equal(ys, holds)
    assert ys.sum() >= 3


def test_feature_layouts_and_phase_encoding():
    tau, q, ph = gait(seconds=2)
    for inputs, n in (("both", 6), ("torque", 2), ("encoder", 4)):
        spec = SPEC.with_inputs(inputs)
        F = build_features(tau, q, ph, spec)
        assert F.shape == (tau.shape[0], n) == (tau.shape[0], spec.n_channels)
    F = build_features(tau, q, ph, SPEC)
    np.testing.assert_allclose(F[:, 4] ** 2 + F[:, 5] ** 2, 1.0)
    np.testing.assert_allclose(np.arctan2(F[:, 4], F[:, 5]) % (2 * np.pi), ph, atol=1e-12)
    assert SPEC.channels == ("tau_spring_knee_l", "tau_spring_knee_r", "q_knee_l", "q_knee_r",
                             "phase_sin", "phase_cos")


@pytest.mark.parametrize("kw", [
    {"window_s": 0.0}, {"stride_s": -1}, {"inputs": "emg"}, {"joints": ("ankle",)},
    {"sample_rate_hz": 100.0, "feature_rate_hz": 30.0}, {"window_s": 0.33},
    {"joints": ("knee_l", "knee_l")}, {"window_s": float("nan")},
])
def test_bad_window_spec_is_refused(kw):
    with pytest.raises(ParameterError):
        WindowSpec(**{**SPEC.to_dict(), **kw})


# --- detector ----------------------------------------------------------------------------
def test_fit_is_reproducible_and_quantiles_ordered(trained):
    X = np.concatenate([windows(SPEC, seed=s, seconds=30) for s in range(4)])
    again = VAEDetector(SPEC, seed=0, **FAST).fit(X)
    for k in trained.weights_:
        np.testing.assert_array_equal(trained.weights_[k], again.weights_[k])
    q = [trained.normal_score_quantiles_[p] for p in sorted(trained.normal_score_quantiles_)]
    assert all(a <= b for a, b in zip(q[:-1], q[1:], strict=True)) and q[0] > 0
    assert trained.threshold_ == trained.normal_score_quantiles_[0.99]
    assert trained.loss_history_[-1] < trained.loss_history_[0]
    # min-max statistics are the per-channel extremes of the training windows
    np.testing.assert_allclose(trained.data_min_, X.min(axis=(0, 1)))
    np.testing.assert_allclose(trained.data_max_, X.max(axis=(0, 1)))


@pytest.mark.parametrize("distortion,levels", [
    ("shift", (0.0, 0.5, 1.0, 2.0)),
    ("amp", (1.0, 0.75, 0.5, 0.2)),
    ("offset", (0.0, 1.0, 2.0, 4.0)),
])
def test_score_monotone_in_injected_distortion(trained, distortion, levels):
    means = []
    for lev in levels:
        X = np.concatenate([windows(SPEC, seed=50 + s, seconds=15, **{distortion: lev})
                            for s in range(3)])
        means.append(float(np.mean(trained.score_samples(X))))
    assert all(a < b for a, b in zip(means[:-1], means[1:], strict=True)), means
    assert means[-1] > 3 * means[0]


@pytest.mark.slow
def test_baselines_rank_distorted_windows_above_normal():
    from sklearn.metrics import roc_auc_score
    X = np.concatenate([windows(SPEC, seed=s, seconds=30) for s in range(3)])
    normal = windows(SPEC, seed=70, seconds=20)
    bad = windows(SPEC, seed=71, seconds=20, shift=1.5, offset=2.0)
    y = np.r_[np.zeros(len(normal)), np.ones(len(bad))]
    for det in (PCADetector(SPEC), IsolationForestDetector(SPEC, n_estimators=50)):
        s = det.fit(X).score_samples(np.concatenate([normal, bad]))
        assert roc_auc_score(y, s) > 0.9, type(det).__name__


def test_nan_windows_get_nan_score_and_invalid_flag(trained):
    X = windows(SPEC, seed=9, seconds=5)
    X[2, 3, 1] = np.nan
    X[4, 0, 0] = np.inf
    s, valid = trained.score_windows(X)
    assert not valid[2] and not valid[4] and valid[[0, 1, 3]].all()
    assert np.isnan(s[2]) and np.isnan(s[4]) and np.isfinite(s[valid]).all()
    for det in (PCADetector(SPEC).fit(windows(SPEC, seconds=10)),):
        s2, v2 = det.score_windows(X)
        assert np.isnan(s2[2]) and not v2[2]


def test_fit_skips_nan_windows_and_needs_data():
    X = windows(SPEC, seconds=10)
    Xn = X.copy()
    Xn[0, 0, 0] = np.nan
    det = VAEDetector(SPEC, epochs=2, hidden=4, latent=2).fit(Xn)
    with pytest.raises(ParameterError):
        VAEDetector(SPEC, epochs=2, channel_weighting="max").fit(X)
    assert np.isfinite(det.data_min_).all()
    with pytest.raises(ParameterError):
        VAEDetector(SPEC, epochs=2).fit(np.full_like(X[:3], np.nan))
    with pytest.raises(ParameterError):
        VAEDetector(SPEC, epochs=0).fit(X)
    with pytest.raises(ParameterError):
        VAEDetector(SPEC).score_samples(X)             # not fitted


def test_wrong_window_shape_is_a_mismatch(trained):
    X = windows(SPEC.with_inputs("torque"), seconds=5)
    with pytest.raises(ModelMismatchError):
        trained.score_samples(X)
    with pytest.raises(ModelMismatchError):
        make_windows(np.zeros((100, 3)), SPEC)


# --- model files -------------------------------------------------------------------------
def test_save_load_round_trip(trained, tmp_path):
    path = tmp_path / "vae.npz"
    trained.save(path)
    back = load_detector(path, expect=SPEC)
    X = windows(SPEC, seed=11, seconds=10, shift=0.5)
    np.testing.assert_array_equal(back.score_samples(X), trained.score_samples(X))
    assert back.normal_score_quantiles_ == trained.normal_score_quantiles_
    np.testing.assert_array_equal(back.normal_scores_, trained.normal_scores_)
    assert back.normal_scores_.size >= 10
    assert np.quantile(back.normal_scores_, 0.99) == pytest.approx(back.threshold_)
    assert back.spec == trained.spec
    with np.load(path, allow_pickle=False) as z:          # plain arrays only
        meta = json.loads(str(z["meta"]))
    assert meta["format_version"] == 2
    assert meta["channels"] == list(SPEC.channels)


def test_mismatched_model_is_refused(trained, tmp_path):
    path = tmp_path / "vae.npz"
    trained.save(path)
    for other in (SPEC.with_inputs("encoder"), WindowSpec(**{**SPEC.to_dict(), "window_s": 1.0}),
                  WindowSpec(**{**SPEC.to_dict(), "sample_rate_hz": 200.0}),
                  WindowSpec(**{**SPEC.to_dict(), "joints": ("hip_l", "hip_r")})):
        with pytest.raises(ModelMismatchError):
            load_detector(path, expect=other)


def _rewrite(path, out, **changes):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    for k, v in changes.items():
        if k == "drop":
            arrays.pop(v)
        elif k == "channels":
            meta["channels"] = v
        else:
            meta[k] = v
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(out, **arrays)


def test_corrupt_or_foreign_model_files(trained, tmp_path):
    path = tmp_path / "vae.npz"
    trained.save(path)
    cases = {"version.npz": ({"format_version": 99}, FormatError),
             "format.npz": ({"format": "other"}, FormatError),
             "drop.npz": ({"drop": "enc_w"}, FormatError),
             "chan.npz": ({"channels": ["a", "b"]}, ModelMismatchError)}
    for name, (changes, err) in cases.items():
        _rewrite(path, tmp_path / name, **changes)
        with pytest.raises(err):
            load_detector(tmp_path / name)
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(FormatError):
        load_detector(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError):
        load_detector(tmp_path / "absent.npz")


def test_channel_weighting_is_a_weighted_mean_of_channel_errors(trained, tmp_path):
    X = windows(SPEC, seed=21, seconds=10, amp=0.6)
    e = trained.channel_errors(X)
    np.testing.assert_allclose(e.mean(axis=1), trained.score_samples(X), rtol=1e-10)
    np.testing.assert_array_equal(trained.channel_weights_, np.ones(SPEC.n_channels))
    Xtr = np.concatenate([windows(SPEC, seed=s, seconds=30) for s in range(4)])
    wdet = VAEDetector(SPEC, seed=0, channel_weighting="residual", **FAST).fit(Xtr)
    w = wdet.channel_weights_
    np.testing.assert_allclose(w, np.mean(wdet.channel_mse_) / wdet.channel_mse_)
    np.testing.assert_allclose(wdet.score_samples(X), (wdet.channel_errors(X) * w).mean(1),
                               rtol=1e-10)
    # same network as the unweighted fit (same seed): only the score differs
    np.testing.assert_array_equal(wdet.weights_["enc_w"], trained.weights_["enc_w"])
    wdet.save(tmp_path / "w.npz")
    back = load_detector(tmp_path / "w.npz")
    assert back.channel_weighting == "residual"
    np.testing.assert_array_equal(back.score_samples(X), wdet.score_samples(X))
    tau, q, ph = gait(seconds=3, seed=4)
    sc = back.streaming_scorer(0.01)
    got = [sc.score for k in range(ph.size) if sc.push(tau[k], q[k], ph[k])]
    want = back.score_samples(make_windows(build_features(tau, q, ph, SPEC), SPEC))
    np.testing.assert_allclose(got, want, rtol=1e-9)


# --- pooled score (score_pool_s) -----------------------------------------------------------
def test_pooled_score_is_the_largest_run_mean_of_the_squared_errors(trained):
    """score_pool_s: the streaming (one window) and batch paths of NumpyVAE against a direct
    loop over the runs of k rows of the squared errors; k = the whole window is eq. (s)."""
    from exohil.learning.anomaly._vae import NumpyVAE
    X = windows(SPEC, seed=31, seconds=10, amp=0.7)
    Xn = trained._normalise(X)
    P, C = SPEC.n_points, SPEC.n_channels
    e = NumpyVAE(trained.weights_).squared_errors(Xn).reshape(-1, P, C)
    for k in (1, 2, P // 2, P):
        net = NumpyVAE(trained.weights_, pool=(P, k))
        want = np.array([max(e[i, a:a + k].mean() for a in range(P - k + 1))
                         for i in range(len(e))])
        np.testing.assert_allclose(net.score_batch(Xn), want, rtol=1e-12)
        np.testing.assert_allclose([net.score(x) for x in Xn], want, rtol=1e-12)
    np.testing.assert_allclose(NumpyVAE(trained.weights_, pool=(P, P)).score_batch(Xn),
                               NumpyVAE(trained.weights_).score_batch(Xn), rtol=1e-12)
    with pytest.raises(ValueError):
        NumpyVAE(trained.weights_, pool=(P, P + 1))


def test_score_pool_s_detector_round_trip_and_old_files(trained, tmp_path):
    """A pooled detector scores through the pooled path, saves and loads it; a bad duration
    is refused when the detector is made; a format-1 file (no score_pool_s) loads and scores
    with the whole-window score."""
    import copy
    dt_block = 1.0 / SPEC.feature_rate_hz
    for bad in (0.0, dt_block / 2, SPEC.window_s + dt_block, float("nan"), "0.1", True):
        with pytest.raises(ParameterError):
            VAEDetector(SPEC, score_pool_s=bad)
    pooled = copy.deepcopy(trained)
    pooled.score_pool_s = 2 * dt_block
    pooled._set_weights(pooled.channel_weights_)
    X = windows(SPEC, seed=32, seconds=10, amp=0.7)
    s = pooled.score_samples(X)
    assert np.all(s >= trained.score_samples(X) - 1e-12)   # a max of run means >= the mean
    path = tmp_path / "pooled.npz"
    pooled.save(path)
    back = load_detector(path, expect=SPEC)
    assert back.score_pool_s == pytest.approx(2 * dt_block)
    np.testing.assert_array_equal(back.score_samples(X), s)
    plain = tmp_path / "plain.npz"
    trained.save(plain)
    with np.load(plain, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    meta["format_version"] = 1
    del meta["params"]["score_pool_s"]
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v1.npz", **arrays)
    old = load_detector(tmp_path / "v1.npz", expect=SPEC)
    assert old.score_pool_s is None
    np.testing.assert_array_equal(old.score_samples(X), trained.score_samples(X))
    _rewrite(path, tmp_path / "badpool.npz", params={**meta["params"], "score_pool_s": 99.0})
    with pytest.raises(FormatError):
        load_detector(tmp_path / "badpool.npz")
