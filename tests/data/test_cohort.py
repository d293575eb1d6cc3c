"""Virtual cohort: attributes, events, continuity, cross-task ties, null cohort, statistics,
determinism, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from exohil.data import Dataset
from exohil.data.cohort import (
    CohortParams,
    generate_cohort,
    generate_null_cohort,
    periodic_closure,
    task_reference,
    variance_split,
)
from exohil.data.reference import load_bovi
from exohil.data.stats import cohort_stats
from exohil.errors import ParameterError, UnknownTaskError


@pytest.fixture(scope="module")
def cohort10():
    return generate_cohort(10, 0)


# --- model pieces ---------------------------------------------------------------------------

@pytest.mark.parametrize("task", ["walking", "stair_ascent", "stair_descent"])
@pytest.mark.parametrize("joint", ["hip", "knee"])
def test_periodic_closure_closes_value_and_slope_and_leaves_the_rest(task, joint):
    m = load_bovi().angles_deg[task][joint][0]
    q = periodic_closure(m, 88.0)
    assert q[-1] == q[0]
    np.testing.assert_array_equal(q[:89], m[:89])

    def wrap_d2(x):  # second difference across the cycle boundary
        return abs(x[1] - 2 * x[0] + x[-2])

    interior = np.abs(np.diff(q, 2)).max()
    # as smooth across the boundary as inside the cycle (the raw stair curves jump)
    assert wrap_d2(q) <= interior
    if task == "stair_ascent":
        assert abs(m[0] - m[-1]) > 40 and wrap_d2(m) > 10 * interior


@pytest.mark.parametrize("task", ["walking", "stair_ascent", "stair_descent", "squat",
                                  "sit_to_stand"])
def test_variance_split_adds_up_to_the_reference_variance(task):
    ref = task_reference(task)
    L, r = variance_split(ref)
    total = sum(a ** 2 for a in L.values()) + r
    np.testing.assert_allclose(total, ref.sd_deg ** 2, rtol=1e-12)
    assert np.all(r >= (1 - CohortParams().max_structured_share) * ref.sd_deg ** 2 - 1e-9)


# --- bad input ------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [0, -3, 2.5, True])
def test_bad_subject_counts(n):
    with pytest.raises(ParameterError):
        generate_cohort(n, 0)


def test_bad_arguments():
    with pytest.raises(UnknownTaskError):
        generate_cohort(2, 0, tasks=("walking", "running"))
    with pytest.raises(ParameterError):
        generate_cohort(2, -1)
    with pytest.raises(ParameterError):
        generate_cohort(2, 0, trials_per_task=0)
    with pytest.raises(ParameterError):
        generate_cohort(2, 0, fs_hz=5.0)
    with pytest.raises(ParameterError):
        CohortParams(male_fraction=1.5)


# --- structure ------------------------------------------------------------------------------

def test_structure_events_and_continuity(cohort10):
    ds = cohort10
    assert len(ds.wearers) == 10 and ds.tasks == ["walking", "stair_ascent", "stair_descent",
                                                  "squat", "sit_to_stand"]
    assert {w.sex for w in ds.wearers} == {"M", "F"}
    for tr in ds.trials:
        deg = np.degrees(tr.angles_rad)
        assert deg.min() > -35 and deg.max() < 140          # physiological range
        # continuous: at 100 Hz no sample-to-sample step above 8 deg (~800 deg/s)
        assert np.abs(np.diff(deg, axis=0)).max() < 8.0
        if tr.task in ("walking", "stair_ascent", "stair_descent"):
            hl, hr = tr.events["heel_strike_l"], tr.events["heel_strike_r"]
            assert hl.size >= 8 and hr.size >= 7
            assert hl[0] > 0 and hl[-1] < tr.time_s[-1]
            stride = np.diff(hl)
            assert 0.7 < np.median(stride) < 2.5
            assert stride.std() / stride.mean() < 0.08      # stride-to-stride variability
            # right heel strikes about half a cycle after the left ones
            k = np.searchsorted(hl, hr) - 1
            ok = (k >= 0) & (k < hl.size - 1)
            frac = (hr[ok] - hl[k[ok]]) / (hl[k[ok] + 1] - hl[k[ok]])
            assert np.all((frac > 0.44) & (frac < 0.56))
        else:
            on, end = float(tr.events["onset"][0]), float(tr.events["end"][0])
            assert 0.5 < on < end < tr.time_s[-1]
            quiet = deg[tr.time_s < on - 0.2]
            assert quiet.std(axis=0).max() < 2.0             # quiet standing / sitting


def test_cadence_and_attributes_are_consistent(cohort10):
    for w in cohort10.wearers:
        assert w.latent["leg_length_m"] == pytest.approx(0.530 * w.height_m)
        assert w.mass_kg == pytest.approx(w.latent["bmi_kg_per_m2"] * w.height_m ** 2)
        for tr in cohort10.select(w.wearer_id, "walking"):
            stride = np.median(np.diff(tr.events["heel_strike_l"]))
            cad = 120.0 / stride
            assert cad == pytest.approx(w.latent["cadence_walking_steps_per_min"], rel=0.04)


def test_attributes_around_table_one():
    ds = generate_cohort(400, 3, tasks=("squat",), trials_per_task=1, moment_match=False)
    h = np.array([w.height_m for w in ds.wearers]) * 100
    m = np.array([w.mass_kg for w in ds.wearers])
    a = np.array([w.age_y for w in ds.wearers])
    assert h.mean() == pytest.approx(173.4, abs=1.5) and h.std() == pytest.approx(9.1, abs=1.2)
    assert m.mean() == pytest.approx(66.3, abs=3.0) and 9.0 < m.std() < 16.0
    assert a.mean() == pytest.approx(25.6, abs=0.5)
    assert np.mean([w.sex == "M" for w in ds.wearers]) == pytest.approx(0.7, abs=0.01)


# --- determinism ----------------------------------------------------------------------------

def test_same_seed_gives_identical_bytes(tmp_path):
    a, b, c = tmp_path / "a.h5", tmp_path / "b.h5", tmp_path / "c.h5"
    generate_cohort(3, 7, trials_per_task=1).save(a)
    generate_cohort(3, 7, trials_per_task=1).save(b)
    generate_cohort(3, 8, trials_per_task=1).save(c)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()
    back = Dataset.load(a)
    assert back.wearer(0).latent == generate_cohort(3, 7, trials_per_task=1).wearer(0).latent


# --- statistics against the reference -------------------------------------------------------

def test_match_fraction_seed0_ten_subjects(cohort10):
    st = cohort_stats(cohort10)
    assert st["match_fraction"] >= 0.9
    assert st["match_fraction_templates"] >= 0.8
    # walking is not touched by the stair closure: it matches everywhere
    for joint in ("hip", "knee"):
        assert st["tasks"]["walking"]["joints"][joint]["match_fraction"] >= 0.95
    # stair samples miss almost only in the periodic-closure region (88..100 %)
    for task in ("stair_ascent", "stair_descent"):
        for joint, j in st["tasks"][task]["joints"].items():
            early = [p for p in j["failing_pct"] if p <= 88]
            assert len(early) <= 5, (task, joint, j["failing_pct"])
    json.dumps(st)  # JSON-able


def test_match_without_moment_matching_in_a_larger_cohort():
    # i.i.d. wearers: the model itself (not the moment matching) reproduces Bovi's mean and SD
    ds = generate_cohort(40, 11, trials_per_task=1, moment_match=False,
                         tasks=("walking", "stair_ascent", "stair_descent"))
    assert cohort_stats(ds)["match_fraction"] >= 0.88


def test_stats_detect_a_wrong_cohort(cohort10):
    # a cohort whose knee is 10 deg more flexed everywhere must fail the criterion
    from exohil.data import Trial

    shifted = [Trial(t.wearer_id, t.task, t.trial, t.time_s,
                     t.angles_rad + np.radians([0, 10, 0, 10]), t.joints, t.events, t.source)
               for t in cohort10.trials if t.task == "walking"]
    ds = Dataset(cohort10.wearers, shifted)
    st = cohort_stats(ds)
    assert st["tasks"]["walking"]["joints"]["knee"]["mean_ok_fraction"] < 0.2
    assert st["tasks"]["walking"]["joints"]["hip"]["match_fraction"] >= 0.95


# --- cross-task ties and the null cohort ----------------------------------------------------

def _knee_offsets(ds, task):
    from exohil.data.stats import wearer_curves

    curves, _ = wearer_curves(ds, task)
    return np.array([curves["knee"][w].mean() for w in ds.wearer_ids])


def test_tasks_are_tied_in_the_cohort_and_independent_in_the_null_cohort():
    kw = dict(trials_per_task=1, cycles_per_trial=3, moment_match=False,
              tasks=("walking", "stair_descent"))
    tied = generate_cohort(60, 5, **kw)
    null = generate_null_cohort(60, 5, **kw)
    r_tied = np.corrcoef(_knee_offsets(tied, "walking"), _knee_offsets(tied, "stair_descent"))
    r_null = np.corrcoef(_knee_offsets(null, "walking"), _knee_offsets(null, "stair_descent"))
    assert r_tied[0, 1] > 0.4
    assert abs(r_null[0, 1]) < 0.3
    # the null cohort's walking is the tied cohort's walking (same seed)
    np.testing.assert_array_equal(tied.select(0, "walking")[0].angles_rad,
                                  null.select(0, "walking")[0].angles_rad)
    assert null.meta["independent_tasks"] is True


def test_habitual_knee_flexion_is_carried_into_every_task():
    ds = generate_cohort(50, 2, trials_per_task=1, cycles_per_trial=3, moment_match=False)
    z = np.array([w.latent["knee_flexion_z"] for w in ds.wearers])
    for task in ("walking", "stair_ascent", "stair_descent", "squat", "sit_to_stand"):
        r = np.corrcoef(z, _knee_offsets(ds, task))[0, 1]
        assert r > 0.3, (task, r)


# --- CLI ------------------------------------------------------------------------------------

def test_cli_generate_stats_plot(tmp_path):
    from exohil.cli import app

    runner = CliRunner()
    out = tmp_path / "c.h5"
    r = runner.invoke(app, ["cohort", "generate", "--subjects", "3", "--seed", "1",
                            "--trials", "1", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout.strip().splitlines()[-1])["wearers"] == 3
    r = runner.invoke(app, ["cohort", "stats", str(out), "--json"])
    assert r.exit_code == 0, r.output
    st = json.loads(r.stdout.strip().splitlines()[-1])
    assert 0.0 <= st["match_fraction"] <= 1.0 and "walking" in st["tasks"]
    png = tmp_path / "f.png"
    r = runner.invoke(app, ["cohort", "plot", str(out), "--out", str(png)])
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = runner.invoke(app, ["cohort", "generate", "--subjects", "0", "--out",
                            str(tmp_path / "x.h5")])
    assert r.exit_code == 2 and not (tmp_path / "x.h5").exists()
    r = runner.invoke(app, ["cohort", "generate", "--subjects", "2", "--tasks",
                            "walking,running", "--out", str(tmp_path / "y.h5")])
    assert r.exit_code == 2 and "running" in r.output and not (tmp_path / "y.h5").exists()
    r = runner.invoke(app, ["cohort", "plot", str(out), "--out", str(tmp_path / "f.xyz")])
    assert r.exit_code == 2 and "format" in r.output


def test_stats_on_data_without_events_and_a_single_wearer(cohort10):
    # real recordings usually come without events: cycles are then detected from the signal
    from exohil.data import Trial

    w0 = cohort10.wearers[0]
    bare = [Trial(t.wearer_id, t.task, t.trial, t.time_s, t.angles_rad, t.joints, {}, "x")
            for t in cohort10.select(w0.wearer_id) if t.task in ("walking", "squat")]
    st = cohort_stats(Dataset([w0], bare))
    walk = st["tasks"]["walking"]
    assert walk["events_source"] == {"detected": 6} and walk["n_cycles"] >= 30
    assert walk["joints"]["knee"]["sd_basis"].startswith("within-wearer")
    assert st["tasks"]["squat"]["events_source"] == {"detected": 6}
    assert st["match_fraction"] is not None


def test_stats_bad_input():
    from exohil.errors import DataError

    with pytest.raises(DataError):
        cohort_stats(Dataset([], []))
