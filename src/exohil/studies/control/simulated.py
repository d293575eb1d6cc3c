"""Studies of the controller in closed loop on the project simulator (:mod:`exohil.sim`):
the beta x B table, the per-wearer table, the fault fallback (docs/results/control.md) and
the holding-conflict run behind ``exohil control holding``. Seeded, no clock.

Metrics, on the actuated joints (the knees by default), first 2 s skipped:

- ``impedance_residual_ratio`` and ``dob_error_ratio``: :func:`closed_loop_metrics` with
  ``tau_ext`` = the cuff torque ``tau_int`` that a DOB built on the exo's own links
  estimates (see :class:`exohil.studies.session.ControlSetup`, ``model``);
- transparency: RMS of the simulator's ``tau_e`` (the wearer's impedance torque, the
  deviation from its intent) and of the cuff torque ``tau_int``, motors off over
  transparent mode (:class:`~exohil.control._baseline.TransparentController`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from exohil.control import ControllerParams, calibrate_score_scaling
from exohil.sim import SimConfig


def _rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(math.sqrt(np.mean(x * x))) if x.size else math.nan


def default_cohort():
    """The small cohort the documented numbers use: ``generate_cohort(1, 7, ...)``."""
    from exohil.data.cohort import generate_cohort
    return generate_cohort(1, 7, trials_per_task=2, cycles_per_trial=5)


def simulator_params(sea=None, params: ControllerParams | None = None,
                     **kw) -> ControllerParams:
    """``params``, or the gains :func:`exohil.studies.session.simulate` uses by default: the
    :meth:`ControllerParams.simulator` preset with the SEA's motor damping compensated
    (``**kw``: groups or fields replaced, as in :meth:`ControllerParams.replace`)."""
    if params is not None:
        return params.replace(**kw)
    sea = _sea(None) if sea is None else sea
    return ControllerParams.simulator(motor_damping=sea.damping_nms_per_rad, **kw)


def transparent_variant(name: str | None) -> tuple[dict | None, dict]:
    """The simulator's transparent law by name (``None``: the defaults):
    ``(TransparentController options for a session in mode "transparent"
    (ControlSetup.transparent_options), the matching TransparentParams fields for the
    impedance controller's transparent mode / fault fallback)``. Names:
    :class:`exohil.studies.session.TransparentVariant` (``"kalman"``, the default:
    constant-jerk Kalman acceleration; ``"difference"``: filtered differences)."""
    from exohil.control import check_choice
    from exohil.studies.session import TRANSPARENT_VARIANTS, TransparentVariant
    if name is None:
        return None, {}
    opts = TRANSPARENT_VARIANTS[check_choice(TransparentVariant, name, "transparent law")]
    return dict(opts), {"transparent_accel_estimator": opts["accel_estimator"],
                        "transparent_torque_rate_cutoff_hz": opts["torque_rate_cutoff_hz"]}


def _sea(B: float | None):
    from exohil.dynamics import SEAParams
    return SEAParams() if B is None else SEAParams(inertia_kgm2=float(B))


def transparency(dataset, wearer=0, *, seconds: float = 30.0, seed: int = 0,
                 B: float | None = None, actuated=("knee_l", "knee_r"),
                 skip_s: float = 2.0, sea=None, transparent: str | None = None) -> dict:
    """Transparent mode vs motors off: RMS of ``tau_e`` and of the cuff torque ``tau_int``
    on the actuated joints (N*m) and the ratios motors-off / transparent. ``sea``
    (``SEAParams``) overrides ``B``; ``transparent`` names the law
    (:func:`transparent_variant`, default the simulator's)."""
    from exohil.studies.session import ControlSetup, simulate
    out = {}
    sea = _sea(B) if sea is None else sea
    opts, _ = transparent_variant(transparent)
    config = SimConfig(wearer=wearer, task="walking", seconds=seconds, seed=seed, sea=sea,
                       actuated=actuated)
    for mode in ("transparent", "motors_off"):
        log = simulate(dataset, config, mode, control=ControlSetup(transparent_options=opts))
        k = log.t >= log.t[0] + skip_s
        cols = [log.joints.index(j) for j in actuated]
        out[mode] = {"tau_e_rms_nm": _rms(log.tau_e[k][:, cols]),
                     "tau_int_rms_nm": _rms(log.tau_int[k][:, cols])}
    tr, off = out["transparent"], out["motors_off"]
    return {"joints": list(actuated), **out,
            "tau_e_ratio": off["tau_e_rms_nm"] / tr["tau_e_rms_nm"],
            "tau_int_ratio": off["tau_int_rms_nm"] / tr["tau_int_rms_nm"]}


def closed_loop(dataset, wearer=0, *, mode: str = "normative", seconds: float = 30.0,
                seed: int = 0, B: float | None = None, params: ControllerParams | None = None,
                control_model: str = "exo", sea=None,
                heel_strike_delay_s: float | None = None) -> dict:
    """One closed-loop walk; returns the closed-loop metrics of
    :func:`exohil.studies.session.simulate`. ``sea`` (``SEAParams``) overrides ``B``;
    ``heel_strike_delay_s`` None = the session's default
    (:data:`~exohil.studies.session.HEEL_STRIKE_DETECTION_DELAY_S`)."""
    from exohil.studies.session import ControlSetup, simulate
    sea = _sea(B) if sea is None else sea
    log = simulate(dataset, SimConfig(wearer=wearer, task="walking", seconds=seconds,
                                      seed=seed, sea=sea), mode,
                   control=ControlSetup(params=params, model=control_model,
                                        heel_strike_delay_s=heel_strike_delay_s))
    m = log.metrics
    keys = ("impedance_residual_ratio", "dob_error_ratio", "w_min", "nan_commands",
            "tau_ext_rms_nm", "saturated_ticks", "faults", "control_joints")
    return {k: m[k] for k in keys}


def sim_sweep(dataset, betas: Sequence[float] = (50.0, 100.0, 200.0),
              Bs: Sequence[float] = (0.0526, 0.1), *, seconds: float = 30.0, seed: int = 0,
              params: ControllerParams | None = None,
              progress: Callable[[int], None] | None = None,
              actuators: Sequence[str] | None = None, gains: str | None = None,
              transparent: str | None = None,
              heel_strike_delay_s: float | None = None) -> list[dict]:
    """Normative closed loop for every (beta, actuator) and transparency for every actuator.

    The actuators are the rotor inertias ``Bs`` (``SEAParams(inertia_kgm2=B)``, torque and
    speed limits of the default class) or, when ``actuators`` is given, named classes of
    :func:`exohil.dynamics.sea.actuator_class` (B, torque and speed limits together).
    ``params`` (default :meth:`ControllerParams.simulator` with the SEA's motor damping):
    the base gains; ``beta`` is replaced and ``K_v`` follows ``B`` (``2 zeta_bl sqrt(K B)``).
    ``gains``: ``"preset"`` keeps the base's other gains, ``"actuator"`` re-derives them with
    :meth:`ControllerParams.for_actuator`; default ``"actuator"`` with ``actuators``, else
    ``"preset"``. ``heel_strike_delay_s`` goes to :func:`closed_loop`; ``transparent`` names
    the transparent law of the transparency columns (:func:`transparent_variant`). Returns
    one row per (actuator, beta).
    """
    from exohil.dynamics.sea import actuator_class
    from exohil.errors import ParameterError
    gains = gains or ("actuator" if actuators is not None else "preset")
    if gains not in ("preset", "actuator"):
        raise ParameterError(f"gains must be 'preset' or 'actuator', got {gains!r}")
    cases = ([(name, actuator_class(name)) for name in actuators] if actuators is not None
             else [(None, _sea(B)) for B in Bs])
    rows = []
    for name, sea in cases:
        base = simulator_params(sea, params)
        if gains == "actuator":
            base = ControllerParams.for_actuator(sea, base)
        tr = transparency(dataset, seconds=seconds, seed=seed, sea=sea,
                          transparent=transparent)
        for beta in betas:
            p = base.replace(beta=float(beta))
            m = closed_loop(dataset, seconds=seconds, seed=seed, sea=sea, params=p,
                            heel_strike_delay_s=heel_strike_delay_s)
            sl = p.sea_loop
            kv = 2.0 * sl.zeta_bl * math.sqrt(sea.K * sea.B) if sl.K_v is None else sl.K_v
            row = {} if name is None else {"actuator": name}
            row.update({"beta": float(beta), "B_kgm2": float(sea.B), "K_v": float(kv),
                        "K_z": p.impedance.K_z,
                        "deflection_jerk_psd": p.estimators.deflection_jerk_psd,
                        "torque_limit_nm": sea.torque_limit_nm,
                        "speed_limit_rad_s": sea.speed_limit_rad_s, **m,
                        "transparent_tau_e_ratio": tr["tau_e_ratio"],
                        "transparent_tau_int_ratio": tr["tau_int_ratio"],
                        "transparency": {k: tr[k] for k in ("transparent", "motors_off")}})
            rows.append(row)
            if progress is not None:
                progress(1)
    return rows


def fault_fallback(dataset, wearer=0, *, seconds: float = 30.0, fault_at_s: float = 5.0,
                   seed: int = 0, params: ControllerParams | None = None,
                   settle_s: float = 1.0, transparent: str | None = None, sea=None,
                   actuated=("knee_l", "knee_r")) -> dict:
    """What the wearer feels after a fault: normative walking, one NaN knee-angle reading at
    ``fault_at_s`` (a real invalid frame: the safety layer latches ``invalid`` and falls back
    to transparent mode for the rest of the run), against the same walk with the motors off
    and with the simulator's :class:`~exohil.control._baseline.TransparentController`.

    RMS of the cuff torque ``tau_int`` on the actuated joints from ``fault_at_s + settle_s``
    to the end (N*m), the share of those ticks at the torque limit, the command's RMS and
    its per-tick change (99th percentile and max, N*m), and the faults. ``params`` default
    :meth:`ControllerParams.simulator` with the SEA's motor damping (its
    ``transparent_law``); ``transparent`` names the transparent law of both the fallback and
    the baseline (:func:`transparent_variant`, default the simulator's); ``sea`` (default
    ``SEAParams()``) and ``actuated`` set the plant.
    """
    from exohil.errors import ParameterError
    from exohil.studies.session import ControlSetup, simulate
    if not (0.0 < fault_at_s and fault_at_s + settle_s < seconds):
        raise ParameterError(f"need 0 < fault_at_s and fault_at_s + settle_s < seconds, got "
                             f"{fault_at_s}, {settle_s}, {seconds}")
    sea = sea or _sea(None)
    opts, law = transparent_variant(transparent)
    p = simulator_params(sea, params, **law)
    from exohil.data import JOINTS
    act = tuple(actuated)
    bad = JOINTS.index(act[0])        # the plant's frames are in JOINTS order
    injected = []

    def inject(controller, frame, t_s):
        if t_s >= fault_at_s and not injected:
            frame.q[bad] = math.nan
            injected.append(float(t_s))
        return None

    out = {}
    config = SimConfig(wearer=wearer, task="walking", seconds=seconds, seed=seed, sea=sea,
                       actuated=act)
    for mode in ("normative", "motors_off", "transparent"):
        control = ControlSetup(params=p if mode == "normative" else None,
                               transparent_options=opts)
        log = simulate(dataset, config, mode, control=control,
                       score_fn=inject if mode == "normative" else None)
        if tuple(log.joints) != tuple(JOINTS):     # the NaN went into JOINTS order
            raise ParameterError(f"fault_fallback expects frames in {JOINTS} order, the "
                                 f"plant has {log.joints}")
        c = [log.joints.index(j) for j in act]
        k = log.t >= fault_at_s + settle_s
        u = log.u[:, c]
        du = np.abs(np.diff(u, axis=0))[k[1:]]
        out[mode] = {"cuff_rms_nm": _rms(log.tau_int[k][:, c]),
                     "u_rms_nm": _rms(u[k]),
                     "du_p99_nm": float(np.percentile(du, 99)) if du.size else math.nan,
                     "du_max_nm": float(du.max()) if du.size else math.nan,
                     "limit_share": float(np.mean(np.abs(u[k]) >= 0.999 * sea.torque_limit_nm)),
                     "faults": list(log.metrics.get("faults", []))}
        if mode == "normative":
            kb = (log.t >= 2.0) & (log.t < fault_at_s)
            out["before_fault_cuff_rms_nm"] = _rms(log.tau_int[kb][:, c])
    if not injected:
        raise ParameterError("the fault was never injected (no controller tick after "
                             "fault_at_s)")
    after = out.pop("normative")
    return {"wearer": wearer, "seconds": float(seconds), "fault_at_s": injected[0],
            "transparent_law": str(p.transparent.transparent_law),
            "transparent_accel_estimator": str(p.transparent.transparent_accel_estimator),
            "transparent_torque_rate_cutoff_hz": p.transparent.transparent_torque_rate_cutoff_hz,
            "after_fault": after,
            "before_fault_cuff_rms_nm": out.pop("before_fault_cuff_rms_nm"),
            "motors_off": out["motors_off"], "transparent_baseline": out["transparent"],
            "ratio_motors_off_to_fallback": out["motors_off"]["cuff_rms_nm"]
            / after["cuff_rms_nm"]}


def per_wearer(dataset, wearers: Sequence[int] | None = None, *, seconds: float = 30.0,
               seed: int = 0, params: ControllerParams | None = None, sea=None,
               progress: Callable[[int], None] | None = None,
               transparent: str | None = None,
               heel_strike_delay_s: float | None = None) -> dict:
    """The three closed-loop ratios for each wearer of ``dataset`` (default: all), and
    their spread: does a number measured on wearer 0 hold for the others?

    Per wearer: :func:`closed_loop` in normative mode (``params`` default
    :meth:`ControllerParams.simulator` with the SEA's motor damping) and
    :func:`transparency`. ``summary`` gives, per ratio, the median, min, max and the number
    of wearers meeting the issue's target (residual <= 0.20, observer error <= 0.15,
    transparency >= 5x). ``transparent`` names the transparent law
    (:func:`transparent_variant`); ``heel_strike_delay_s`` goes to :func:`closed_loop`.
    """
    from exohil.errors import ParameterError
    n_all = len(dataset.wearers)
    wearers = list(range(n_all)) if wearers is None else [int(w) for w in wearers]
    if not wearers:
        raise ParameterError("per_wearer needs at least one wearer")
    bad = [w for w in wearers if not 0 <= w < n_all]
    if bad:
        raise ParameterError(f"wearer indices {bad} outside 0..{n_all - 1} of this cohort")
    sea = _sea(None) if sea is None else sea
    p = simulator_params(sea, params)
    rows = []
    for w in wearers:
        m = closed_loop(dataset, w, seconds=seconds, seed=seed, sea=sea, params=p,
                        heel_strike_delay_s=heel_strike_delay_s)
        tr = transparency(dataset, w, seconds=seconds, seed=seed, sea=sea,
                          transparent=transparent)
        rows.append({"wearer": w, "wearer_id": dataset.wearers[w].wearer_id, **m,
                     "transparent_tau_e_ratio": tr["tau_e_ratio"],
                     "transparent_tau_int_ratio": tr["tau_int_ratio"],
                     "transparency": {k: tr[k] for k in ("transparent", "motors_off")}})
        if progress is not None:
            progress(1)
    targets = {"impedance_residual_ratio": ("<=", 0.20), "dob_error_ratio": ("<=", 0.15),
               "transparent_tau_int_ratio": (">=", 5.0),
               "transparent_tau_e_ratio": (">=", 5.0)}
    summary = {}
    for key, (op, lim) in targets.items():
        v = np.array([r[key] for r in rows], dtype=float)
        met = v <= lim if op == "<=" else v >= lim
        summary[key] = {"median": float(np.median(v)), "min": float(v.min()),
                        "max": float(v.max()), "target": f"{op} {lim:g}",
                        "n_met": int(met.sum()), "n": int(v.size)}
    return {"seconds": float(seconds), "seed": int(seed), "rows": rows, "summary": summary}


def _hold_segments(log, z: np.ndarray, wl: np.ndarray, cd: np.ndarray, act,
                   bounds: dict) -> dict:
    """Per segment of a holding run (``bounds``: name -> (t0, t1) or (t0, t1, tick mask)):
    ``z`` RMS (rad/s) and the
    issue's impedance residual ``w C_d z`` = ``C_d(t)(qd - qd_d) + K_d(t)(q - q_d) - tau_hat``
    (the identity of eq. vectorz, true state) as an RMS in N*m and in % of the segment's
    RMS(tau_e) (the cuff torque ``tau_int``, the torque the controller's observer estimates;
    :func:`exohil.control.closed_loop_metrics` uses the same). ``z`` in rad/s is the residual
    divided by the admittance ``w C_d``: when ``w`` falls, the same torque residual is a
    larger ``z``."""
    cd = np.broadcast_to(np.asarray(cd, float), (np.shape(log.q)[1],))[act]
    resid = wl * cd[None, :] * z
    tau_e = np.asarray(log.tau_int, float)[:, act]
    out = {}
    for name, (a, b, *extra) in bounds.items():
        k = (log.t >= a) & (log.t < b)
        if extra:                               # an additional tick mask
            k &= extra[0]
        if not k.any():
            out[name] = {"z_rms": math.nan, "residual_rms_nm": math.nan,
                         "tau_e_rms_nm": math.nan, "residual_ratio": math.nan, "ticks": 0}
            continue
        r, te = _rms(resid[k]), _rms(tau_e[k])
        out[name] = {"z_rms": _rms(z[k]), "residual_rms_nm": r, "tau_e_rms_nm": te,
                     "residual_ratio": r / te if te > 0 else math.nan,
                     "ticks": int(np.count_nonzero(k))}
    return out


class DetectorScore:
    """``score_fn`` for :func:`exohil.studies.session.simulate` from a trained anomaly detector
    (:func:`exohil.learning.anomaly.load_detector`) through its
    :class:`~exohil.learning.anomaly.StreamingScorer`: pushes the sensor frame and the gait
    phase every tick, returns the new raw score when one is emitted (NaN windows are passed
    on: the controller maps NaN to the floor of ``w``). The phase is the one the detector was
    trained on: the adaptive oscillator on the measured ``phase_joint`` angle
    (:class:`exohil.learning.anomaly.EncoderPhase`), not the controller's reference
    phase (which is phase-locked to the detected heel strikes and is a different signal).

    No score is returned before the first window that lies wholly after ``warmup_s``
    (default 3 s), i.e. before ``warmup_s + window_s`` (the stream is pushed from the first
    tick): the detector's training recordings drop their first 3 s (the oscillator's
    lock-in and the plant's start-up, docs/guide/anomaly.md), so a window holding any of them
    is out of distribution. Without the warm-up the trained VAE drives ``w`` to 0.65 at 1-2 s
    of the Fig. 12 run, a false alarm of the start-up; with a warm-up of ``warmup_s`` alone
    (windows allowed to end right after it) the windows ending in 3-4 s still hold start-up
    samples, and a detector calibrated to the wearer scores them 9x its normal median."""

    def __init__(self, detector, joints, dt: float = 1e-3, phase_joint: str = "knee_l",
                 warmup_s: float = 3.0):
        from exohil.errors import ParameterError
        from exohil.learning.anomaly import EncoderPhase, StreamingScorer
        if not (math.isfinite(warmup_s) and warmup_s >= 0):
            raise ParameterError(f"DetectorScore needs warmup_s >= 0, got {warmup_s}")
        self.scorer = StreamingScorer(detector, dt, joints=tuple(joints))
        self.phase = EncoderPhase(dt)
        self._i = list(joints).index(phase_joint)
        self.warmup_s = float(warmup_s)
        self.first_score_s = self.warmup_s + float(detector.spec.window_s)
        self._t0 = None

    def __call__(self, controller, frame, t_s):
        if self._t0 is None:
            self._t0 = t_s
        phase = self.phase.push(float(frame.q[self._i]))
        if self.scorer.push(frame.tau_spring, frame.q, phase) and \
                t_s - self._t0 >= self.first_score_s:
            return self.scorer.score
        return None


class StandInScoreSim:
    """Stand-in anomaly score when no trained detector is given: every 10 ms, the mean over
    the last 20 calls of ``||tau_hat(t) - tau_hat(t - T)||^2`` (T = the stride), as
    :class:`exohil.studies.control.testbed_study.StandInScore` on the testbed."""

    def __init__(self, period_s: float, n: int, dt: float = 1e-3):
        from exohil.studies.control.testbed_study import StandInScore
        self.inner = StandInScore(period_s, n)
        self.every = max(1, int(round(0.01 / dt)))
        self.k = 0

    def __call__(self, controller, frame, t_s):
        self.k += 1
        if self.k % self.every:
            return None
        return self.inner(controller, t_s)


class TemplateScore:
    """Stand-in anomaly score against a normal-walking template (no trained detector):
    every 10 ms, the mean over the last ``window`` calls of ``||(tau_hat - T(phase)) /
    S(phase)||^2`` on the actuated joints, ``T`` and ``S`` the mean and standard deviation
    of ``tau_hat`` per phase bin (of the controller's reference phase) learned while
    ``learning`` (the calibration run), then frozen. ``S`` is floored at ``std_floor_nm``;
    ``normalise=False`` uses ``S = 1`` (unnormalised: normal walking's own
    stride-to-stride deviations near heel strike then hide a 15 % hold). No score before
    ``warmup_s`` (the controller's start-up; a detector needs a full window too)."""

    def __init__(self, joints_idx, n_bins: int = 50, window: int = 50, dt: float = 1e-3,
                 *, normalise: bool = True, std_floor_nm: float = 0.5,
                 warmup_s: float = 1.0):
        from exohil.errors import ParameterError
        if int(n_bins) < 1 or int(window) < 1:
            raise ParameterError(f"TemplateScore needs n_bins >= 1 and window >= 1, got "
                                 f"{n_bins}, {window}")
        if not (math.isfinite(std_floor_nm) and std_floor_nm > 0 and math.isfinite(warmup_s)
                and warmup_s >= 0):
            raise ParameterError(f"TemplateScore needs std_floor_nm > 0 and warmup_s >= 0, "
                                 f"got {std_floor_nm}, {warmup_s}")
        self.idx = np.asarray(joints_idx, dtype=int)
        self.n_bins = int(n_bins)
        self.sum = np.zeros((self.n_bins, self.idx.size))
        self.sq = np.zeros((self.n_bins, self.idx.size))
        self.cnt = np.zeros(self.n_bins)
        self.d2 = np.zeros(int(window))
        self.every = max(1, int(round(0.01 / dt)))
        self.k = 0
        self.learning = True
        self.normalise = bool(normalise)
        self.var_floor = float(std_floor_nm) ** 2
        self.warmup_s = float(warmup_s)

    def freeze(self) -> TemplateScore:
        self.learning = False
        self.d2[:] = 0.0
        self.k = 0
        return self

    def __call__(self, controller, frame, t_s):
        self.k += 1
        if self.k % self.every or t_s < self.warmup_s:
            return None
        ph = float(getattr(getattr(controller, "reference", None), "phase", 0.0))
        b = int((ph % (2 * math.pi)) / (2 * math.pi) * self.n_bins) % self.n_bins
        x = controller.tau_hat[self.idx]
        if self.learning:
            if t_s > 1.0:                       # after the start-up transient
                self.sum[b] += x
                self.sq[b] += x * x
                self.cnt[b] += 1
        c = self.cnt[b]
        mu = self.sum[b] / c if c else 0.0
        e = x - mu
        if self.normalise:
            var = self.sq[b] / c - mu * mu if c > 1 else np.ones_like(x)
            e = e / np.sqrt(np.maximum(var, self.var_floor))
        self.d2[(self.k // self.every) % self.d2.size] = float(e @ e)
        return float(self.d2.mean())


def calibrated_to_wearer(detector, dataset, wearer, seconds: float, *, seed: int = 0,
                         warmup_s: float = 3.0):
    """A copy of ``detector`` calibrated to ``wearer`` on ``seconds`` of normative walking
    on the simulator (``warmup_s`` of start-up simulated and dropped, as the anomaly
    benchmark's calibration recordings), through
    :meth:`~exohil.learning.anomaly.VAEDetector.calibrate_wearer_stream`: the stream the
    robot measures (spring torque, encoders, the oscillator phase of the left knee)."""
    import copy

    from exohil.errors import ParameterError
    from exohil.studies.anomaly.source import recording_from_log
    from exohil.studies.session import simulate
    if detector is None:
        raise ParameterError("wearer calibration needs a trained detector (--anomaly-model)")
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ParameterError(f"wearer calibration needs seconds > 0, got {seconds!r}")
    log = simulate(dataset, SimConfig(wearer=wearer, task="walking",
                                      seconds=seconds + warmup_s, seed=seed), "normative")
    rec = recording_from_log(log, detector.spec.joints, "exohil.sim (normative mode)",
                             warmup_s=warmup_s)
    det = copy.deepcopy(detector)
    det.calibrate_wearer_stream(rec["tau_spring"], rec["q"], rec["phase"], rec["tau_hat"])
    return det


def sim_holding_run(dataset, wearer=0, *, seconds: float = 16.0, severity="medium",
                    seed: int = 0, detector=None, calib_s: tuple = (3.0, 8.0),
                    params: ControllerParams | None = None,
                    conflict_calibration: bool = True,
                    wearer_calibration_s: float | None = None) -> dict:
    """Normative walking on the simulator with a holding conflict (seeded onset), ``w``
    driven by the detector's score (or the stand-in :class:`TemplateScore`), calibrated with
    :func:`calibrate_score_scaling` on a conflict-free run at the nominal weight and, with
    ``conflict_calibration``, a labelled holding conflict of seed ``seed + 1`` (its median
    score maps to the midpoint ``w = 1``; without it, or when that median does not exceed the
    normal 99 % quantile (a detector that does not separate the hold; reported as
    ``calibration["conflict_median_over_normal_q99"]``), ``3x`` the normal 99 % quantile does).

    ``wearer_calibration_s`` (with a ``detector``): first calibrate a copy of the detector
    to this wearer the way the anomaly benchmark does for a held-out wearer
    (:meth:`~exohil.learning.anomaly.VAEDetector.calibrate_wearer_stream`: the wearer's
    phase template and the median-score scale) on a separate normative walk of that many
    seconds (after the benchmark's 3 s start-up, seed ``seed + 2``); the given detector is
    not changed. None: the detector as loaded (the training wearers' pooled template, raw
    score).

    Returns a dict for :func:`exohil.report.figures_impedance.plot_impedance_figure`: ``t``,
    ``score_cal``, ``w``, ``z`` (N, n_actuated: ``qd - qd_r`` of eq. vectorz from the true
    state), ``hold`` (onset, end), ``z_labels``, ``calibration``, ``stand_in``, and
    ``residual`` (N, n_actuated: ``w C_d z`` in N*m, the issue's impedance residual) and
    ``segments`` (normal from 3 s / hold / hold with ``w <= lambda_2`` / after:
    :func:`_hold_segments`, ``z`` and the residual in N*m and in % of RMS(tau_e)).
    """
    from exohil.dynamics import SEAParams
    from exohil.studies.session import ControlSetup, simulate
    sea = SEAParams()
    p0 = simulator_params(sea, params)
    wp = p0.impedance.weight
    at_nominal = ControlSetup(params=p0.replace(fixed_w=wp.w_nominal))

    from exohil.data import JOINTS
    template = TemplateScore([JOINTS.index(j) for j in ("knee_l", "knee_r")])

    if wearer_calibration_s is not None:
        detector = calibrated_to_wearer(detector, dataset, wearer, wearer_calibration_s,
                                        seed=seed + 2)

    def score_fn():
        if detector is not None:
            return DetectorScore(detector, JOINTS)
        return template

    cal = simulate(dataset, SimConfig(wearer=wearer, task="walking", seconds=calib_s[1],
                                      seed=seed), "fixed_impedance", control=at_nominal,
                   score_fn=score_fn())
    template.freeze()
    k = (cal.t >= calib_s[0]) & np.isfinite(cal.score)
    raw = cal.score[k][::10]
    conflict_scores = None
    if conflict_calibration:
        # a labelled holding conflict of another seed, at the nominal weight: the median of
        # its scores (from 0.5 s after the onset) is mapped to the midpoint w = 1
        cc = simulate(dataset, SimConfig(wearer=wearer, task="walking", conflict="holding",
                                         severity=severity, seconds=seconds, seed=seed + 1),
                      "fixed_impedance", control=at_nominal, score_fn=score_fn())
        template.freeze()
        if cc.conflicts:
            c1 = cc.conflicts[0]
            kc = ((cc.t >= c1["onset_s"] + 0.5) & (cc.t < c1["end_s"])
                  & np.isfinite(cc.score))
            if np.count_nonzero(kc) > 100:
                conflict_scores = cc.score[kc][::10]
    separation = None
    if conflict_scores is not None:
        # a detector that does not score the labelled hold above the normal 99 % quantile
        # cannot be calibrated on it: fall back to the ratio rule and say so
        q99 = float(np.quantile(raw[np.isfinite(raw)], 0.99))
        separation = float(np.median(conflict_scores)) / q99 if q99 > 0 else math.nan
        if not separation > 1.0:
            conflict_scores = None
    scaling = calibrate_score_scaling(raw, wp, conflict_scores=conflict_scores)
    p = p0.replace(score_scaling=scaling)
    log = simulate(dataset, SimConfig(wearer=wearer, task="walking", conflict="holding",
                                      severity=severity, seconds=seconds, seed=seed),
                   "normative", control=ControlSetup(params=p), score_fn=score_fn())
    act = [log.joints.index(j) for j in log.meta["actuated"]]
    cd, kd = np.asarray(p.impedance.C_d, float), np.asarray(p.impedance.K_d, float)
    w = np.maximum(log.w, wp.w_floor)[:, None]
    z = ((log.qd - log.qd_d) + (kd / cd) * (log.q - log.q_d)
         - log.tau_hat / (w * cd))[:, act]
    c = log.conflicts[0] if log.conflicts else {"onset_s": math.nan, "end_s": math.nan}
    s_cal = scaling.apply(np.nan_to_num(log.score, nan=0.0))
    on, off = float(c["onset_s"]), float(c["end_s"])
    segments = _hold_segments(log, z, w, cd, act,
                              {"normal": (3.0, on), "hold": (on, off),
                               # the part of the hold with w at or below its midpoint lambda_2
                               "hold_w_low": (on, off, log.w <= wp.lambda_2),
                               "after": (off, float(log.t[-1]) + 1.0)}) \
        if math.isfinite(on) else {}
    return {"t": log.t, "score_cal": s_cal, "w": log.w, "z": z, "segments": segments,
            "residual": w * np.broadcast_to(cd, (len(log.joints),))[act][None, :] * z,
            "hold": (float(c["onset_s"]), float(c["end_s"])),
            "z_labels": [f"z {log.joints[i]}" for i in act],
            "calibration": {"gain": scaling.gain, "offset": scaling.offset,
                            "conflict_scores": conflict_scores is not None,
                            "conflict_median_over_normal_q99": separation,
                            "wearer_calibration_s": wearer_calibration_s},
            "stand_in": detector is None, "metrics": log.metrics}


def sim_hold_at_weight(dataset, w: float, wearer=0, *, seconds: float = 16.0,
                       severity="medium", seed: int = 0,
                       params: ControllerParams | None = None, sea=None,
                       sensor_params=None) -> dict:
    """The controller through a holding conflict with ``w`` forced to ``w`` while held (an
    oracle score from the simulator's conflict label: isolates the controller from the
    detector). Returns ``z`` RMS / max (rad/s, knees, true state) before, during and after
    the hold, the mean ``w`` while held, saturated ticks and faults. ``sea`` and
    ``sensor_params`` change the actuator and the sensors of both runs (``params`` is
    taken as given: derive it for them first, e.g. with :func:`simulator_params`)."""
    from exohil.control import WeightParams
    from exohil.errors import ParameterError
    from exohil.studies.session import ControlSetup, simulate
    p = simulator_params(sea, params)
    wp: WeightParams = p.impedance.weight
    if not (isinstance(w, (int, float)) and math.isfinite(w) and 0 < w <= wp.w_nominal):
        raise ParameterError(f"sim_hold_at_weight: w must be in (0, {wp.w_nominal:.3f}] (the "
                             f"weight range; values below the floor {wp.w_floor} act as the "
                             f"floor), got {w!r}")
    config = SimConfig(wearer=wearer, task="walking", conflict="holding", severity=severity,
                       seconds=seconds, seed=seed, sea=sea, sensor_params=sensor_params)
    probe = simulate(dataset, config, "fixed_impedance",
                     control=ControlSetup(params=p.replace(fixed_w=wp.w_nominal)))
    c = probe.conflicts[0]
    on, off = float(c["onset_s"]), float(c["end_s"])
    sc = p.impedance.score_scaling
    s_hold = (wp.score_at(max(w, wp.w_floor)) - sc.offset) / sc.gain if w < wp.w_nominal \
        else -sc.offset / sc.gain

    def oracle(controller, frame, t_s):
        return s_hold if on <= t_s < off else 0.0

    log = simulate(dataset, config, "normative", control=ControlSetup(params=p),
                   score_fn=oracle)
    act = [log.joints.index(j) for j in log.meta["actuated"]]
    cd, kd = np.asarray(p.impedance.C_d, float), np.asarray(p.impedance.K_d, float)
    wl = np.maximum(log.w, wp.w_floor)[:, None]
    z = ((log.qd - log.qd_d) + (kd / cd) * (log.q - log.q_d) - log.tau_hat / (wl * cd))[:, act]
    out = {"w_hold_target": float(w), "hold_s": [on, off]}
    bounds = {"normal": (2.0, on), "hold": (on, off), "after": (off, float(log.t[-1]) + 1.0)}
    seg = _hold_segments(log, z, wl, cd, act, bounds)
    for name, (a, b) in bounds.items():
        k = (log.t >= a) & (log.t < b)
        out[f"z_rms_{name}"] = _rms(z[k])
        out[f"residual_rms_nm_{name}"] = seg[name]["residual_rms_nm"]
        out[f"residual_ratio_{name}"] = seg[name]["residual_ratio"]
        out[f"z_max_{name}"] = float(np.max(np.abs(z[k]))) if np.any(k) else math.nan
        if name == "hold":
            out["w_mean_hold"] = float(np.mean(log.w[k]))
    out["saturated_ticks"] = int(log.metrics["saturated_ticks"])
    out["faults"] = log.metrics["faults"]
    return out
