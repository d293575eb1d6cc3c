"""Bovi 2011 reference (packaged file, conversion tool) and squat / sit-to-stand templates."""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys

import numpy as np
import pytest

from exohil.data.reference import (
    BOVI_TASKS,
    load_bovi,
    movement_template,
    reference_curve,
    squat_sts_templates,
)
from exohil.errors import DataError, UnknownTaskError
from tests._helpers import REPO, SHARED

XLS = SHARED / "data" / "bovi2011" / "mmc3.xls"
SHIPPED = REPO / "src" / "exohil" / "resources" / "bovi2011_adult.json"


def _need_xls():
    if not XLS.is_file():
        pytest.skip("../shared/data/bovi2011/mmc3.xls is absent (reference data unavailable)")
    for mod in ("pandas", "xlrd"):
        if importlib.util.find_spec(mod) is None:
            pytest.skip(f"{mod} is not installed (dev extra)")


def test_shapes_and_tasks():
    ref = load_bovi()
    assert load_bovi() is ref  # cached
    for task in BOVI_TASKS + ("walking_xs", "walking_l"):
        for joint in ("hip", "knee", "pelvis_tilt"):
            mean, sd = ref.angles_deg[task][joint]
            assert mean.shape == (101,) and sd.shape == (101,)
            assert np.all(sd > 0)
            assert not mean.flags.writeable
        for joint in ("hip", "knee"):
            mean, sd = ref.moments_nm_per_kg[task][joint]
            assert mean.shape == (101,) and np.all(sd >= 0)


def test_known_values_of_adult_natural_walking():
    ref = load_bovi()
    # Adult knee in natural walking: swing peak near 62 deg around 70-75 %, stance peak ~19 deg.
    knee = ref.angles_deg["walking"]["knee"][0]
    assert 55 < knee.max() < 70 and 65 <= int(np.argmax(knee)) <= 78
    assert 14 < knee[10:25].max() < 24
    hip = ref.angles_deg["walking"]["hip"][0]
    assert -12 < hip.min() < -4 and 45 <= int(np.argmin(hip)) <= 58
    # Adult (not Young) parameters: cadence 109.8 steps/min, stride length 1.33 m
    c_mean, c_sd = ref.parameters["walking"]["cadence_steps_per_min"]
    assert c_mean == pytest.approx(109.796415, abs=1e-6)
    assert c_sd == pytest.approx(9.071953, abs=1e-6)
    assert ref.n["walking"]["cadence_steps_per_min"] == 124
    assert ref.parameters["walking"]["stride_length_m"][0] == pytest.approx(1.325606, abs=1e-6)
    # events: foot off 63 % of the cycle, contralateral strike ~50.7 %
    assert ref.events["walking"]["foot_off_pct"][0] == pytest.approx(63.170147)
    assert ref.events["walking"]["contralateral_foot_strike_pct"][0] == pytest.approx(50.69, 1e-3)


def test_derived_speed_is_consistent_with_height_normalised_speed():
    # speed_m_per_s is derived as stride length x cadence / 120; Bovi also reports speed
    # normalised to body height (%BH/s). Their ratio is an implied body height: it must be an
    # adult one. Independent check of the derivation.
    # Only for level walking: on stairs Bovi's height-normalised speed is not stride length /
    # stride time (27.6 %BH/s vs 26.3 %BH / 1.67 s); the docstring of BoviReference says so.
    ref = load_bovi()
    for task in ("walking", "walking_xs", "walking_s", "walking_m", "walking_l"):
        v, _ = ref.parameters[task]["speed_m_per_s"]
        v_bh, _ = ref.parameters[task]["speed_pct_height_per_s"]
        height = v / (v_bh / 100.0)
        assert 1.55 < height < 1.85, (task, height)


def test_moment_sign_is_extension_positive():
    ref = load_bovi()
    # Early stance of walking: hip and knee extensor moments act (loading response).
    hip = ref.moments_nm_per_kg["walking"]["hip"][0]
    knee = ref.moments_nm_per_kg["walking"]["knee"][0]
    assert hip[5:15].mean() > 0.2
    assert knee[8:20].mean() > 0.2
    # Late stance of walking: the hip moment is flexor (negative in this convention).
    assert hip[45:55].mean() < -0.3


def test_unknown_task_and_joint():
    ref = load_bovi()
    with pytest.raises(UnknownTaskError):
        ref.angle_deg("running", "knee")
    with pytest.raises(DataError):
        ref.angle_deg("walking", "elbow")
    with pytest.raises(UnknownTaskError):
        reference_curve("running", "knee")
    with pytest.raises(UnknownTaskError):
        movement_template("walking")


def test_templates_follow_their_key_numbers():
    tpls = squat_sts_templates()
    for task in ("squat", "sit_to_stand"):
        tpl = tpls[task]["template"]
        assert tpl.sources  # every template cites its sources
        for i, joint in enumerate(("hip", "knee")):
            mean, sd = tpls[task][joint]
            assert mean.shape == (101,) and np.all(sd > 0)
            assert mean[0] == pytest.approx(tpl.start_deg[i], abs=1e-9)
            assert mean[-1] == pytest.approx(tpl.end_deg[i], abs=1e-9)
            assert mean.max() == pytest.approx(max(tpl.peak_deg[i], tpl.start_deg[i]), abs=0.5)
            assert sd.max() == pytest.approx(tpl.peak_sd_deg[i], abs=0.5)
            assert np.max(np.abs(np.diff(mean))) < 5.0  # smooth: < 5 deg per 1 %
    # sit-to-stand: hip flexes (trunk lean) before extending; knee only extends
    hip = tpls["sit_to_stand"]["hip"][0]
    knee = tpls["sit_to_stand"]["knee"][0]
    assert hip.max() > hip[0] + 10
    assert np.all(np.diff(knee) <= 1e-9)


def test_conversion_tool_reproduces_shipped_file(tmp_path):
    _need_xls()
    r = subprocess.run([sys.executable, str(REPO / "tools" / "convert_bovi.py"), str(XLS),
                        str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "bovi2011_adult.json").read_bytes() == SHIPPED.read_bytes()


def test_shipped_curves_match_the_xls_read_independently():
    _need_xls()
    import warnings

    import pandas as pd

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sheet = pd.read_excel(XLS, sheet_name="Joint Rotations", header=None, engine="xlrd")
    names = sheet.iloc[:, 0].ffill()
    block = sheet[names == "Knee Flex/Extension"]
    # Adult block: 'Adult' in row 0; tasks in row 1; 3 columns per task (mean-SD, mean, mean+SD)
    adult = int(np.where(sheet.iloc[0].astype(str).str.strip() == "Adult")[0][0])
    row1 = sheet.iloc[1].astype(str).str.strip().tolist()
    col = next(c for c in range(adult, sheet.shape[1]) if row1[c] == "Ascending")
    lo = block.iloc[:, col].astype(float).to_numpy()
    mean = block.iloc[:, col + 1].astype(float).to_numpy()
    hi = block.iloc[:, col + 2].astype(float).to_numpy()
    m, s = load_bovi().angles_deg["stair_ascent"]["knee"]
    np.testing.assert_allclose(m, mean, atol=1e-6)
    np.testing.assert_allclose(s, (hi - lo) / 2, atol=1e-6)
    assert math.isclose(float(np.mean(hi - mean)), float(np.mean(mean - lo)), rel_tol=1e-6)
