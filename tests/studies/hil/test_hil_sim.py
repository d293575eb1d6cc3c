"""HIL session on the closed-loop simulator (SimulatorEvaluator, evaluator="simulator")."""

from __future__ import annotations

import json

import numpy as np
import pytest

from exohil.errors import ParameterError
from exohil.learning.bayesopt._cost import hil_cost

WEARER = 3      # the "new" wearer of generate_cohort(4, 7)


@pytest.fixture(scope="module")
def cohort():
    import torch
    torch.set_num_threads(1)
    from exohil.data.cohort import generate_cohort
    return generate_cohort(4, 7, trials_per_task=2, cycles_per_trial=5)


def _evaluator(cohort, **kw):
    from exohil.studies.hil.simulator import SimulatorEvaluator
    from exohil.studies.hil.surrogate import make_dmp
    kw.setdefault("seconds", 30.0)
    return SimulatorEvaluator(cohort, WEARER, 0.5, dmp=make_dmp(), **kw)


def _cycles(q, n):
    return np.broadcast_to(q, (n,) + q.shape).copy()


def _distorted(q_h):
    """The wearer's cycle 40 % larger around its mean and 10 % of a cycle late."""
    from exohil.studies.hil.surrogate import _shift
    m = q_h.mean(axis=0)
    big = m + 1.4 * (q_h - m)
    return np.stack([_shift(big[:, j], 0.10) for j in range(2)], axis=1)


def test_own_cycle_costs_less_than_distorted(cohort):
    ev = _evaluator(cohort)
    own = ev.wearer.q_h
    costs = {}
    for name, q in (("own", own), ("bad", _distorted(own)), ("own2", own)):
        r = ev.walk(_cycles(q, 3))
        assert r["status"] == "ok"
        n = r["q"].shape[0]
        # 3 strides of ~1.1 s at 1 kHz
        assert 2.4 * ev.wearer.stride_time_s * 1000 < n < 3.6 * ev.wearer.stride_time_s * 1000
        costs[name] = {lam: hil_cost(r["q_d"], r["q"], r["s"], lam) for lam in (0.0, 0.5, 1.0)}
    for lam in (0.0, 0.5, 1.0):
        assert np.isfinite(costs["own"][lam]) and np.isfinite(costs["bad"][lam])
        assert costs["bad"][lam] > 1.5 * max(costs["own"][lam], costs["own2"][lam]), lam


def test_reference_switch_has_no_jump_with_crossfade(cohort):
    ev = _evaluator(cohort)
    a = ev.wearer.q_h
    b = a + np.radians(8.0)                    # same shape, 8 deg higher
    base = ev.walk(_cycles(a, 2))
    step_own = np.abs(np.diff(base["q_d"], axis=0)).max()
    fade = ev.walk(_cycles(b, 2), blend=0.1)
    # across the switch (the wrap tick itself belongs to neither window: 2 ticks apart)
    seq = np.concatenate([base["q_d"][-1:], fade["q_d"]])
    d = np.abs(np.diff(seq, axis=0))
    assert d[0].max() < 2.5 * step_own and d[1:].max() < 1.5 * step_own
    # the switched reference is really b afterwards (the test could fail)
    assert abs(np.mean(fade["q_d"][-500:] - base["q_d"][-500:]) - np.radians(8.0)) < 0.02
    # without the cross-fade the same switch jumps by ~8 deg in one tick
    back = ev.walk(_cycles(a, 1))
    seq2 = np.concatenate([fade["q_d"][-1:], back["q_d"]])
    assert np.abs(np.diff(seq2, axis=0)).max() > np.radians(6.0)
    with pytest.raises(ParameterError):
        ev.walk(_cycles(a, 1), blend=1.5)


def test_switching_reference_series_equals_the_base_class_series():
    # the own basis used at a switch / blend must give the CycleReference's own values
    from exohil.interfaces import SensorFrame
    from exohil.studies.hil.simulator import SwitchingCycleReference

    t = np.linspace(0, 2 * np.pi, 101)
    cyc = np.column_stack([0.5 + 0.4 * np.sin(t) + 0.1 * np.cos(3 * t), 0.3 * np.cos(2 * t)])
    ref = SwitchingCycleReference(cyc, 1.1)
    frame = SensorFrame.zeros(2)
    out, mine = np.zeros((3, 2)), np.zeros((3, 2))
    for _ in range(137):
        ref.evaluate(frame, 1e-3, out)
    ref._eval_coef(ref._coef, mine)
    assert np.allclose(mine, out, atol=1e-12)
    # and the analytic value: the cycle itself at that phase (few harmonics: exact series)
    ph = ref.phase
    assert mine[0, 0] == pytest.approx(0.5 + 0.4 * np.sin(ph) + 0.1 * np.cos(3 * ph))
    assert mine[1, 1] == pytest.approx(-0.6 * np.sin(2 * ph) * ref.omega)


