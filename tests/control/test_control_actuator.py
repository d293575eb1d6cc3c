"""Named actuator classes (exohil.dynamics.sea) and the gains derived from the actuator
(ControllerParams.for_actuator), incl. the closed loop of the gear-70 class on the simulator
(the preset's fixed gains oscillate, the derived ones do not) and the CLI flags."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from exohil.control import ControllerParams
from exohil.dynamics import SEAParams
from exohil.dynamics.sea import ACTUATOR_CLASSES, DEFAULT_ACTUATOR, actuator_class
from exohil.errors import ParameterError

torch.set_num_threads(1)

B0 = 0.0526          # the default class, (3.33e-6 + 1.93e-6) * 100^2


@pytest.fixture(scope="module")
def cohort():
    from exohil.data.cohort import generate_cohort
    return generate_cohort(1, 7, trials_per_task=2, cycles_per_trial=5)


# ------------------------------------------------------------------ actuator classes
def test_default_class_is_the_default_object():
    assert actuator_class("gear100") == SEAParams()
    assert set(ACTUATOR_CLASSES) == {"gear100", "gear70", "gear50", "gear70-30nm"}


@pytest.mark.parametrize("name,ratio,torque", [("gear70", 70, 21.0), ("gear50", 50, 15.0),
                                               ("gear70-30nm", 70, 30.0)])
def test_classes_follow_the_gear_ratio(name, ratio, torque):
    s = actuator_class(name)
    # closed forms from the catalogue figures, written out independently of from_actuator
    assert s.inertia_kgm2 == pytest.approx((3.33e-6 + 1.93e-6) * ratio ** 2, rel=1e-12)
    assert s.torque_limit_nm == pytest.approx(torque, rel=1e-12)
    assert s.speed_limit_rad_s == pytest.approx(8500 * 2 * math.pi / 60 / ratio, rel=1e-12)
    assert s.gear_ratio == ratio
    assert s.stiffness_nm_per_rad == 635.0
    assert s.damping_nms_per_rad == DEFAULT_ACTUATOR["damping_nms_per_rad"]
    # the SEA mode rises as the ratio falls: sqrt(K/B) ~ 1/N
    assert math.sqrt(635.0 / s.B) == pytest.approx(math.sqrt(635.0 / B0) * 100 / ratio,
                                                   rel=1e-9)


def test_unknown_class_raises():
    with pytest.raises(ParameterError, match="gear70"):
        actuator_class("gear80")
    with pytest.raises(ParameterError):
        actuator_class(None)


# ------------------------------------------------------------------ derived gains
def test_for_actuator_is_exactly_the_preset_for_the_default_class():
    sea = SEAParams()
    assert ControllerParams.for_actuator(sea) == ControllerParams.simulator(
        motor_damping=sea.damping_nms_per_rad)
    base = ControllerParams().replace(K_z=(20.0, 25.0), beta=70.0)
    assert ControllerParams.for_actuator(sea, base) is base


@pytest.mark.parametrize("name", ["gear70", "gear50"])
def test_for_actuator_rule_closed_form(name):
    sea = actuator_class(name)
    p = ControllerParams.for_actuator(sea)
    B = sea.B
    # K_z proportional to B (K_z / B kept at the default class's 18 / B0)
    assert p.impedance.K_z / B == pytest.approx(18.0 / B0, rel=1e-12)
    # Kalman bandwidth ~ psd^(1/6) moved with the SEA mode sqrt(K/B)
    assert (p.estimators.deflection_jerk_psd / 1e4) ** (1 / 6) == pytest.approx(
        math.sqrt(B0 / B), rel=1e-12)
    # K_v follows B through kv_vector: 2 zeta sqrt(K B)
    from exohil.control import sea_spec
    assert p.sea_loop.kv_vector(sea_spec(sea, 2)) == pytest.approx(
        [2 * 0.7 * math.sqrt(635.0 * B)] * 2, rel=1e-12)
    # everything else is the preset's
    ref = ControllerParams.simulator(motor_damping=0.1)
    assert p.replace(K_z=ref.impedance.K_z, deflection_jerk_psd=1e4) == ref


def test_for_actuator_per_joint_and_bad_inputs():
    sea = actuator_class("gear50")
    p = ControllerParams.for_actuator(sea, ControllerParams().replace(K_z=(10.0, 20.0)))
    assert p.impedance.K_z == pytest.approx((10.0 * sea.B / B0, 20.0 * sea.B / B0), rel=1e-12)
    with pytest.raises(ParameterError):
        ControllerParams.for_actuator(sea, reference_inertia_kgm2=-1.0)
    with pytest.raises(ParameterError):
        ControllerParams.for_actuator(None)
    with pytest.raises(ParameterError):
        ControllerParams.for_actuator([SEAParams(), sea])      # two different B


# ------------------------------------------------------------------ closed loop
def _hf_rms(log, f_lo=25.0):
    from scipy import signal
    k = log.t >= log.t[0] + 1.0
    f, P = signal.welch(log.tau_spring[k][:, [1, 3]], fs=1000.0, nperseg=1024, axis=0)
    hi = f >= f_lo
    return float(np.sqrt(np.mean(np.sum(P[hi], axis=0)) * (f[1] - f[0])))


def test_gear70_oscillates_with_the_preset_and_not_with_derived_gains(cohort):
    from exohil.sim import SimConfig
    from exohil.studies.session import ControlSetup, simulate
    sea = actuator_class("gear70")
    runs = {}
    for name, p in (("preset", ControllerParams.simulator(motor_damping=0.1)),
                    ("derived", ControllerParams.for_actuator(sea))):
        runs[name] = simulate(cohort,
                              SimConfig(wearer=0, task="walking", seconds=4.0, seed=0, sea=sea),
                              "normative", control=ControlSetup(params=p))
    hf = {k: _hf_rms(v) for k, v in runs.items()}
    sat = {k: v.metrics["saturated_ticks"] for k, v in runs.items()}
    assert runs["derived"].metrics["nan_commands"] == 0
    assert hf["preset"] > 3.0 * hf["derived"], hf          # the 35-60 Hz limit cycle
    assert sat["preset"] > 10 * max(sat["derived"], 1), sat
    # the default class's derived gains are the preset: same run, same numbers
    d0 = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=2.5, seed=0, sea=SEAParams()),
                  "normative",
                  control=ControlSetup(params=ControllerParams.for_actuator(SEAParams())))
    p0 = simulate(cohort, SimConfig(wearer=0, task="walking", seconds=2.5, seed=0, sea=SEAParams()),
                  "normative")
    np.testing.assert_array_equal(d0.u, p0.u)


def test_cli_control_sweep_actuator(cohort, tmp_path):
    from typer.testing import CliRunner

    from exohil.cli import app
    path = tmp_path / "c.h5"
    cohort.save(path)
    res = CliRunner().invoke(app, ["control", "sweep", "--plant", "sim", "--cohort", str(path),
                                   "--betas", "100", "--actuator", "gear70", "--seconds", "3",
                                   "--json"])
    assert res.exit_code == 0, res.output
    (row,) = json.loads(res.stdout.strip().splitlines()[-1])["rows"]
    sea = actuator_class("gear70")
    assert row["actuator"] == "gear70" and row["B_kgm2"] == pytest.approx(sea.B)
    assert row["K_z"] == pytest.approx(ControllerParams.for_actuator(sea).impedance.K_z)
    assert row["torque_limit_nm"] == pytest.approx(21.0)
    tr = row["transparency"]
    assert row["transparent_tau_int_ratio"] == pytest.approx(
        tr["motors_off"]["tau_int_rms_nm"] / tr["transparent"]["tau_int_rms_nm"])
    bad = CliRunner().invoke(app, ["control", "sweep", "--plant", "sim", "--cohort",
                                   str(path), "--betas", "100", "--actuator", "gear80",
                                   "--seconds", "3"])
    assert bad.exit_code != 0
    testbed = CliRunner().invoke(app, ["control", "sweep", "--plant", "testbed", "--actuator",
                                       "gear70", "--seconds", "1"])
    assert testbed.exit_code != 0 and "--plant sim" in testbed.output


def test_diagnose_actuator_keys(monkeypatch):
    """The diagnosis's actuator keys (DiagnoseConfig -> diagnose_setup) and that the command
    hands the same actuator, gains and sensors to the residual diagnosis and the hold."""
    from typer.testing import CliRunner

    from exohil.cli import app
    from exohil.studies.control import diagnose
    from exohil.studies.control.diagnose import DiagnoseConfig, diagnose_setup

    sea, p, sensors = diagnose_setup(DiagnoseConfig(actuator="gear50"))
    assert sea == actuator_class("gear50") and sensors is None
    assert p == ControllerParams.for_actuator(actuator_class("gear50"))
    sea, p, _ = diagnose_setup(DiagnoseConfig(actuator="gear50", gains="preset"))
    assert p == ControllerParams.simulator(motor_damping=0.1)
    sea, p, _ = diagnose_setup(DiagnoseConfig(B_kgm2=0.02))     # B alone: the preset
    assert p == ControllerParams.simulator(motor_damping=0.1) and sea.B == 0.02
    seen = {}
    metrics = {"impedance_residual_ratio": 0.2, "dob_error_ratio": 0.05, "w_min": 0.9,
               "saturated_ticks": 0, "faults": []}

    def fake(dataset=None, wearer=0, **kw):
        seen.update(kw, dataset=dataset, wearer=wearer)
        return {"metrics": metrics}
    monkeypatch.setattr(diagnose, "residual_diagnosis", fake)
    monkeypatch.setattr(diagnose, "format_diagnosis", lambda d: "table")
    r = CliRunner().invoke(app, ["control", "diagnose", "--set", "actuator=gear50", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout) == {"metrics": metrics}           # one JSON object
    assert "table" in r.stderr
    assert seen["sea"] == actuator_class("gear50")
    assert seen["dataset"] is None and seen["wearer"] == 0     # the default cohort, wearer 0
    assert seen["params"] == ControllerParams.for_actuator(actuator_class("gear50"))
    import exohil.studies.control.simulated as ss  # --hold-w runs the same actuator
    held = {}

    def fake_hold(dataset, w, wearer=0, **kw):
        held.update(kw, w=w, wearer=wearer)
        return {"w_hold_target": w, "w_mean_hold": w, "hold_s": [8.0, 10.5],
                "z_rms_normal": 0.1, "z_rms_hold": 0.2, "z_rms_after": 0.1,
                "saturated_ticks": 0, "faults": []}
    monkeypatch.setattr(ss, "sim_hold_at_weight", fake_hold)
    monkeypatch.setattr(ss, "default_cohort", lambda: None)
    r = CliRunner().invoke(app, ["control", "diagnose", "--set", "actuator=gear70",
                                 "--hold-w", "0.6", "--json"])
    assert r.exit_code == 0, r.output
    assert held["sea"] == actuator_class("gear70") and held["w"] == 0.6
    assert held["params"] == ControllerParams.for_actuator(actuator_class("gear70"))
    assert held["sensor_params"] is None and "seconds" not in held    # its own 16 s
    r = CliRunner().invoke(app, ["control", "diagnose", "--hold-w", "0.6", "--config",
                                 "encoder-8192", "--seconds", "9", "--json"])
    assert r.exit_code == 0, r.output
    assert held["sensor_params"].encoder_lines == 8192
    assert held["params"].estimators.encoder_lines == 8192 and held["seconds"] == 9.0
