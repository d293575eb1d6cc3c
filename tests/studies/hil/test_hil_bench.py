"""Scoring of the HIL benchmark and the surrogate evaluator's invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exohil.studies.hil.benchmark import summarise
from exohil.studies.hil.surrogate import (
    SurrogateEvaluator,
    SurrogateParams,
    make_dmp,
    make_wearers,
    sampled_gait_weights,
)


def _run(method, wearer, deployed, evaluated=None):
    return {"wearer": wearer, "method": method, "eval_time_s": 7.0, "true_x0": deployed[0],
            "true_eval": list(evaluated if evaluated is not None else deployed),
            "true_deployed": list(deployed), "ask_s": [0.0] + [0.5] * (len(deployed) - 1)}


def test_evals_to_band_median_and_unreached_runs():
    runs = [_run("a", "w0", [2.0, 1.5, 1.04, 1.0]),       # best 1.0; 1.04 <= 1.05: 3 evals
            _run("a", "w1", [4.0, 3.0, 2.0, 2.0]),        # best 2.0 (from b): 3 evals
            _run("b", "w0", [2.0, 2.0, 2.0, 2.0]),        # never within 5 %
            _run("b", "w1", [2.2, 2.2, 2.0, 2.0])]        # 3 evals
    s = summarise(runs, ["a", "b"])
    a, b = s["methods"]["a"], s["methods"]["b"]
    assert a["evals_to_5pct"]["median"] == 3.0 and a["reached"] == 1.0
    assert a["minutes_to_5pct"]["median"] == pytest.approx(3 * 7.0 / 60)
    assert b["reached"] == 0.5 and math.isinf(b["evals_to_5pct"]["iqr"][1])
    assert math.isinf(b["evals_to_5pct"]["median"])  # half failed: not flattered
    assert b["evals_to_5pct"]["iqr"][0] == 3.0
    assert s["wearers"]["w0"]["best_cost"] == 1.0 and s["wearers"]["w1"]["best_cost"] == 2.0
    assert a["final_cost_over_best"]["median"] == pytest.approx(1.0)
    assert a["proposal_s"]["median"] == 0.5


def test_surrogate_noise_free_cost_is_the_mean_of_noisy_costs_up_to_a_constant():
    w = make_wearers(1, 2024)[0]
    dmp = make_dmp()
    mask = dmp.mask(10)
    ev = SurrogateEvaluator(w, 0.5, dmp=dmp)
    x0 = sampled_gait_weights(w, dmp, mask, 0)
    x1 = x0.copy()
    x1[mask] *= 1.1
    rng = np.random.default_rng(0)
    noisy0 = np.mean([ev.cost(x0, rng) for _ in range(40)])
    noisy1 = np.mean([ev.cost(x1, rng) for _ in range(40)])
    # the noise is additive and independent of the profile: the difference of means equals
    # the difference of noise-free costs (the variance floor cancels)
    d_true = ev.true_cost(x1) - ev.true_cost(x0)
    assert noisy1 - noisy0 == pytest.approx(d_true, abs=0.1 * abs(d_true))
    assert noisy0 > ev.true_cost(x0)
    # without any noise the two agree exactly
    quiet = SurrogateEvaluator(w, 0.5, SurrogateParams(stride_sd_deg=0, sensor_sd_deg=0),
                               dmp=dmp)
    assert quiet.cost(x0, rng) == pytest.approx(quiet.true_cost(x0))


def test_surrogate_tracking_optimum_is_lazy_with_a_lag():
    # per harmonic the tracking-only optimum scales the intent by (1-a)H / (1-aH), |.| < 1
    w = make_wearers(1, 2024)[0]
    ev = SurrogateEvaluator(w, 1.0)
    p = ev.p
    a = p.k_d_nm_per_rad / (p.k_d_nm_per_rad + p.k_h_nm_per_rad)
    h = 1.0 / (1.0 + 1j * ev.omega * p.lag_s)
    gain = abs((1 - a) * h / (1 - a * h))
    assert gain < 1.0
    q_h = w.q_h
    # a profile scaled towards the mean by that gain tracks better than the intent itself
    lazy = q_h.mean(axis=0) + gain * (q_h - q_h.mean(axis=0))
    q, _ = ev.response(lazy[None], None)
    q0, _ = ev.response(q_h[None], None)
    assert np.mean((lazy[:-1] - q[0]) ** 2) < np.mean((q_h[:-1] - q0[0]) ** 2)


@pytest.mark.slow
def test_ray_backend_gives_the_same_runs_as_local():
    # a run's numbers depend only on its item (seeds, wearer), never on the worker: Ray and
    # local processes must return identical observations, deployed costs and settings
    pytest.importorskip("ray")
    from exohil.studies.hil.benchmark import run_hil_benchmark

    kw = {"methods": ("exohil", "random"), "n_wearers": 1, "seeds": (1,), "minutes": 0.5,
          "n_jobs": 1}
    s_local, r_local = run_hil_benchmark(backend="local", **kw)
    s_ray, r_ray = run_hil_benchmark(backend="ray", **kw)
    assert s_ray["backend"] == "ray" and s_local["backend"] == "local"
    assert len(r_ray) == len(r_local) == 2
    for a, b in zip(r_local, r_ray, strict=True):
        assert a["method"] == b["method"] and a["seed"] == b["seed"]
        assert a["observed"] == b["observed"] and a["true_deployed"] == b["true_deployed"]
        assert len(set(a["observed"])) > 1        # not a constant run (the test could fail)
    for m in kw["methods"]:
        assert (s_ray["methods"][m]["final_cost"] == s_local["methods"][m]["final_cost"])


def test_authors_starts_is_validated_and_recorded():
    from exohil.errors import ParameterError
    from exohil.studies.hil.benchmark import _settings, run_hil_benchmark

    with pytest.raises(ParameterError, match="authors_starts"):
        run_hil_benchmark(authors_starts=0)
    with pytest.raises(ParameterError, match="simulator"):
        run_hil_benchmark(anomaly_model="vae.npz")
    assert _settings(("exohil", "authors_bayes_opt"), 10) == {
        "exohil": {}, "authors_bayes_opt": {"acq_starts": 10}}
