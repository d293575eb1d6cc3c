"""Streaming scorer: same windows as the batch path, no score before a full window, NaN
handling, joint re-ordering, mismatch refusal and no allocation per update."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
import torch

from exohil.errors import ModelMismatchError
from exohil.learning.anomaly import (
    StreamingScorer,
    VAEDetector,
    WindowSpec,
    build_features,
    make_windows,
    window_end_index,
)
from tests._helpers import push_stream

torch.set_num_threads(1)


SPEC = WindowSpec(window_s=0.5, stride_s=0.2, sample_rate_hz=100.0, feature_rate_hz=20.0)


def stream(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    ph = np.mod(2 * np.pi * 0.9 * t, 2 * np.pi)
    q = np.c_[0.4 - 0.3 * np.sin(ph), 0.4 - 0.3 * np.sin(ph + np.pi)] + rng.normal(0, .01, (n, 2))
    tau = np.c_[4 * np.sin(ph), 4 * np.sin(ph + np.pi)] + rng.normal(0, 0.1, (n, 2))
    return tau, q, ph


@pytest.fixture(scope="module")
def det():
    tau, q, ph = stream(3000)
    X = make_windows(build_features(tau, q, ph, SPEC), SPEC)
    return VAEDetector(SPEC, hidden=16, latent=3, epochs=10, batch_size=64).fit(X)


@pytest.fixture(scope="module")
def pooled(det):
    """The same network scored as the largest mean over 0.1 s runs (score_pool_s)."""
    import copy
    d = copy.deepcopy(det)
    d.score_pool_s = 0.1
    d._set_weights(d.channel_weights_)
    return d


@pytest.mark.parametrize("which", ["det", "pooled"])
def test_stream_equals_batch(which, request):
    det = request.getfixturevalue(which)
    tau, q, ph = stream(437, seed=1)
    got = push_stream(det.streaming_scorer(0.01), tau, q, ph)
    want = det.score_samples(make_windows(build_features(tau, q, ph, SPEC), SPEC))
    assert [k for k, _, _ in got] == list(window_end_index(437, SPEC))
    np.testing.assert_allclose([s for _, s, _ in got], want, rtol=1e-9)
    # emitted at the fixed rate stride_s
    assert np.all(np.diff([k for k, _, _ in got]) == SPEC.stride_s * SPEC.sample_rate_hz)


def test_short_stream_yields_no_score(det):
    sc = det.streaming_scorer(0.01)
    tau, q, ph = stream(SPEC.window_samples - 1)
    assert push_stream(sc, tau, q, ph) == []
    assert sc.n_scores == 0 and math.isnan(sc.score) and not sc.valid
    assert sc.push(tau[0], q[0], ph[0])                  # the sample completing the window
    sc.reset()
    assert sc.n_scores == 0 and math.isnan(sc.score)


def test_nan_sample_invalidates_only_windows_containing_it(det):
    tau, q, ph = stream(300, seed=2)
    tau[120, 1] = np.nan
    got = push_stream(det.streaming_scorer(0.01), tau, q, ph)
    for k, s, valid in got:
        contains = k - SPEC.window_samples < 120 <= k
        assert valid is (not contains)
        assert math.isnan(s) == contains
    assert any(not v for _, _, v in got) and got[-1][2]


def test_inf_phase_or_angle_invalidates_without_raising(det):
    tau, q, ph = stream(300, seed=5)
    ph = ph.copy()
    ph[60] = np.inf
    q[200, 0] = -np.inf
    got = push_stream(det.streaming_scorer(0.01), tau, q, ph)
    bad = [k for k, _, v in got if not v]
    assert bad and all(k - SPEC.window_samples < 60 <= k or k - SPEC.window_samples < 200 <= k
                       for k in bad)
    assert all(math.isnan(s) for k, s, v in got if not v)


def test_stream_joint_order_is_mapped(det):
    tau, q, ph = stream(200, seed=3)
    ref = push_stream(det.streaming_scorer(0.01), tau, q, ph)
    # stream carries (hip_l, knee_r, knee_l): model picks its knees by name
    extra = np.zeros((200, 1))
    tau3 = np.c_[extra, tau[:, 1], tau[:, 0]]
    q3 = np.c_[extra, q[:, 1], q[:, 0]]
    sc = StreamingScorer(det, 0.01, joints=("hip_l", "knee_r", "knee_l"))
    np.testing.assert_allclose([s for _, s, _ in push_stream(sc, tau3, q3, ph)],
                               [s for _, s, _ in ref], rtol=1e-12)


def test_stream_mismatch_is_refused(det):
    with pytest.raises(ModelMismatchError):
        StreamingScorer(det, 0.001)                      # 1 kHz stream, 100 Hz model
    with pytest.raises(ModelMismatchError):
        StreamingScorer(det, 0.01, joints=("hip_l", "knee_l"))
    with pytest.raises(ModelMismatchError):
        StreamingScorer(det, 0.01, inputs="torque")


@pytest.mark.parametrize("pool_s", [None, 0.1])
def test_no_allocation_per_update_after_warm_up(pool_s):
    # A window of 50 points x 6 channels: any copy of it would be a 2400-byte array.
    spec = WindowSpec(window_s=1.0, stride_s=0.2, sample_rate_hz=100.0, feature_rate_hz=50.0)
    tau, q, ph = stream(2400, seed=4)
    X = make_windows(build_features(tau, q, ph, spec), spec)
    sc = VAEDetector(spec, hidden=16, latent=3, epochs=2, score_pool_s=pool_s).fit(
        X).streaming_scorer(0.01)
    rows = [(tau[k].copy(), q[k].copy(), float(ph[k])) for k in range(2400)]
    tracemalloc.start()
    try:
        for r in rows[:400]:                             # warm-up, traced (several scores)
            sc.push(*r)
        n0 = sc.n_scores
        before, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for k in range(400, 2400):                     # (a slice of rows would allocate)
            sc.push(*rows[k])
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert sc.n_scores - n0 == 100
    # Nothing is kept per update or per score: 2000 updates and 100 scores would leave at
    # least 2000 * 32 B (or 100 * 32 B) behind. What may differ is a few bytes of int objects
    # and one 120 B block numpy's np.take(..., out=) keeps between calls (traced: freed in
    # the warm-up, re-allocated in the measured loop, depending on the test order), so the
    # bound is 1 KB, far below either. The transient peak (interpreter bookkeeping of the
    # calls) stays below the size of one window array.
    assert after - before < 1024, (before, after)
    assert peak - before < spec.n_inputs * 8, (before, peak)
