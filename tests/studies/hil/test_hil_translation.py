"""The optimised walking weights are translated to the other tasks at the end of a session."""

import numpy as np
import pytest

from exohil.data.cohort import generate_cohort
from exohil.learning.translator import (
    load_translators,
    save_translators,
    train_translators,
    translate_walking,
)
from exohil.studies.hil.personalize import run_personalize

KNEES = ("knee_l", "knee_r")


@pytest.fixture(scope="module")
def knee_translator(tmp_path_factory):
    ds = generate_cohort(5, 3)
    path = tmp_path_factory.mktemp("tr") / "translator.pt"
    models = train_translators(ds, 20, 15, seed=0, joints=KNEES, max_epochs=40,
                               inner_folds=2, n_ensemble=1)
    save_translators(path, models, {"trained_on": ds.wearer_ids})
    return path


def test_session_translates_its_best_walking_weights(tmp_path, knee_translator):
    res = run_personalize(out=tmp_path / "s", minutes=0.4, translator=knee_translator)
    tr = res["translation"]
    assert tr["done"], tr
    assert tr["joints"] == list(KNEES)
    # the same as translating the session's best weights directly
    models = load_translators(knee_translator, n_kernels=20)
    direct = translate_walking(models, np.asarray(res["best_weights"]).reshape(2, -1))
    assert set(tr["tasks"]) == set(direct)
    for task, (p, q) in direct.items():
        np.testing.assert_allclose(tr["tasks"][task]["params"], p, rtol=0, atol=1e-9)
        q_rec = np.asarray(tr["tasks"][task]["trajectory_rad"])
        np.testing.assert_allclose(q_rec, q, rtol=0, atol=1e-9)
        # a knee trajectory: finite, within the anatomical range (-10 .. 140 deg)
        assert np.all(np.isfinite(q_rec))
        assert np.degrees(q_rec).min() > -10 and np.degrees(q_rec).max() < 140


def test_translation_is_skipped_with_a_reason_without_a_knee_translator(tmp_path):
    res = run_personalize(out=tmp_path / "s", minutes=0.2)
    assert res["translation"] == {"done": False, "reason": "no --translator file given"}
