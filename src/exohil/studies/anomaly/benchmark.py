"""The conflict-detection benchmark (paper Fig. 9 ablation) and training from a cohort.

Protocol
--------
- Recording modes (``BenchConfig.train_mode`` for the training recordings, ``.mode`` for the
  test and calibration recordings): ``"normative"`` (default: the robot assists along the
  dataset's mean cycle, what the controller's w(s) and the HIL cost see in use) or
  ``"transparent"`` (the robot follows the wearer; with ``mode = train_mode =
  "transparent"`` and ``calibration="none"`` the protocol records unassisted walking and
  scores raw).
- Train: normal recordings of the *training* wearers over all five tasks.
- Test: *held-out* wearers walking, with one labelled conflict episode per recording,
  for the scenarios asynchronisation, imbalance and holding (the simulator's conflict
  groups, each drawing one of its kinds per recording), at each severity.
- Calibration (``BenchConfig.calibration``): ``"wearer"`` (default) divides every score of a
  held-out wearer by its median over a separate normal walking recording of that wearer
  (:meth:`VAEDetector.calibrate_wearer`; the baselines get the same), ``"none"`` uses the raw
  score. ``auc`` is in the chosen calibration; ``variants`` holds both.
- Phase template (``BenchConfig.template``, default ``"torque"``; ``"none"`` = the paper's
  raw windows): the torque channels are replaced by their deviation from a per-phase-bin
  template (:class:`~exohil.learning.anomaly.PhaseTemplate`, eq. phase_template). Every
  training recording is windowed with its own template (learned on itself); a held-out
  wearer's recordings with the template of its calibration walk (as
  :meth:`VAEDetector.calibrate_wearer_stream` does online). ``baselines.template_energy``:
  the non-learned mean squared torque deviation of a window (the Fig. 12 stand-in's score);
  ``variants.population_template_uncalibrated``: the raw score of the held-out wearers'
  windows built with the training wearers' pooled template (what a saved model gives
  without a per-wearer calibration). ``baselines.feature_z``: a non-learned per-wearer
  score, the window's summary features as z-scores against the wearer's calibration walk
  (:func:`feature_z_scores`); ``variants.vae_feature_z_max`` (calibrated runs, medium): the
  larger of the calibrated VAE score and that z-score, per window.
- A window is positive when at least half of its samples are inside a conflict episode
  (:func:`exohil.learning.anomaly.window_labels`); AUC over all windows of the scenario.
- Detectors (:func:`detector_specs`, ``BenchConfig.ablation``): the paper's ablation by
  modality. "both" is the multimodal detector (with the default template: the torque's
  deviations from the wearer's template at the encoder-driven phase; the encoders enter
  through that phase, not as channels), "torque" the interaction torque alone (raw torque
  windows: no phase, no template), "encoder" the angle and phase channels alone, and
  "both_channels" the paper's channel layout (torque deviations, angles, phase) with the
  template. ``ablation="channels"``: the detectors are the channel subsets of that layout
  instead ("both" is then the paper's layout), so with a template the "torque" model uses
  the encoder phase through its template. Two baselines on the same windows
  (PCA reconstruction error, isolation forest); ``variants.residual_weighted``: the same VAEs
  scored with per-channel residual weights (``channel_weighting="residual"``);
  ``variants.uncalibrated`` / ``variants.wearer_calibrated``: raw scores / scores divided by
  the median score of a separate normal walking recording of the same held-out wearer;
  ``variants.wearer_calibrated_two_sided``: ``|log(s / median)|``, which also flags windows
  reconstructed unusually *well* (a collapsed, low-energy gait). ``auc_per_wearer``: the
  medium-severity AUC of each held-out wearer alone. ``auc_ci95``: the 95 % interval of
  each headline AUC from a bootstrap over the held-out *wearers* (whole wearers resampled
  with replacement, their windows pooled: :func:`wearer_bootstrap_auc`);
  ``auc_difference``: "both" minus each other detector on the same resamples (the paper's
  multimodal claim), with its interval and the share of resamples where it is <= 0.
- Calibrated-fusion variants (medium severity, also in :func:`run_validation`; evaluation
  variants, none is the default): ``variants.log_z`` scores each window by :func:`log_z` against
  its wearer's calibration windows (a log-normal model: the normal median *and* spread);
  ``variants.modality_fusion_{max,poe}`` splits the reconstruction error of the VAE with both
  modalities as channels ("both_channels"; "both" with ``ablation="channels"``) into its torque
  and encoder channels, calibrates each part by :func:`log_z` and fuses them (:func:`fuse_z`:
  max, or product of experts = sum of log tail probabilities);
  ``variants.late_fusion_{max,poe}`` does the same with the torque-only and encoder-only VAEs.
  With ``BenchConfig.short_window_s``: a second VAE per input on short windows, each long window
  scored by the max of the short windows inside it (:func:`max_over_short`),
  ``variants.short_only`` and ``variants.multiscale_{max,poe}`` (the long and the short z
  fused). The fusion variants use the unweighted channel errors.
- ``BenchConfig.n_test``: more held-out wearers as a second view; the cohort is generated with
  ``n_train + n_test`` wearers, which is a different draw (the generator's draws depend on the
  cohort size), training wearers included.
- Timings: one window scored by the streaming path (numpy MLP) against the same network in
  torch (the baseline), one ``push`` of the streaming scorer, training time.

JSON (:func:`run_benchmark`)::

    {"benchmark": "anomaly", "source": ..., "protocol": {"train_mode", "mode", "torque",
     "calibration", "template", "score_pool_s", "ablation"},
     "detectors": {DETECTOR: {"inputs", "template", "modalities", "channels"}},
     "auc": {SCENARIO: {"both", "torque", "encoder", "both_channels"}},
     "auc_ci95": {SCENARIO: {DETECTOR: [lo, hi]}},
     "auc_difference": {SCENARIO: {"both_minus_torque" | "both_minus_encoder" |
                                   "both_minus_both_channels":
                                   {"difference", "difference_ci95", "p_not_above"}}},
     "auc_by_severity": {SCENARIO: {LEVEL: {DETECTOR: x}}},
     "baselines": {"pca": {SCENARIO: {...}}, "iforest": {SCENARIO: {...}}},
     "timings": {...}, "machine": {...}, "cases": [...], "config": {...}, "figures": [...]}

``auc`` is at ``medium`` severity ("both_channels" only with a template in the
modalities ablation). ``cases`` follows the project's benchmark convention.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from exohil.data import TASKS
from exohil.errors import ConfigError, ParameterError
from exohil.learning.anomaly import (
    INPUTS,
    TEMPLATES,
    TORQUE_SOURCES,
    IsolationForestDetector,
    PCADetector,
    VAEDetector,
    WindowSpec,
    build_features,
    fit_template,
    make_windows,
    window_end_index,
    window_labels,
)
from exohil.studies.anomaly.source import check_mode, make_source, recording_seed
from exohil.studies.config import ConfigTable, StudyConfig

SCENARIOS = ("asynchronisation", "imbalance", "holding")
SEVERITIES = ("low", "medium", "high")
CALIBRATIONS = ("none", "wearer")

FUSIONS = ("max", "poe")

#: ``BenchConfig.ablation``: what the detectors "both" / "torque" / "encoder" are
#: (:func:`detector_specs`)
ABLATIONS = ("modalities", "channels")

__all__ = ["BenchConfig", "check_config", "CALIBRATIONS", "FUSIONS", "QUICK", "FULL",
           "run_benchmark", "run_validation", "train_from_source", "train_anomaly_model",
           "windows_of", "auc", "log_z", "fuse_z", "max_over_short", "SCORE_POOL_S",
           "wearer_bootstrap_auc", "supervised_ceiling", "supervised_ceiling_cnn",
           "window_summary_features", "feature_z_scores", "ABLATIONS", "detector_specs",
           "CONFIG", "ValidationConfig", "configure"]


#: Default of ``BenchConfig.score_pool_s`` and of :func:`train_anomaly_model`: one 20 ms
#: block at the default 50 Hz feature rate, i.e. the score is the largest per-block
#: reconstruction error in the window (chosen with :func:`run_validation` over 1-50 blocks,
#: docs/decisions/index.md); None = the window's mean squared error, eq. (s).
SCORE_POOL_S: float | None = 0.02


@dataclass(frozen=True)
class BenchConfig:
    """Sizes of one benchmark run."""

    n_train: int = 12
    n_test: int = 6
    seconds_train: float = 12.0
    seconds_test: float = 15.0
    epochs: int = 60
    test_tasks: tuple[str, ...] = ("walking",)
    warmup_s: float = 3.0
    scenarios: tuple[str, ...] = SCENARIOS
    severities: tuple[str, ...] = SEVERITIES
    window_s: float = 1.0
    stride_s: float = 0.1
    feature_rate_hz: float = 50.0
    iforest_trees: int = 100
    timing_reps: int = 2000
    seed: int = 0
    source: str = "auto"
    mode: str = "normative"
    train_mode: str = "normative"
    torque: str = "spring"
    calibration: str = "wearer"
    template: str = "torque"
    #: multi-scale variant (``variants.multiscale_*``): a second VAE per input on windows of
    #: this length (s), its score the max over the short windows inside a long one; None: off.
    #: ``window_s - short_window_s`` must be a whole number of strides.
    short_window_s: float | None = None
    #: the 1 s detectors' score (``VAEDetector.score_pool_s``): None = the window's mean
    #: squared error, eq. (s); a duration = the largest mean over runs of that length
    score_pool_s: float | None = SCORE_POOL_S
    #: resamples of the wearer-level bootstrap of the headline AUCs (``auc_ci95``,
    #: ``auc_difference``; :func:`wearer_bootstrap_auc`)
    n_boot: int = 2000
    #: what the detectors are (:func:`detector_specs`): "modalities" (default: each uses
    #: exactly the modalities its name says) or "channels" (the channel subsets of the
    #: paper's layout)
    ablation: str = "modalities"
    #: validation only: also fit *supervised* classifiers (labels of the other folds, an
    #: oracle) on the same windows: gradient boosting on summary features and a small CNN
    #: (``supervised_ceiling`` in the JSON)
    supervised_ceiling: bool = False
    extra: dict = field(default_factory=dict)


# Sizes: the quick run stays well under a minute and the full run under ten minutes (the
# timings of a run are in its JSON, docs/results/anomaly.md).
QUICK = BenchConfig(n_train=3, n_test=1, seconds_train=5.0, seconds_test=10.0, epochs=30,
                    warmup_s=2.0, iforest_trees=50, timing_reps=500)
FULL = BenchConfig()


def rec_template(rec: dict, spec: WindowSpec, kind: str = "wearer"):
    """The :class:`~exohil.learning.anomaly.PhaseTemplate` of a (normal) recording in
    ``spec``'s layout, or None for a layout without template channels."""
    if not spec.template_channels:
        return None
    return fit_template(rec["tau_spring"], rec["q"], rec["phase"], spec,
                        tau_hat=rec.get("tau_hat"), kind=kind)


