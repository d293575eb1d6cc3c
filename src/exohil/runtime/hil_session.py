"""Online HIL personalisation session (paper section VIII-D), with kill-safe resume.

Protocol, as in the paper: the wearer walks; the assistive profile (knee DMP weights) is
updated every 7th heel strike. Strides 1-6 of each period are measured with the current
profile and give one J_HIL value; during stride 7 the optimiser, in a worker thread, takes
that value (``tell``) and computes the next proposal (``ask``); the new profile starts at the
next heel strike (a phase boundary), cross-faded over the first ``blend_fraction`` of the
stride so that q_d has no jump. The control loop never waits for the optimiser: if the
proposal is not ready at the heel strike, the current profile keeps running, stride by stride,
until it is (``late_strides`` counts those strides, which cost walking time but are not
measured).

What drives the wearer (``evaluator`` in every result):

- ``"surrogate"`` (what exists today): :mod:`exohil.learning._bo_surrogate`, stride-level
  (101 samples per stride), an impedance/lag interaction model with an anomaly-score stand-in.
  The simulated session is faster than real time, so "ready at the heel strike" is decided
  from the optimiser's measured CPU time (its worker thread; the wall time on a shared
  machine is logged too): a proposal that took longer than a stride costs
  ``ceil(cpu / stride) - 1`` late strides of simulated walking.
- ``"simulator"``: :class:`exohil.learning._bo_simulator.SimulatorEvaluator`, the 1 kHz
  closed loop of :mod:`exohil.sim` (one continuous simulation; each new profile is queued
  into the running reference and takes over at the next heel strike) with the variable
  impedance controller and the VAE score (or a documented stand-in). Its ``walk`` returns
  the 1 kHz window (desired and measured knee angles, score) and a status; a window cut
  short by a fault or hit by a conflict is told to the optimiser as failed (no number).
  Simulated time is the simulation's own clock; late strides are charged as for the
  surrogate.

Convergence: the optimiser's box has been halved below 1.5 % (the authors' stop rule,
``HILBayesOpt.converged``) or the minutes are used up.

Files in ``out``: ``opt_state.json`` (+ ``.bak``; the optimiser state, saved after every
evaluation and proposal), ``session.json`` (progress: strides, simulated time; atomic),
``evaluations.jsonl`` (one line per completed evaluation, appended after the state was saved),
``result.json`` at the end (with the translated tasks when a knee translator is given).
"""

from __future__ import annotations

import concurrent.futures
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from exohil.data._storage import atomic_write_text
from exohil.errors import ParameterError, StateFileError
from exohil.learning.hil_cost import check_lambda, hil_cost

__all__ = ["LAMBDA_SWEEP", "EVALUATORS", "SessionConfig", "HILSession", "crossfade",
           "run_personalize", "plot_lambda_sweep", "profile_metrics", "sweep_summary",
           "wearer_from_dataset"]

LAMBDA_SWEEP = (0.0, 0.25, 0.5, 0.75, 1.0)


@dataclass(frozen=True)
class SessionConfig:
    """Session protocol parameters."""

    minutes: float = 14.0             # the paper's session length per walking task
    strides_per_update: int = 7       # update at every 7th heel strike
    strides_measured: int = 6         # strides 1-6 measure
    blend_fraction: float = 0.1       # cross-fade over the first 10 % of the first stride
    realtime: bool = False            # True: poll the worker without waiting (hardware)

    def __post_init__(self):
        if not self.minutes > 0:
            raise ParameterError(f"minutes must be > 0, got {self.minutes}")
        if not 1 <= self.strides_measured < self.strides_per_update:
            raise ParameterError("need 1 <= strides_measured < strides_per_update")
        if not 0.0 <= self.blend_fraction <= 1.0:
            raise ParameterError("blend_fraction must lie in [0, 1]")


