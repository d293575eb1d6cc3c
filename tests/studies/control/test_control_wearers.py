"""Per-wearer closed-loop ratios (`exohil control wearers`): rows agree with the single-run
studies, the summary counts agree with the rows, bad indices are refused."""

import json

import numpy as np
import pytest

from exohil.data.cohort import generate_cohort
from exohil.errors import ParameterError
from exohil.studies.control.simulated import closed_loop, per_wearer, transparency


@pytest.fixture(scope="module")
def cohort():
    return generate_cohort(2, 3, trials_per_task=1, cycles_per_trial=4)


def test_per_wearer_rows_and_summary(cohort):
    res = per_wearer(cohort, [1, 0], seconds=3.0)
    assert [r["wearer"] for r in res["rows"]] == [1, 0]
    assert [r["wearer_id"] for r in res["rows"]] == [cohort.wearers[1].wearer_id,
                                                     cohort.wearers[0].wearer_id]
    r1 = res["rows"][0]
    # the same runs as the single-run studies (seeded: identical numbers)
    tr = transparency(cohort, 1, seconds=3.0)
    assert r1["transparent_tau_int_ratio"] == tr["tau_int_ratio"]
    m = closed_loop(cohort, 1, seconds=3.0)
    assert r1["impedance_residual_ratio"] == m["impedance_residual_ratio"]
    assert r1["nan_commands"] == 0
    s = res["summary"]["transparent_tau_int_ratio"]
    v = np.array([r["transparent_tau_int_ratio"] for r in res["rows"]])
    assert s["n"] == 2 and s["n_met"] == int(np.sum(v >= 5.0))
    assert s["min"] <= s["median"] <= s["max"] and s["median"] == pytest.approx(np.median(v))
    s = res["summary"]["impedance_residual_ratio"]
    v = np.array([r["impedance_residual_ratio"] for r in res["rows"]])
    assert s["n_met"] == int(np.sum(v <= 0.20))


def test_per_wearer_bad_input(cohort):
    with pytest.raises(ParameterError, match="outside 0..1"):
        per_wearer(cohort, [2], seconds=1.0)
    with pytest.raises(ParameterError, match="at least one"):
        per_wearer(cohort, [], seconds=1.0)


def test_cli_control_wearers(tmp_path, cohort):
    from typer.testing import CliRunner

    from exohil.cli import app
    path = tmp_path / "c.h5"
    cohort.save(path)
    res = CliRunner().invoke(app, ["control", "wearers", "--cohort", str(path), "--wearers",
                                   "0", "--seconds", "2", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert [r["wearer"] for r in out["rows"]] == [0]
    assert set(out["summary"]) == {"impedance_residual_ratio", "dob_error_ratio",
                                   "transparent_tau_int_ratio", "transparent_tau_e_ratio"}