def population_template(recs, spec: WindowSpec):
    """The pooled template of normal recordings (concatenated), kind "population"."""
    if not spec.template_channels or not recs:
        return None
    cat = {k: np.concatenate([r[k] for r in recs]) for k in ("tau_spring", "q", "phase")}
    cat["tau_hat"] = (None if any(r.get("tau_hat") is None for r in recs)
                      else np.concatenate([r["tau_hat"] for r in recs]))
    return rec_template(cat, spec, kind="population")


def windows_of(rec: dict, spec: WindowSpec, template=None):
    """Windows (n, P, C), window labels (n,) and window end times (n,) of a recording.

    ``template``: the wearer's phase template, needed by a layout with template channels;
    ``"self"`` learns it from this recording (the training recordings: each one its own,
    in-sample, template)."""
    if isinstance(template, str) and template == "self":
        template = rec_template(rec, spec)
    if spec.uses_dob and rec.get("tau_hat") is None:
        raise ParameterError(f"the layout uses the disturbance-observer torque but the "
                             f"recording ({rec.get('source')}) has none: only the simulator's "
                             "impedance modes log it. Fix: mode='normative' or torque='spring'")
    F = build_features(rec["tau_spring"], rec["q"], rec["phase"], spec,
                       tau_hat=rec.get("tau_hat"), template=template)
    X = make_windows(F, spec)
    y = window_labels(rec["label"], spec)
    t_end = np.asarray(rec["time_s"])[window_end_index(F.shape[0], spec)]
    return X, y, t_end


def detector_specs(spec_both: WindowSpec, ablation: str = "modalities") -> dict:
    """The benchmark's VAE detectors by name, each with its layout (docs/guide/anomaly.md).

    ``spec_both``: the paper's channel layout (torque, angle and phase channels; the torque
    channels as template deviations when it has a template). ``ablation="channels"``:
    "both" / "torque" / "encoder" are its channel subsets; with a template
    the "torque" model then still uses the encoders, through the phase that indexes the
    template (:attr:`WindowSpec.modalities`), so it is not a single-modality detector.
    ``"modalities"`` (default): every detector uses exactly the modalities its name says.
    With a template: "both" = the torque deviations from the template at the encoder phase,
    without raw angle or phase channels (the multimodal design chosen on validation: the
    raw phase channels' reconstruction error is anti-informative for imbalance); "torque" =
    the raw torque windows (no phase, no template: the interaction torque alone); "encoder"
    = the angle and phase channels; "both_channels" = ``spec_both`` itself (the paper's
    channels with the template, "both" of the channels ablation). Without a template the
    two ablations are the same three detectors (the paper's layout and its subsets).
    """
    if ablation not in ABLATIONS:
        raise ParameterError(f"ablation must be one of {ABLATIONS}, got {ablation!r}")
    sub = {inputs: spec_both.with_inputs(inputs) for inputs in INPUTS}
    if ablation == "channels" or not spec_both.template_channels:
        return sub
    out = {"both": sub["torque"], "torque": sub["torque"].raw_layout(),
           "encoder": sub["encoder"], "both_channels": spec_both}
    for name, spec in out.items():
        want = ("torque", "encoder") if name.startswith("both") else (name,)
        assert spec.modalities == want, (name, spec.modalities)
    return out


def _template_energy_key(specs: dict) -> str:
    """The detector the template-energy baseline is reported under: the one whose channels
    it uses, the torque deviations at the encoder phase ("both" in the modalities ablation,
    "torque" in the channels one)."""
    return "both" if specs["both"].inputs == "torque" else "torque"


def _describe(specs: dict) -> dict:
    """{detector: {"inputs", "template", "modalities", "channels"}} for the JSON."""
    return {n: {"inputs": s.inputs, "template": s.template, "modalities": list(s.modalities),
                "channels": list(s.channels)} for n, s in specs.items()}


class _Layout:
    """Windows holding every channel the benchmark's detectors need (``specs``, from
    :func:`detector_specs`): ``base``'s channels, then the raw torque channels if a
    detector needs them and ``base`` has them only as template deviations. ``index[name]``
    selects a detector's channels (by name) from such windows."""

    def __init__(self, specs: dict, base: WindowSpec):
        self.base = base
        missing = [c for s in specs.values() for c in s.channels if c not in base.channels]
        self.extra = base.with_inputs("torque").raw_layout() if missing else None
        names = base.channels + (() if self.extra is None else self.extra.channels)
        if any(c not in names for c in missing):
            raise ParameterError(f"no benchmark layout holds the channels {missing}")
        self.specs = dict(specs)
        self.index = {n: np.array([names.index(c) for c in s.channels])
                      for n, s in specs.items()}

    def windows(self, rec: dict, template=None):
        """:func:`windows_of` in the combined layout (the template is ``base``'s)."""
        X, y, t_end = windows_of(rec, self.base, template=template)
        if self.extra is not None:
            X = np.concatenate([X, windows_of(rec, self.extra)[0]], axis=2)
        return X, y, t_end

    def short(self, short_window_s: float):
        """The same layouts with ``short_window_s`` windows, and their n_sub
        (:func:`max_over_short`)."""
        from dataclasses import replace
        base, n_sub = _short_spec(self.base, short_window_s)
        return _Layout({n: replace(s, window_s=base.window_s) for n, s in self.specs.items()},
                       base), n_sub


def source_is_sim(rec: dict) -> bool:
    return str(rec.get("source", "")).startswith("exohil.sim")


def auc(scores, labels) -> float:
    """ROC AUC over the finite scores; NaN when only one class is present."""
    from sklearn.metrics import roc_auc_score
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(labels, dtype=bool)
    ok = np.isfinite(s)
    if ok.sum() < 2 or y[ok].all() or not y[ok].any():
        return float("nan")
    return float(roc_auc_score(y[ok], s[ok]))


def _pair_counts(scores, labels, groups, keys):
    """``C[a, b]``: the Mann-Whitney count of (positive of group a, negative of group b)
    pairs ranked right (ties count a half), and the positives / negatives per group."""
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(labels, dtype=bool)
    g = np.asarray(groups)
    ok = np.isfinite(s)
    neg = [np.sort(s[ok & ~y & (g == k)]) for k in keys]
    pos = [s[ok & y & (g == k)] for k in keys]
    C = np.array([[np.searchsorted(nb, pa, side="left").sum()
                   + 0.5 * (np.searchsorted(nb, pa, side="right")
                            - np.searchsorted(nb, pa, side="left")).sum()
                   for nb in neg] for pa in pos], dtype=np.float64).reshape(len(keys), -1)
    return C, np.array([len(p) for p in pos], float), np.array([len(n) for n in neg], float)


def wearer_bootstrap_auc(scores, labels, wearers, *, n_boot: int = 2000, seed: int = 0,
                         reference=None) -> dict:
    """The pooled AUC and its 95 % interval from a bootstrap over *wearers* (clusters).

    Windows of one wearer are not independent (one conflict episode per recording, one
    gait), so the interval resamples whole wearers with replacement and pools their
    windows, the way the benchmark pools them. The pooled AUC of a resample is computed
    exactly from the per-wearer-pair Mann-Whitney counts ``C`` (:func:`_pair_counts`):
    with multiplicities ``m``, ``AUC = m' C m / ((m . P) (m . N))``. With ``reference``
    (another detector's scores on the same windows) the same resamples give the paired
    difference ``AUC(scores) - AUC(reference)`` and its interval, both on the windows
    that both detectors scored (finite in both). Resamples with no
    positive or no negative window are dropped; with fewer than two wearers the intervals
    are NaN. Returns ``{"auc", "ci95", "n_boot",
    "n_wearers"}`` (plus ``"difference"``, ``"difference_ci95"``, ``"p_not_above"``: the
    share of resamples where the difference is <= 0).
    """
    y = np.asarray(labels, dtype=bool)
    g = np.asarray(wearers)
    keys = list(dict.fromkeys(g.tolist()))
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) or n_boot < 1:
        raise ParameterError(f"n_boot must be an integer >= 1, got {n_boot!r}")
    rng = np.random.default_rng(seed)
    M = np.stack([np.bincount(rng.integers(0, len(keys), len(keys)), minlength=len(keys))
                  for _ in range(n_boot)]).astype(np.float64)

    def aucs(sc):
        C, P, N = _pair_counts(sc, y, g, keys)
        with np.errstate(divide="ignore", invalid="ignore"):
            return (np.einsum("ka,ab,kb->k", M, C, M) / ((M @ P) * (M @ N)),
                    float(C.sum() / (P.sum() * N.sum())) if P.sum() and N.sum()
                    else float("nan"))

    a, full = aucs(scores)
    ok = np.isfinite(a) & (len(keys) >= 2)        # one wearer: no interval, not a point
    out = {"auc": full, "n_boot": int(ok.sum()), "n_wearers": len(keys),
           "ci95": [float(np.percentile(a[ok], 2.5)), float(np.percentile(a[ok], 97.5))]
           if ok.any() else [float("nan")] * 2}
    if reference is not None:
        # paired: both detectors on the windows both of them scored
        sa = np.asarray(scores, dtype=np.float64)
        sb = np.asarray(reference, dtype=np.float64)
        both = np.isfinite(sa) & np.isfinite(sb)
        a2, full_a = aucs(np.where(both, sa, np.nan))
        b, full_b = aucs(np.where(both, sb, np.nan))
        d = a2 - b
        ok = np.isfinite(d) & (len(keys) >= 2)
        out.update({"difference": full_a - full_b,
                    "difference_ci95": [float(np.percentile(d[ok], 2.5)),
                                        float(np.percentile(d[ok], 97.5))]
                    if ok.any() else [float("nan")] * 2,
                    "p_not_above": float(np.mean(d[ok] <= 0)) if ok.any()
                    else float("nan")})
    return out


