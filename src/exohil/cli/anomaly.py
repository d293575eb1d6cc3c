"""`exohil train anomaly` and `exohil benchmark anomaly`: the conflict detector (paper sec. V)."""

from __future__ import annotations

from pathlib import Path

import typer

from exohil.cli import benchmark_app, train_app
from exohil.cli._common import emit_json, handle_errors, progress_bar, say, show_progress


@train_app.command("anomaly")
@handle_errors
def train_anomaly(
    cohort: Path = typer.Option(..., "--cohort", help="Cohort file (exohil cohort generate)."),
    out: Path = typer.Option(..., "--out", help="Model file to write (.npz)."),
    inputs: str = typer.Option("both", help="Which of the benchmark's detectors: both (the "
                               "multimodal one: with the torque template, the torque "
                               "deviations at the encoder phase) | torque (the interaction "
                               "torque alone) | encoder | both_channels (the paper's torque, "
                               "angle and phase channels); see --ablation."),
    ablation: str = typer.Option("modalities", help="What --inputs names: modalities "
                                 "(default; each detector uses exactly the modalities of "
                                 "its name) | channels (the channel subsets of the paper's "
                                 "layout, the earlier rounds' ablation)."),
    window_s: float = typer.Option(1.0, "--window-s", help="Window length (s)."),
    stride_s: float = typer.Option(0.1, "--stride-s", help="Window stride (s)."),
    feature_rate_hz: float = typer.Option(50.0, "--feature-rate-hz",
                                          help="Rate inside a window after block averaging."),
    seconds: float = typer.Option(40.0, help="Simulated seconds per wearer and task."),
    epochs: int = typer.Option(60, help="Training epochs."),
    seed: int = typer.Option(0, help="Seed of simulation and training."),
    source: str = typer.Option("auto", help="auto | sim | synthetic (stand-in)."),
    mode: str = typer.Option("normative", help="Recording mode of the normal data: normative "
                             "(the robot assists, as in use) | transparent."),
    torque: str = typer.Option("spring", help="Torque channels: spring | dob | spring+dob "
                               "(dob = the controller's disturbance observer; normative only)."),
    template: str = typer.Option("torque", help="Phase-template deviation channels: torque "
                                 "(default) | torque+angle | none (the paper's raw windows). "
                                 "The model carries the cohort's pooled template; "
                                 "calibrate_wearer_stream replaces it per wearer."),
    score_pool_s: float | None = typer.Option(
        None, "--score-pool-s", help="Score = the largest mean squared error over runs of "
        "this length (s) inside a window (default: the benchmark's, "
        "anomaly_bench.SCORE_POOL_S); 0 = the window's mean squared error, eq. (s)."),
    json_: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
):
    """Train the VAE conflict detector on normal recordings of a cohort (all five tasks)."""
    from exohil.data import Dataset
    from exohil.studies.anomaly.benchmark import SCORE_POOL_S, train_anomaly_model

    pool = SCORE_POOL_S if score_pool_s is None else (score_pool_s or None)
    ds = Dataset.load(cohort)
    n = len(ds.wearer_ids) * 5 + epochs
    with progress_bar("train anomaly", n, show_progress(json_)) as adv:
        det, summary = train_anomaly_model(ds, inputs=inputs, window_s=window_s,
                                           stride_s=stride_s, feature_rate_hz=feature_rate_hz,
                                           seconds=seconds, epochs=epochs, seed=seed,
                                           source=source, progress=adv, mode=mode,
                                           torque=torque, template=template,
                                           score_pool_s=pool, ablation=ablation)
    det.save(out)
    summary["model"] = str(out)
    if json_:
        emit_json(summary)
    else:
        say(f"trained on {summary['n_windows']} windows of {len(summary['wearers'])} wearers "
            f"({summary['source']}); loss {summary['loss_first']:.3g} -> "
            f"{summary['loss_last']:.3g}; normal q99 = {summary['threshold']:.4g}")
        say(f"wrote {out}")


