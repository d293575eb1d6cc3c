"""Simulated sessions: modes, metrics, determinism, conflict labels, MCAP logs, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from exohil.errors import DataError, ParameterError
from exohil.sim import SimConfig, SimulationLog, conflicts
from exohil.studies.session import simulate

pytest.importorskip("exohil.dynamics")
ALL = ("hip_l", "knee_l", "hip_r", "knee_r")


@pytest.fixture(scope="module")
def cohort():
    from exohil.data.cohort import generate_cohort
    return generate_cohort(1, 11, trials_per_task=2, cycles_per_trial=5)


@pytest.fixture(scope="module")
def cohort_file(cohort, tmp_path_factory):
    path = tmp_path_factory.mktemp("cohort") / "cohort.h5"
    cohort.save(path)
    return path


def test_transparent_far_below_motors_off_all_joints(cohort):
    tr = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=5, seed=1, actuated=ALL),
                  "transparent")
    off = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=5, seed=1, actuated=ALL),
                   "motors_off")
    assert tr.metrics["tau_e_rms_nm"] < 0.5 * off.metrics["tau_e_rms_nm"]
    # motors off, the actuators are passive: no net work on the leg over a step
    assert off.metrics["power_per_step_w"] < 0.05
    assert np.all(off.u == 0.0)


def test_transparent_below_motors_off_knees(cohort):
    tr = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=5, seed=1), "transparent")
    off = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=5, seed=1), "motors_off")
    assert tr.metrics["tau_e_rms_nm"] < 0.85 * off.metrics["tau_e_rms_nm"]
    assert np.all(tr.u[:, [0, 2]] == 0.0)  # hips unactuated


def test_noexo_is_the_wearer_alone(cohort):
    log = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=4, seed=1), "noexo")
    assert np.all(log.tau_spring == 0) and np.all(log.u == 0)
    np.testing.assert_array_equal(log.theta, log.q)
    # the wearer's feed-forward is its own inverse dynamics: it tracks its intent closely
    assert log.metrics["tracking_rmse_deg"] < 0.5
    # effort = wearer's active knee torque; extensor part negative (flexion positive)
    knee = list(log.joints).index("knee_l")
    tau = log.tau_wearer[:, knee]
    assert log.metrics["effort"]["knee_extensor_rms_nm"] > 0
    assert np.sqrt(np.mean(np.maximum(-tau, 0) ** 2)) == pytest.approx(
        log.metrics["effort"]["knee_extensor_rms_nm"], rel=0.25)


def test_determinism_with_a_seed(cohort):
    a = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=2, seed=5, conflict="tremor"),
                 "transparent")
    b = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=2, seed=5, conflict="tremor"),
                 "transparent")
    c = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=2, seed=6, conflict="tremor"),
                 "transparent")
    for name in ("q", "theta", "u", "tau_e", "q_meas", "stance_meas"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.conflicts == b.conflicts
    assert not np.array_equal(a.q_meas, c.q_meas)


@pytest.mark.parametrize("task", ["squat", "sit_to_stand", "stair_ascent"])
def test_other_tasks_run_with_support(cohort, task):
    log = simulate(cohort, SimConfig(wearer=0, task=task, seconds=3, seed=2), "transparent")
    assert np.all(np.isfinite(log.q))
    if task in ("squat", "sit_to_stand"):
        s = log.metrics["support_torque_nm"]
        assert s > 0
        np.testing.assert_allclose(log.stance, 1.0)
    else:
        assert log.metrics["support_torque_nm"] == 0.0
        assert log.heel_strike.any()


def test_support_torque_takes_over_part_of_the_extensor_effort(cohort):
    on = simulate(cohort, SimConfig(wearer=0, task="squat", seconds=7, seed=0, support=True),
                  "transparent")
    off = simulate(cohort, SimConfig(wearer=0, task="squat", seconds=7, seed=0, support=False),
                   "transparent")
    s = on.metrics["support_torque_nm"]
    assert s > 0 and off.metrics["support_torque_nm"] == 0
    knees = [1, 3]
    assert on.u[:, knees].mean() < off.u[:, knees].mean() - 0.5 * s  # extension = negative
    assert (on.metrics["effort"]["knee_extensor_rms_nm"]
            < off.metrics["effort"]["knee_extensor_rms_nm"] - 0.3 * s)


def test_bad_session_input(cohort):
    with pytest.raises(ParameterError, match="unknown conflict kind"):
        simulate(cohort, SimConfig(wearer=0, task="walking", seconds=1, conflict="sneeze"),
                 "transparent")
    with pytest.raises(ParameterError):
        simulate(cohort, SimConfig(wearer=0, task="walking", seconds=1), "nonsense-mode")
    with pytest.raises(DataError):
        simulate(cohort, SimConfig(wearer=3, task="walking", seconds=1), "transparent")
    with pytest.raises(ParameterError):
        simulate(cohort, SimConfig(wearer=0, task="walking", seconds=-1), "transparent")
    with pytest.raises(ParameterError, match="stable limit"):
        simulate(cohort, SimConfig(wearer=0, task="walking", seconds=1, dt=0.5, substeps=1),
                 "transparent")


@pytest.mark.slow
@pytest.mark.parametrize("group", ["asynchronisation", "imbalance", "holding"])
def test_every_conflict_group_gives_a_labelled_recording(cohort, group, tmp_path):
    seconds = 8.0
    log = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=seconds, seed=3,
                                     conflict=group, severity="high"),
                   "transparent")
    (c,) = log.conflicts
    assert c["group"] == ("imbalance" if group == "imbalance" else group)
    assert c["kind"] in conflicts.GROUPS[group]
    inside = (log.t > c["onset_s"] + 1e-3) & (log.t < c["end_s"] - 1e-3)
    assert np.all(log.conflict_kind[inside] == c["kind"])
    assert np.all(log.conflict_code[(log.t < c["onset_s"] - 1e-3)] == 0)
    path = tmp_path / "run.mcap"
    log.save_mcap(path)
    from exohil.sim import read_mcap
    back = read_mcap(path)
    assert back.conflicts == log.conflicts
    np.testing.assert_array_equal(back.conflict_code, log.conflict_code)
    np.testing.assert_allclose(back.q, log.q, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(back.tau_e, log.tau_e, rtol=1e-8, atol=1e-9)
    np.testing.assert_array_equal(back.heel_strike_meas, log.heel_strike_meas)
    assert back.meta["joints"] == list(log.joints)
    if group == "holding":
        # someone holding the robot back: the interaction torque rises during the hold
        rms_in = np.sqrt(np.mean(log.tau_e[inside][:, 1] ** 2))
        rms_out = np.sqrt(np.mean(log.tau_e[log.t < c["onset_s"]][:, 1] ** 2))
        assert rms_in > 1.5 * rms_out


def test_make_backend_drives_like_simulate(cohort):
    """The backend path and simulate() run the same physics: same seed, same controller
    kind -> the same trajectory."""
    from exohil.control import TransparentController
    from exohil.sim import make_backend
    be, traj, cf = make_backend(cohort, 0, "walking", seconds=3.0, seed=4, conflict="tremor")
    assert cf is not None and cf.kind == "tremor"
    ctrl = TransparentController(be.plant.sea, be.joints)
    u = np.zeros(len(be.joints))
    ctrl.reset(be.read())
    qs = []
    for _ in range(traj.q_h.shape[0]):
        ctrl.step(be.read(), 1e-3, u)
        be.write(u)
        qs.append(be.plant.state.q)
    log = simulate(cohort,
                   SimConfig(wearer=0, task="walking", seconds=3.0, seed=4, conflict="tremor"),
                   "transparent", controller=TransparentController(be.plant.sea, be.joints))
    np.testing.assert_allclose(np.array(qs), log.q, atol=1e-12)


def test_other_modes_forwarded_to_exohil_control(cohort):
    control = pytest.importorskip("exohil.control")
    if not hasattr(control, "build_controller"):
        pytest.skip("exohil.control.build_controller not available")
    log = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=1.5, seed=0), "normative")
    assert log.meta["mode"] == "normative"
    assert np.all(np.isfinite(log.u)) and np.any(log.u != 0)


def test_session_modes_and_config_objects(cohort):
    """The session's modes as a StrEnum and a tuple of strings; simulate takes a SimConfig
    and a ControlSetup, its mode decides whether the exo is worn."""
    from exohil.control import ControllerParams
    from exohil.studies.session import (
        CONTROL_MODELS,
        MODES,
        ControlSetup,
        SessionMode,
        TransparentVariant,
    )
    assert MODES == ("transparent", "motors_off", "noexo", "normative", "optimised",
                     "fixed_impedance")
    assert tuple(SessionMode) == MODES and CONTROL_MODELS == ("exo", "full")
    assert {v.value for v in TransparentVariant} == {"kalman", "difference"}
    cfg = SimConfig(wearer=0, task="walking", seconds=0.3, seed=0)
    log = simulate(cohort, cfg, SessionMode.NOEXO)     # exo taken off by the mode
    assert type(log.meta["mode"]) is str and log.meta["mode"] == "noexo"
    assert np.all(log.tau_spring == 0)
    with pytest.raises(ParameterError, match="config.exo is False.*Fix: mode='noexo'"):
        simulate(cohort, SimConfig(wearer=0, seconds=0.3, exo=False), "normative")
    with pytest.raises(ParameterError, match="config must be an exohil.sim.SimConfig"):
        simulate(cohort, 0, "walking")
    with pytest.raises(ParameterError, match="mode must be one of transparent, motors_off"):
        simulate(cohort, cfg, "sideways")
    with pytest.raises(ParameterError, match="control must be a ControlSetup"):
        simulate(cohort, cfg, "normative", control=ControllerParams())
    with pytest.raises(ParameterError, match="ControlSetup.model must be one of exo, full"):
        ControlSetup(model="wearer")
    with pytest.raises(ParameterError, match="ControlSetup.params must be"):
        ControlSetup(params={"beta": 1.0})
    with pytest.raises(ParameterError, match="heel_strike_delay_s"):
        ControlSetup(heel_strike_delay_s=-0.01)
    assert ControlSetup(heel_strike_delay_s=None).heel_strike_delay_s == 0.03
    a = simulate(cohort, cfg, "normative")
    b = simulate(cohort, cfg, SessionMode.NORMATIVE,
                 control=ControlSetup(params=ControllerParams.simulator(motor_damping=0.1)))
    np.testing.assert_array_equal(a.u, b.u)        # the default gains, spelled out
    assert a.metrics["control_model"] == "exo"


def test_mcap_channels_and_schema(cohort, tmp_path):
    from mcap.reader import make_reader
    log = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=0.3, seed=0), "transparent")
    path = tmp_path / "s.mcap"
    log.save_mcap(path)
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    topics = {ch.topic for ch in summary.channels.values()}
    assert set(log.channels()) | {"/exohil/meta"} == topics
    for sch in summary.schemas.values():
        assert sch.encoding == "jsonschema"
        json.loads(sch.data)
    counts = summary.statistics.channel_message_counts
    by_topic = {summary.channels[cid].topic: k for cid, k in counts.items()}
    assert by_topic["/exohil/state"] == log.t.size == 300
    from exohil.errors import FormatError
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(FormatError):
        SimulationLog.from_mcap(bad)


def test_cli_simulate_json_and_errors(cohort_file, tmp_path):
    from typer.testing import CliRunner

    from exohil.cli import app
    runner = CliRunner()
    out = tmp_path / "cli.mcap"
    res = runner.invoke(app, ["sim", "run", "--cohort", str(cohort_file), "--wearer", "0",
                              "--task", "walking", "--mode", "transparent", "--conflict",
                              "stop", "--severity", "low", "--seconds", "6", "--out",
                              str(out), "--json", "--seed", "2"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout.strip().splitlines()[-1])
    for key in ("realtime_factor", "tau_e_rms_nm", "effort", "power_per_step_w", "conflicts"):
        assert key in d
    assert d["conflicts"][0]["kind"] == "stop" and d["conflicts"][0]["severity"] == "low"
    assert d["effort"]["knee_extensor_rms_nm"] > 0
    assert out.is_file()
    res = runner.invoke(app, ["sim", "run", "--cohort", str(cohort_file), "--conflict", "sneeze",
                              "--seconds", "1", "--json"])
    assert res.exit_code == 2
    assert "unknown conflict kind" in res.output
    res = runner.invoke(app, ["sim", "run", "--cohort", str(cohort_file), "--task", "running",
                              "--seconds", "1"])
    assert res.exit_code == 2
    # --transparent names the law; the two laws give different transparent sessions
    tau = {}
    for law in ("kalman", "difference"):
        res = runner.invoke(app, ["sim", "run", "--cohort", str(cohort_file), "--seconds", "3",
                                  "--transparent", law, "--json"])
        assert res.exit_code == 0, res.output
        tau[law] = json.loads(res.stdout.strip().splitlines()[-1])["tau_int_rms_nm"]
    res = runner.invoke(app, ["sim", "run", "--cohort", str(cohort_file), "--seconds", "3",
                              "--json"])
    assert json.loads(res.stdout.strip().splitlines()[-1])["tau_int_rms_nm"] == tau["kalman"]
    assert tau["kalman"] != tau["difference"]
    res = runner.invoke(app, ["sim", "run", "--cohort", str(cohort_file), "--seconds", "1",
                              "--transparent", "moon"])
    assert res.exit_code == 2 and "transparent law must be one of" in res.output
