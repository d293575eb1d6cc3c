"""ControllerParams as named groups (exohil.control._params) and the closed sets as string
enums (exohil.control._choices): validation names the field, replace() routes a field to its
group and leaves the other groups untouched, the presets, the enums equal their values."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from exohil.control import (
    MODES,
    AccelEstimator,
    ControllerParams,
    DobGain,
    EstimatorParams,
    ImpedanceParams,
    Mode,
    ObserverParams,
    SafetyParams,
    SEALoopParams,
    TransparentLaw,
    TransparentParams,
    VelocityEstimator,
    build_controller,
    check_mode,
)
from exohil.errors import ParameterError
from exohil.studies.control.testbed import TwoLinkLeg


def test_field_names_are_unique_across_the_groups():
    p = ControllerParams()
    groups = [f.name for f in dataclasses.fields(p) if dataclasses.is_dataclass(getattr(p, f.name))]
    assert groups == ["impedance", "observer", "estimators", "sea_loop", "transparent", "safety"]
    n_fields = sum(len(dataclasses.fields(getattr(p, g))) for g in groups)
    names = ControllerParams.field_names()
    assert len(names) == n_fields + 1                  # + switch_s
    for name, group in names.items():
        assert hasattr(getattr(p, group) if group else p, name)


def test_groups_are_frozen():
    p = ControllerParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.observer.beta = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.observer = ObserverParams()


@pytest.mark.parametrize("make, match", [
    (lambda: ImpedanceParams(C_d=-1.0), r"ImpedanceParams\.C_d must be finite and > 0"),
    (lambda: ImpedanceParams(K_z=(1.0, np.nan)), r"ImpedanceParams\.K_z"),
    (lambda: ImpedanceParams(w_tau_s=-0.1), r"ImpedanceParams\.w_tau_s .*>= 0"),
    (lambda: ImpedanceParams(weight=2.0),
     r"ImpedanceParams\.weight must be an instance of WeightParams.*Fix"),
    (lambda: ObserverParams(beta=0.0), r"ObserverParams\.beta .*> 0"),
    (lambda: ObserverParams(dob_gain="magic"),
     r"ObserverParams\.dob_gain must be one of paper, per_joint, got 'magic'"),
    (lambda: ObserverParams(dob_jerk_psd=-1.0), r"ObserverParams\.dob_jerk_psd .*or None"),
    (lambda: EstimatorParams(latency_s=0.06),
     r"EstimatorParams\.latency_s must be in \[0, 0\.05\)"),
    (lambda: EstimatorParams(encoder_lines=0), r"EstimatorParams\.encoder_lines"),
    (lambda: EstimatorParams(velocity_estimator="magic"),
     r"EstimatorParams\.velocity_estimator must be one of kinematic, sea_model"),
    (lambda: EstimatorParams(sea_delay_ticks=51), r"EstimatorParams\.sea_delay_ticks"),
    (lambda: SEALoopParams(K_v=-1.0), r"SEALoopParams\.K_v .*>= 0"),
    (lambda: SEALoopParams(zeta_bl=0.0), r"SEALoopParams\.zeta_bl"),
    (lambda: TransparentParams(transparent_law="follow"),
     r"TransparentParams\.transparent_law must be one of feedforward, torque_loop"),
    (lambda: TransparentParams(transparent_accel_estimator="magic"),
     r"transparent_accel_estimator must be one of difference, kalman"),
    (lambda: TransparentParams(transparent_torque_rate_cutoff_hz=0.0),
     r"transparent_torque_rate_cutoff_hz .*> 0 or None"),
    (lambda: SafetyParams(speed_limit_factor=0.0), r"SafetyParams\.speed_limit_factor"),
    (lambda: ControllerParams(switch_s=-1.0), r"ControllerParams\.switch_s"),
    (lambda: ControllerParams(observer=5),
     r"ControllerParams\.observer must be an instance of ObserverParams"),
    (lambda: ControllerParams(observer={"K_z": 1.0}),
     r"\['K_z'\] are not fields of ObserverParams"),
])
def test_validation_names_the_field(make, match):
    with pytest.raises(ParameterError, match=match):
        make()


def test_replace_routes_a_field_to_its_group_and_keeps_the_others():
    p = ControllerParams.simulator()
    q = p.replace(beta=200.0)
    assert q.observer.beta == 200.0 and p.observer.beta == 100.0
    assert q.observer.dob_gain == p.observer.dob_gain
    for g in ("impedance", "estimators", "sea_loop", "transparent", "safety"):
        assert getattr(q, g) is getattr(p, g)
    assert q == p.replace(observer={"beta": 200.0})
    assert q == p.replace(observer=dataclasses.replace(p.observer, beta=200.0))
    assert p.replace() is p
    # a group given whole replaces the preset's group; a field named beside it applies on top
    r = p.replace(safety=SafetyParams(), stale_timeout_s=0.02)
    assert r.safety == SafetyParams(stale_timeout_s=0.02)
    assert p.safety.speed_limit_factor == 1.25 and r.safety.speed_limit_factor == 1.0
    assert p.replace(switch_s=0.0).switch_s == 0.0
    # a mapping in the constructor builds the group
    assert ControllerParams(observer={"beta": 100.0}).observer == ObserverParams(beta=100.0)


def test_replace_refuses_unknown_names_and_misplaced_fields():
    p = ControllerParams()
    with pytest.raises(ParameterError, match=r"unknown controller parameter\(s\) \['gamma'\].*"
                                             r"observer: beta, dob_gain"):
        p.replace(gamma=1.0)
    with pytest.raises(ParameterError, match=r"not fields of ObserverParams"):
        p.replace(observer={"K_z": 1.0})
    with pytest.raises(ParameterError, match=r"EstimatorParams\.latency_s"):
        p.replace(latency_s=-1.0)
    with pytest.raises(ParameterError, match="unknown controller parameter"):
        build_controller("transparent", TwoLinkLeg(), None, gamma=1.0)


def test_presets():
    s = ControllerParams.simulator()
    assert (s.impedance.K_z, s.observer.beta, s.estimators.latency_s) == (18.0, 100.0, 1.5e-3)
    assert s.impedance.scale_K_z_with_w and s.impedance.scale_k_g_with_w
    assert not s.impedance.qdd_r_rate_term
    assert s.transparent.transparent_law == TransparentLaw.TORQUE_LOOP
    assert s.transparent.transparent_accel_estimator == AccelEstimator.KALMAN
    assert s.transparent.transparent_accel_cutoff_hz == 50.0
    assert s.transparent.transparent_torque_rate_cutoff_hz == 100.0
    assert s.safety.speed_limit_factor == 1.25
    # a change keeps the rest of the preset
    t = ControllerParams.simulator(transparent_law="feedforward", motor_damping=0.1)
    assert t.transparent.transparent_accel_estimator == "kalman"
    assert t.sea_loop.motor_damping == 0.1 and t.impedance.K_z == 18.0
    p = ControllerParams.paper()
    assert p.sea_loop.K_v == 1e-3 and p.impedance.phi_z == 0.0
    assert ControllerParams.paper(K_v=None).sea_loop.K_v is None


def test_enums_equal_their_values_and_the_tuples():
    assert MODES == ("transparent", "normative", "optimised", "fixed_impedance")
    assert tuple(Mode) == MODES and all(isinstance(m, str) for m in MODES)
    assert Mode.NORMATIVE == "normative" and f"{Mode.FIXED_IMPEDANCE}" == "fixed_impedance"
    assert check_mode("optimised") is Mode.OPTIMISED
    with pytest.raises(ParameterError, match="control mode must be one of transparent, "
                                             "normative, optimised, fixed_impedance, got 'x'"):
        check_mode("x")
    assert ObserverParams(dob_gain="per_joint") == ObserverParams(dob_gain=DobGain.PER_JOINT)
    assert ObserverParams(dob_gain="per_joint").dob_gain is DobGain.PER_JOINT
    assert EstimatorParams().velocity_estimator is VelocityEstimator.KINEMATIC
    assert {m.value for m in TransparentLaw} == {"feedforward", "torque_loop"}


def test_controller_takes_a_mode_or_its_string():
    dyn = TwoLinkLeg()
    ref = np.array([0.2, 0.4])
    a = build_controller("normative", dyn, None, reference=ref)
    b = build_controller(Mode.NORMATIVE, dyn, None, reference=ref)
    assert a.mode is Mode.NORMATIVE and b.mode == "normative"
    a.set_mode("transparent")
    assert a.mode is Mode.TRANSPARENT
    with pytest.raises(ParameterError, match="control mode must be one of"):
        a.set_mode("sideways")