def crossfade(q_old: np.ndarray, q_new: np.ndarray, blend_fraction: float) -> np.ndarray:
    """Desired cycle of the first stride after a switch, (n_points, n_joints).

    .. math:: q_d(\\phi) = (1 - b(\\phi))\\,q_{old}(\\phi) + b(\\phi)\\,q_{new}(\\phi),\\quad
              b = \\mathrm{smoothstep}(\\phi / (2\\pi\\,\\beta))

    starting at the heel strike (phase 0) with beta = ``blend_fraction``: continuous in value
    and slope at both ends of the blend, so the switch has no jump.
    """
    n = q_old.shape[0]
    u = np.linspace(0.0, 1.0, n)
    if blend_fraction <= 0:
        b = np.ones(n)
    else:
        x = np.clip(u / blend_fraction, 0.0, 1.0)
        b = x * x * (3.0 - 2.0 * x)
    return (1.0 - b)[:, None] * q_old + b[:, None] * q_new


def profile_metrics(q_d: np.ndarray) -> dict:
    """Amplitude (range, rad) and roughness (RMS 2nd difference, rad) per joint of a cycle."""
    q = np.asarray(q_d)
    d2 = np.diff(np.concatenate([q[-2:-1], q, q[1:2]]), n=2, axis=0)
    return {"amplitude_rad": (q.max(axis=0) - q.min(axis=0)).tolist(),
            "roughness_rad": np.sqrt(np.mean(d2 ** 2, axis=0)).tolist()}


