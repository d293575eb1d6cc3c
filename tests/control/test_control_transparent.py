"""The ImpedanceController's transparent mode (also its fallback on any fault) is the SEA
torque loop of the simulator's TransparentController: checked against that second
implementation on the same frames, and in closed loop on the simulator (where the feedforward
law, ``transparent_law="feedforward"``, oscillates against the torque limit)."""

import math

import numpy as np
import pytest

from exohil.control import ControllerParams
from exohil.dynamics import SEAParams
from exohil.errors import ParameterError
from tests._helpers import run_transparent_laws


def test_torque_loop_equals_the_baseline_controller():
    U1, U2, umax = run_transparent_laws()
    inside = np.abs(U2) < umax                         # the baseline does not clip
    assert inside.mean() > 0.8
    np.testing.assert_array_less(np.abs(U1), umax + 1e-12)
    rms = math.sqrt(np.mean(U2[inside] ** 2))
    assert rms > 1.0
    # the two differ only in where the exo model is evaluated (the controller's Kalman
    # angle/velocity vs the measured angle and the filtered difference): a missing or wrong
    # term (e.g. B qdd, D thetadot, the k_d loop) would differ by more than this
    err = np.abs(U1 - U2)[inside]
    assert np.median(err) < 0.005 * rms, (np.median(err), rms)
    assert np.max(err) < 0.05 * rms, (np.max(err), rms)


@pytest.mark.slow
def test_fault_fallback_is_transparent_on_the_simulator():
    """A real fault (one NaN knee reading) latches transparent mode; with the simulator
    preset's torque loop the wearer then feels less than a third of the motors-off drag and
    nothing at the torque limit; the feedforward law is worse than the motors off."""
    from exohil.data.cohort import generate_cohort
    from exohil.studies.control.simulated import fault_fallback
    ds = generate_cohort(1, 7, trials_per_task=1, cycles_per_trial=4)
    sea = SEAParams()
    r = fault_fallback(ds, 0, seconds=9.0, fault_at_s=3.0)
    a = r["after_fault"]
    assert r["transparent_law"] == "torque_loop" and a["faults"] == ["invalid_frame"]
    assert 2.99 <= r["fault_at_s"] < 3.01
    assert a["limit_share"] < 0.005
    assert a["cuff_rms_nm"] < r["motors_off"]["cuff_rms_nm"] / 3.0
    # the same law as the transparent baseline: the same felt torque within 10 %
    assert a["cuff_rms_nm"] == pytest.approx(r["transparent_baseline"]["cuff_rms_nm"], rel=0.1)
    p = ControllerParams.simulator(motor_damping=sea.damping_nms_per_rad,
                                   transparent_law="feedforward")
    ff = fault_fallback(ds, 0, seconds=9.0, fault_at_s=3.0, params=p)["after_fault"]
    assert ff["cuff_rms_nm"] > r["motors_off"]["cuff_rms_nm"] and ff["limit_share"] > 0.05


def test_cli_control_fallback(tmp_path):
    import json

    from typer.testing import CliRunner

    from exohil.cli import app
    from exohil.data.cohort import generate_cohort
    path = tmp_path / "c.h5"
    generate_cohort(1, 7, trials_per_task=1, cycles_per_trial=4).save(path)
    res = CliRunner().invoke(app, ["control", "fallback", "--cohort", str(path), "--seconds",
                                   "3", "--fault-at", "1.5", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["after_fault"]["faults"] == ["invalid_frame"]
    res = CliRunner().invoke(app, ["control", "fallback", "--cohort", str(path), "--seconds",
                                   "3", "--fault-at", "2.5"])
    assert res.exit_code != 0 and "fault_at_s" in res.output


def test_transparent_law_is_checked():
    with pytest.raises(ParameterError, match="transparent_law"):
        ControllerParams().replace(transparent_law="follow")
    with pytest.raises(ParameterError, match="transparent_omega_rad_s"):
        ControllerParams().replace(transparent_omega_rad_s=0.0)