def window_summary_features(X) -> np.ndarray:
    """Per-channel summary of windows ``(n, T, C)`` (:func:`feature_z_scores`,
    :func:`supervised_ceiling`): mean, SD,
    RMS, max |x|, mean |first difference|, and the power in five bands of the window's
    spectrum (FFT bins 1, 2-3, 4-7, 8-13, 14+: at 50 Hz and 1 s, 1 / 2-3 / 4-7 / 8-13 /
    14-25 Hz). ``(n, 10 C)``."""
    X = np.asarray(X, dtype=np.float64)
    f = [X.mean(1), X.std(1), np.sqrt((X ** 2).mean(1)), np.abs(X).max(1),
         np.abs(np.diff(X, axis=1)).mean(1)]
    P = np.abs(np.fft.rfft(X - X.mean(1, keepdims=True), axis=1)) ** 2
    edges = [1, 2, 4, 8, 14, max(P.shape[1], 15)]
    f += [P[:, a:b].sum(1) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return np.concatenate(f, axis=1)


def _feature_z(F, Fcal) -> np.ndarray:
    """Summary features ``F`` as z-scores against one wearer's calibration features."""
    return (F - Fcal.mean(0)) / (Fcal.std(0) + 1e-9)


def feature_z_scores(X, wearers, cal) -> np.ndarray:
    """A non-learned baseline: each window's :func:`window_summary_features` as z-scores
    against its wearer's calibration windows (``cal[w]``: the mean and SD of each feature
    over that wearer's normal walk), scored by the mean squared z and divided by the median
    of the calibration windows' own scores (the VAE's per-wearer step). Needs no training
    data at all, only each wearer's normal walk. ``wearers``: the wearer of each window."""
    X = np.asarray(X)
    g = np.asarray(wearers)
    out = np.full(len(X), np.nan)
    for w in dict.fromkeys(g.tolist()):
        fc = window_summary_features(cal[w])
        med = float(np.median(np.mean(_feature_z(fc, fc) ** 2, axis=1)))
        k = g == w
        out[k] = np.mean(_feature_z(window_summary_features(X[k]), fc) ** 2, axis=1) / med
    out[~np.all(np.isfinite(X), axis=(1, 2))] = np.nan
    return out


def _standardise_windows(X, Xcal) -> np.ndarray:
    """Windows standardised per channel against a wearer's calibration windows."""
    m = Xcal.mean(axis=(0, 1))
    s = Xcal.std(axis=(0, 1)) + 1e-9
    return ((np.asarray(X, dtype=np.float64) - m) / s).astype(np.float32)


def supervised_ceiling_cnn(test, cal, groups, *, seed: int = 0, epochs: int = 30) -> float:
    """:func:`supervised_ceiling` with a small 1-D convolutional network on the raw windows
    instead of summary features (two 5-tap convolutions of 32 channels, ReLU, a max over
    time, a linear output; Adam 1e-3, weight decay 1e-4, ``epochs`` epochs of batches of
    64, the positive class weighted by its rarity; torch seeded with ``seed`` per fold).
    Each wearer's windows are standardised per channel against its own calibration walk.
    The same oracle (labels of the other folds); it sees the windows' shape, which the
    summary features lose."""
    import torch
    from torch import nn
    X = {w: _standardise_windows(test[w][0], cal[w]) for w in test}
    Xn = {w: _standardise_windows(cal[w], cal[w]) for w in test}
    n_ch = next(iter(X.values())).shape[2]
    S, Y = [], []
    for g in groups:
        tr = [w for w in test if w not in g]
        xt = torch.from_numpy(np.concatenate([X[w] for w in tr] + [Xn[w] for w in tr]))
        yt = torch.from_numpy(np.concatenate([test[w][1] for w in tr]
                                             + [np.zeros(len(Xn[w]), bool) for w in tr])
                              .astype(np.float32))
        torch.manual_seed(seed)
        net = nn.Sequential(nn.Conv1d(n_ch, 32, 5, padding=2), nn.ReLU(),
                            nn.Conv1d(32, 32, 5, padding=2), nn.ReLU(),
                            nn.AdaptiveMaxPool1d(1), nn.Flatten(), nn.Linear(32, 1))
        opt = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=1e-4)
        frac = float(yt.mean())
        pw = torch.tensor((1.0 - frac) / frac if frac > 0 else 1.0)
        for _ in range(epochs):
            perm = torch.randperm(len(xt))
            for i in range(0, len(perm), 64):
                b = perm[i:i + 64]
                out = net(xt[b].transpose(1, 2)).squeeze(1)
                loss = nn.functional.binary_cross_entropy_with_logits(out, yt[b],
                                                                      pos_weight=pw)
                opt.zero_grad()
                loss.backward()
                opt.step()
        with torch.no_grad():
            for w in g:
                S.append(net(torch.from_numpy(X[w]).transpose(1, 2)).squeeze(1).numpy())
                Y.append(test[w][1])
    return auc(np.concatenate(S), np.concatenate(Y))


def supervised_ceiling(test, cal, groups, *, seed: int = 0) -> float:
    """AUC of a *supervised* detector on the validation windows: an oracle bound of what the
    windows carry, to read the unsupervised detector against.

    ``test[w]`` is ``(X, y)``, the windows and labels of wearer ``w``'s conflict recording,
    ``cal[w]`` its normal calibration windows, ``groups`` the folds (lists of wearers). For
    each fold a gradient-boosting classifier is fitted on the *labelled* recordings and
    calibration walks of the other folds' wearers and scores the fold. Features:
    :func:`window_summary_features`, standardised per wearer against its own calibration
    windows (the unsupervised detectors' per-wearer step). It uses labels no robot has, so
    it is not a detector to ship; it bounds what this model finds in these windows (a
    stronger model may find more: :func:`supervised_ceiling_cnn`). Returns the pooled AUC
    over all wearers.
    """
    from sklearn.ensemble import HistGradientBoostingClassifier
    Fc = {w: window_summary_features(cal[w]) for w in test}
    F = {w: _feature_z(window_summary_features(test[w][0]), Fc[w]) for w in test}
    Fn = {w: _feature_z(Fc[w], Fc[w]) for w in test}
    S, Y = [], []
    for g in groups:
        tr = [w for w in test if w not in g]
        X = np.concatenate([F[w] for w in tr] + [Fn[w] for w in tr])
        y = np.concatenate([test[w][1] for w in tr] + [np.zeros(len(Fn[w]), bool) for w in tr])
        m = HistGradientBoostingClassifier(max_iter=200, learning_rate=0.05,
                                           random_state=seed).fit(X, y)
        for w in g:
            S.append(m.predict_proba(F[w])[:, 1])
            Y.append(test[w][1])
    return auc(np.concatenate(S), np.concatenate(Y))


def log_z(scores, normal_scores) -> np.ndarray:
    r"""A score relative to one wearer's normal scores, under a log-normal model of them.

    .. math:: z = (\log s - m) / d, \quad m, d = \text{mean, SD of } \log c

    with ``c`` the scores of that wearer's normal (calibration) windows. Unlike the ratio to
    the median (the default calibration, :meth:`VAEDetector.calibrate_wearer`) it also
    divides by the wearer's normal spread, so the z of two modalities (or two window
    lengths) are on one scale and can be fused (:func:`fuse_z`). Not in the paper (an
    evaluation variant, docs/results/anomaly.md). ``scores`` (n,) > 0 or NaN;
    ``normal_scores`` (m,), at least 2 finite and positive. Returns (n,), NaN where
    ``scores`` is NaN.
    """
    c = np.asarray(normal_scores, dtype=np.float64)
    c = c[np.isfinite(c) & (c > 0)]
    if c.size < 2:
        raise ParameterError(f"log_z needs at least 2 finite positive normal scores, "
                             f"got {c.size}")
    lc = np.log(c)
    sd = float(np.std(lc))
    if not sd > 0:
        raise ParameterError("log_z: the normal scores are all equal (no spread)")
    s = np.asarray(scores, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.log(s) - float(np.mean(lc))) / sd


def fuse_z(zs, rule: str) -> np.ndarray:
    r"""Fuse calibrated scores ``zs`` (sequence of (n,) arrays from :func:`log_z`).

    ``"max"``: the largest z (an alarm when any part is unusual for this wearer);
    ``"poe"`` (product of experts): the sum of the parts' log tail probabilities under the
    standard normal, :math:`-\sum_m \log(1 - \Phi(z_m))`, i.e. the joint tail
    probability if the parts were independent. Returns (n,)."""
    if rule not in FUSIONS:
        raise ParameterError(f"fusion rule must be one of {FUSIONS}, got {rule!r}")
    z = np.asarray([np.asarray(v, dtype=np.float64) for v in zs])
    if rule == "max":
        return np.max(z, axis=0)
    from scipy.stats import norm
    return -np.sum(norm.logsf(z), axis=0)