class HILSession:
    """One online session: a wearer model (``evaluator``), an ask/tell optimiser, lambda.

    Parameters
    ----------
    evaluator : SurrogateEvaluator-like
        Has ``desired(w) -> (101, 2)``, ``response(q_d (k, 101, 2), rng) -> (q, s)``,
        ``wearer.stride_time_s``, ``lam`` and ``true_cost(w)`` (optional).
    optimizer : HILBayesOpt (or any ask/tell optimiser)
    out : directory for the session files
    config : SessionConfig
    seed : int
        Seed of the walking noise.
    """

    def __init__(self, evaluator, optimizer, out, *, config: SessionConfig | None = None,
                 seed: int = 0, evaluator_name: str = "surrogate"):
        self.ev = evaluator
        self.opt = optimizer
        self.out = Path(out)
        self.cfg = SessionConfig() if config is None else config
        self.seed = int(seed)
        self.evaluator_name = evaluator_name
        self.stride_s = float(evaluator.wearer.stride_time_s)
        # max_switch_step_rad: largest excess of a switching stride's sample-to-sample step
        # over the steps of the two profiles it blends (rad per 1 % of the cycle)
        self.progress = {"strides": 0, "sim_time_s": 0.0, "late_strides": 0,
                         "n_evaluations": 0, "max_switch_step_rad": 0.0}

    # --- files ---------------------------------------------------------------------------
    @property
    def progress_path(self) -> Path:
        return self.out / "session.json"

    @property
    def log_path(self) -> Path:
        return self.out / "evaluations.jsonl"

    def load_progress(self) -> None:
        """Read ``session.json`` after a resume (the optimiser state is the authority)."""
        if self.progress_path.exists():
            try:
                self.progress.update(json.loads(self.progress_path.read_text()))
            except json.JSONDecodeError as exc:
                raise StateFileError(f"{self.progress_path}: corrupt session progress "
                                     f"({exc})") from None
        # killed between the state save and the progress save: account the missing period
        missing = self.opt.n_told - int(self.progress["n_evaluations"])
        if missing > 0:
            self.progress["n_evaluations"] = self.opt.n_told
            self.progress["strides"] += missing * self.cfg.strides_per_update
            self.progress["sim_time_s"] += missing * self.cfg.strides_per_update * self.stride_s

    def _save_progress(self) -> None:
        atomic_write_text(self.progress_path, json.dumps(self.progress))

    # --- the loop ------------------------------------------------------------------------
    def _walk(self, cycles: np.ndarray, rng, record: bool = True, new=None):
        """Walk one stride per cycle; returns ``(q_d, q, s, status)`` of the window.

        The simulator gets the new profile ``new`` (all strides) and cross-fades to it itself
        (analytically); the surrogate gets the sampled cycles (the first cross-faded)."""
        n = cycles.shape[0]
        self.progress["strides"] += n
        if hasattr(self.ev, "walk"):                        # closed-loop simulator
            blend = 0.0
            if new is not None:
                cycles = np.broadcast_to(new, cycles.shape)
                blend = self.cfg.blend_fraction
            r = self.ev.walk(cycles, rng, record=record, blend=blend)
            self.progress["sim_time_s"] += r["seconds"]
            if not record:
                return None, None, None, r["status"]
            return r["q_d"], r["q"], r["s"], r["status"]
        q, s = self.ev.response(cycles, rng)
        self.progress["sim_time_s"] += n * self.stride_s
        q_d = cycles[:, :-1].reshape(-1, q.shape[-1])
        return q_d, q.reshape(-1, q.shape[-1]), s.reshape(-1), "ok"

    def _tell_ask(self, w, cost, status="ok") -> tuple[np.ndarray, float, float]:
        t0, c0 = time.perf_counter(), time.thread_time()
        if status == "ok":
            self.opt.tell(w, cost)
        else:
            self.opt.tell(w, None, status=status)
        nxt = self.opt.ask()
        return nxt, time.perf_counter() - t0, time.thread_time() - c0

    def run(self, progress=None) -> dict:
        """Walk until converged or the minutes are used up; returns the result summary."""
        cfg = self.cfg
        budget_s = cfg.minutes * 60.0
        tick = progress if progress is not None else (lambda n=1: None)
        tick(self.progress["sim_time_s"])
        w_cur = self.opt.ask()
        q_prev = self.ev.desired(w_cur)
        wall0 = time.perf_counter()
        ask_walls = []
        with concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                   thread_name_prefix="hil-opt") as pool:
            while self.progress["sim_time_s"] < budget_s and not self.opt.converged:
                rng = np.random.default_rng([self.seed, int(self.progress["strides"])])
                q_new = self.ev.desired(w_cur)
                cycles = np.broadcast_to(q_new, (cfg.strides_measured,) + q_new.shape).copy()
                cycles[0] = crossfade(q_prev, q_new, cfg.blend_fraction)
                # how much larger the biggest sample-to-sample step of the switching stride is
                # than that of the old and new profiles themselves (0 = no jump at all)
                step = float(np.max(np.abs(np.diff(cycles[0], axis=0))))
                own = max(float(np.max(np.abs(np.diff(q_prev, axis=0)))),
                          float(np.max(np.abs(np.diff(q_new, axis=0)))))
                self.progress["max_switch_step_rad"] = max(self.progress["max_switch_step_rad"],
                                                           step - own)
                t_before = self.progress["sim_time_s"]
                q_d, q, s, status = self._walk(cycles, rng, new=q_new)  # strides 1-6
                cost = hil_cost(q_d, q, s, self.ev.lam) if status == "ok" else math.nan
                if status == "ok" and not math.isfinite(cost):
                    status = "missing"
                fut = pool.submit(self._tell_ask, w_cur, cost, status)  # stride 7: optimiser
                self._walk(q_new[None], rng, record=False)
                late = 0
                if cfg.realtime:
                    while not fut.done():
                        self._walk(q_new[None], rng, record=False)
                        late += 1
                    nxt, wall, cpu = fut.result()
                else:
                    # faster than real time: charge the strides the proposal would have taken
                    # on a machine of its own (CPU time of the worker thread; the wall time
                    # on a shared machine is logged too)
                    nxt, wall, cpu = fut.result()
                    late = max(0, math.ceil(cpu / self.stride_s) - 1)
                    if late:
                        self._walk(np.broadcast_to(q_new, (late,) + q_new.shape), rng,
                                   record=False)
                ask_walls.append(cpu)
                self.progress["late_strides"] += late
                self.progress["n_evaluations"] = self.opt.n_told
                self._save_progress()
                rec = {"index": self.opt.n_told - 1, "cost": cost if math.isfinite(cost)
                       else None, "status": status, "sim_time_s": self.progress["sim_time_s"],
                       "late_strides": late, "optimizer_s": wall, "optimizer_cpu_s": cpu}
                with open(self.log_path, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps(rec) + "\n")
                tick(self.progress["sim_time_s"] - t_before)
                q_prev, w_cur = q_new, nxt
        return self.result(time.perf_counter() - wall0, ask_walls)

    def result(self, wall_s: float = math.nan, ask_walls=()) -> dict:
        X, costs, status = self.opt.observations()
        w_best, c_best = self.opt.best()
        q_best = self.ev.desired(w_best)
        q_start = self.ev.desired(self.opt.x0)
        start_cost = float(costs[0]) if costs.size else math.nan
        res = {
            "evaluator": self.evaluator_name, "lambda": self.ev.lam,
            "wearer": self.ev.wearer.wearer_id, "stride_time_s": self.stride_s,
            "n_evaluations": self.opt.n_told, "n_failed": int(sum(s != "ok" for s in status)),
            "start_cost": start_cost, "best_cost": c_best, "costs": costs.tolist(),
            "converged": bool(self.opt.converged),
            "bound_fraction": self.opt.bound_fraction, "n_halvings": self.opt.n_halvings,
            "simulated_minutes": self.progress["sim_time_s"] / 60.0,
            "strides": self.progress["strides"], "late_strides": self.progress["late_strides"],
            "max_switch_step_rad": self.progress["max_switch_step_rad"],
            "wall_s": wall_s,
            "optimizer_cpu_s_median": (float(np.median(ask_walls)) if len(ask_walls)
                                       else None),
            "best_weights": w_best.tolist(), "start_weights": self.opt.x0.tolist(),
            "q_d_best_rad": q_best.tolist(), "q_d_start_rad": q_start.tolist(),
            "q_h_rad": np.asarray(self.ev.wearer.q_h).tolist(),
            "best_profile": profile_metrics(q_best), "start_profile": profile_metrics(q_start),
            "wearer_profile": profile_metrics(self.ev.wearer.q_h),
            "config": asdict(self.cfg), "out": str(self.out),
        }
        res.update(self._model_best(X, status))
        if hasattr(self.ev, "score_source"):
            res["score_source"] = self.ev.score_source
            res["controller_faults"] = int(getattr(self.ev, "n_faults", 0))
            res["statuses"] = list(status)
        if hasattr(self.ev, "true_cost"):
            res["true_start_cost"] = self.ev.true_cost(self.opt.x0)
            res["true_best_cost"] = self.ev.true_cost(w_best)
        return res


    def _model_best(self, X: np.ndarray, status) -> dict:
        """The evaluated point with the lowest GP posterior mean (a noise-robust alternative
        to the best *observed* point, which a lucky window can win); reported, not deployed."""
        ok = np.array([s == "ok" for s in status], dtype=bool)
        if not hasattr(self.opt, "predict") or int(ok.sum()) < 2:
            return {"model_best_index": None}
        idx = np.flatnonzero(ok)
        mu, _ = self.opt.predict(X[idx])
        k = int(idx[int(np.argmin(mu))])
        q = self.ev.desired(X[k])
        return {"model_best_index": k, "model_best_predicted_cost": float(np.min(mu)),
                "model_best_weights": X[k].tolist(), "q_d_model_best_rad": q.tolist(),
                "model_best_profile": profile_metrics(q)}


