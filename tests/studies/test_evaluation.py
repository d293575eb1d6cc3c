"""Tests of exohil.studies.evaluation (modes x tasks, paper Figs. 14 and 16).

Small runs (a few simulated seconds). Numbers are checked against closed forms (effort and
power of sinusoids), the simulator's own metric code (a second implementation), a direct
computation from the raw log, and invariants (no exo -> no exo power; determinism).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from exohil.data import JOINTS
from exohil.errors import DataError, ParameterError, UnknownWearerError
from exohil.studies import evaluation as ev

torch = pytest.importorskip("torch")
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cohort():
    from exohil.data.cohort import generate_cohort
    return generate_cohort(3, seed=0)


@pytest.fixture(scope="module")
def walking_result(cohort):
    """Four modes, 5 s of walking, wearer 0, logs kept (shared by several tests)."""
    own, _ = ev._wearer_mean(cohort, cohort.wearer_ids[0], "walking", 101)
    opt = ev.AssistReference("walking", JOINTS, own, "own_mean")
    return ev.evaluate_modes(cohort, 0, "walking", references={"optimised": opt},
                             seconds=5.0, seed=3, skip_s=1.5, keep_logs=True)


# ------------------------------------------------------------------ metrics, closed forms
def test_effort_metrics_of_sinusoids_match_closed_form():
    # per stride tau = A sin(2 pi t / T): RMS of the positive part = RMS of the negative
    # part = A / 2; two knees with amplitudes 10 and 30 -> mean over knees = 10
    T, n_per, strides = 1.0, 1000, 4
    t = np.arange(n_per * strides) / n_per
    s = np.sin(2 * np.pi * t / T)
    tau = np.stack([10.0 * s, 30.0 * s], axis=1)
    starts = np.arange(strides) * n_per
    m = ev.effort_metrics(tau, np.r_[starts, n_per * strides])
    assert m["extensor_rms_nm"]["n"] == strides
    assert m["extensor_rms_nm"]["mean"] == pytest.approx(10.0, rel=1e-6)
    assert m["flexor_rms_nm"]["mean"] == pytest.approx(10.0, rel=1e-6)
    # an extension-only torque has no flexor effort
    m2 = ev.effort_metrics(-np.abs(tau), np.r_[starts, n_per * strides], first=n_per)
    assert m2["flexor_rms_nm"]["mean"] == 0.0
    assert m2["extensor_rms_nm"]["n"] == strides - 1


def test_power_metrics_closed_form():
    n = 2000
    x = 2 * np.pi * np.arange(n) / 1000.0  # two periods of 1000 samples
    tau = np.stack([np.sin(x), np.zeros(n)], axis=1)
    qd = np.stack([np.cos(x), np.ones(n)], axis=1)
    m = ev.power_metrics(tau, qd, [0, 1000, 2000])
    # mean of sin cos = 0; mean of max(sin(2x) / 2, 0) = 1 / (2 pi)
    assert m["power_per_step_w"]["mean"] == pytest.approx(0.0, abs=1e-12)
    assert m["positive_power_per_step_w"]["mean"] == pytest.approx(1 / (2 * np.pi), rel=1e-4)
    m = ev.power_metrics(3.0 * qd, qd, [0, 1000, 2000])
    assert m["power_per_step_w"]["mean"] == pytest.approx(3.0 * (0.5 + 1.0), rel=1e-9)


# ------------------------------------------------------------------ references
def test_normative_reference_is_mean_over_other_wearers(cohort):
    ids = cohort.wearer_ids
    ref = ev.normative_reference(cohort, "walking", exclude_wearer=0)
    assert ref.joints == JOINTS and ref.q.shape == (101, 4)
    assert ref.meta["wearers"] == tuple(ids[1:])
    manual = np.mean([ev._wearer_mean(cohort, w, "walking", 101)[0] for w in ids[1:]], axis=0)
    np.testing.assert_allclose(ref.q, manual, atol=1e-12)
    full = ev.normative_reference(cohort, "walking")
    assert np.max(np.abs(full.q - ref.q)) > 1e-4  # leaving the wearer out changes the mean
    assert 0.7 < ref.duration_s < 1.6
    with pytest.raises(UnknownWearerError):
        ev.normative_reference(cohort, "walking", exclude_wearer="nobody")
    one = cohort.subset(ids[:1])
    with pytest.raises(DataError):
        ev.normative_reference(one, "walking", exclude_wearer=0)


@pytest.mark.parametrize("task,tol_deg", [("walking", 1.0), ("squat", 1.0)])
def test_dmp_weights_round_trip(cohort, task, tol_deg):
    ref = ev.normative_reference(cohort, task, exclude_wearer=0)
    sub = ev.AssistReference(task, ("hip_l", "knee_l"), ref.q[:, [0, 1]], "test")
    w = sub.dmp_weights()
    back = ev.reference_from_weights(task, w, joints=("hip_l", "knee_l"))
    assert back.q.shape == sub.q.shape
    err = np.degrees(np.sqrt(np.mean((back.q - sub.q) ** 2)))
    assert err < tol_deg
    # the same through as_reference with a mapping
    again = ev.as_reference({"weights": w, "joints": ("hip_l", "knee_l")}, task)
    np.testing.assert_allclose(again.q, back.q)
    # a translator's predict() row (1, d) and a bare array work too
    np.testing.assert_allclose(ev.as_reference(np.ravel(w)[None, :], task).q, back.q)
    if task == "walking":
        np.testing.assert_allclose(ev.as_reference(w, task).q, back.q)
        w4 = ev.normative_reference(cohort, task).dmp_weights()
        assert ev.as_reference(w4, task).joints == JOINTS
    with pytest.raises(ParameterError):
        ev.reference_from_weights(task, np.ones(7), joints=("hip_l", "knee_l"))
    with pytest.raises(ParameterError):
        ev.reference_from_weights(task, np.full(w.size, np.nan), joints=("hip_l", "knee_l"))


def test_missing_right_leg_is_the_left_leg_shifted(cohort):
    ref = ev.normative_reference(cohort, "walking", exclude_wearer=0)
    left = ev.AssistReference("walking", ("hip_l", "knee_l"), ref.q[:, :2], "left")
    q = ev._complete_joints(left, 0.5, None)
    x = np.linspace(0, 1, 101)
    shifted = np.interp(np.mod(x - 0.5, 1), x[:-1], ref.q[:-1, 1], period=1.0)
    np.testing.assert_allclose(q[:, 3], shifted, atol=1e-12)
    np.testing.assert_allclose(q[50, 3], ref.q[0, 1], atol=1e-12)  # half a cycle later
    np.testing.assert_allclose(q[:, 1], ref.q[:, 1])
    knees = ev.AssistReference("walking", ("knee_l",), ref.q[:, 1:2], "knee only")
    with pytest.raises(ParameterError):
        ev._complete_joints(knees, 0.5, None)
    filled = ev._complete_joints(knees, 0.5, ref)
    np.testing.assert_allclose(filled[:, 0], ref.q[:, 0])


@pytest.mark.parametrize("task", ["squat", "sit_to_stand"])
def test_repetition_schedule_matches_the_simulated_wearer(cohort, task):
    # the controller's discrete-task cycle must follow the wearer's own schedule
    from exohil.sim import VirtualWearer
    vw = VirtualWearer(cohort, 0, task, seed=0)
    rep = ev._repetition(vw.movement_, vw.movement_s_, task)
    assert rep.shape == vw.template_.shape
    np.testing.assert_allclose(rep, vw.template_, atol=1e-12)


def test_combined_reference_layout(cohort):
    sq = ev.normative_reference(cohort, "squat", exclude_wearer=0)
    st = ev.normative_reference(cohort, "sit_to_stand", exclude_wearer=0)
    c = ev.combined_squat_sit_to_stand_reference(sq, st, pause_s=1.0, squat_s=2.0,
                                                 sit_to_stand_s=1.5, dt=0.01)
    seg = c["segments"]
    assert seg["pause"][1] - seg["pause"][0] == pytest.approx(1.0)
    assert c["t"][-1] == pytest.approx(2.0 + 0.01 + 1.0 + 1.5, abs=0.02)
    i0, i1 = (np.searchsorted(c["t"], x) for x in seg["pause"])
    assert np.all(c["q"][i0:i1] == c["q"][i0])           # the pause holds the posture
    np.testing.assert_allclose(c["q"][0], sq.q[0])
    np.testing.assert_allclose(c["q"][-1], st.q[-1])
    with pytest.raises(ParameterError):
        ev.combined_squat_sit_to_stand_reference(sq, st, pause_s=-1.0)
    with pytest.raises(ParameterError):
        ev.combined_squat_sit_to_stand_reference(st, st)   # wrong task for the squat


# ------------------------------------------------------------------ closed loop
@pytest.mark.slow
def test_evaluate_modes_structure_and_invariants(walking_result):
    r = walking_result
    assert set(r["modes"]) == set(ev.EVAL_MODES)
    for mode, row in r["modes"].items():
        for k in ("extensor_rms_nm", "flexor_rms_nm"):
            assert math.isfinite(row[k]["mean"]) and row[k]["mean"] > 0, (mode, k)
            assert row[k]["n"] >= 2
        assert row["nan_commands"] == 0
        assert math.isfinite(row["power_per_step_w"]["mean"])
    # the wearer alone: no exo, no transferred power, exactly
    assert r["modes"]["noexo"]["power_per_step_w"]["mean"] == 0.0
    assert r["modes"]["noexo"]["w_min"] is None
    assert r["modes"]["normative"]["w_min"] > 0
    assert r["references"] == {"normative": "normative", "optimised": "own_mean"}
    assert set(r["finding"]) >= {"optimised_vs_transparent", "normative_vs_transparent",
                                 "optimised_vs_normative"}
    # the result (without the raw logs) is strict JSON for metrics.json
    import json

    from exohil.jsonutil import to_json
    back = json.loads(to_json({k: v for k, v in r.items() if k != "logs"}))
    assert back["modes"]["optimised"]["extensor_rms_nm"]["n"] >= 2
    # an impedance mode tracks its reference: q_d is logged and differs from transparent
    assert np.all(np.isfinite(r["logs"]["normative"]["q_d"][100:]))
    assert np.all(np.isnan(r["logs"]["transparent"]["q_d"]))


@pytest.mark.slow
def test_power_per_step_equals_raw_log(walking_result):
    # independent recomputation from the raw log: steps from the heel-strike times
    r = walking_result
    for mode in ("transparent", "normative"):
        log = r["logs"][mode]
        kn = [log["joints"].index(j) for j in ("knee_l", "knee_r")]
        p = (log["tau_spring"][:, kn] * log["qd"][:, kn]).sum(axis=1)
        hs_t = log["t"][np.any(log["heel_strike"], axis=1)]
        vals = []
        for a, b in zip(hs_t[:-1], hs_t[1:], strict=True):
            if a >= log["t"][0] + r["skip_s"]:
                sel = (log["t"] >= a) & (log["t"] < b)
                vals.append(p[sel].mean())
        assert len(vals) == r["modes"][mode]["power_per_step_w"]["n"]
        assert r["modes"][mode]["power_per_step_w"]["mean"] == pytest.approx(
            float(np.mean(vals)), rel=1e-9, abs=1e-12)
        assert r["modes"][mode]["power_per_step_w"]["mean"] != 0.0


@pytest.mark.slow
def test_effort_agrees_with_simulator_metric_code(walking_result):
    # second implementation: the simulator's own per-stride effort over its stride edges
    r = walking_result
    for mode in ("transparent", "noexo"):
        log = r["logs"][mode]
        kn = [log["joints"].index(j) for j in ("knee_l", "knee_r")]
        # the simulator uses complete strides between phase wraps (not the start at t = 0)
        edges = np.asarray(log["stride_start"])[1:]
        assert np.all(np.diff(edges) >= 10)
        mine = ev.effort_metrics(log["tau_active"][:, kn], edges)
        sim = r["simulator_metrics"][mode]["effort"]
        assert mine["extensor_rms_nm"]["mean"] == pytest.approx(sim["knee_extensor_rms_nm"],
                                                                rel=1e-9)
        assert mine["flexor_rms_nm"]["mean"] == pytest.approx(sim["knee_flexor_rms_nm"],
                                                              rel=1e-9)


@pytest.mark.slow
def test_determinism_with_a_seed(cohort):
    kw = dict(modes=("transparent",), seconds=3.5, skip_s=1.0)
    a = ev.evaluate_modes(cohort, 1, "walking", seed=11, **kw)
    b = ev.evaluate_modes(cohort, 1, "walking", seed=11, **kw)
    c = ev.evaluate_modes(cohort, 1, "walking", seed=12, **kw)
    assert a["modes"] == b["modes"] and a["per_stride"] == b["per_stride"]
    assert a["per_stride"] != c["per_stride"]


@pytest.mark.slow
def test_combined_task_pools_both_parts(cohort):
    r = ev.evaluate_modes(cohort, 0, ev.COMBINED_TASK, modes=("transparent", "noexo"),
                          seconds=6.5, seed=0)
    assert r["task"] == ev.COMBINED_TASK and set(r["parts"]) == {"squat", "sit_to_stand"}
    for mode in ("transparent", "noexo"):
        row = r["modes"][mode]
        n_parts = sum(p["modes"][mode]["n_strides"] for p in r["parts"].values())
        assert row["n_strides"] == n_parts >= 2
        assert row["extensor_rms_nm"]["mean"] > 0 and row["nan_commands"] == 0
        vals = sum((p["per_stride"][mode]["extensor_nm"] for p in r["parts"].values()), [])
        assert row["extensor_rms_nm"]["mean"] == pytest.approx(np.mean(vals))
    assert r["modes"]["noexo"]["power_per_step_w"]["mean"] == 0.0


@pytest.mark.slow
def test_discrete_reference_is_played_with_the_wearer(cohort):
    # the logged q_d equals the reference laid into the wearer's repetition schedule, at the
    # wearer's time (Fourier truncation of the controller's CycleReference < 1 deg)
    from exohil.sim import VirtualWearer
    ref = ev.normative_reference(cohort, "squat", exclude_wearer=0)
    log = ev.run_closed_loop(cohort, 0, "squat", mode="normative", reference=ref,
                             seconds=7.0, seed=0)
    vw = VirtualWearer(cohort, 0, "squat", seed=0)
    cyc, period = ev.controller_cycle(ref, vw)
    t = np.arange(log["t"].size) * 1e-3
    x = np.arange(cyc.shape[0]) / cyc.shape[0]
    expect = np.stack([np.interp(np.mod(t / period, 1.0), x, cyc[:, j], period=1.0)
                       for j in range(cyc.shape[1])], axis=1)
    err_deg = np.degrees(np.sqrt(np.mean((log["q_d"][500:] - expect[500:]) ** 2, axis=0)))
    assert np.all(err_deg < 1.0), err_deg
    # and it is the normative movement, not the wearer's own
    own = ev._repetition(vw.movement_, vw.movement_s_, "squat")
    assert np.max(np.abs(own - cyc)) > np.radians(1.0)
    assert log["nan_commands"] == 0


def test_bad_arguments(cohort):
    with pytest.raises(ParameterError):
        ev.evaluate_modes(cohort, 0, "walking", modes=("flying",), seconds=3)
    with pytest.raises(ParameterError):  # optimised needs a reference
        ev.evaluate_modes(cohort, 0, "walking", modes=("optimised",), seconds=3)
    with pytest.raises(ParameterError):
        ev.evaluate_modes(cohort, 0, "walking", modes=("noexo",), seconds=1.0)
    with pytest.raises(ParameterError):
        ev.evaluate_modes(cohort, 0, "walking", references={"noexo": 1}, seconds=3)
    with pytest.raises(ParameterError):  # combined references must name both parts
        ev.evaluate_modes(cohort, 0, ev.COMBINED_TASK, modes=("normative",),
                          references={"normative": np.zeros((101, 4))}, seconds=3)
    with pytest.raises(ParameterError):
        ev.AssistReference("walking", ("knee_l",), np.zeros((101, 2)))
    from exohil.errors import UnknownTaskError
    with pytest.raises(UnknownTaskError):
        ev.evaluate_modes(cohort, 0, "running", modes=("noexo",), seconds=3)
    with pytest.raises(UnknownWearerError):
        ev.evaluate_modes(cohort, "nobody", "walking", modes=("noexo",), seconds=3)
    with pytest.raises(DataError, match="simulate longer"):  # no complete stride after 2 s
        ev.evaluate_modes(cohort, 0, "walking", modes=("noexo",), seconds=2.6)


# ------------------------------------------------------------------ figures
def _fake_result(task, scale=1.0):
    modes = {}
    for i, m in enumerate(ev.EVAL_MODES):
        modes[m] = {k: {"mean": scale * (i + 1.0), "sd": 0.1, "n": 5}
                    for k in ("extensor_rms_nm", "flexor_rms_nm", "power_per_step_w",
                              "positive_power_per_step_w")}
        modes[m]["n_strides"] = 5
    return {"task": task, "wearer_id": "V00", "seconds": 30.0, "seed": 0, "modes": modes}


@pytest.mark.slow
def test_figures_fig14_and_fig16(tmp_path):
    from exohil.report import figures_modes as fm
    fig = fm.plot_modes(_fake_result("walking"))
    axes = fig.axes
    assert len(axes) == 3
    # bar heights are the means, in the paper's mode order
    heights = [p.get_height() for p in axes[1].patches]
    assert heights == [1.0, 2.0, 3.0, 4.0]
    import matplotlib.pyplot as plt
    plt.close(fig)
    res16 = {t: _fake_result(t, 2.0) for t in ("stair_ascent", "stair_descent",
                                                 ev.COMBINED_TASK)}
    info = fm.save_modes_figure(res16, tmp_path / "fig16.png", figure="Fig. 16", dpi=40)
    assert (tmp_path / "fig16.png").stat().st_size > 500
    assert "VIRTUAL cohort" in info["caption"] and "Fig. 16" in info["caption"]
    assert "pooled" in info["caption"] and "Hatched" not in info["caption"]
    res16["stair_ascent"]["modes"]["normative"].update(fault=8, fault_names=["speed_limit"])
    res16["stair_ascent"]["modes"]["transparent"].update(fault=8, fault_names=["speed_limit"])
    fig = fm.plot_modes(res16)
    assert fig.axes[0].patches[1].get_hatch() == "//"
    assert fig.axes[0].patches[0].get_hatch() is None  # transparent stays transparent
    plt.close(fig)
    cap = fm.caption_modes(res16)
    assert "Stair ascent Normative" in cap and "Stair ascent Transparent" not in cap
    with pytest.raises(ParameterError):
        fm.save_modes_figure(res16, tmp_path / "fig16.bmp")
    with pytest.raises(ParameterError):
        fm.plot_modes({})


def test_finding_and_fault_notes():
    rows = {m: {"extensor_rms_nm": {"mean": v}, "flexor_rms_nm": {"mean": 2 * v}}
            for m, v in (("transparent", 10.0), ("normative", 9.0), ("optimised", 8.0),
                         ("noexo", 12.0))}
    per = {m: {"extensor_nm": [rows[m]["extensor_rms_nm"]["mean"] + d for d in (0, 1, 2)],
               "flexor_nm": [1.0, 2.0, 3.0]} for m in rows}
    f = ev.finding(rows, per)
    assert f["optimised_vs_transparent"]["extensor_change_pct"] == pytest.approx(-20.0)
    assert f["optimised_vs_transparent"]["lower_extensor"] is True
    assert f["transparent_vs_noexo"]["flexor_change_pct"] == pytest.approx(-100 / 6)
    assert f["optimised_vs_normative"]["extensor_paired_diff_nm"] == {
        "mean": pytest.approx(-1.0), "sd": pytest.approx(0.0), "n": 3}
    assert "extensor_paired_diff_nm" not in ev.finding(rows)["optimised_vs_normative"]
    ok = {"fault": 8, "fault_names": ["speed_limit"]}
    assert not ev.fell_back("transparent", ok) and ev.fell_back("normative", ok)
    assert ev.fell_back("transparent", {"fault": 1, "fault_names": ["invalid_frame"]})
    notes = ev._fault_notes({"transparent": {**ok, "fault_t_s": 0.5},
                             "normative": {**ok, "fault_t_s": 1.25}, "noexo": {"fault": 0}})
    assert len(notes) == 2 and "unchanged" in notes[0] and "t = 1.250 s" in notes[1]
