"""Weight fitting: recursive least squares against batch least squares, forgetting, windup
guard, allocation-free update, online DMP learning from an oscillator-driven stream."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exohil.errors import DataError, ParameterError
from exohil.primitives import RecursiveLeastSquares, RhythmicDMP, fit_rls, least_squares

TWO_PI = 2.0 * math.pi


def test_rls_without_forgetting_equals_batch_least_squares():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, 6))
    W_true = rng.normal(size=(3, 6))
    Y = X @ W_true.T + 0.01 * rng.normal(size=(400, 3))
    rls = RecursiveLeastSquares(6, 3, forgetting=1.0, delta=1e8).partial_fit(X, Y)
    W_ls = least_squares(X, Y).T
    np.testing.assert_allclose(rls.coef_, W_ls, atol=1e-6)
    np.testing.assert_allclose(rls.predict(X[:5]), X[:5] @ W_ls.T, atol=1e-5)


def test_forgetting_tracks_a_change():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(3000, 4))
    W1, W2 = rng.normal(size=(1, 4)), rng.normal(size=(1, 4))
    Y = np.where(np.arange(3000)[:, None] < 1500, X @ W1.T, X @ W2.T)
    fast = RecursiveLeastSquares(4, 1, forgetting=0.98).partial_fit(X, Y)
    slow = RecursiveLeastSquares(4, 1, forgetting=1.0).partial_fit(X, Y)
    assert np.abs(fast.coef_ - W2).max() < 1e-6
    assert np.abs(slow.coef_ - W2).max() > 0.1 * np.abs(W2 - W1).max()


def test_windup_guard_bounds_covariance_of_unexcited_direction():
    # two identical regressors (the authors' duplicated end kernel): one direction is never
    # excited, so plain forgetting would grow P there without bound
    rng = np.random.default_rng(2)
    rls = RecursiveLeastSquares(2, 1, forgetting=0.99, delta=1.0, max_trace=1e4)
    for _ in range(5000):
        x = np.full(2, rng.normal())
        rls.update(x, np.array([2.0 * x[0]]))
    assert np.all(np.isfinite(rls.P_))
    assert np.trace(rls.P_) < 1.01e4 / 0.99
    np.testing.assert_allclose(rls.coef_.sum(), 2.0, atol=1e-6)


def test_update_is_allocation_free(traced_growth):
    rls = RecursiveLeastSquares(20, 2, forgetting=0.999)
    rng = np.random.default_rng(3)
    xs = [rng.normal(size=20) for _ in range(500)]
    ys = [rng.normal(size=2) for _ in range(500)]
    grown, peak = traced_growth(lambda k: rls.update(xs[k % 500], ys[k % 500]), warm=500,
                                n=500)
    assert grown <= 64
    assert peak < 512, peak


def test_online_dmp_learning_matches_batch_fit():
    """25 s of walking at 100 Hz (the authors' protocol) gives the batch weights' cycle."""
    rng = np.random.default_rng(4)
    teacher = RhythmicDMP(2).set_weights(rng.normal(scale=3.0, size=(2, 20)))
    t = np.arange(0.0, 25.0, 0.01)
    phase = (TWO_PI * 1.1 * t) % TWO_PI
    q = teacher.evaluate(phase) + math.radians(0.3) * rng.normal(size=(t.size, 2))
    learner = fit_rls(RhythmicDMP(2), phase, q, forgetting=0.999)
    err = np.degrees(np.abs(learner.trajectory(101) - teacher.trajectory(101))).max()
    assert err < 0.3, err
    assert learner.rls_.n_updates_ == t.size


def test_bad_inputs():
    with pytest.raises(ParameterError):
        RecursiveLeastSquares(3, 1, forgetting=0.0)
    with pytest.raises(ParameterError):
        RecursiveLeastSquares(3, 1, forgetting=1.5)
    with pytest.raises(ParameterError):
        RecursiveLeastSquares(0, 1)
    rls = RecursiveLeastSquares(3, 1)
    with pytest.raises(DataError, match="NaN"):
        rls.partial_fit(np.full((4, 3), np.nan), np.zeros(4))
    with pytest.raises(DataError):
        rls.partial_fit(np.zeros((4, 2)), np.zeros(4))
    dmp = RhythmicDMP(2)
    with pytest.raises(DataError, match=">= 0"):
        fit_rls(dmp, -np.ones(10), np.zeros((10, 2)))
    with pytest.raises(DataError, match="shape"):
        fit_rls(dmp, np.ones(10), np.zeros((9, 2)))
    with pytest.raises(ParameterError):
        least_squares(np.eye(3), np.ones((3, 1)), ridge=-1.0)


def test_features_in_place_matches_basis_and_does_not_allocate(traced_growth):
    dmp = RhythmicDMP(2, convention="authors")
    buf = np.empty(20)
    for ph in (0.0, 1.3, 5.9, 40.0):
        np.testing.assert_allclose(dmp.features(ph, buf), dmp.basis_trajectory([ph])[0],
                                   atol=1e-13)
    rls = RecursiveLeastSquares(20, 2)
    q = np.zeros(2)
    phases = [0.001 * i for i in range(500)]
    grown, peak = traced_growth(lambda k: rls.update(dmp.features(phases[k % 500], buf), q),
                                warm=500, n=500)
    assert grown <= 64 and peak < 512, (grown, peak)


def test_public_api_is_documented():
    import inspect

    import exohil.primitives as prim
    for name in prim.__all__:
        obj = getattr(prim, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert inspect.getdoc(obj), name
        if inspect.isclass(obj):
            for meth_name, meth in inspect.getmembers(obj, inspect.isfunction):
                if not meth_name.startswith("_"):
                    assert inspect.getdoc(meth), f"{name}.{meth_name}"