def recheck_profiles(ev, res: dict, n: int, strides: int = 6) -> dict:
    """Walk the start, best-observed and model-best weights of a session result ``n`` times
    each (interleaved, each window ``strides`` measured strides after a cross-faded switch,
    plus the optimiser's stride as in a session) on evaluator ``ev``; J per window.

    Returns ``{name: {"mean", "sd", "n_ok", "costs"}}`` and ``"best_minus_start"`` (mean
    difference and its standard error, J units)."""
    from exohil.learning.hil_cost import hil_cost

    profiles = {"start": res["start_weights"], "best": res["best_weights"]}
    if res.get("model_best_weights") is not None:
        profiles["model_best"] = res["model_best_weights"]
    costs = {k: [] for k in profiles}
    for _ in range(int(n)):
        for name, w in profiles.items():
            q = ev.desired(np.asarray(w, dtype=np.float64))
            r = ev.walk(np.broadcast_to(q, (strides,) + q.shape), blend=0.1)
            c = hil_cost(r["q_d"], r["q"], r["s"], ev.lam) if r["status"] == "ok" else math.nan
            costs[name].append(float(c))
            ev.walk(q[None], record=False)
    out = {}
    for name, c in costs.items():
        a = np.asarray(c)
        ok = a[np.isfinite(a)]
        out[name] = {"mean": float(ok.mean()) if ok.size else math.nan,
                     "sd": float(ok.std(ddof=1)) if ok.size > 1 else math.nan,
                     "n_ok": int(ok.size), "costs": [None if not math.isfinite(v) else v
                                                     for v in c]}
    d = np.asarray(costs["best"]) - np.asarray(costs["start"])
    d = d[np.isfinite(d)]
    out["best_minus_start"] = {
        "mean": float(d.mean()) if d.size else math.nan,
        "se": float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else math.nan}
    return out


