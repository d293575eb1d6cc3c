"""Diagnosis of the impedance-model residual on the simulator (why it stays above 20 %,
docs/results/control.md).

:func:`residual_diagnosis` runs one closed loop (:func:`exohil.studies.session.simulate`,
normative walking by default) and splits the impedance residual, computed with the true
state,

.. math::
    r = w C_d(\\dot q - \\dot q_d) + w K_d(q - q_d) - \\hat\\tau_e
      = \\underbrace{w C_d z}_{\\text{controller's own } z}
      + \\underbrace{w C_d(\\dot q - \\hat{\\dot q})}_{\\text{velocity estimate}}
      + \\underbrace{w K_d(q - \\hat q)}_{\\text{angle estimate}}

(an identity, since the controller's ``z = qd_hat - qd_r`` with ``qd_r = qd_d - C_d^{-1} K_d
(q_hat - q_d) + tau_hat / (w C_d)``; checked by the tests), and reports every term's RMS and
its RMS per frequency band (Welch PSD, 4096-sample Hann segments), as a percentage of
RMS(tau_e), next to the observer error ``tau_hat - tau_e``, the spring-torque tracking error
``tau_s - (u_s - B qdd)`` (``u_s`` recovered from the command: ``u + K_v (theta_dot - q_dot)
- D theta_dot``), and the actuator's clipping (the plant's torque-speed envelope).

A second view (reported next to the metric, never instead of it): the same residual
on the ticks farther than ``pad_s`` from any tick whose command the actuator did not deliver
(``|u_cmd - u_applied| > 1e-6`` or at the controller's own torque limit).

The controller's internals are read through ``simulate``'s ``score_fn`` hook (called before
every control step, so the record of tick k is the state the controller left at tick k-1);
nothing in the control loop changes. The command is ``exohil control diagnose``; its hardware
and controller variants are the fields of :class:`DiagnoseConfig` (:func:`diagnose_setup`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from exohil.errors import ParameterError
from exohil.studies.config import StudyConfig

BAND_EDGES_HZ = (0.0, 2.0, 5.0, 10.0, 14.0, 22.0, 35.0, 60.0, 500.0)


def _rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(math.sqrt(np.mean(x * x))) if x.size else math.nan


def band_rms(x: np.ndarray, fs: float = 1000.0, edges=BAND_EDGES_HZ,
             nperseg: int = 4096) -> np.ndarray:
    """RMS of ``x`` (T, m) per frequency band (pooled over columns), shape (len(edges) - 1,).

    One-sided Welch PSD (Hann, ``nperseg`` samples, mean removed per segment); the band RMS is
    ``sqrt(mean over columns of sum(PSD) df)``, so the bands' squares add up to the variance
    (up to the window's leakage and the segments' mean removal).
    """
    from scipy import signal
    x = np.asarray(x, dtype=float)
    x = x.reshape(x.shape[0], -1)
    f, P = signal.welch(x, fs=fs, nperseg=min(nperseg, x.shape[0]), axis=0)
    df = f[1] - f[0]
    out = np.empty(len(edges) - 1)
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        k = (f >= a) & (f < b)
        out[i] = math.sqrt(float(np.mean(np.sum(P[k], axis=0))) * df)
    return out


class _Probe:
    """``score_fn`` for :func:`exohil.studies.session.simulate` that records the
    controller's state."""

    def __init__(self):
        self.rows = []
        self.ctrl = None

    def __call__(self, controller, frame, t_s):
        self.ctrl = controller
        c = controller
        self.rows.append(np.concatenate([c._vl, c._ql, c.z, c._defl_rate, c._u_last]))
        return None

    def arrays(self, n_steps: int, n: int):
        """(vh, qh, z, deflection rate, command), each (n_steps, n), aligned with the log
        (the row recorded before tick k + 1 is the state after tick k)."""
        R = np.array(self.rows[1:] + [self._final()])
        R = R[:n_steps]
        return tuple(R[:, i * n:(i + 1) * n] for i in range(5))

    def _final(self):
        c = self.ctrl
        return np.concatenate([c._vl, c._ql, c.z, c._defl_rate, c._u_last])