def max_over_short(short_scores, n_sub: int) -> np.ndarray:
    """Multi-scale: each long window's score from the ``n_sub`` short windows inside it.

    Short and long windows start together every stride (:func:`make_windows`), so long
    window ``k`` holds short windows ``k .. k + n_sub - 1``, ``n_sub = (P_long - P_short) /
    stride_blocks + 1``; ``short_scores`` (n_long + n_sub - 1,) of one recording -> (n_long,)
    maxima (NaN if one of them is NaN: an invalid sample stays flagged)."""
    s = np.asarray(short_scores, dtype=np.float64)
    if s.size < n_sub:
        return np.empty(0)
    return np.lib.stride_tricks.sliding_window_view(s, n_sub).max(axis=1)


def _short_spec(spec_both: WindowSpec, short_window_s: float) -> tuple[WindowSpec, int]:
    """The multi-scale variant's short-window layout and its n_sub (checked)."""
    from dataclasses import replace
    short = replace(spec_both, window_s=float(short_window_s))
    diff = spec_both.n_points - short.n_points
    if diff <= 0 or diff % spec_both.stride_blocks:
        raise ParameterError(f"short_window_s={short_window_s} must be shorter than "
                             f"window_s={spec_both.window_s} by a whole number of strides "
                             f"({spec_both.stride_s} s)")
    return short, diff // spec_both.stride_blocks + 1


def _per_wearer_z(s, wid, normal: dict) -> np.ndarray:
    """:func:`log_z` of pooled scores ``s`` (n,), each against its wearer's ``normal[w]``."""
    out = np.full(len(s), np.nan)
    for w in np.unique(wid):
        m = wid == w
        out[m] = log_z(s[m], normal[w])
    return out


def _fusion_variants(err, cal_err, y, wid, specs: dict, short=None) -> dict:
    """AUCs of the calibrated-fusion (and multi-scale) variants on pooled windows.

    ``err``: {detector: (n, C) channel errors of the pooled test windows}; ``cal_err``:
    {detector: {wearer: (m, C) channel errors of its calibration windows}}; ``specs``: the
    detectors' layouts (:func:`detector_specs`); ``y``, ``wid`` (n,) labels and wearer of
    each window; ``short``: None, or ({detector: (n,) :func:`max_over_short` scores},
    {detector: {wearer: (m,) the same of its calibration walk}}). Returns {variant:
    {detector: AUC}}. The modality fusion splits the errors of the detector with both
    modalities as channels ("both_channels" in the modalities ablation, else "both").
    """
    multi = "both_channels" if "both_channels" in err else "both"
    tau = np.array([c.startswith(("tau_", "dev_tau_")) for c in specs[multi].channels])
    zs = {inp: _per_wearer_z(e.mean(axis=1), wid,
                             {w: c.mean(axis=1) for w, c in cal_err[inp].items()})
          for inp, e in err.items()}
    out = {"log_z": {inp: auc(z, y) for inp, z in zs.items()}}
    eb, cb = err[multi], cal_err[multi]
    part = {name: _per_wearer_z(eb[:, m].mean(axis=1), wid,
                                {w: c[:, m].mean(axis=1) for w, c in cb.items()})
            for name, m in (("torque", tau), ("encoder", ~tau))}
    for rule in FUSIONS:
        # the channel-layout VAE's reconstruction error split by modality, calibrated, fused
        out[f"modality_fusion_{rule}"] = {multi: auc(fuse_z(
            [part["torque"], part["encoder"]], rule), y)}
        # two single-input VAEs, each calibrated, fused
        out[f"late_fusion_{rule}"] = {"both": auc(fuse_z([zs["torque"], zs["encoder"]],
                                                         rule), y)}
    if short is not None:
        s_short, c_short = short
        zsh = {inp: _per_wearer_z(s, wid, c_short[inp]) for inp, s in s_short.items()}
        out["short_only"] = {inp: auc(z, y) for inp, z in zsh.items()}
        for rule in FUSIONS:
            out[f"multiscale_{rule}"] = {inp: auc(fuse_z([zs[inp], zsh[inp]], rule), y)
                                         for inp in zsh}
    return out


def _machine() -> dict:
    import torch

    from exohil.machine import machine_info
    return machine_info(torch=torch.__version__, torch_threads=1)


def train_from_source(source, wearers, *, spec: WindowSpec, seconds: float, epochs: int,
                      seed: int, tasks=TASKS, progress=None, mode=None, **vae_kw):
    """Windows of normal recordings of ``wearers`` over ``tasks`` -> fitted VAEDetector.

    ``mode``: recording mode (None: the source's). Returns (detector, X) with X the training
    windows (n, P, C) in ``spec``'s layout. A layout with a phase template: every recording
    is windowed with its own template, and the detector carries the population template of
    the walking recordings (replace it with :meth:`VAEDetector.calibrate_wearer_stream`).
    """
    Xs, walks = [], []
    for w in wearers:
        for task in tasks:
            rec = source.recording(w, task, seconds=seconds, mode=mode,
                                   seed=recording_seed("train", w, task, seed))
            Xs.append(windows_of(rec, spec, template="self")[0])
            if task == "walking" and spec.template_channels:
                walks.append(rec)
            if progress is not None:
                progress(1)
    X = np.concatenate(Xs)
    det = VAEDetector(spec, epochs=epochs, seed=seed, **vae_kw).fit(X)
    det.set_template(population_template(walks, spec))
    return det, X


def train_anomaly_model(dataset, *, inputs: str = "both", window_s: float = 1.0,
                        stride_s: float = 0.1, feature_rate_hz: float = 50.0,
                        seconds: float = 40.0, epochs: int = 60, seed: int = 0,
                        source: str = "auto", wearers=None, progress=None,
                        mode: str = "normative", torque: str = "spring",
                        template: str = "torque", score_pool_s: float | None = SCORE_POOL_S,
                        ablation: str = "modalities", **vae_kw):
    """Train the conflict detector on normal recordings of a cohort.

    Every wearer of ``dataset`` (or the ids in ``wearers``) is simulated in ``mode``
    ("normative", the default: the normal data the controller sees in use; or
    "transparent": the robot follows the wearer) for ``seconds`` per task
    over all five tasks. ``torque``: the torque channels (:data:`TORQUE_SOURCES`; "dob" needs
    an impedance mode). ``template``: phase-template deviation channels (:data:`TEMPLATES`;
    the model then carries the population template of the cohort's walking, to be replaced
    per wearer with :meth:`VAEDetector.calibrate_wearer_stream`; default "torque", as the
    benchmark). ``score_pool_s``: the detector's score (:class:`VAEDetector`; default the
    benchmark's, :data:`SCORE_POOL_S`; None = the window MSE, eq. (s)). ``inputs``: a
    detector of the benchmark, by its name in :func:`detector_specs` under ``ablation``
    (default "both" under "modalities": the benchmark's multimodal detector, which with a
    template has only the torque-deviation channels; "both_channels" the paper's channel
    layout; ``ablation="channels"`` reads ``inputs`` as :attr:`WindowSpec.inputs`). Returns
    ``(detector, summary)``, summary a JSON-ready dict (source, mode,
    wearers, windows, channels, quantiles, losses, template kind, time).
    """
    t0 = time.perf_counter()
    check_mode(mode)
    src = make_source(source, n_wearers=len(dataset.wearer_ids), seed=seed, dataset=dataset,
                      mode=mode)
    ids = list(src.wearer_ids)
    if wearers is not None:
        missing = [w for w in wearers if w not in ids]
        if missing:
            raise ParameterError(f"wearers {missing} are not in the cohort ({len(ids)} wearers)")
        idx = [ids.index(w) for w in wearers]
    else:
        idx = list(range(len(ids)))
    specs = detector_specs(WindowSpec(window_s, stride_s, src.sample_rate_hz, feature_rate_hz,
                                      src.joints, "both", torque, template), ablation)
    if inputs not in specs:
        raise ParameterError(f"inputs must be one of {tuple(specs)} (ablation {ablation!r}, "
                             f"template {template!r}), got {inputs!r}")
    spec = specs[inputs]
    det, X = train_from_source(src, idx, spec=spec, seconds=seconds, epochs=epochs, seed=seed,
                               progress=progress, score_pool_s=score_pool_s, **vae_kw)
    summary = {"source": src.name, "mode": mode, "wearers": [ids[k] for k in idx],
               "tasks": list(TASKS),
               "n_windows": int(X.shape[0]), "channels": list(spec.channels),
               "detector": inputs, "ablation": ablation,
               "modalities": list(spec.modalities),
               "spec": spec.to_dict(),
               "template": (None if det.template_ is None else det.template_.kind),
               "score_pool_s": det.score_pool_s,
               "normal_score_quantiles": {str(k): v for k, v in
                                          det.normal_score_quantiles_.items()},
               "threshold": det.threshold_, "loss_first": det.loss_history_[0],
               "loss_last": det.loss_history_[-1], "train_s": time.perf_counter() - t0}
    return det, summary


def _timing(det: VAEDetector, X: np.ndarray, reps: int) -> dict:
    import torch

    from exohil.learning.anomaly import StreamingScorer
    sc = StreamingScorer(det, 1.0 / det.spec.sample_rate_hz)
    xn = det._normalise(X[:1])[0].copy()
    net_np = sc._net
    t_np = np.empty(reps)
    for k in range(reps):
        t0 = time.perf_counter()
        net_np.score(xn)
        t_np[k] = time.perf_counter() - t0
    module = det.torch_module().eval()
    xt = torch.as_tensor(xn[None], dtype=torch.float32)
    t_th = np.empty(reps)
    with torch.no_grad():
        for k in range(reps):
            t0 = time.perf_counter()
            mu, _ = module.encode(xt)
            float(torch.mean((module.decode(mu) - xt) ** 2))
            t_th[k] = time.perf_counter() - t0
    # one full streaming update including the window scoring
    n = det.spec.window_samples * 3
    tau = np.zeros(len(det.spec.joints))
    q = np.zeros(len(det.spec.joints))
    t_push = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        sc.push(tau, q, 0.1 * k, tau)          # tau_hat read only by an observer model
        t_push[k] = time.perf_counter() - t0
    us = 1e6
    return {"score_window_numpy_us": {"median": float(np.median(t_np) * us),
                                      "p99": float(np.quantile(t_np, 0.99) * us)},
            "score_window_torch_us": {"median": float(np.median(t_th) * us),
                                      "p99": float(np.quantile(t_th, 0.99) * us)},
            "push_us": {"median": float(np.median(t_push) * us),
                        "p99": float(np.quantile(t_push, 0.99) * us),
                        "max": float(np.max(t_push) * us)}}