def sweep_summary(results: list[dict]) -> list[dict]:
    """Per lambda of a sweep: amplitude (range, deg) and roughness (RMS 2nd difference over
    the 101-sample cycle, mrad) of the optimised knee profile, mean of the two knees, next to
    those of the start profile and the wearer's intent (the paper's Fig. 13 finding: lambda = 1
    lazy / small amplitude, lambda = 0 fluctuating). ``best_is_start``: the best observation
    was the start vector itself (nothing to compare then)."""
    def mets(r, key):
        m = r.get(key)
        if not m:
            return None, None
        return (float(np.degrees(np.mean(m["amplitude_rad"]))),
                float(1e3 * np.mean(m["roughness_rad"])))

    rows = []
    for r in results:
        row = {"lambda": r["lambda"], "n_evaluations": r["n_evaluations"],
               "n_failed": r["n_failed"], "simulated_minutes": r["simulated_minutes"],
               "wall_s": r["wall_s"], "converged": r["converged"],
               "start_cost": r["start_cost"], "best_cost": r["best_cost"],
               "best_is_start": bool(np.array_equal(r["best_weights"], r["start_weights"]))}
        rc = r.get("recheck")
        if rc:
            for name in ("start", "best", "model_best"):
                if name in rc:
                    row[f"recheck_{name}_cost"] = rc[name]["mean"]
                    row[f"recheck_{name}_sd"] = rc[name]["sd"]
            row["recheck_best_minus_start"] = rc["best_minus_start"]
        for name, key in (("best", "best_profile"), ("model_best", "model_best_profile"),
                          ("start", "start_profile"), ("wearer", "wearer_profile")):
            row[f"{name}_amplitude_deg"], row[f"{name}_roughness_mrad"] = mets(r, key)
        rows.append(row)
    return rows


def wearer_from_dataset(dataset, wearer):
    """A surrogate wearer from a dataset's walking trials: mean knee cycle and stride time.

    The left heel strikes (``heel_strike_l``) cut each walking trial into cycles; each cycle
    of ``knee_l`` and ``knee_r`` is resampled to 101 points (0..100 %) and the cycles averaged.
    """
    from exohil.errors import DataError
    from exohil.learning._bo_surrogate import N_POINTS, SurrogateWearer, _periodic

    trials = dataset.require(wearer, "walking")
    cycles, strides = [], []
    for tr in trials:
        hs = np.asarray(tr.events.get("heel_strike_l", []), dtype=np.float64)
        if hs.size < 2 or "knee_l" not in tr.joints or "knee_r" not in tr.joints:
            continue
        q = tr.angles(["knee_l", "knee_r"])
        for a, b in zip(hs[:-1], hs[1:], strict=True):
            tt = np.linspace(a, b, N_POINTS)
            if a < tr.time_s[0] or b > tr.time_s[-1]:
                continue
            c = np.stack([np.interp(tt, tr.time_s, q[:, j]) for j in range(2)], axis=1)
            if np.all(np.isfinite(c)):
                cycles.append(c)
                strides.append(b - a)
    if not cycles:
        raise DataError(f"wearer {wearer!r}: no complete walking cycle with knee_l, knee_r "
                        f"and heel_strike_l events", fix="use a cohort with segmented walking")
    q_h = np.mean(cycles, axis=0)
    q_h = np.stack([_periodic(q_h[:, j]) for j in range(2)], axis=1)
    wid = dataset.wearer(wearer).wearer_id
    return SurrogateWearer(wid, q_h, float(np.median(strides)))