def test_walk_is_deterministic_with_seed(cohort):
    runs = []
    for seed in (0, 0, 1):
        ev = _evaluator(cohort, seed=seed, seconds=8.0)
        r = ev.walk(_cycles(ev.wearer.q_h, 2))
        runs.append(r)
    assert runs[0]["q"].shape == runs[1]["q"].shape
    np.testing.assert_array_equal(runs[0]["q"], runs[1]["q"])
    np.testing.assert_array_equal(runs[0]["s"], runs[1]["s"])
    assert runs[0]["q"].shape != runs[2]["q"].shape or not np.array_equal(runs[0]["q"],
                                                                          runs[2]["q"])


@pytest.mark.slow
def test_cut_short_and_conflict_marked(cohort):
    ev = _evaluator(cohort, seconds=4.0)
    r = ev.walk(_cycles(ev.wearer.q_h, 6))       # 6 strides do not fit in 4 s
    assert r["status"] == "cut_short"
    # a stumble: windows overlapping its labelled interval are "conflict", the others "ok"
    ev = _evaluator(cohort, seconds=30.0, conflict="stumble", severity="high", seed=2)
    on, end = ev.conflict.onset_s, ev.conflict.end_s
    assert 0.0 < on < 24.0, "precondition: the seeded stumble lies inside the walk"
    seen = []
    while True:
        t0 = ev.backend.t_s
        r = ev.walk(_cycles(ev.wearer.q_h, 2))
        if r["status"] == "cut_short":
            break
        t1 = ev.backend.t_s
        overlap = t0 < end and on < t1
        seen.append((r["status"], overlap))
    assert any(ov for _, ov in seen) and any(not ov for _, ov in seen)
    for status, ov in seen:
        assert status == ("conflict" if ov else "ok")


@pytest.mark.slow
def test_simulator_session_and_failed_evaluations(cohort, tmp_path):
    from exohil.learning.bayesopt import HILBayesOpt
    from exohil.runtime.hil_session import HILSession, SessionConfig
    from exohil.studies.hil.surrogate import sampled_gait_weights
    ev = _evaluator(cohort, seconds=50.0, conflict="stumble", severity="high", seed=2)
    mask = ev.dmp.mask(10)
    x0 = sampled_gait_weights(ev.wearer, ev.dmp, mask, 0)
    opt = HILBayesOpt(x0, mask=mask, seed=0, state_path=tmp_path / "opt_state.json")
    res = HILSession(ev, opt, tmp_path, config=SessionConfig(minutes=0.6), seed=0,
                     evaluator_name="simulator").run()
    assert res["evaluator"] == "simulator" and res["score_source"] == "stand-in"
    assert res["n_evaluations"] >= 4
    log = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert len(log) == res["n_evaluations"]
    st = [rec["status"] for rec in log]
    assert "conflict" in st and "ok" in st                  # the stumble hit one window
    _, costs, status = opt.observations()
    for rec, c, s in zip(log, costs, status, strict=True):
        assert s == rec["status"]
        if s == "ok":
            assert np.isfinite(c) and rec["cost"] == pytest.approx(c)
        else:
            assert np.isnan(c) and rec["cost"] is None     # not fed to the GP as a number
    assert res["n_failed"] == sum(s != "ok" for s in st)
    assert 0.55 < res["simulated_minutes"] < 0.75
    assert res["max_switch_step_rad"] < 1e-9