def _vae_kwargs(cfg, short: bool = False) -> dict:
    """:class:`VAEDetector` keywords of a benchmark config: its ``epochs``, ``seed`` and
    (not for the multi-scale variant's short-window models, ``short``) ``score_pool_s``,
    then ``cfg.extra["vae"]`` (which may override them, e.g. ``{"seed": 1}`` for the seed
    spread)."""
    kw = {"epochs": cfg.epochs, "seed": cfg.seed}
    if not short:
        kw["score_pool_s"] = cfg.score_pool_s
    return {**kw, **dict(cfg.extra.get("vae", {}))}

def run_benchmark(config: BenchConfig = QUICK, out_dir=None, progress=None,
                  dataset=None, model_out=None, draw=None) -> dict:
    """Run the benchmark; figures into ``out_dir`` when it and ``draw`` are given (see
    :mod:`exohil.studies.figures`; :func:`exohil.report.figures.draw`). Returns the JSON dict.

    ``model_out``: also save the multimodal ("both") detector trained on the training
    wearers there (the demo uses it downstream instead of training a second one).
    """
    import torch
    from threadpoolctl import threadpool_limits
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        # one BLAS thread: the numbers are per core, and an oversubscribed BLAS on a shared
        # machine slows the PCA baseline many times over
        with threadpool_limits(limits=1):
            return _run(config, out_dir, progress, dataset, model_out, draw)
    finally:
        torch.set_num_threads(torch_threads)


def check_config(cfg: BenchConfig) -> None:
    """ParameterError for a configuration the benchmark cannot run."""
    for s in cfg.scenarios:
        if s not in SCENARIOS:
            raise ParameterError(f"unknown scenario {s!r}; use {SCENARIOS}")
    if "medium" not in cfg.severities:
        raise ParameterError("the severities must include 'medium' (the headline AUC)")
    check_mode(cfg.mode)
    check_mode(cfg.train_mode)
    if cfg.torque not in TORQUE_SOURCES:
        raise ParameterError(f"torque must be one of {TORQUE_SOURCES}, got {cfg.torque!r}")
    if cfg.template not in TEMPLATES:
        raise ParameterError(f"template must be one of {TEMPLATES}, got {cfg.template!r}")
    if cfg.calibration not in CALIBRATIONS:
        raise ParameterError(f"calibration must be one of {CALIBRATIONS}, "
                             f"got {cfg.calibration!r}")
    if cfg.ablation not in ABLATIONS:
        raise ParameterError(f"ablation must be one of {ABLATIONS}, got {cfg.ablation!r}")
    if not (isinstance(cfg.n_train, int) and isinstance(cfg.n_test, int)
            and cfg.n_train >= 1 and cfg.n_test >= 1):
        raise ParameterError(f"n_train and n_test must be integers >= 1, got "
                             f"{cfg.n_train!r}, {cfg.n_test!r}")
    if isinstance(cfg.n_boot, bool) or not isinstance(cfg.n_boot, int) or cfg.n_boot < 1:
        raise ParameterError(f"n_boot must be an integer >= 1, got {cfg.n_boot!r}")
    if cfg.short_window_s is not None:
        if not (isinstance(cfg.short_window_s, (int, float))
                and math.isfinite(cfg.short_window_s) and cfg.short_window_s > 0):
            raise ParameterError(f"short_window_s must be a positive number of seconds or "
                                 f"None, got {cfg.short_window_s!r}")
        _short_spec(WindowSpec(cfg.window_s, cfg.stride_s, 1000.0, cfg.feature_rate_hz,
                               template=cfg.template), cfg.short_window_s)
    # a bad pooled-score duration fails here, before anything is simulated
    VAEDetector(WindowSpec(cfg.window_s, cfg.stride_s, 1000.0, cfg.feature_rate_hz,
                           template=cfg.template), score_pool_s=cfg.score_pool_s)
    if cfg.torque != "spring" and "transparent" in (cfg.mode, cfg.train_mode):
        raise ParameterError("the disturbance-observer torque (torque="
                             f"{cfg.torque!r}) is only logged in an impedance mode; the "
                             "transparent controller has no observer. Fix: mode and "
                             "train_mode 'normative', or torque='spring'")


