"""``exohil dmp encode``: JSON contract, rhythmic and discrete, errors (CSV written here)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from exohil.cli import app
from exohil.primitives import DiscreteDMP, RhythmicDMP


def _write_csv(path, t, cols: dict):
    names = list(cols)
    with open(path, "w") as f:
        f.write("time," + ",".join(names) + "\n")
        for i in range(len(t)):
            f.write(f"{t[i]:.6f}," + ",".join(f"{cols[n][i]:.6f}" for n in names) + "\n")


def _gait_cycle_deg(n=121, period=1.1):
    t = np.linspace(0.0, period, n)
    ph = 2 * math.pi * t / period
    hip = 15 + 22 * np.cos(ph) + 3 * np.sin(2 * ph)
    knee = 30 - 25 * np.cos(ph + 0.7) + 12 * np.sin(2 * ph + 0.3) - 4 * np.cos(3 * ph)
    return t, {"hip_l": hip, "knee_l": knee}


def _run(args):
    res = CliRunner().invoke(app, args)
    return res, res.stdout


def test_encode_rhythmic_json(tmp_path):
    t, cols = _gait_cycle_deg()
    path = tmp_path / "cycle.csv"
    _write_csv(path, t, cols)
    res, out = _run(["dmp", "encode", str(path), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(out.strip().splitlines()[-1])
    assert data["kind"] == "rhythmic" and data["kernels"] == 20
    assert set(data["columns"]) == {"hip_l", "knee_l"}
    for name, c in data["columns"].items():
        assert len(c["weights"]) == 20
        assert 0.0 <= c["rmse_deg"] < 0.5
        # independent check: the reported weights reproduce the column
        dmp = RhythmicDMP(1).set_weights(np.array([c["weights"]]))
        pred = np.degrees(dmp.evaluate(2 * math.pi * t / t[-1])[:, 0])
        rmse = np.sqrt(np.mean((pred - cols[name]) ** 2))
        assert rmse == pytest.approx(c["rmse_deg"], rel=1e-3, abs=1e-3)


def test_encode_columns_and_kernels(tmp_path):
    t, cols = _gait_cycle_deg()
    path = tmp_path / "cycle.csv"
    _write_csv(path, t, cols)
    res, out = _run(["dmp", "encode", str(path), "--columns", "knee_l", "--kernels", "12",
                     "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(out.strip().splitlines()[-1])
    assert list(data["columns"]) == ["knee_l"] and data["kernels"] == 12
    assert len(data["columns"]["knee_l"]["weights"]) == 12


def test_encode_discrete(tmp_path):
    t = np.linspace(0.0, 2.0, 201)
    s = t / 2.0
    mj = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    cols = {"hip_l": 90 - 85 * mj, "knee_l": 95 - 90 * mj}
    path = tmp_path / "sts.csv"
    _write_csv(path, t, cols)
    res, out = _run(["dmp", "encode", str(path), "--discrete", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(out.strip().splitlines()[-1])
    assert data["kind"] == "discrete" and data["kernels"] == 15
    for name, c in data["columns"].items():
        assert c["rmse_deg"] < 1.0
        assert c["y0_rad"] == pytest.approx(math.radians(cols[name][0]), abs=1e-6)
        assert c["g_rad"] == pytest.approx(math.radians(cols[name][-1]), abs=1e-6)
    dmp = DiscreteDMP(1)
    v = data["columns"]["knee_l"]
    dmp.from_params_vector(np.array(v["weights"] + [v["y0_rad"], v["g_rad"]]))
    assert np.degrees(dmp.trajectory(2)[:, 0]) == pytest.approx([95.0, 5.0], abs=0.05)


def test_encode_human_output_goes_to_stderr(tmp_path):
    t, cols = _gait_cycle_deg()
    path = tmp_path / "cycle.csv"
    _write_csv(path, t, cols)
    res = CliRunner().invoke(app, ["dmp", "encode", str(path)])
    assert res.exit_code == 0
    assert res.stdout == ""
    assert "RMSE" in res.stderr


def test_encode_errors(tmp_path):
    t, cols = _gait_cycle_deg()
    path = tmp_path / "cycle.csv"
    _write_csv(path, t, cols)
    res, _ = _run(["dmp", "encode", str(path), "--columns", "ankle_l", "--json"])
    assert res.exit_code == 2 and "ankle_l" in res.stderr
    res, _ = _run(["dmp", "encode", str(path), "--kernels", "1", "--json"])
    assert res.exit_code == 2 and ">= 2" in res.stderr
    res, _ = _run(["dmp", "encode", str(tmp_path / "missing.csv"), "--json"])
    assert res.exit_code == 2
    # a "cycle" whose ends are 20 deg apart is refused with the gap in the message
    t2 = np.linspace(0, 1, 101)
    _write_csv(tmp_path / "open.csv", t2,
               {"knee_l": 10 + 20 * t2, "hip_l": 10 + 5 * np.sin(2 * np.pi * t2)})
    res, _ = _run(["dmp", "encode", str(tmp_path / "open.csv"), "--json"])
    assert res.exit_code == 2 and "20.00 deg" in res.stderr
