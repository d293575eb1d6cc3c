"""The controller of exohil.control in closed loop on the project simulator (exohil.sim):
torque bookkeeping, the closed-loop metrics in simulate(), Theorem 1 on the simulator, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from exohil.control import ControllerParams, SafetyParams
from exohil.errors import ParameterError
from exohil.sim import SimConfig
from exohil.studies.session import ControlSetup, simulate

torch.set_num_threads(1)
KNEES = [1, 3]


@pytest.fixture(scope="module")
def cohort():
    from exohil.data.cohort import generate_cohort
    return generate_cohort(1, 11, trials_per_task=2, cycles_per_trial=5)


@pytest.fixture(scope="module")
def normative_log(cohort):
    # phase 0 at the detected heel strike (the configuration of the 50 % / 10 % numbers)
    return simulate(cohort, SimConfig(wearer=0, task="walking", seconds=5, seed=0), "normative",
                    control=ControlSetup(heel_strike_delay_s=0.0))


@pytest.fixture(scope="module")
def models(cohort):
    from exohil.sim._wearer import VirtualWearer
    from exohil.sim.session import build_plant, exo_links_model
    vw = VirtualWearer(cohort, 0, "walking")
    plant, dyn, wdyn, sea = build_plant(vw)
    return dyn, wdyn, exo_links_model(dyn, wdyn), sea


def test_logged_torques_match_the_equations_of_motion(normative_log, models):
    """tau_ext (from the plant's drive) against a second computation from the true state,
    M qdd + C qd + g - tau_spring with the full model; the full model = wearer legs + exo
    links term by term (linear in the segments), and tau_int = the exo links' inverse
    dynamics - tau_spring."""
    dyn, wdyn, exo, _ = models
    log = normative_log
    qdd = np.gradient(log.qd, 1e-3, axis=0)
    ks = range(1000, 4000, 7)
    err, err_split, err_int, scale = [], [], [], []
    for k in ks:
        q, qd = log.q[k], log.qd[k]
        full = dyn.inverse_dynamics(q, qd, qdd[k])
        err.append(full - log.tau_spring[k] - log.tau_ext[k])
        # full = wearer legs + exo links, term by term
        err_split.append(full - wdyn.inverse_dynamics(q, qd, qdd[k])
                         - exo.inverse_dynamics(q, qd, qdd[k]))
        err_int.append(exo.inverse_dynamics(q, qd, qdd[k]) - log.tau_spring[k]
                       - log.tau_int[k])
        scale.append(log.tau_ext[k])
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
    # the plant holds M, C, g over a 1 ms period and logs the end-of-period state, so the
    # discrete check agrees to a few per cent of the signal, not to round-off
    assert rms(err) < 0.05 * rms(scale)
    assert rms(err_split) < 1e-9 * rms(scale)
    assert rms(err_int) < 1e-9 * rms(scale)


def test_simulate_normative_reports_closed_loop_metrics(normative_log):
    m = normative_log.metrics
    for key in ("impedance_residual_ratio", "dob_error_ratio", "w_min", "nan_commands"):
        assert key in m
    assert m["nan_commands"] == 0 and m["faults"] == []
    assert m["control_joints"] == ["knee_l", "knee_r"]
    assert m["w_min"] == pytest.approx(2.0, abs=1e-3)       # no score: nominal weight
    # a 5 s run with 2 s skipped (the 30 s numbers: docs/results/control.md)
    assert m["dob_error_ratio"] < 0.2
    assert m["impedance_residual_ratio"] < 0.8
    # the logged controller internals reproduce the metric (independent recomputation)
    log = normative_log
    k = log.t >= log.t[0] + 2.0
    ti, th = log.tau_int[k][:, KNEES], log.tau_hat[k][:, KNEES]
    ratio = np.sqrt(np.mean((th - ti) ** 2)) / np.sqrt(np.mean(ti ** 2))
    assert ratio == pytest.approx(m["dob_error_ratio"], rel=1e-9)
    assert np.all(log.u[:, [0, 2]] == 0.0)                   # passive hips get no torque


def test_full_model_observer_sees_the_muscles_too(cohort, normative_log):
    """With the plant's full (legs + exo) model the DOB has to estimate the wearer's muscle
    torque as well, which the knee SEAs cannot cancel: far worse than the exo model."""
    full = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=5, seed=0), "normative",
                    control=ControlSetup(model="full", heel_strike_delay_s=0.0))
    assert full.metrics["dob_error_ratio"] > 2 * normative_log.metrics["dob_error_ratio"]
    assert full.metrics["tau_ext_rms_nm"] > 1.5 * normative_log.metrics["tau_ext_rms_nm"]
    with pytest.raises(ParameterError):
        simulate(cohort, SimConfig(wearer=0, task="walking", seconds=1), "normative",
                 control=ControlSetup(model="wearer"))


def test_theorem1_on_the_simulator_z_converges(cohort, models):
    """Theorem 1 in closed loop on the simulator: from the start-up mismatch (z of several
    rad/s), V = z^T (M + B) z / 2 (the exo's M at the knees, the true state) decays
    exponentially and z stays small; no fault."""
    from exohil.sim.sensors import SensorParams
    _, _, exo, sea = models
    p = ControllerParams.simulator(switch_s=0.0, latency_s=0.0,
                                   motor_damping=sea.damping_nms_per_rad)
    log = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=2, seed=0,
                                     sensor_params=SensorParams.ideal()),
                   "normative", control=ControlSetup(params=p))
    w = np.maximum(log.w, p.impedance.weight.w_floor)[:, None]
    z = ((log.qd - log.qd_d) + (13.0 / 15.0) * (log.q - log.q_d)
         - log.tau_hat / (w * 15.0))[:, KNEES]
    V = np.array([0.5 * z[k] @ ((exo.M(log.q[k])[np.ix_(KNEES, KNEES)]
                                 + sea.B * np.eye(2)) @ z[k]) for k in range(z.shape[0])])
    t = log.t
    # the start-up mismatch (the observer converging from 0 within a few ms) puts V at its
    # peak early: far from z = 0
    k0 = int(np.argmax(V))
    assert t[k0] < 0.03 and V[k0] > 0.1
    assert V[(t > 0.1) & (t < 0.12)].max() < 0.02 * V[k0]
    # V decays exponentially; the nominal loop (M + B) z' = -K_z z predicts the rate
    # 2 K_z / lambda_max(M + B); this run decays at about 0.23 of it (the SEA lag and the
    # observer transient are not in the theorem's z equation): require at least 0.15
    lam = max(np.linalg.eigvalsh(exo.M(q)[np.ix_(KNEES, KNEES)]).max()
              for q in log.q[:200]) + sea.B
    rate = 2.0 * p.impedance.K_z / lam               # V ~ exp(-rate t)
    k1 = int(np.searchsorted(t, t[k0] + 0.05))
    assert V[k1] < V[k0] * np.exp(-0.15 * rate * (t[k1] - t[k0]))
    # not checked here: the literal ultimate bound ||z|| <= ||tau_hat - tau_e|| / K_z,
    # which the simulator violates (docs/guide/control.md); the testbed test checks it
    assert np.linalg.norm(z[t > 0.1], axis=1).max() < 0.5
    assert log.metrics["faults"] == [] and log.metrics["nan_commands"] == 0


def test_optimised_mode_and_given_reference(cohort):
    from exohil.studies.session import normative_cycle
    cyc = normative_cycle(cohort, "walking") + np.array([0.0, 0.05, 0.0, 0.05])
    log = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=3, seed=0), "optimised",
                   control=ControlSetup(reference=cyc))
    assert log.metrics["nan_commands"] == 0 and log.metrics["faults"] == []
    # the reference given is the one tracked: q_d carries the offset at the knees
    assert np.mean(log.q_d[:, 1]) == pytest.approx(np.mean(cyc[:, 1]), abs=0.05)


def test_mcap_round_trip_keeps_controller_channels(normative_log, tmp_path):
    path = normative_log.save_mcap(tmp_path / "n.mcap")
    back = type(normative_log).from_mcap(path)
    for name in ("tau_hat", "q_d", "qd_d", "w", "tau_ext", "tau_int"):
        np.testing.assert_allclose(getattr(back, name), getattr(normative_log, name),
                                   rtol=1e-6, atol=1e-9)


def test_params_paper_and_simulator_presets():
    p = ControllerParams.paper()
    assert p.sea_loop.K_v == 1e-3 and p.impedance.phi_z == 0.0 and p.sea_loop.uf_rate_ff == 0.0
    assert (p.impedance.qdd_r_rate_term and p.estimators.latency_s == 0.0
            and p.observer.beta == 50.0)
    s = ControllerParams.simulator()
    assert (s.impedance.K_z == 18.0 and s.observer.beta == 100.0
            and not s.impedance.qdd_r_rate_term)
    assert s.safety.speed_limit_factor == 1.25
    for bad in (dict(latency_s=-1e-3), dict(motor_damping=-1.0), dict(uf_rate_ff=-0.1)):
        with pytest.raises(ParameterError):
            ControllerParams().replace(**bad)
    with pytest.raises(ParameterError):
        SafetyParams(speed_limit_factor=0.0)


def test_speed_limit_margin(models):
    from exohil.control import build_controller
    _, _, exo, sea = models
    c1 = build_controller("transparent", exo, sea)
    c2 = build_controller("transparent", exo, sea,
                          safety=SafetyParams(speed_limit_factor=1.25))
    assert c1.qd_limit == pytest.approx(sea.speed_limit_rad_s)
    assert c2.qd_limit == pytest.approx(1.25 * sea.speed_limit_rad_s)


def test_plant_torque_speed_envelope_is_a_limit(models):
    """A command inside the torque-speed envelope is delivered unchanged; above it, it is
    clipped to u_max (1 - |theta_dot| / w_max)."""
    from exohil.sim import Plant
    dyn, _, _, sea = models
    p = Plant(dyn, sea)
    w = 0.5 * sea.speed_limit_rad_s
    p.reset(q0=np.zeros(4), theta_d0=[w, w])
    p.step(np.array([0.0, 5.0, 0.0, 29.0]), 1e-3)
    u = p.state.u
    assert u[1] == pytest.approx(5.0)
    assert u[3] == pytest.approx(sea.torque_limit_nm * 0.5, rel=1e-6)


@pytest.mark.slow
def test_cli_simulate_normative_json_and_figure(cohort, tmp_path):
    from typer.testing import CliRunner

    from exohil.cli import app
    path = tmp_path / "c.h5"
    cohort.save(path)
    runner = CliRunner()
    res = runner.invoke(app, ["sim", "run", "--cohort", str(path), "--mode", "normative",
                              "--seconds", "3", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout.strip().splitlines()[-1])
    for key in ("impedance_residual_ratio", "dob_error_ratio", "w_min", "nan_commands",
                "tau_int_rms_nm", "control_joints"):
        assert key in d
    assert d["nan_commands"] == 0
    png = tmp_path / "f.png"
    res = runner.invoke(app, ["control", "holding", "--out", str(png), "--cohort", str(path),
                              "--seconds", "9", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout.strip().splitlines()[-1])
    assert png.is_file() and d["stand_in_score"] is True and d["plant"] == "sim"
    assert d["hold_s"][0] < d["hold_s"][1] <= 9.0
    assert d["severity"] == "medium" and "w_back_s_after_end" in d
    # the residual by segment: z RMS there is the run's own z RMS (same ticks), and the
    # residual (N*m) is w C_d z with w <= w_nominal (C_d = 15 per knee in the preset)
    seg = d["segments"]
    assert set(seg) == {"normal", "hold", "hold_w_low", "after"}
    assert seg["hold"]["z_rms"] == pytest.approx(d["z_rms_hold"], rel=1e-12)
    assert 0 < seg["hold"]["residual_rms_nm"] <= 2.0 * 15.0 * seg["hold"]["z_rms"] + 1e-9
    res = runner.invoke(app, ["control", "holding", "--out", str(png), "--plant", "moon"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["control", "holding", "--out", str(png), "--cohort", str(path),
                              "--severity", "extreme"])
    assert res.exit_code != 0 and "--severity must be" in res.output
    res = runner.invoke(app, ["control", "holding", "--out", str(png), "--cohort", str(path),
                              "--wearer-calibration", "15"])
    assert res.exit_code == 2 and "--anomaly-model" in res.output


def test_simulator_preset_step_is_allocation_free(models, traced_growth):
    """The options used on the simulator (latency prediction, motor damping, spring-rate
    feed-forward, no qdd_r rate term) keep the tick allocation-free."""

    from exohil.control import ConstantReference, build_controller
    from exohil.interfaces import SensorFrame
    _, _, exo, sea = models
    p = ControllerParams.simulator(motor_damping=0.1, uf_rate_ff=0.5)
    q0 = np.array([0.1, 0.3, 0.1, 0.3])
    ctl = build_controller("normative", exo, sea, params=p, reference=ConstantReference(q0),
                           actuated=("knee_l", "knee_r"))
    frame = SensorFrame.zeros(4)
    frame.q[:] = q0
    frame.theta[:] = q0
    ctl.reset(frame)
    out = np.zeros(4)

    def tick(k):
        frame.t_s = (k + 1) * 1e-3
        frame.q[1] = 0.3 + 0.1 * np.sin(2 * np.pi * k * 1e-3)
        frame.theta[1] = frame.q[1] + 1e-3
        frame.tau_spring[1] = 635.0 * 1e-3
        ctl.step(frame, 1e-3, out)

    grown, peak = traced_growth(tick, 300, 2000)
    assert grown < 512
    assert peak < 2048
    assert np.all(np.isfinite(out)) and ctl.fault == 0


def test_cycle_reference_compensates_the_heel_strike_delay():
    """Detections 30 ms after the true heel strikes: locked, the phase at a detection is
    omega * 30 ms (closed form), not 0; without the delay it is 0."""
    import math

    from exohil.control import CycleReference
    from exohil.interfaces import SensorFrame
    ph = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    cyc = np.stack([np.sin(ph), np.cos(ph)], axis=1)
    T, dt, delay = 1.1, 1e-3, 0.03
    got = {}
    for d in (0.0, delay):
        ref = CycleReference(cyc, period_s=T, follow_heel_strikes=True,
                             heel_strike_delay_s=d)
        frame = SensorFrame.zeros(2)
        ref.reset(frame)
        out = np.zeros((3, 2))
        at = []
        n_T = int(round(T / dt))
        for k in range(int(12 / dt)):
            frame.heel_strike[0] = (k % n_T) == int(round(delay / dt))
            ref.evaluate(frame, dt, out)
            if frame.heel_strike[0]:
                at.append(ref.phase)
        got[d] = math.remainder(at[-1], 2 * math.pi)
    assert got[0.0] == pytest.approx(0.0, abs=0.02)
    assert got[delay] == pytest.approx(2 * math.pi * delay / T, abs=0.02)
    with pytest.raises(ParameterError):
        CycleReference(cyc, period_s=T, heel_strike_delay_s=-0.1)


def test_cli_control_sweep_on_the_simulator(cohort, tmp_path):
    from typer.testing import CliRunner

    from exohil.cli import app
    path = tmp_path / "c.h5"
    cohort.save(path)
    res = CliRunner().invoke(app, ["control", "sweep", "--plant", "sim", "--cohort", str(path),
                                   "--betas", "100", "--B", "0.0526", "--seconds", "3",
                                   "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout.strip().splitlines()[-1])
    (row,) = d["rows"]
    assert d["plant"] == "exohil.sim" and d["joints"] == ["knee_l", "knee_r"]
    assert row["beta"] == 100.0 and row["B_kgm2"] == pytest.approx(0.0526)
    # K_v follows B: 2 zeta sqrt(K B)
    assert row["K_v"] == pytest.approx(2 * 0.7 * np.sqrt(635.0 * 0.0526))
    assert row["nan_commands"] == 0 and row["transparent_tau_int_ratio"] > 1.0