def _run(cfg: BenchConfig, out_dir, progress, dataset, model_out=None,
         draw=None) -> dict:
    t_start = time.perf_counter()
    check_config(cfg)
    source = make_source(cfg.source, n_wearers=cfg.n_train + cfg.n_test, seed=cfg.seed,
                         dataset=dataset, warmup_s=cfg.warmup_s, mode=cfg.mode)
    if cfg.torque != "spring" and not hasattr(source, "mode"):
        raise ParameterError("the synthetic stand-in has no disturbance observer: use "
                             "torque='spring' or the simulator")
    n_w = len(source.wearer_ids)
    n_train, n_test = cfg.n_train, cfg.n_test
    if n_w < n_train + n_test:
        # a given cohort smaller than the configuration: keep a third (>= 1) held out
        if n_w < 2:
            raise ParameterError(f"the cohort has {n_w} wearer(s); the benchmark needs at "
                                 "least 2 (one to train on, one held out)")
        n_test = min(n_test, max(1, n_w // 3))
        n_train = n_w - n_test
    train_w = list(range(n_train))
    test_w = list(range(n_train, n_train + n_test))
    adv = progress or (lambda n=1: None)

    spec_both = WindowSpec(cfg.window_s, cfg.stride_s, source.sample_rate_hz,
                           cfg.feature_rate_hz, source.joints, "both", cfg.torque, cfg.template)
    specs = detector_specs(spec_both, cfg.ablation)
    lay = _Layout(specs, spec_both)
    lay_short, n_sub = (None, 0) if cfg.short_window_s is None else lay.short(
        cfg.short_window_s)
    spec_short = None if lay_short is None else lay_short.base

    # --- training windows (one layout holding every detector's channels) ---------------
    # with a phase template, each training recording is windowed with its own template
    t0 = time.perf_counter()
    Xtr, walks, Xtr_short = [], [], []
    for w in train_w:
        for task in TASKS:
            rec = source.recording(w, task, seconds=cfg.seconds_train, mode=cfg.train_mode,
                                   seed=recording_seed("train", w, task, cfg.seed))
            Xtr.append(lay.windows(rec, template="self")[0])
            if spec_short is not None:
                Xtr_short.append(lay_short.windows(rec, template="self")[0])
            if task == "walking" and spec_both.template_channels:
                walks.append(rec)
            adv(1)
    Xtr = np.concatenate(Xtr)
    pop_template = population_template(walks, spec_both)
    del walks
    t_sim_train = time.perf_counter() - t0

    # --- calibration and test windows ----------------------------------------------------
    # per-wearer calibration: a separate normal walking recording of each held-out wearer in
    # the test mode, as the first seconds of a new wearer's session would give online; with
    # a phase template it also gives the wearer's template (calibrate_wearer_stream)
    t0 = time.perf_counter()
    Xcal, tpl, Xcal_short = {}, {}, {}
    for w in test_w:
        rec = source.recording(w, "walking", seconds=cfg.seconds_test, mode=cfg.mode,
                               seed=recording_seed("calibration", w, cfg.seed))
        tpl[w] = rec_template(rec, spec_both)
        Xcal[w] = lay.windows(rec, template=tpl[w])[0]
        if spec_short is not None:                 # (the template has no window length)
            Xcal_short[w] = lay_short.windows(rec, template=tpl[w])[0]
        adv(1)
    test = {}        # (scenario, severity) -> (X, y, trace, wearer of each window)
    test_pop = {}    # scenario -> medium windows with the population template instead
    kinds = {}       # scenario -> conflict kind drawn per held-out wearer (walking)
    test_short = {}  # scenario -> [(wearer, short windows of one medium recording)]
    for sc in cfg.scenarios:
        for sev in cfg.severities:
            Xs, ys, ws = [], [], []
            trace = None
            for w in test_w:
                for task in cfg.test_tasks:
                    rec = source.recording(w, task, conflict=sc, severity=sev,
                                           seconds=cfg.seconds_test, mode=cfg.mode,
                                           # no severity in the seed: one wearer meets the
                                           # same conflict kind at every severity
                                           seed=recording_seed("test", w, task, sc, cfg.seed))
                    X, y, t_end = lay.windows(rec, template=tpl[w])
                    if sev == "medium" and pop_template is not None:
                        test_pop.setdefault(sc, []).append(
                            lay.windows(rec, template=pop_template)[0])
                    if sev == "medium" and spec_short is not None:
                        test_short.setdefault(sc, []).append(
                            (w, lay_short.windows(rec, template=tpl[w])[0]))
                    Xs.append(X)
                    ys.append(y)
                    ws.append(np.full(len(y), w))
                    if trace is None and task == "walking":
                        trace = (rec, t_end, X, w)
                    if sev == "medium" and task == "walking":
                        kinds.setdefault(sc, []).append(_kind_of(rec))
                    adv(1)
            test[sc, sev] = (np.concatenate(Xs), np.concatenate(ys), trace, np.concatenate(ws))
    t_sim_test = time.perf_counter() - t0

    # --- detectors -------------------------------------------------------------------
    dets, train_s = {}, {}
    base = {"pca": {}, "iforest": {}}
    ch = lay.index                      # each detector's channels in the combined windows
    names = tuple(specs)
    for inputs in names:
        spec = specs[inputs]
        X = Xtr[:, :, ch[inputs]]
        t0 = time.perf_counter()
        dets[inputs] = VAEDetector(spec, **_vae_kwargs(cfg)).fit(X)
        dets[inputs].set_template(pop_template)
        train_s[inputs] = time.perf_counter() - t0
        base["pca"][inputs] = PCADetector(spec, seed=cfg.seed).fit(X)
        base["iforest"][inputs] = IsolationForestDetector(
            spec, n_estimators=cfg.iforest_trees, seed=cfg.seed).fit(X)
        adv(1)
    dets_short = {}
    if spec_short is not None:
        Xtr_short = np.concatenate(Xtr_short)
        t0 = time.perf_counter()
        for inputs in names:
            dets_short[inputs] = VAEDetector(
                lay_short.specs[inputs], **_vae_kwargs(cfg, short=True)).fit(
                Xtr_short[:, :, lay_short.index[inputs]])
        train_s["short_windows"] = time.perf_counter() - t0
        del Xtr_short

    def table():
        return {sc: {sev: {} for sev in cfg.severities} for sc in cfg.scenarios}
    auc_raw, auc_cal, auc_2s, auc_w = table(), table(), table(), table()
    auc_pw = {sc: {} for sc in cfg.scenarios}
    # each held-out wearer's median normal score (raw), per detector and input: the
    # per-wearer calibration (VAEDetector.calibrate_wearer divides by the same median)

    def medians(d, inputs):
        return {w: float(np.nanmedian(d.score_samples(Xcal[w][:, :, ch[inputs]])))
                for w in test_w}
    med = {inputs: medians(dets[inputs], inputs) for inputs in names}
    base_med = {b: {inputs: medians(d[inputs], inputs) for inputs in names}
                for b, d in base.items()}
    # the residual-weighted score's own per-wearer medians
    cw = {inputs: dets[inputs].channel_weights_for("residual") for inputs in names}
    wmed = {inputs: {w: float(np.nanmedian((dets[inputs].channel_errors(
        Xcal[w][:, :, ch[inputs]]) * cw[inputs]).mean(axis=1))) for w in test_w}
        for inputs in names}
    base_raw = {b: table() for b in base}
    base_cal = {b: table() for b in base}
    calibrated = cfg.calibration == "wearer"
    roc = {}
    cal_err = {inputs: {w: dets[inputs].channel_errors(Xcal[w][:, :, ch[inputs]])
                        for w in test_w} for inputs in names}
    fusion, heads = {}, {}
    from sklearn.metrics import roc_curve
    for (sc, sev), (X, y, _, wid) in test.items():
        for inputs in names:
            Xi = X[:, :, ch[inputs]]
            e = dets[inputs].channel_errors(Xi)
            s = dets[inputs].score_samples(Xi)      # = e.mean(1) without score_pool_s
            scale = np.array([med[inputs][w] for w in wid])
            auc_raw[sc][sev][inputs] = auc(s, y)
            auc_cal[sc][sev][inputs] = auc(s / scale, y)
            with np.errstate(divide="ignore", invalid="ignore"):
                auc_2s[sc][sev][inputs] = auc(np.abs(np.log(s / scale)), y)
            if sev == "medium":
                # one wearer alone: the calibration (a positive factor) does not change it
                auc_pw[sc][inputs] = [auc(s[wid == w], y[wid == w]) for w in test_w]
                fusion.setdefault(sc, {})[inputs] = e
            sw = (e * cw[inputs]).mean(axis=1)
            if calibrated:
                sw = sw / np.array([wmed[inputs][w] for w in wid])
            auc_w[sc][sev][inputs] = auc(sw, y)
            if sev == "medium":
                head = s / scale if calibrated else s
                heads.setdefault(sc, {})[inputs] = (head, y, wid)
                ok = np.isfinite(head)
                if y[ok].any() and not y[ok].all():
                    fpr, tpr, _ = roc_curve(y[ok], head[ok])
                    roc[sc, inputs] = (fpr, tpr)
            for b, d in base.items():
                sb = d[inputs].score_samples(Xi)
                base_raw[b][sc][sev][inputs] = auc(sb, y)
                bscale = np.array([base_med[b][inputs][w] for w in wid])
                with np.errstate(divide="ignore", invalid="ignore"):
                    base_cal[b][sc][sev][inputs] = auc(sb / bscale, y)
    if spec_both.template_channels:
        # non-learned baseline: the window's mean squared torque deviation from the
        # wearer's template (the Fig. 12 stand-in's score on these windows)
        ti = np.array([k for k, c in enumerate(spec_both.channels) if c.startswith("dev_tau")])
        te = _template_energy_key(specs)
        emed = {w: float(np.nanmedian(np.mean(Xcal[w][:, :, ti] ** 2, axis=(1, 2))))
                for w in test_w}
        base_raw["template_energy"], base_cal["template_energy"] = table(), table()
        for (sc, sev), (X, y, _, wid) in test.items():
            se = np.mean(X[:, :, ti] ** 2, axis=(1, 2))
            base_raw["template_energy"][sc][sev][te] = auc(se, y)
            base_cal["template_energy"][sc][sev][te] = auc(
                se / np.array([emed[w] for w in wid]), y)
    # non-learned, per wearer by construction: feature z-scores against the calibration walk
    base_raw["feature_z"], base_cal["feature_z"] = table(), table()
    vae_fz = {sc: {} for sc in cfg.scenarios}    # variant: max(VAE score, feature_z)
    for (sc, sev), (X, y, _, wid) in test.items():
        for inputs in names:
            sz = feature_z_scores(X[:, :, ch[inputs]], wid,
                                  {w: Xcal[w][:, :, ch[inputs]] for w in test_w})
            base_raw["feature_z"][sc][sev][inputs] = base_cal["feature_z"][sc][sev][inputs] = \
                auc(sz, y)
            if sev == "medium" and calibrated:
                vae_fz[sc][inputs] = auc(np.fmax(heads[sc][inputs][0], sz), y)
    short_fused = {}
    for sc in cfg.scenarios:
        short = None
        if spec_short is not None:
            short = ({inputs: np.concatenate([max_over_short(dets_short[inputs].score_samples(
                Xs[:, :, lay_short.index[inputs]]), n_sub)
                for _, Xs in test_short[sc]]) for inputs in names},
                {inputs: {w: max_over_short(dets_short[inputs].score_samples(
                    Xcal_short[w][:, :, lay_short.index[inputs]]), n_sub)
                    for w in test_w} for inputs in names})
        _, y, _, wid = test[sc, "medium"]
        short_fused[sc] = _fusion_variants(fusion[sc], cal_err, y, wid, specs, short)
    auc_pop = None
    if test_pop:
        # what a saved model gives out of the box (no calibrate_wearer_stream): the training
        # wearers' pooled template and the raw score
        auc_pop = {sc: {inputs: auc(dets[inputs].score_samples(
            np.concatenate(test_pop[sc])[:, :, ch[inputs]]), test[sc, "medium"][1])
            for inputs in names} for sc in test_pop}
    auc_sev = auc_cal if calibrated else auc_raw
    base_auc = base_cal if calibrated else base_raw
    # wearer-level (cluster) bootstrap of the headline: the interval of each detector's
    # pooled AUC, and of "both" minus each single input on the same resamples
    auc_ci, auc_diff = {}, {}
    for sc, hd in heads.items():
        hb, y, wid = hd["both"]
        auc_ci[sc] = {inp: wearer_bootstrap_auc(h, y, wid, n_boot=cfg.n_boot)["ci95"]
                      for inp, (h, _, _) in hd.items()}
        auc_diff[sc] = {}
        for inp in (n for n in names if n != "both"):
            r = wearer_bootstrap_auc(hb, y, wid, n_boot=cfg.n_boot, reference=hd[inp][0])
            auc_diff[sc][f"both_minus_{inp}"] = {k: r[k] for k in (
                "difference", "difference_ci95", "p_not_above")}

    timings = _timing(dets["both"], Xtr[:1][:, :, ch["both"]], cfg.timing_reps)
    if model_out is not None:
        dets["both"].save(model_out)         # uncalibrated: calibrate_wearer per new wearer
    timings.update({"train_vae_s": train_s, "simulate_train_s": t_sim_train,
                    "simulate_test_s": t_sim_test})

    figures = []
    if out_dir is not None and draw is not None:
        figures = draw("anomaly", figure_data(roc, test, dets, names, cfg,
                                              med["both"] if calibrated else None, tpl),
                       Path(out_dir))
    timings["total_s"] = time.perf_counter() - t_start

    npw = timings["score_window_numpy_us"]["median"]
    thw = timings["score_window_torch_us"]["median"]

    def medium(t):
        return {sc: dict(t[sc]["medium"]) for sc in cfg.scenarios}
    is_sim = hasattr(source, "mode")
    result = {
        "benchmark": "anomaly",
        "source": (f"exohil.sim (train: {cfg.train_mode} mode, test: {cfg.mode} mode)"
                   if is_sim else source.name),
        "protocol": {"train_mode": cfg.train_mode if is_sim else None,
                     "mode": cfg.mode if is_sim else None, "torque": cfg.torque,
                     "calibration": cfg.calibration, "template": cfg.template,
                     "score_pool_s": cfg.score_pool_s, "ablation": cfg.ablation},
        "detectors": _describe(specs),
        "auc": medium(auc_sev),
        "auc_ci95": auc_ci,
        "auc_difference": auc_diff,
        "auc_by_severity": auc_sev,
        "baselines": {b: medium(v) for b, v in base_auc.items()},
        "baselines_by_severity": base_auc,
        "baselines_uncalibrated": {b: medium(v) for b, v in base_raw.items()},
        "variants": {"uncalibrated": medium(auc_raw),
                     "wearer_calibrated": medium(auc_cal),
                     "residual_weighted": medium(auc_w),
                     "wearer_calibrated_two_sided": medium(auc_2s),
                     **({"population_template_uncalibrated": auc_pop} if auc_pop else {}),
                     **({"vae_feature_z_max": vae_fz} if calibrated else {}),
                     **_by_variant(short_fused)},
        "variants_by_severity": {"uncalibrated": auc_raw, "wearer_calibrated": auc_cal,
                                 "residual_weighted": auc_w,
                                 "wearer_calibrated_two_sided": auc_2s},
        "auc_per_wearer": auc_pw,
        "conflict_kinds": kinds,
        "normal_score_quantiles": {inp: {str(k): v for k, v in
                                         d.normal_score_quantiles_.items()}
                                   for inp, d in dets.items()},
        "n_windows": {"train": int(Xtr.shape[0]),
                      "test": {f"{sc}/{sev}": [int(len(y)), int(np.sum(y))]
                               for (sc, sev), (_, y, _, _) in test.items()},
                      "calibration_per_wearer": int(min(len(v) for v in Xcal.values()))},
        "timings": timings,
        "machine": _machine(),
        "cases": [{"name": "score_window", "metric": "median", "unit": "us", "value": npw,
                   "baseline": "torch_forward", "baseline_value": thw,
                   "speedup": thw / npw if npw > 0 else None}],
        "config": {**{k: v for k, v in asdict(cfg).items() if k != "extra"},
                   "n_train": len(train_w), "n_test": len(test_w),
                   "spec": spec_both.to_dict(), "train_wearers": [source.wearer_ids[w]
                                                                  for w in train_w],
                   "test_wearers": [source.wearer_ids[w] for w in test_w]},
        "figures": [str(f) for f in figures],
    }
    return result


def run_validation(config: BenchConfig = FULL, folds: int = 4, progress=None,
                   dataset=None) -> dict:
    """Choose settings without the held-out wearers: k-fold over the *training* wearers.

    The ``config.n_train`` training wearers are split into ``folds`` consecutive groups; for
    each group a VAE per input is trained on the other training wearers (all five tasks,
    ``config.train_mode``) and scored on the group's walking recordings with one conflict
    (medium severity, ``config.mode``), with the same recording seeds as
    :func:`run_benchmark` uses for held-out wearers, and each wearer's own calibration
    recording. ``config.extra["vae"]`` (a dict) is passed to :class:`VAEDetector`.

    Returns a JSON-ready dict: ``auc`` / ``auc_uncalibrated`` ({scenario: {input: AUC}}
    pooled over all validation wearers), ``auc_per_wearer``, ``conflict_kinds``, ``config``;
    with ``config.supervised_ceiling`` also ``supervised_ceiling`` ({"gbm" | "cnn":
    {scenario: {input: AUC}}} of :func:`supervised_ceiling` and
    :func:`supervised_ceiling_cnn` on the same windows and folds).
    The held-out wearers of :func:`run_benchmark` are never simulated here.
    """
    import torch
    from threadpoolctl import threadpool_limits
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            return _validate(config, folds, progress, dataset)
    finally:
        torch.set_num_threads(torch_threads)


def _validate(cfg: BenchConfig, folds: int, progress, dataset) -> dict:
    t_start = time.perf_counter()
    check_config(cfg)
    if not (isinstance(folds, int) and 2 <= folds <= cfg.n_train):
        raise ParameterError(f"folds must be an integer in 2..n_train={cfg.n_train}, "
                             f"got {folds!r}")
    source = make_source(cfg.source, n_wearers=cfg.n_train + cfg.n_test, seed=cfg.seed,
                         dataset=dataset, warmup_s=cfg.warmup_s, mode=cfg.mode)
    if cfg.torque != "spring" and not hasattr(source, "mode"):
        raise ParameterError("the synthetic stand-in has no disturbance observer: use "
                             "torque='spring' or the simulator")
    if len(source.wearer_ids) < cfg.n_train:
        raise ParameterError(f"the cohort has {len(source.wearer_ids)} wearers, fewer than "
                             f"n_train={cfg.n_train}")
    adv = progress or (lambda n=1: None)
    vae_kw = dict(cfg.extra.get("vae", {}))
    spec_both = WindowSpec(cfg.window_s, cfg.stride_s, source.sample_rate_hz,
                           cfg.feature_rate_hz, source.joints, "both", cfg.torque, cfg.template)
    specs = detector_specs(spec_both, cfg.ablation)
    names = tuple(specs)
    lay = _Layout(specs, spec_both)
    ch = lay.index
    lay_short, n_sub = (None, 0) if cfg.short_window_s is None else lay.short(
        cfg.short_window_s)
    spec_short = None if lay_short is None else lay_short.base
    train_w = list(range(cfg.n_train))
    Xtr, Xte, Xcal, kinds = {}, {}, {}, {}
    Str, Ste, Scal = {}, {}, {}                    # the same in the short layout (variant)
    for w in train_w:
        # as in run_benchmark: training recordings with their own (in-sample) templates,
        # a scored wearer's conflict recordings with the template of its calibration walk
        recs = [source.recording(w, task, seconds=cfg.seconds_train, mode=cfg.train_mode,
                                 seed=recording_seed("train", w, task, cfg.seed))
                for task in TASKS]
        Xtr[w] = [lay.windows(r, template="self")[0] for r in recs]
        if spec_short is not None:
            Str[w] = [lay_short.windows(r, template="self")[0] for r in recs]
        del recs
        adv(1)
        rec = source.recording(w, "walking", seconds=cfg.seconds_test, mode=cfg.mode,
                               seed=recording_seed("calibration", w, cfg.seed))
        tpl = rec_template(rec, spec_both)
        Xcal[w] = lay.windows(rec, template=tpl)[0]
        if spec_short is not None:
            Scal[w] = lay_short.windows(rec, template=tpl)[0]
        for sc in cfg.scenarios:
            rec = source.recording(w, "walking", conflict=sc, severity="medium",
                                   seconds=cfg.seconds_test, mode=cfg.mode,
                                   seed=recording_seed("test", w, "walking", sc, cfg.seed))
            Xte[w, sc] = lay.windows(rec, template=tpl)[:2]
            if spec_short is not None:
                Ste[w, sc] = lay_short.windows(rec, template=tpl)[0]
            kinds[w, sc] = _kind_of(rec)
        adv(1)
    groups = [list(g) for g in np.array_split(np.array(train_w), folds)]
    scores = {}                                   # (inputs, w, sc) -> (raw s, y, median)
    errs, cal_errs = {}, {}                       # channel errors (fusion variants)
    short_s, short_cal = {}, {}                   # max_over_short scores (multi-scale)
    for g in groups:
        fit_w = [w for w in train_w if w not in g]
        X = np.concatenate([x for w in fit_w for x in Xtr[w]])
        for inputs in names:
            idx = ch[inputs]
            det = VAEDetector(specs[inputs], **_vae_kwargs(cfg)).fit(X[:, :, idx])
            for w in g:
                cal_errs[inputs, int(w)] = det.channel_errors(Xcal[w][:, :, idx])
                med = float(np.nanmedian(det.score_samples(Xcal[w][:, :, idx])))
                for sc in cfg.scenarios:
                    Xw, y = Xte[w, sc]
                    errs[inputs, int(w), sc] = det.channel_errors(Xw[:, :, idx])
                    scores[inputs, int(w), sc] = (det.score_samples(Xw[:, :, idx]), y, med)
        if spec_short is not None:
            XS = np.concatenate([x for w in fit_w for x in Str[w]])
            for inputs in names:
                idx = lay_short.index[inputs]
                det = VAEDetector(lay_short.specs[inputs],
                                  **_vae_kwargs(cfg, short=True)).fit(XS[:, :, idx])
                for w in g:
                    short_cal[inputs, int(w)] = max_over_short(
                        det.score_samples(Scal[w][:, :, idx]), n_sub)
                    for sc in cfg.scenarios:
                        short_s[inputs, int(w), sc] = max_over_short(
                            det.score_samples(Ste[w, sc][:, :, idx]), n_sub)
            del XS
        adv(1)
    out_cal = {sc: {} for sc in cfg.scenarios}
    out_raw = {sc: {} for sc in cfg.scenarios}
    per_w = {sc: {} for sc in cfg.scenarios}
    for sc in cfg.scenarios:
        for inputs in names:
            parts = [scores[inputs, w, sc] for w in train_w]
            s = np.concatenate([p[0] for p in parts])
            y = np.concatenate([p[1] for p in parts])
            m = np.concatenate([np.full(len(p[1]), p[2]) for p in parts])
            out_raw[sc][inputs] = auc(s, y)
            out_cal[sc][inputs] = auc(s / m, y)
            per_w[sc][inputs] = [auc(p[0], p[1]) for p in parts]
    fused = {}
    for sc in cfg.scenarios:
        y = np.concatenate([Xte[w, sc][1] for w in train_w])
        wid = np.concatenate([np.full(len(Xte[w, sc][1]), w) for w in train_w])
        err = {inp: np.concatenate([errs[inp, w, sc] for w in train_w]) for inp in names}
        cal = {inp: {w: cal_errs[inp, w] for w in train_w} for inp in names}
        short = None
        if spec_short is not None:
            short = ({inp: np.concatenate([short_s[inp, w, sc] for w in train_w])
                      for inp in names},
                     {inp: {w: short_cal[inp, w] for w in train_w} for inp in names})
        fused[sc] = _fusion_variants(err, cal, y, wid, specs, short)
    energy = None
    if spec_both.template_channels:
        # the non-learned baseline of run_benchmark: mean squared torque deviation
        ti = np.array([k for k, c in enumerate(spec_both.channels) if c.startswith("dev_tau")])
        te = _template_energy_key(specs)
        energy = {}
        for sc in cfg.scenarios:
            ss, yy = [], []
            for w in train_w:
                med = float(np.nanmedian(np.mean(Xcal[w][:, :, ti] ** 2, axis=(1, 2))))
                Xw, y = Xte[w, sc]
                ss.append(np.mean(Xw[:, :, ti] ** 2, axis=(1, 2)) / med)
                yy.append(y)
            energy[sc] = {te: auc(np.concatenate(ss), np.concatenate(yy))}
    feature_z, vae_fz = {sc: {} for sc in cfg.scenarios}, {sc: {} for sc in cfg.scenarios}
    for sc in cfg.scenarios:
        y = np.concatenate([Xte[w, sc][1] for w in train_w])
        for inp in names:
            idx = ch[inp]
            fz = np.concatenate([feature_z_scores(
                Xte[w, sc][0][:, :, idx], np.full(len(Xte[w, sc][1]), w),
                {w: Xcal[w][:, :, idx]}) for w in train_w])
            feature_z[sc][inp] = auc(fz, y)
            s_cal = np.concatenate([scores[inp, w, sc][0] / scores[inp, w, sc][2]
                                    for w in train_w])
            vae_fz[sc][inp] = auc(np.fmax(s_cal, fz), y)
    ceiling = None
    if cfg.supervised_ceiling:
        gl = [[int(w) for w in g] for g in groups]
        ceiling = {}
        for name, fn in (("gbm", supervised_ceiling), ("cnn", supervised_ceiling_cnn)):
            ceiling[name] = {sc: {inp: fn(
                {w: (Xte[w, sc][0][:, :, ch[inp]], Xte[w, sc][1]) for w in train_w},
                {w: Xcal[w][:, :, ch[inp]] for w in train_w}, gl,
                seed=cfg.seed) for inp in names} for sc in cfg.scenarios}
    is_sim = hasattr(source, "mode")
    return {
        "benchmark": "anomaly_validation",
        "source": (f"exohil.sim (train: {cfg.train_mode} mode, test: {cfg.mode} mode)"
                   if is_sim else source.name),
        "protocol": {"train_mode": cfg.train_mode if is_sim else None,
                     "mode": cfg.mode if is_sim else None, "torque": cfg.torque,
                     "calibration": cfg.calibration, "template": cfg.template,
                     "score_pool_s": cfg.score_pool_s, "folds": folds,
                     "ablation": cfg.ablation},
        "detectors": _describe(specs),
        "auc": out_cal if cfg.calibration == "wearer" else out_raw,
        "auc_uncalibrated": out_raw, "auc_wearer_calibrated": out_cal,
        "auc_per_wearer": per_w,
        "variants": {**_by_variant(fused),
                     **({"vae_feature_z_max": vae_fz} if cfg.calibration == "wearer" else {})},
        "baselines": {"feature_z": feature_z,
                      **({"template_energy": energy} if energy is not None else {})},
        **({"supervised_ceiling": ceiling} if ceiling is not None else {}),
        "conflict_kinds": {sc: [kinds[w, sc] for w in train_w] for sc in cfg.scenarios},
        "validation_wearers": [source.wearer_ids[w] for w in train_w],
        "folds": [[source.wearer_ids[w] for w in g] for g in groups],
        "vae": vae_kw, "spec": spec_both.to_dict(),
        "total_s": time.perf_counter() - t_start,
        "machine": _machine(),
    }


def _by_variant(per_scenario: dict) -> dict:
    """{scenario: {variant: v}} -> {variant: {scenario: v}}."""
    out = {}
    for sc, d in per_scenario.items():
        for name, v in d.items():
            out.setdefault(name, {})[sc] = v
    return out


def _kind_of(rec) -> str | None:
    return rec.get("conflict_kind")


def figure_data(roc, test, dets, names, cfg, med=None, tpl=None) -> dict:
    """What the ROC and trace figures show (drawn by ``exohil.report.figures_anomaly``).

    ``med`` ({wearer: median normal score}) calibrates the trace, ``tpl`` ({wearer:
    PhaseTemplate}) gives the trace wearer's template. Returns ``{"scenarios", "names",
    "roc": {scenario: {inputs: (fpr, tpr)}}, "traces": {scenario: {...}}}``; a trace holds the
    held-out wearer's walking recording (``time_s``, ``label``, ``tau_spring_knee_l``), the
    streaming score (``score_t``, ``score``), ``calibrated``, ``threshold`` and ``mode``.
    """
    from exohil.learning.anomaly import StreamingScorer
    scen = list(cfg.scenarios)
    out = {"scenarios": scen, "names": list(names),
           "roc": {sc: {inp: roc[sc, inp] for inp in names if (sc, inp) in roc}
                   for sc in scen},
           "traces": {}}
    for sc in scen:
        trace = test[sc, "medium"][2]
        if trace is None:
            continue
        rec, w = trace[0], trace[3]
        det = dets["both"]
        if tpl is not None and tpl.get(w) is not None:
            det.set_template(tpl[w])
        scale = 1.0 if med is None else 1.0 / med[w]
        th = rec.get("tau_hat")
        if th is None:
            th = rec["tau_spring"]            # not read by a spring-torque model
        scorer = StreamingScorer(det, 1.0 / det.spec.sample_rate_hz, joints=rec["joints"])
        ts, ss = [], []
        for k in range(rec["time_s"].size):
            if scorer.push(rec["tau_spring"][k], rec["q"][k], rec["phase"][k], th[k]):
                ts.append(rec["time_s"][k])
                ss.append(scorer.score * scale)
        out["traces"][sc] = {
            "time_s": rec["time_s"], "label": rec["label"],
            "tau_spring_knee_l": rec["tau_spring"][:, 0], "score_t": np.asarray(ts),
            "score": np.asarray(ss), "calibrated": med is not None,
            "threshold": float(det.threshold_),
            "mode": cfg.mode if source_is_sim(rec) else "stand-in"}
    return out


@dataclass(frozen=True)
class ValidationConfig:
    """Which protocol ``exohil anomaly benchmark`` runs: the held-out benchmark
    (:func:`run_benchmark`) or, with ``validate``, the k-fold validation over the training
    wearers (:func:`run_validation` with ``folds`` folds)."""

    validate: bool = False
    folds: int = 4


_CONFIG_HELP = {
    "n_train": "Training wearers.",
    "n_test": "Held-out wearers; the cohort is drawn with n_train + n_test wearers (another "
              "draw for another size). Not with validate.",
    "seconds_train": "Simulated seconds per training recording (wearer and task).",
    "seconds_test": "Simulated seconds per test recording.",
    "epochs": "Training epochs of each VAE.",
    "test_tasks": "Tasks of the test recordings.",
    "warmup_s": "Seconds simulated before a recording starts.",
    "scenarios": "Conflict scenarios (asynchronisation, imbalance, holding).",
    "severities": "Conflict severities (low, medium, high; medium is the headline).",
    "window_s": "Window length (s).",
    "stride_s": "Window stride (s).",
    "feature_rate_hz": "Rate inside a window after block averaging (Hz).",
    "iforest_trees": "Trees of the isolation-forest baseline.",
    "timing_reps": "Repetitions of the one-window timing.",
    "seed": "Seed of cohort, simulation and training (the --seed option).",
    "source": "Recordings: auto | sim | synthetic (the --source option).",
    "mode": "Recording mode of the test and calibration recordings: normative (the robot "
            "assists, as in use) | transparent.",
    "train_mode": "Recording mode of the training recordings: normative | transparent.",
    "torque": "Torque channels: spring | dob | spring+dob (dob = the controller's "
              "disturbance observer; normative recordings only).",
    "calibration": "wearer (score / the held-out wearer's normal median) | none (raw score).",
    "template": "Phase-template deviation channels: torque | torque+angle | none (the "
                "paper's raw windows); templates from each wearer's normal walking.",
    "short_window_s": "Also measure the multi-scale variant: a second VAE per input on "
                      "windows of this length (s), fused with the long one "
                      "(variants.multiscale_*); \"none\" = off.",
    "score_pool_s": "Score of the 1 s detectors: the largest mean squared error over runs "
                    "of this length (s) inside the window; \"none\" = the window's mean "
                    "squared error, eq. (s).",
    "n_boot": "Resamples of the wearer bootstrap of the headline AUCs.",
    "ablation": "The detectors: modalities (both = the multimodal detector, torque = the "
                "interaction torque alone, encoder = the angle and phase alone, plus "
                "both_channels, the paper's channel layout) | channels (the channel subsets "
                "of the paper's layout).",
    "supervised_ceiling": "With validate: also fit supervised classifiers on the other "
                          "folds' labels (gradient boosting, a small CNN): what the windows "
                          "carry (supervised_ceiling in the JSON).",
    "extra": "Keyword arguments of the VAEs, as a table: [extra.vae] seed = 1 trains the "
             "VAEs with their own seed (default: seed).",
    "validate": "Run the k-fold validation over the training wearers instead of the "
                "held-out benchmark (to choose settings without the held-out wearers).",
    "folds": "Folds of the validation.",
}

#: The keys of ``exohil anomaly benchmark --config`` (:mod:`exohil.studies.config`).
CONFIG = StudyConfig("anomaly", "exohil anomaly benchmark", (BenchConfig, ValidationConfig),
                     _CONFIG_HELP)


def configure(table: ConfigTable | None = None, *, quick: bool = False,
              seed: int | None = None, source: str | None = None
              ) -> tuple[BenchConfig, ValidationConfig]:
    """The benchmark's configuration: :data:`QUICK` or :data:`FULL`, then the config
    ``table`` (:func:`exohil.studies.config.load_config` with :data:`CONFIG`), then ``seed``
    and ``source`` when given. Checked (:func:`check_config`)."""
    cfg, run = QUICK if quick else FULL, ValidationConfig()
    if table is not None:
        cfg, run = table.apply(cfg, run)
        if run.validate and "n_test" in table:
            raise ConfigError("n_test sets the benchmark's held-out wearers; the validation "
                              "never uses them", path=table.origins["n_test"],
                              fix="drop n_test or validate")
    if seed is not None:
        cfg = replace(cfg, seed=seed)
    if source is not None:
        cfg = replace(cfg, source=source)
    if cfg.supervised_ceiling and not run.validate:
        raise ConfigError("supervised_ceiling is a validation diagnostic (it needs labelled "
                          "folds)", path=table.origins.get("supervised_ceiling")
                          if table is not None else None,
                          fix="add validate = true (--config validate)")
    check_config(cfg)
    return cfg, run