EVALUATORS = ("surrogate", "simulator")
#: the virtual cohort of a simulator session without ``--cohort``: generate_cohort(4, 7);
#: the session wearer is the given index (default: the last, W003, the "new" wearer)
SIM_DEFAULT_COHORT = (4, 7)


def _sim_dataset(cohort):
    from exohil.data import Dataset
    if cohort is not None:
        return Dataset.load(cohort) if not hasattr(cohort, "require") else cohort
    from exohil.data.cohort import generate_cohort
    return generate_cohort(*SIM_DEFAULT_COHORT, trials_per_task=2, cycles_per_trial=5)


def run_personalize(*, cohort=None, wearer: int = 0, lam: float = 0.5, minutes: float = 14.0,
                    out, seed: int = 0, resume: bool = False, use_backup: bool = False,
                    optimizer_kw: dict | None = None, translator=None, progress=None,
                    evaluator: str = "surrogate", anomaly_model=None,
                    evaluator_kw: dict | None = None, recheck: int = 0) -> dict:
    """``exohil personalize``: one session for one wearer and lambda; returns the result.

    ``evaluator="surrogate"``: ``cohort`` None uses the surrogate held-out wearers
    (:func:`make_wearers`, seed 2024). ``evaluator="simulator"``: the closed loop
    (:class:`~exohil.learning._bo_simulator.SimulatorEvaluator`) for wearer ``wearer`` of
    ``cohort`` (a file or a Dataset; None: ``generate_cohort(4, 7)``), the anomaly score from
    ``anomaly_model`` (a :func:`~exohil.learning.anomaly.load_detector` file, trained without
    this wearer) or the stand-in; ``evaluator_kw`` go to the evaluator (e.g. ``conflict``).
    ``translator``: a file of :func:`exohil.learning.translator.save_translators`; the
    optimised walking weights are then translated to its tasks (``result["translation"]``).
    ``recheck`` > 0 (simulator only): afterwards the start, best-observed and model-best
    profiles are walked again ``recheck`` times each, interleaved, on a fresh walk of the same
    wearer (another noise seed), ``result["recheck"]`` = mean / SD of J per profile: whether
    the "best" is better than the start or a lucky window (a best-of-N observation is biased
    low).
    """
    from exohil.data import Dataset
    from exohil.learning._bo_surrogate import (
        SurrogateEvaluator,
        make_dmp,
        make_wearers,
        sampled_gait_weights,
    )
    from exohil.learning.bayesopt import HILBayesOpt

    lam = check_lambda(lam)
    recheck = int(recheck)
    if recheck < 0:
        raise ParameterError(f"recheck must be >= 0, got {recheck}")
    if evaluator not in EVALUATORS:
        raise ParameterError(f"evaluator must be one of {EVALUATORS}, got {evaluator!r}")
    if anomaly_model is not None and evaluator != "simulator":
        raise ParameterError("an anomaly model is only used by the simulator evaluator. "
                             "Fix: add --evaluator simulator")
    out = Path(out)
    dmp = make_dmp()
    mask = dmp.mask(10)
    if evaluator == "simulator":
        from exohil.learning._bo_simulator import SimulatorEvaluator
        det = None
        if anomaly_model is not None:
            from exohil.learning.anomaly import load_detector
            det = load_detector(anomaly_model)
        ds = _sim_dataset(cohort)
        # the walk must cover the whole session (+ late strides and the last stride)
        ev = SimulatorEvaluator(ds, int(wearer), lam, dmp=dmp, detector=det, seed=seed,
                                seconds=minutes * 60.0 + 60.0, **(evaluator_kw or {}))
        w = ev.wearer
    elif cohort is None:
        if not 0 <= int(wearer) < 50:
            raise ParameterError(f"surrogate wearer index must lie in 0..49, got {wearer}")
        w = make_wearers(int(wearer) + 1, 2024)[int(wearer)]
    else:
        w = wearer_from_dataset(Dataset.load(cohort), int(wearer))
    if evaluator == "surrogate":
        ev = SurrogateEvaluator(w, lam, dmp=dmp)
    state = out / "opt_state.json"
    if resume:
        opt = HILBayesOpt.resume(state, use_backup=use_backup)
    else:
        if state.exists():
            raise StateFileError(f"{state} exists: pass --resume to continue that session, "
                                 f"or choose another --out")
        out.mkdir(parents=True, exist_ok=True)
        x0 = sampled_gait_weights(w, dmp, mask, seed)
        opt = HILBayesOpt(x0, mask=mask, seed=seed, state_path=state, **(optimizer_kw or {}))
    session = HILSession(ev, opt, out, config=SessionConfig(minutes=minutes), seed=seed,
                         evaluator_name=evaluator)
    if resume:
        session.load_progress()
    res = session.run(progress=progress)
    if recheck and evaluator == "simulator":
        ev2 = SimulatorEvaluator(ds, int(wearer), lam, dmp=dmp, detector=det,
                                 seed=seed + 1000,
                                 seconds=recheck * 3 * 8 * 1.5 * ev.wearer.stride_time_s + 60,
                                 **(evaluator_kw or {}))
        res["recheck"] = recheck_profiles(ev2, res, recheck)
    res["translation"] = _translate(translator, np.asarray(res["best_weights"]))
    atomic_write_text(out / "result.json", json.dumps(res))
    return res