def test_recheck_walks_each_profile_again_and_ranks_a_distorted_one_worse(cohort):
    from exohil.studies.hil.personalize import recheck_profiles
    from exohil.studies.hil.surrogate import sampled_gait_weights
    ev = _evaluator(cohort, seconds=25.0)
    mask = ev.dmp.mask(10)
    x0 = sampled_gait_weights(ev.wearer, ev.dmp, mask, 0)
    bad = x0.copy()
    bad[mask] *= 1.5                         # a much larger swing than the wearer's own
    rc = recheck_profiles(ev, {"start_weights": x0, "best_weights": bad}, 2, strides=2)
    assert set(rc) == {"start", "best", "best_minus_start"}
    assert rc["start"]["n_ok"] == rc["best"]["n_ok"] == 2
    assert rc["best"]["mean"] > 1.5 * rc["start"]["mean"] > 0
    d = np.subtract(rc["best"]["costs"], rc["start"]["costs"])
    assert rc["best_minus_start"]["mean"] == pytest.approx(d.mean())


def test_vae_score_through_streaming_scorer(cohort):
    from exohil.learning.anomaly import VAEDetector, WindowSpec, build_features, make_windows
    from exohil.sim import SimConfig
    from exohil.studies.session import simulate
    spec = WindowSpec(window_s=0.5, stride_s=0.1)
    # wearer 0, not WEARER
    log = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=6.0, seed=0), "transparent")
    k = [log.joints.index(j) for j in spec.joints]
    X = make_windows(build_features(log.tau_spring_meas[:, k], log.q_meas[:, k],
                                    2 * np.pi * log.phase, spec), spec)
    det = VAEDetector(spec, hidden=16, latent=4, epochs=3, seed=0).fit(X)
    ev = _evaluator(cohort, detector=det, seconds=12.0)
    assert ev.score_source == "vae"
    # the unmeasured warm-up walked before the first evaluation
    assert ev.sim_time_s >= 3.0
    r = ev.walk(_cycles(ev.wearer.q_h, 3))
    s = r["s"]
    assert np.isfinite(s).all()                        # full windows from the first sample
    assert np.all(s[np.isfinite(s)] >= 0)
    # held between scores: about one new value per 100 ms
    n_changes = np.count_nonzero(np.diff(s[np.isfinite(s)]))
    assert abs(n_changes - np.isfinite(s).sum() / 100) <= 3
    assert np.isfinite(hil_cost(r["q_d"], r["q"], r["s"], 0.5))
    assert 0.0 <= r["high_score_fraction"] <= 1.0
    assert r["status"] == "ok"                          # score_conflict is off by default


def test_bad_input(cohort, tmp_path):
    from exohil.studies.hil.personalize import run_personalize
    ev = _evaluator(cohort, seconds=4.0)
    with pytest.raises(ParameterError):
        ev.walk(np.zeros((2, 50, 2)))
    with pytest.raises(ParameterError):
        ev.walk(np.full((1, 101, 2), np.nan))
    with pytest.raises(ParameterError):
        _evaluator(cohort, conflict="holding")
    with pytest.raises(ParameterError):
        run_personalize(out=tmp_path, evaluator="bogus")
    with pytest.raises(ParameterError):
        run_personalize(out=tmp_path, anomaly_model=tmp_path / "x.pt")


def test_cli_personalize_simulator(tmp_path):
    from typer.testing import CliRunner

    from exohil.cli import app
    res = CliRunner().invoke(app, ["hil", "run", "--evaluator", "simulator", "--wearer", "3",
                                   "--minutes", "0.3", "--out", str(tmp_path / "run"),
                                   "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["evaluator"] == "simulator"
    assert out["n_evaluations"] >= 2 and all(np.isfinite(out["costs"]))
    assert json.loads((tmp_path / "run" / "result.json").read_text())["evaluator"] == "simulator"


def test_benchmark_run_on_simulator():
    from exohil.studies.hil.benchmark import run_one_simulator, summarise
    item = {"wearer_index": 3, "n_wearers": 2, "wearer_seed": 7, "seed": 0, "method": "random",
            "n_evals": 3, "lam": 0.5}
    r = run_one_simulator(item)
    assert r["evaluator"] == "simulator" and len(r["observed"]) == 3
    assert r["statuses"] == ["ok"] * 3 and all(np.isfinite(r["observed"]))
    dep = np.asarray(r["true_deployed"])
    assert np.all(np.diff(dep) <= 0) and dep[-1] == pytest.approx(min(r["observed"]))
    assert 7.0 < r["eval_time_s"] < 7 * 1.5
    s = summarise([r], ["random"])
    assert s["methods"]["random"]["evals_to_5pct"]["median"] == float(np.argmin(dep) + 1) \
        or s["methods"]["random"]["evals_to_5pct"]["median"] <= 3