@benchmark_app.command("anomaly")
@handle_errors
def benchmark_anomaly(
    quick: bool = typer.Option(False, "--quick", help="Small run (< 60 s)."),
    out: Path | None = typer.Option(None, "--out", help="Directory for the figures."),
    seed: int = typer.Option(0, help="Seed of cohort, simulation and training."),
    source: str = typer.Option("auto", help="auto | sim | synthetic (stand-in)."),
    mode: str = typer.Option("normative", help="Recording mode of the test and calibration "
                             "recordings: normative | transparent."),
    train_mode: str = typer.Option("normative", "--train-mode",
                                   help="Recording mode of the training recordings."),
    torque: str = typer.Option("spring", help="Torque channels: spring | dob | spring+dob."),
    calibration: str = typer.Option("wearer", help="wearer (score / the held-out wearer's "
                                    "normal median) | none (raw score)."),
    template: str = typer.Option("torque", help="Phase-template deviation channels: torque "
                                 "(default) | torque+angle | none (the paper's raw windows); "
                                 "templates from each wearer's normal walking."),
    ablation: str = typer.Option("modalities", help="The ablation's detectors: modalities "
                                 "(default: both = the multimodal detector, torque = the "
                                 "interaction torque alone, encoder = the angle and phase "
                                 "alone, plus both_channels, the paper's channel layout) | "
                                 "channels (the channel subsets of the paper's layout; with a "
                                 "template its torque model uses the encoder phase: the "
                                 "earlier rounds' numbers)."),
    validate: bool = typer.Option(False, "--validate", help="Instead: k-fold validation over "
                                  "the training wearers only (how the settings were chosen)."),
    folds: int = typer.Option(4, help="Folds of --validate."),
    window_s: float | None = typer.Option(None, "--window-s", help="Window length (s)."),
    short_window_s: float | None = typer.Option(
        None, "--short-window-s", help="Also measure the multi-scale variant: a second VAE "
        "per input on windows of this length (s), fused with the 1 s one (variants."
        "multiscale_*; the headline auc is unchanged)."),
    held_out: int | None = typer.Option(
        None, "--held-out", help="Held-out wearers of the benchmark (default 6; the cohort "
        "is then drawn with n_train + N wearers, a different draw). Not with --validate."),
    score_pool_s: float | None = typer.Option(
        None, "--score-pool-s", help="Score of the 1 s detectors: the largest mean squared "
        "error over runs of this length (s) inside the window (default: "
        "anomaly_bench.SCORE_POOL_S); 0 = the window's mean squared error, eq. (s)."),
    vae_seed: int | None = typer.Option(
        None, "--vae-seed", help="Seed of the VAEs' training only (default: --seed, which "
        "also seeds the cohort and the recordings): the seed spread of the detectors."),
    supervised_ceiling: bool = typer.Option(
        False, "--supervised-ceiling", help="With --validate: also fit supervised "
        "classifiers (the other folds' labels: an oracle) on the same windows, gradient "
        "boosting on summary features and a small CNN: what the windows carry, to read the "
        "detector against (supervised_ceiling in the JSON)."),
    json_: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
):
    """AUC of the detector on held-out wearers: scenarios x inputs x severities, baselines.

    The protocol before the assisted default: --mode transparent --train-mode transparent
    --calibration none.
    """
    from dataclasses import replace

    from exohil.errors import ParameterError
    from exohil.studies.anomaly.benchmark import (
        FULL,
        QUICK,
        check_config,
        run_benchmark,
        run_validation,
    )

    cfg = replace(QUICK if quick else FULL, seed=seed, source=source, mode=mode,
                  train_mode=train_mode, torque=torque, calibration=calibration,
                  template=template, ablation=ablation)
    if window_s is not None:
        cfg = replace(cfg, window_s=window_s)
    if short_window_s is not None:
        cfg = replace(cfg, short_window_s=short_window_s)
    if score_pool_s is not None:
        cfg = replace(cfg, score_pool_s=score_pool_s or None)
    if vae_seed is not None:
        cfg = replace(cfg, extra={**cfg.extra, "vae": {**cfg.extra.get("vae", {}),
                                                       "seed": vae_seed}})
    if supervised_ceiling:
        if not validate:
            raise ParameterError("--supervised-ceiling is a validation diagnostic (it needs "
                                 "labelled folds). Fix: add --validate")
        cfg = replace(cfg, supervised_ceiling=True)
    if held_out is not None:
        if validate:
            raise ParameterError("--held-out sets the benchmark's held-out wearers; "
                                 "--validate never uses them. Fix: drop one of the two")
        cfg = replace(cfg, n_test=held_out)
    check_config(cfg)
    if validate:
        with progress_bar("validate anomaly", 2 * cfg.n_train + folds,
                          show_progress(json_)) as adv:
            res = run_validation(cfg, folds=folds, progress=adv)
        say(f"source: {res['source']}; k-fold over the training wearers "
            f"{res['validation_wearers'][0]}..{res['validation_wearers'][-1]} ({folds} folds)")
        for sc, v in res["auc"].items():
            say(f"{sc:<18}" + "".join(f"{k}={x:.3f}  " for k, x in v.items())
                + f"(calibration {calibration})")
        for model, per_sc in res.get("supervised_ceiling", {}).items():
            for sc, v in per_sc.items():
                say(f"{sc:<18}" + "".join(f"{k}={x:.3f}  " for k, x in v.items())
                    + f"(supervised ceiling, {model}: labels of the other folds)")
        if json_:
            emit_json(res)
        return
    n = (cfg.n_train * 5 + len(cfg.scenarios) * len(cfg.severities) * cfg.n_test
         * len(cfg.test_tasks) + cfg.n_test + 3)
    from exohil.report.figures import draw
    with progress_bar("benchmark anomaly", n, show_progress(json_)) as adv:
        res = run_benchmark(cfg, out_dir=out, progress=adv, draw=draw)
    pool = cfg.score_pool_s
    say(f"source: {res['source']}; torque {torque}, calibration {calibration}, "
        f"template {template}, ablation {ablation}, score "
        + ("window MSE" if pool is None else f"largest {pool:g} s run of the window"))
    say(f"{'scenario':<18}{'both':>8}{'torque':>8}{'encoder':>9}{'pca':>8}{'iforest':>9}"
        "   (AUC, medium severity)")
    for sc, v in res["auc"].items():
        b = res["baselines"]
        say(f"{sc:<18}{v['both']:8.3f}{v['torque']:8.3f}{v['encoder']:9.3f}"
            f"{b['pca'][sc]['both']:8.3f}{b['iforest'][sc]['both']:9.3f}")
    n_w = res["config"]["n_test"]
    say(f"95 % intervals, bootstrap over the {n_w} held-out wearers:" if n_w >= 2 else
        "no intervals: one held-out wearer (the bootstrap resamples wearers)")
    for sc, ci in (res["auc_ci95"].items() if n_w >= 2 else ()):
        d = res["auc_difference"][sc]["both_minus_torque"]
        say(f"{sc:<18}both [{ci['both'][0]:.3f}, {ci['both'][1]:.3f}]  torque "
            f"[{ci['torque'][0]:.3f}, {ci['torque'][1]:.3f}]  both - torque "
            f"{d['difference']:+.3f} [{d['difference_ci95'][0]:+.3f}, "
            f"{d['difference_ci95'][1]:+.3f}]")
    tm = res["timings"]
    say(f"score one window: numpy {tm['score_window_numpy_us']['median']:.1f} us (p99 "
        f"{tm['score_window_numpy_us']['p99']:.1f}), torch "
        f"{tm['score_window_torch_us']['median']:.1f} us; total {tm['total_s']:.1f} s")
    for f in res["figures"]:
        say(f"wrote {f}")
    if json_:
        emit_json(res)