OPTIMISED_JOINTS = ("knee_l", "knee_r")


def _translate(path, w_best: np.ndarray) -> dict:
    """Translate the optimised walking weights (2 knees x 20) with a saved translator file."""
    if path is None:
        return {"done": False, "reason": "no --translator file given"}
    from exohil.errors import ExohilError
    from exohil.learning.translator import load_translators, translate_walking

    try:
        models = load_translators(path, n_kernels=20)
        joints = {tuple(m.layout.joints) for m in models.values() if m.layout is not None}
        if joints != {OPTIMISED_JOINTS}:
            return {"done": False,
                    "reason": f"the translator encodes joints {sorted(joints)}, the optimised "
                              f"vector holds {OPTIMISED_JOINTS}; train it on the knees only"}
        out = translate_walking(models, w_best.reshape(len(OPTIMISED_JOINTS), -1))
    except ExohilError as exc:
        return {"done": False, "reason": str(exc)}
    return {"done": True, "joints": list(OPTIMISED_JOINTS),
            "tasks": {t: {"params": p.tolist(), "trajectory_rad": q.tolist()}
                      for t, (p, q) in out.items()}}


def plot_lambda_sweep(results: list[dict], path) -> Path:
    """Fig. 13-like figure: the optimised knee cycle for every lambda, and the wearer's intent.

    lambda = 1 blue, lambda = 0 red, lambdas in between as mean +/- SD (black), as in the
    paper's figure; the wearer's intent dashed.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    pct = np.linspace(0, 100, 101)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for j, ax in enumerate(axes):
        mid = [np.asarray(r["q_d_best_rad"])[:, j] for r in results if 0 < r["lambda"] < 1]
        for r in results:
            q = np.degrees(np.asarray(r["q_d_best_rad"])[:, j])
            if r["lambda"] == 1:
                ax.plot(pct, q, color="tab:blue", label="lambda = 1")
            elif r["lambda"] == 0:
                ax.plot(pct, q, color="tab:red", label="lambda = 0")
        if mid:
            m = np.degrees(np.mean(mid, axis=0))
            sd = np.degrees(np.std(mid, axis=0))
            ax.plot(pct, m, color="k", label="0 < lambda < 1 (mean)")
            ax.fill_between(pct, m - sd, m + sd, color="k", alpha=0.2)
        ax.plot(pct, np.degrees(np.asarray(results[0]["q_h_rad"])[:, j]), "k--", lw=0.8,
                label="wearer intent")
        ax.set_xlabel("gait cycle (%)")
        ax.set_title(("left", "right")[j] + " knee")
    axes[0].set_ylabel("knee flexion (deg)")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"HIL optimisation vs lambda ({results[0]['evaluator']} evaluator)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