def residual_diagnosis(dataset=None, wearer=0, *, mode: str = "normative",
                       seconds: float = 30.0, seed: int = 0,
                       heel_strike_delay_s: float | None = None, params=None, sea=None,
                       sensor_params=None, skip_s: float = 2.0, pad_s: float = 0.1) -> dict:
    """One closed-loop run and the frequency decomposition of its residual (see module doc).

    Parameters
    ----------
    dataset : Dataset, optional
        Default: the documented 1-wearer cohort
        (:func:`exohil.studies.control.simulated.default_cohort`).
    heel_strike_delay_s : float or None
        :class:`~exohil.studies.session.ControlSetup`'s (None = its default, 30 ms).
    params, sea, sensor_params
        ``ControllerParams`` (default ``ControllerParams.simulator`` with the SEA's damping),
        ``SEAParams`` and ``SensorParams`` of the run.
    pad_s : float
        Half-width of the window excluded around a clipped tick in the second view.

    Returns
    -------
    dict with ``metrics`` (the issue's numbers from ``simulate``), ``band_edges_hz``,
    ``terms`` (name -> {"total_pct", "bands_pct"}), ``clipped_tick_fraction``,
    ``clip_rms_pct`` (RMS of the undelivered command), ``unsaturated_view`` ({"residual_pct",
    "excluded_fraction"}), ``identity_error_nm`` (max deviation of the decomposition).
    """
    from exohil.dynamics import SEAParams
    from exohil.errors import ParameterError
    from exohil.sim import SimConfig
    from exohil.studies.control.simulated import default_cohort, simulator_params
    from exohil.studies.session import ControlSetup, simulate
    for name, v in (("seconds", seconds), ("skip_s", skip_s), ("pad_s", pad_s)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ParameterError(f"residual_diagnosis: {name} must be a finite number >= 0, "
                                 f"got {v!r}")
    if seconds < skip_s + 2.0:
        raise ParameterError(f"residual_diagnosis: seconds ({seconds}) must be at least "
                             f"skip_s + 2 s ({skip_s + 2.0}) for the band estimates")
    ds = default_cohort() if dataset is None else dataset
    sea = SEAParams() if sea is None else sea
    params = simulator_params(sea, params)
    probe = _Probe()
    log = simulate(ds, SimConfig(wearer=wearer, task="walking", seconds=seconds, seed=seed,
                                 sea=sea, sensor_params=sensor_params), mode,
                   control=ControlSetup(params=params,
                                        heel_strike_delay_s=heel_strike_delay_s),
                   score_fn=probe)
    ctrl = probe.ctrl
    n = len(log.joints)
    vh, qh, z, dd, u_cmd = probe.arrays(log.t.shape[0], n)
    act = [log.joints.index(j) for j in log.meta["actuated"]]
    keep = log.t >= log.t[0] + skip_s
    w = log.w[:, None]
    Cd, Kd = ctrl.Cd, ctrl.Kd
    tau_e = log.tau_int
    D = ctrl.params.sea_loop.motor_damping
    u_s = u_cmd + ctrl.Kv * dd - D * (vh + dd)
    qdd = np.gradient(log.qd, log.t, axis=0)
    terms = {
        "residual": w * Cd * (log.qd - log.qd_d) + w * Kd * (log.q - log.q_d) - log.tau_hat,
        "wCd_z_own": w * Cd * z,
        "wCd_velocity_error": w * Cd * (log.qd - vh),
        "wKd_angle_error": w * Kd * (log.q - qh),
        "observer_error": log.tau_hat - tau_e,
        "spring_torque_tracking_error": log.tau_spring - (u_s - ctrl.Bv * qdd),
        "u_s": u_s,
        "tau_e": tau_e,
    }
    den = _rms(tau_e[keep][:, act])
    out_terms = {}
    for name, x in terms.items():
        xa = x[keep][:, act]
        out_terms[name] = {"total_pct": 100.0 * _rms(xa) / den,
                           "bands_pct": [100.0 * b / den for b in band_rms(xa)]}
    ident = terms["residual"] - terms["wCd_z_own"] - terms["wCd_velocity_error"] \
        - terms["wKd_angle_error"]
    undelivered = (u_cmd - log.u)[:, act]
    umax = ctrl.umax[act]
    clip = np.any(np.abs(undelivered) > 1e-6, axis=1) | np.any(
        np.abs(u_cmd[:, act]) >= umax - 1e-9, axis=1)
    half = int(round(pad_s / float(log.meta["dt_s"])))
    near = np.convolve(clip.astype(float), np.ones(2 * half + 1), mode="same") > 0.5
    k2 = keep & ~near
    res_unsat = terms["residual"][k2][:, act]
    return {
        "metrics": {k: log.metrics[k] for k in ("impedance_residual_ratio", "dob_error_ratio",
                                                 "w_min", "nan_commands", "saturated_ticks",
                                                 "faults")},
        "tau_e_rms_nm": den,
        "band_edges_hz": list(BAND_EDGES_HZ),
        "terms": out_terms,
        "clipped_tick_fraction": float(np.mean(clip[keep])),
        "clip_rms_pct": 100.0 * _rms(undelivered[keep]) / den,
        "unsaturated_view": {
            "residual_pct": 100.0 * _rms(res_unsat) / den if res_unsat.size else math.nan,
            "excluded_fraction": float(np.mean(near[keep]))},
        "identity_error_nm": float(np.max(np.abs(ident[keep][:, act]))),
        # the law's velocity against the true state (the same alignment as the terms)
        "velocity_error_rms_rad_s": _rms((log.qd - vh)[keep][:, act]),
        "velocity_estimator": str(ctrl.params.estimators.velocity_estimator),
    }


FIR_FEATURES = ("q", "q+theta", "q+theta+u")


def causal_fir_features(q_meas, theta_meas=None, u=None, taps: int = 100) -> np.ndarray:
    """Design matrix of a causal linear velocity estimator for one joint.

    Row ``r`` belongs to tick ``k = r + taps`` and holds what the controller has read when it
    computes that tick's command (the frame of tick ``k`` is the reading logged at ``k - 1``):
    ``q[k-1-i] - q[k-1]`` (``i = 1..taps-1``), then, if given, ``theta[k-1-i] - q[k-1]`` and
    the commands ``u[k-1-i]`` (``i = 0..taps-1``), and a constant. Differences to the newest
    angle make the estimate independent of where the joint is. Shape ``(T - taps, n_cols)``.
    """
    from numpy.lib.stride_tricks import sliding_window_view
    q_meas = np.asarray(q_meas, dtype=float)
    if not (isinstance(taps, (int, np.integer)) and 2 <= taps < q_meas.shape[0]):
        from exohil.errors import ParameterError
        raise ParameterError(f"causal_fir_features: taps must be an integer in 2..T-1, "
                             f"got {taps!r}")

    def past(x):   # row r: x[k-1], x[k-2], ..., x[k-taps] with k = r + taps
        return sliding_window_view(np.asarray(x, dtype=float), taps)[:-1, ::-1]

    Wq = past(q_meas)
    cols = [Wq[:, 1:] - Wq[:, :1]]
    if theta_meas is not None:
        cols.append(past(theta_meas) - Wq[:, :1])
    if u is not None:
        cols.append(past(u))
    cols.append(np.ones((Wq.shape[0], 1)))
    return np.hstack(cols)


def velocity_floor(dataset=None, wearer=0, train_wearers=(1, 2, 3), *, taps: int = 100,
                   seconds: float = 30.0, seed: int = 0, params=None, sea=None,
                   sensor_params=None, skip_s: float = 2.0) -> dict:
    """How well *any* linear causal estimator could know the knee velocity on this loop.

    Runs normative walking for ``wearer`` and each of ``train_wearers`` (same controller),
    fits per knee by least squares a causal FIR (:func:`causal_fir_features`: the last
    ``taps`` ms of the joint encoder, optionally the motor encoder and the commands) to the
    *true* velocity of the training wearers, and evaluates it on ``wearer``, against the
    controller's own latency-predicted velocity in the same alignment as
    :func:`residual_diagnosis`. The FIR is an oracle a robot does not have (fitted to the
    true velocity of the same loop), so its error is an estimate of the information floor
    of these signals for linear estimators, not a shippable estimator; ``same_wearer`` fits
    on the first half of ``wearer``'s own run and scores the second half. ``floor_pct`` is
    ``RMS(w C_d (qd - qd_est)) / RMS(tau_e)``: the part of the issue's residual that the
    velocity error alone would leave with a perfect torque loop and observer.
    ``sensor_params`` (a :class:`~exohil.sim.sensors.SensorParams`) changes the sensors of
    every run; ``params`` should then be told their resolution.
    """
    from exohil.dynamics import SEAParams
    from exohil.errors import ParameterError
    from exohil.sim import SimConfig
    from exohil.studies.control.simulated import default_cohort, simulator_params
    from exohil.studies.session import ControlSetup, simulate
    if wearer in tuple(train_wearers) or not tuple(train_wearers):
        raise ParameterError("velocity_floor: train_wearers must be non-empty and exclude "
                             f"the evaluated wearer {wearer!r}")
    ds = default_cohort() if dataset is None else dataset
    sea = SEAParams() if sea is None else sea
    params = simulator_params(sea, params)

    def run(w, probe=None):
        return simulate(ds, SimConfig(wearer=w, task="walking", seconds=seconds, seed=seed,
                                      sea=sea, sensor_params=sensor_params), "normative",
                        control=ControlSetup(params=params), score_fn=probe)

    probe = _Probe()
    log = run(wearer, probe)
    vh = probe.arrays(log.t.shape[0], len(log.joints))[0]
    act = [log.joints.index(j) for j in log.meta["actuated"]]
    train = [run(w) for w in train_wearers]

    def design(lg, j, kind):
        th = lg.theta_meas[:, j] if "theta" in kind else None
        u = lg.u[:, j] if kind.endswith("+u") else None
        X = causal_fir_features(lg.q_meas[:, j], th, u, taps)
        keep = lg.t[taps:] >= lg.t[0] + skip_s
        return X[keep], lg.qd[taps:, j][keep]

    keep_all = log.t >= log.t[0] + skip_s
    w_cd = log.w[:, None] * np.asarray(probe.ctrl.Cd)[None, :]
    den = _rms(log.tau_int[keep_all][:, act])
    wcd_t = w_cd[taps:][log.t[taps:] >= log.t[0] + skip_s][:, act]   # the FIR rows' w C_d

    def report(err_cols, wcd):
        e = np.column_stack(err_cols)
        return {"velocity_error_rms_rad_s": _rms(e), "floor_pct": 100.0 * _rms(wcd * e) / den}

    law = [(log.qd - vh)[keep_all][:, j] for j in act]
    out = {"taps": int(taps), "train_wearers": [int(w) for w in train_wearers],
           "tau_e_rms_nm": den, "law": report(law, w_cd[keep_all][:, act]), "fir": {}}
    for kind in FIR_FEATURES:
        cross, same = [], []
        h = wcd_t.shape[0] // 2           # same wearer: fit on the first half, score the rest
        for j in act:
            Xs, ys = zip(*[design(lg, j, kind) for lg in train], strict=True)
            coef = np.linalg.lstsq(np.vstack(Xs), np.concatenate(ys), rcond=None)[0]
            X, y = design(log, j, kind)
            cross.append(y - X @ coef)
            c2 = np.linalg.lstsq(X[:h], y[:h], rcond=None)[0]
            same.append(y[h:] - X[h:] @ c2)
        out["fir"][kind] = {"other_wearers": report(cross, wcd_t),
                            "same_wearer": report(same, wcd_t[h:])}
    out["metrics"] = {k: log.metrics[k] for k in ("impedance_residual_ratio",
                                                  "dob_error_ratio")}
    return out


def format_diagnosis(d: dict) -> str:
    """A fixed-width table of :func:`residual_diagnosis`'s result."""
    e = d["band_edges_hz"]
    head = " ".join(f"{a:g}-{b:g}".rjust(7) for a, b in zip(e[:-1], e[1:], strict=True))
    lines = [f"RMS(tau_e) = {d['tau_e_rms_nm']:.2f} N*m; % of it, total and per band (Hz):",
             f"{'term':30s} {'total':>7s} {head}"]
    for name, t in d["terms"].items():
        lines.append(f"{name:30s} {t['total_pct']:7.1f} "
                     + " ".join(f"{b:7.1f}" for b in t["bands_pct"]))
    u = d["unsaturated_view"]
    if "velocity_error_rms_rad_s" in d:
        lines.append(f"law's velocity ({d.get('velocity_estimator', '?')}): error RMS "
                     f"{d['velocity_error_rms_rad_s']:.4f} rad/s against the true state")
    lines.append(f"clipped ticks {100 * d['clipped_tick_fraction']:.1f} %, undelivered command "
                 f"RMS {d['clip_rms_pct']:.1f} %; residual away from clipping "
                 f"{u['residual_pct']:.1f} % (excluding {100 * u['excluded_fraction']:.0f} % "
                 "of the ticks)")
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class DiagnoseConfig:
    """Actuator, sensor and controller variants of a diagnosis run (the keys of
    ``exohil control diagnose --config``); :func:`diagnose_setup` turns them into the run's
    ``SEAParams``, ``ControllerParams`` and ``SensorParams``. None = the simulator's default.
    """

    #: rotor inertia B (kg*m^2)
    B_kgm2: float | None = None
    #: a named actuator class (exohil.dynamics.sea.ACTUATOR_CLASSES)
    actuator: str | None = None
    #: "preset" | "actuator"; None: "actuator" with ``actuator``, else "preset"
    gains: str | None = None
    uf_highpass_rad_s: float = 0.0
    latency_s: float | None = None
    ideal_sensors: bool = False
    envelope: bool = True
    scale_K_z_with_w: bool | None = None
    scale_k_g_with_w: bool | None = None
    velocity_estimator: str | None = None
    sea_joint_inertia_kgm2: float | None = None
    sea_d_psd: float | None = None
    sea_envelope: bool | None = None
    sea_deflection_rate: bool | None = None
    encoder_lines: int | None = None
    motor_encoder_on_shaft: bool = False

    def __post_init__(self):
        if self.gains not in (None, "preset", "actuator"):
            raise ParameterError(f"gains must be preset or actuator, got {self.gains!r}")
        from exohil.control import VelocityEstimator
        names = tuple(m.value for m in VelocityEstimator)
        if self.velocity_estimator not in (None, *names):
            raise ParameterError(f"velocity_estimator must be one of {', '.join(names)}, got "
                                 f"{self.velocity_estimator!r}")
        if self.encoder_lines is not None:
            if self.ideal_sensors or self.motor_encoder_on_shaft:
                raise ParameterError("encoder_lines excludes ideal_sensors and "
                                     "motor_encoder_on_shaft. Fix: set one sensor variant")
            if self.encoder_lines < 1:
                raise ParameterError(f"encoder_lines must be >= 1, got {self.encoder_lines}")
        if self.motor_encoder_on_shaft and self.ideal_sensors:
            raise ParameterError("motor_encoder_on_shaft and ideal_sensors exclude each "
                                 "other. Fix: set one sensor variant")


def diagnose_setup(cfg: DiagnoseConfig | None = None):
    """``(sea, params, sensors)`` of a diagnosis run: ``SEAParams``, ``ControllerParams``
    (the simulator preset told the variants' sensors; re-derived for the actuator with
    ``gains="actuator"``) and ``SensorParams`` (None: the simulator's sensors)."""
    from exohil.control import ControllerParams
    from exohil.dynamics import SEAParams
    from exohil.dynamics.sea import actuator_class
    from exohil.sim.sensors import SensorParams
    from exohil.studies.control.simulated import simulator_params
    cfg = DiagnoseConfig() if cfg is None else cfg
    sea_kw = {} if cfg.B_kgm2 is None else {"inertia_kgm2": cfg.B_kgm2}
    if not cfg.envelope:
        sea_kw.update(speed_limit_rad_s=30.0, torque_limit_nm=100.0)
    sea = SEAParams(**sea_kw) if cfg.actuator is None else dataclasses.replace(
        actuator_class(cfg.actuator), **sea_kw)
    kw = {"uf_highpass_rad_s": cfg.uf_highpass_rad_s}
    if cfg.latency_s is not None:
        kw["latency_s"] = cfg.latency_s
    sensors = None
    if cfg.ideal_sensors:
        sensors = SensorParams(encoder_lines=2 ** 20, encoder_noise_counts=0.0,
                               latency_ticks=0)
        kw.update(encoder_lines=2 ** 20, latency_s=0.5e-3,
                  deflection_resolution_rad=2.0 * math.pi / 2 ** 22)
    if cfg.encoder_lines is not None:
        sensors = SensorParams(encoder_lines=cfg.encoder_lines)
        kw.update(encoder_lines=cfg.encoder_lines,
                  deflection_resolution_rad=sensors.joint_resolution_rad)
    if cfg.motor_encoder_on_shaft:
        sensors = SensorParams(motor_encoder_at_joint=False)
        kw["sea_theta_resolution_rad"] = (sensors.joint_resolution_rad
                                          / float(sea.gear_ratio))
    for key in ("scale_K_z_with_w", "scale_k_g_with_w", "velocity_estimator",
                "sea_joint_inertia_kgm2", "sea_d_psd", "sea_envelope", "sea_deflection_rate"):
        if getattr(cfg, key) is not None:
            kw[key] = getattr(cfg, key)
    p = simulator_params(sea, **kw)
    gains = cfg.gains or ("actuator" if cfg.actuator is not None else "preset")
    if gains == "actuator":
        p = ControllerParams.for_actuator(sea, p)
    return sea, p, sensors


#: The keys of ``exohil control diagnose --config`` (:mod:`exohil.studies.config`).
CONFIG = StudyConfig("diagnose", "exohil control diagnose", (DiagnoseConfig,), {
    "B_kgm2": "Rotor inertia B (kg*m^2).",
    "actuator": "A named actuator class (exohil.dynamics.sea.ACTUATOR_CLASSES: gear100, "
                "gear70, gear50, gear70-30nm).",
    "gains": "preset: the simulator preset's K_z and deflection filter (K_v follows B); "
             "actuator: re-derived by ControllerParams.for_actuator. Default: actuator with "
             "an actuator class, else preset.",
    "uf_highpass_rad_s": "SEALoopParams.uf_highpass_rad_s.",
    "latency_s": "EstimatorParams.latency_s (default: the simulator preset's).",
    "ideal_sensors": "2^20-line encoders, no noise, no latency (the controller told so).",
    "envelope": "false: actuator speed limit 30 rad/s and torque limit 100 N*m (the "
                "torque-speed envelope never binds).",
    "scale_K_z_with_w": "ImpedanceParams.scale_K_z_with_w (default: the preset's).",
    "scale_k_g_with_w": "ImpedanceParams.scale_k_g_with_w (default: the preset's).",
    "velocity_estimator": "EstimatorParams.velocity_estimator: kinematic | sea_model "
                          "(default: the preset's).",
    "sea_joint_inertia_kgm2": "EstimatorParams.sea_joint_inertia_kgm2 (sea_model).",
    "sea_d_psd": "EstimatorParams.sea_d_psd (sea_model).",
    "sea_envelope": "EstimatorParams.sea_envelope (sea_model).",
    "sea_deflection_rate": "EstimatorParams.sea_deflection_rate: eq. uf's deflection rate "
                           "from the SEA model (sea_model).",
    "encoder_lines": "Both encoders with this many lines (quadrature; the simulator has "
                     "2048), noise 0.3 counts and 1 ms latency, the controller told the "
                     "resolution.",
    "motor_encoder_on_shaft": "The motor encoder on the motor shaft (finer by the gear "
                              "ratio), the SEA model told its resolution.",
})
