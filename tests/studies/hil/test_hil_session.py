"""Online HIL session: switching without a jump, the 7-stride protocol, kill and resume."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch

from exohil.errors import StateFileError
from exohil.learning.bayesopt import HILBayesOpt
from exohil.learning.bayesopt._optimizers import RandomSearch
from exohil.runtime.hil_session import HILSession, SessionConfig, crossfade
from exohil.studies.hil.personalize import run_personalize
from exohil.studies.hil.surrogate import (
    SurrogateEvaluator,
    make_dmp,
    make_wearers,
    sampled_gait_weights,
)

torch.set_num_threads(1)


def test_crossfade_starts_on_the_old_profile_ends_on_the_new_and_has_no_jump():
    phi = np.linspace(0, 2 * np.pi, 101)
    q_old = np.stack([np.sin(phi), np.cos(phi)], axis=1)
    q_new = q_old + np.array([0.2, -0.1])  # an offset: a hard switch would jump by 0.2
    beta = 0.1
    q = crossfade(q_old, q_new, beta)
    assert np.allclose(q[0], q_old[0]) and np.allclose(q[11:], q_new[11:])
    # smoothstep's slope is at most 1.5 per blend length: the extra step per sample is
    # bounded by 1.5 * offset / (beta * 100 samples)
    own = max(np.abs(np.diff(q_old, axis=0)).max(), np.abs(np.diff(q_new, axis=0)).max())
    extra = np.abs(np.diff(q, axis=0)).max() - own
    assert extra <= 1.5 * 0.2 / (beta * 100) + 1e-12
    assert extra < 0.2 / 5  # far below the hard switch


def _session(tmp_path, opt_cls=RandomSearch, minutes=1.0, **kw):
    w = make_wearers(1, 2024)[0]
    dmp = make_dmp()
    mask = dmp.mask(10)
    ev = SurrogateEvaluator(w, 0.5, dmp=dmp)
    x0 = sampled_gait_weights(w, dmp, mask, 0)
    opt = opt_cls(x0, mask=mask, seed=0, **kw)
    return HILSession(ev, opt, tmp_path, config=SessionConfig(minutes=minutes)), ev


def test_session_protocol_seven_strides_per_update(tmp_path):
    s, ev = _session(tmp_path, minutes=1.0)
    res = s.run()
    n = res["n_evaluations"]
    # every evaluation is 7 strides plus the strides the optimiser was late
    assert res["strides"] == 7 * n + res["late_strides"]
    assert res["simulated_minutes"] == pytest.approx(res["strides"] * ev.wearer.stride_time_s
                                                     / 60)
    assert res["simulated_minutes"] >= 1.0 > res["simulated_minutes"] - 7.1 * 1.4 / 60
    lines = (tmp_path / "evaluations.jsonl").read_text().splitlines()
    assert len(lines) == n
    # the first evaluation is the start vector, measured on strides 1-6 only
    X, costs, _ = s.opt.observations()
    assert np.array_equal(X[0], s.opt.x0)
    assert res["max_switch_step_rad"] < 0.02
    assert res["best_cost"] == min(costs)


_SCRIPT = ("import sys; from exohil.cli import main; sys.argv = ['exohil', 'hil', 'run', "
           "'--minutes', '30', '--out', sys.argv[1]]; main()")


@pytest.mark.slow
def test_killed_session_resumes_with_every_completed_evaluation(tmp_path, kill_after_lines):
    out = tmp_path / "run"
    log = out / "evaluations.jsonl"
    kill_after_lines([sys.executable, "-c", _SCRIPT, str(out)], log, 5)
    done = [json.loads(line) for line in log.read_text().splitlines(keepends=True)
            if line.endswith("\n")]  # a line cut by the kill is not a completed one
    assert len(done) >= 5
    with pytest.raises(StateFileError, match="--resume"):
        run_personalize(out=out, minutes=1.0)  # refuses to overwrite the killed session
    opt = HILBayesOpt.resume(out / "opt_state.json")
    _, costs, _ = opt.observations()
    assert opt.n_told >= len(done)
    assert np.allclose(costs[: len(done)], [d["cost"] for d in done])
    sim_s = json.loads((out / "session.json").read_text())["sim_time_s"]
    res = run_personalize(out=out, resume=True, minutes=(sim_s + 10.0) / 60.0)
    assert res["n_evaluations"] > opt.n_told
    assert np.allclose(res["costs"][: len(done)], [d["cost"] for d in done])
    assert res["simulated_minutes"] * 60 > sim_s


def test_wearer_from_dataset_averages_the_walking_cycles():
    from exohil.data import Dataset, Trial, Wearer
    from exohil.studies.hil.personalize import wearer_from_dataset

    stride = 1.2
    t = np.arange(0.0, 6 * stride, 0.01)
    ph = 2 * np.pi * t / stride
    knee_l = 0.5 + 0.4 * np.sin(ph)
    knee_r = 0.5 + 0.4 * np.sin(ph + np.pi)
    q = np.stack([np.zeros_like(t), knee_l, np.zeros_like(t), knee_r], axis=1)
    tr = Trial("A", "walking", 0, t, q, events={"heel_strike_l": np.arange(6) * stride})
    w = wearer_from_dataset(Dataset([Wearer("A")], [tr]), 0)
    pct = np.linspace(0, 2 * np.pi, 101)
    assert w.stride_time_s == pytest.approx(stride)
    assert np.allclose(w.q_h[:, 0], 0.5 + 0.4 * np.sin(pct), atol=2e-3)
    assert np.allclose(w.q_h[:, 1], 0.5 + 0.4 * np.sin(pct + np.pi), atol=2e-3)


def test_sweep_summary_amplitude_and_roughness_of_a_sine_cycle():
    from exohil.runtime.hil_session import profile_metrics
    from exohil.studies.hil.personalize import sweep_summary

    k = np.arange(101)
    h = 2 * np.pi / 100

    def cyc(a):
        return np.column_stack([a * np.sin(h * k), a * np.sin(h * k)])

    def res(lam, a_best, same):
        w0 = [0.0, 1.0]
        return {"lambda": lam, "n_evaluations": 3, "n_failed": 0, "simulated_minutes": 0.4,
                "wall_s": 1.0, "converged": False, "start_cost": 2.0, "best_cost": 1.0,
                "best_weights": w0 if same else [0.5, 1.0], "start_weights": w0,
                "best_profile": profile_metrics(cyc(a_best)),
                "start_profile": profile_metrics(cyc(0.5)),
                "wearer_profile": profile_metrics(cyc(0.6))}

    rows = sweep_summary([res(0.0, 0.4, False), res(1.0, 0.5, True)])
    # range of A sin = 2A; the periodic 2nd difference of a sampled sine is -4 sin^2(h/2) q,
    # its RMS over the 101 samples (q[0] = q[100] = 0, 50 = sum of sin^2 over a period)
    a = 0.4
    assert rows[0]["best_amplitude_deg"] == pytest.approx(np.degrees(2 * a))
    assert rows[0]["best_roughness_mrad"] == pytest.approx(
        1e3 * 4 * np.sin(h / 2) ** 2 * a * np.sqrt(50 / 101))
    assert rows[0]["wearer_amplitude_deg"] == pytest.approx(np.degrees(1.2))
    assert rows[0]["model_best_amplitude_deg"] is None      # no GP in these results
    assert not rows[0]["best_is_start"] and rows[1]["best_is_start"]


def test_cli_halve_after(tmp_path):
    """--halve-after reaches the optimiser: 0 never halves the box, 1 halves it after the
    first evaluation without improvement; a negative value is refused with a message."""
    from typer.testing import CliRunner

    from exohil.cli import app
    runner = CliRunner()
    halvings = {}
    for n in (0, 1):
        res = runner.invoke(app, ["hil", "run", "--minutes", "2", "--halve-after", str(n),
                                  "--out", str(tmp_path / f"h{n}"), "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.stdout.strip().splitlines()[-1])
        halvings[n] = out["n_halvings"]
        state = json.loads((tmp_path / f"h{n}" / "opt_state.json").read_text())["state"]
        assert state["config"]["halve_after"] == n
    assert halvings[0] == 0 and halvings[1] >= 1
    res = runner.invoke(app, ["hil", "run", "--halve-after", "-1", "--out",
                              str(tmp_path / "bad")])
    assert res.exit_code != 0 and "--halve-after must be >= 0" in res.output
