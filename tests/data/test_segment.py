"""Segmentation on signals with known events; heel-strike and movement detection; checks."""

from __future__ import annotations

import numpy as np
import pytest

from exohil.data import JOINTS, Trial
from exohil.data.cohort import generate_cohort, periodic_closure
from exohil.data.reference import load_bovi
from exohil.data.segment import (
    SegmentationError,
    cycles,
    detect_heel_strikes,
    detect_movement,
    estimate_period,
    movement,
    segment_cycles,
)
from exohil.errors import DataError

FS = 200.0


def _template_signal(task, strikes, fs=FS):
    """Trial whose left leg follows Bovi's (periodic) mean cycle exactly between the given
    heel strikes; the right leg the same shifted by half a cycle. Returns (trial, cycle_deg)."""
    ref = load_bovi()
    cyc = np.stack([periodic_closure(ref.angles_deg[task][j][0]) for j in ("hip", "knee")], 1)
    t = np.arange(int(strikes[-1] * fs) + 1) / fs
    k = np.clip(np.searchsorted(strikes, t, side="right") - 1, 0, len(strikes) - 2)
    phase = (t - strikes[k]) / (strikes[k + 1] - strikes[k])
    pct = np.linspace(0, 100, 101)
    q = np.empty((t.size, 4))
    for j in range(2):
        q[:, j] = np.interp(100 * phase, pct, cyc[:, j])
        q[:, 2 + j] = np.interp(100 * np.mod(phase - 0.5, 1.0), pct, cyc[:, j])
    m = t <= strikes[-1]
    tr = Trial("X", task, 0, t[m], np.radians(q[m]), JOINTS,
               {"heel_strike_l": strikes})
    return tr, cyc


STRIKES = np.cumsum([0.3, 1.10, 1.05, 1.16, 1.12, 1.08, 1.14, 1.10])


def test_cycles_from_events_recover_the_known_cycle():
    tr, cyc = _template_signal("walking", STRIKES)
    c = cycles(tr, "l", 101)
    assert c.shape == (len(STRIKES) - 1, 101, 4)
    np.testing.assert_allclose(np.degrees(c[:, :, 0]), np.broadcast_to(cyc[:, 0], (7, 101)),
                               atol=0.3)
    np.testing.assert_allclose(np.degrees(c[:, :, 1]), np.broadcast_to(cyc[:, 1], (7, 101)),
                               atol=0.5)
    cs = segment_cycles(tr, "l")
    np.testing.assert_allclose(cs.starts_s, STRIKES[:-1])
    assert cs.events_source == "events" and not cs.rejected


@pytest.mark.parametrize("task", ["walking", "stair_ascent", "stair_descent"])
def test_detected_heel_strikes_on_a_clean_signal(task):
    strikes = STRIKES * (1.5 if task != "walking" else 1.0)
    tr, _ = _template_signal(task, strikes)
    period = estimate_period(tr.time_s, tr.joint("knee_l"))
    assert period == pytest.approx(np.median(np.diff(strikes)), rel=0.05)
    det = detect_heel_strikes(tr.time_s, tr.joint("knee_l"), task=task)
    # the first strike (0.3 s) has a flat signal before it, the last one is the last sample
    inner = strikes[1:-1]
    err = [np.min(np.abs(det - s)) for s in inner]
    assert max(err) < 0.015 * np.median(np.diff(strikes)) + 1.0 / FS
    assert det.size >= inner.size - 1


def test_detected_heel_strikes_on_the_virtual_cohort():
    ds = generate_cohort(4, 3, trials_per_task=1, tasks=("walking", "stair_ascent",
                                                         "stair_descent"))
    errs = []
    for tr in ds.trials:
        for side in "lr":
            true = tr.events[f"heel_strike_{side}"]
            det = detect_heel_strikes(tr.time_s, tr.joint(f"knee_{side}"), task=tr.task)
            per = np.median(np.diff(true))
            # the strikes just outside the trial (not in the events) can be matched too
            true = np.concatenate([[true[0] - per], true, [true[-1] + per]])
            assert true.size - 4 <= det.size <= true.size - 1
            errs += [np.min(np.abs(true - d)) / per for d in det]
    errs = np.asarray(errs)
    # wearers differ from the template in timing: a few % of the cycle on average
    assert errs.mean() < 0.03 and errs.max() < 0.12


def test_cycles_without_events_use_detection():
    tr, cyc = _template_signal("walking", STRIKES)
    bare = Trial("X", "walking", 0, tr.time_s, tr.angles_rad, tr.joints, {})
    cs = segment_cycles(bare, "l")
    assert cs.events_source == "detected" and cs.n_cycles >= 5
    np.testing.assert_allclose(np.degrees(cs.data[:, :, 1]).mean(0), cyc[:, 1], atol=2.0)


def test_quality_checks_drop_bad_cycles_and_say_why():
    tr, _ = _template_signal("walking", STRIKES)
    q = tr.angles_rad.copy()
    t = tr.time_s
    q[(t > 1.0) & (t < 1.05), 1] = np.nan                   # NaN in cycle 0
    q[(t > 3.0), 0] += np.radians(25.0)                      # a 25 deg step in cycle 2
    ev = {"heel_strike_l": np.delete(STRIKES, 5)}            # a missed strike: cycle 4 long
    bad = Trial("X", "walking", 0, t, q, tr.joints, ev)
    cs = segment_cycles(bad, "l")
    reasons = " | ".join(r.reason for r in cs.rejected)
    assert "NaN" in reasons and "discontinuity" in reasons and "median" in reasons
    assert cs.n_cycles == len(ev["heel_strike_l"]) - 1 - 3
    assert len(cs.rejected) == 3


def test_movement_with_and_without_events():
    ds = generate_cohort(3, 4, trials_per_task=2, tasks=("squat", "sit_to_stand"))
    for tr in ds.trials:
        on, end = float(tr.events["onset"][0]), float(tr.events["end"][0])
        mv = movement(tr, 101)
        assert mv.shape == (101, 4)
        i0 = np.searchsorted(tr.time_s, on)
        np.testing.assert_allclose(mv[0], tr.angles_rad[i0], atol=np.radians(2.0))
        a, b = detect_movement(tr.time_s, tr.angles_rad)
        d = end - on
        # detection starts late / ends early on smooth (zero-velocity) profiles
        assert on - 0.05 <= a <= on + 0.2 * d
        assert end - 0.2 * d <= b <= end + 0.05
        bare = Trial(tr.wearer_id, tr.task, tr.trial, tr.time_s, tr.angles_rad, tr.joints, {})
        assert movement(bare).shape == (101, 4)


def test_bad_input():
    ds = generate_cohort(1, 0, trials_per_task=1, tasks=("squat", "walking"))
    squat = ds.select(task="squat")[0]
    walk = ds.select(task="walking")[0]
    bare = Trial("W000", "squat", 9, squat.time_s, squat.angles_rad, squat.joints, {})
    with pytest.raises(SegmentationError):
        cycles(bare)                       # no gait cycles in a squat
    with pytest.raises(DataError):
        cycles(walk, side="x")
    with pytest.raises(DataError):
        detect_heel_strikes(walk.time_s, walk.joint("knee_l"), joint="ankle")
    rng = np.random.default_rng(0)
    t = np.arange(1000) / 100.0
    with pytest.raises(SegmentationError):
        detect_heel_strikes(t, 0.01 * rng.standard_normal(t.size))   # not periodic
    with pytest.raises(SegmentationError):
        detect_movement(t, np.zeros((t.size, 2)))                    # nothing moves
