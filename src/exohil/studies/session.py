"""A simulated session in a named mode: the controller built for it, the closed-loop metrics.

:func:`simulate` runs :func:`exohil.sim.simulate` with the controller of ``mode``
(:func:`controller_for`): ``transparent`` (:class:`~exohil.control.TransparentController`),
``motors_off`` (the exo worn, u = 0: the reference for transparency), ``noexo`` (the wearer
alone: no exo links, no SEA, no controller), or a mode of :data:`exohil.control.MODES`
(``exohil.control.build_controller(mode, dynamics, sea, ...)``). With an impedance controller
it adds the closed-loop numbers of :func:`exohil.control.closed_loop_metrics` to the log's
metrics.
"""

from __future__ import annotations

import numpy as np

from exohil.control import (
    MODES as CONTROL_MODES,
)
from exohil.control import (
    ControllerParams,
    TransparentController,
    ZeroTorque,
    build_controller,
    closed_loop_metrics,
    fault_names,
)
from exohil.data import JOINTS, is_rhythmic
from exohil.errors import ParameterError
from exohil.sim import WearerImpedance
from exohil.sim.sensors import SensorParams
from exohil.sim.session import (
    PlantSetup,
    SimConfig,
    SimulationLog,
    exo_gravity_function,
    exo_inverse_dynamics_function,
    exo_links_model,
)
from exohil.sim.session import simulate as _simulate

__all__ = ["simulate", "controller_for", "MODES", "SIM_MODES", "normative_cycle",
           "wearer_cycle", "TRANSPARENT_VARIANTS", "TRANSPARENT_OPTIONS",
           "HEEL_STRIKE_DETECTION_DELAY_S"]

#: the modes this module builds itself (with the exo worn, u from the transparent law or 0;
#: or the wearer alone); the impedance modes come from :data:`exohil.control.MODES`
SIM_MODES: tuple[str, ...] = ("transparent", "motors_off", "noexo")
# the strain-gauge heel-strike detection (threshold 0.6 on the rising stance signal) fires about
# 30 ms after the true heel strike (measured by the evaluation engineer, 2.8 % of a stride):
# the controller's cycle reference is told so (exohil.control.CycleReference)
HEEL_STRIKE_DETECTION_DELAY_S = 0.03
#: The transparent-mode law the simulator builds (:class:`TransparentController` options):
#: the constant-jerk Kalman acceleration and a 100 Hz torque-rate corner. On the README
#: cohort's 10 wearers the knees' cuff torque falls to 1/6.24 of motors off (median; the
#: earlier cascaded-difference law, ``TRANSPARENT_VARIANTS["difference"]``, 1/4.46), and the
#: command's per-tick change p99 from 21.6 to 8.7 N*m (docs/control.md, "Transparent torque
#: loop options"). ``ControllerParams.simulator()`` sets the same law for the impedance
#: controller's transparent mode and fault fallback.
TRANSPARENT_VARIANTS = {
    "kalman": {"accel_estimator": "kalman", "torque_rate_cutoff_hz": 100.0},
    "difference": {"accel_estimator": "difference", "torque_rate_cutoff_hz": None},
}
TRANSPARENT_OPTIONS = TRANSPARENT_VARIANTS["kalman"]
#: every mode :func:`simulate` accepts
MODES: tuple[str, ...] = SIM_MODES + tuple(m for m in CONTROL_MODES if m not in SIM_MODES)


def normative_cycle(dataset, task: str, joints=JOINTS, n_points: int = 200) -> np.ndarray:
    """The dataset's mean gait cycle (rhythmic tasks) or mean movement (squat, sit-to-stand)
    over all wearers and trials, shape (n_points, len(joints)), rad."""
    return _mean_cycle(dataset.select(task=task), task, joints, n_points)


def _mean_cycle(trials, task, joints, n_points):
    from exohil.data.segment import cycles, movement
    out = []
    for tr in trials:
        cols = [tr.joints.index(j) for j in joints]
        if is_rhythmic(task):
            c = cycles(tr, "l", n_points=n_points)
            if c.size:
                out.append(c[:, :, cols].mean(axis=0))
        else:
            out.append(movement(tr, n_points=n_points)[:, cols])
    if not out:
        raise ParameterError(f"no {task} trials in the dataset for a normative reference")
    return np.mean(out, axis=0)


def wearer_cycle(dataset, wearer_id: str, task: str, joints=JOINTS,
                 n_points: int = 200) -> np.ndarray:
    """The mean cycle of one wearer's own trials (n_points, len(joints)), rad: the stand-in
    for optimised weights when none are given (the trajectory HIL optimisation converges
    towards for that wearer)."""
    return _mean_cycle(dataset.select(wearer=wearer_id, task=task), task, joints, n_points)


def controller_for(mode, plant, dyn, wearer_dyn, sea, actuated, *, dataset=None, task=None,
                   dt=1e-3, period_s=1.0, reference=None, wearer_id=None,
                   control_params=None, control_model="exo",
                   heel_strike_delay_s=HEEL_STRIKE_DETECTION_DELAY_S,
                   follow_heel_strikes=True, transparent_options=None):
    """The controller the simulator builds for one of its own sessions in ``mode``.

    The single place where :func:`simulate` (and every consumer that must build the same
    controller: the HIL simulator evaluator, the report's evaluation) constructs a controller.

    - ``"transparent"``: :class:`TransparentController` (gravity + inverse-dynamics
      compensation of the exo links) with ``transparent_options`` (default
      :data:`TRANSPARENT_OPTIONS`: the constant-jerk Kalman acceleration; with
      ``TRANSPARENT_VARIANTS["difference"]`` the earlier filtered differences, 50 Hz
      acceleration cutoff with knees only, else 15 Hz);
    - ``"motors_off"``: :class:`ZeroTorque`;
    - any other mode of :data:`MODES`: ``exohil.control.build_controller(mode, ...)`` with the
      exo links' model for the observer (``control_model="exo"``; ``"full"`` = ``dyn``) and
      ``ControllerParams.simulator()`` gains (motor damping of ``sea`` compensated) unless
      ``control_params`` is given.

    Parameters: ``plant`` (gives ``joints``), ``dyn`` / ``wearer_dyn`` (the full and the
    wearer's own dynamics; their difference is the exo links' model), ``sea``, ``actuated``
    (joint names). ``reference`` is the desired trajectory; when None and ``dataset`` is given
    it is the normative cycle (``normative`` / ``fixed_impedance``) or the wearer's own mean
    cycle (``optimised``, needs ``wearer_id``) of ``task``, shape (n_points, len(joints)),
    rad. ``dt`` and ``period_s`` in s. Raises :class:`ParameterError` when the mode needs
    ``exohil.control`` and it is absent, or the analytic model for ``control_model="exo"``.
    """
    if mode == "transparent":
        # knees only: a faster acceleration estimate for the B qdd compensation (measured,
        # see exohil.control._baseline); with actuated hips the default 15 Hz is better
        knees_only = all(j.startswith("knee") for j in actuated)
        opts = dict(TRANSPARENT_OPTIONS if transparent_options is None
                    else transparent_options)
        opts.setdefault("accel_cutoff_hz", 50.0 if knees_only else 15.0)
        return TransparentController(
            sea, plant.joints, actuated, exo_gravity=exo_gravity_function(dyn, wearer_dyn),
            exo_inverse_dynamics=exo_inverse_dynamics_function(dyn, wearer_dyn), **opts)
    if mode == "motors_off":
        return ZeroTorque()
    if reference is None and dataset is not None:
        if mode in ("normative", "fixed_impedance"):
            reference = normative_cycle(dataset, task, plant.joints)
        elif mode == "optimised":
            reference = wearer_cycle(dataset, wearer_id, task, plant.joints)
    model = dyn
    if control_model == "exo":
        model = exo_links_model(dyn, wearer_dyn)
        if model is None:
            raise ParameterError("control_model='exo' needs the analytic planar model (the "
                                 "exo links are the difference of two of them). Fix: "
                                 "control_model='full'")
    if control_params is None:
        # the actuator's known motor-side damping D is compensated (+ D theta_dot)
        control_params = ControllerParams.simulator(
            motor_damping=float(getattr(sea, "damping_nms_per_rad", 0.0)))
    return build_controller(mode, model, sea, reference=reference, dt=dt,
                            cycle_period_s=period_s, actuated=actuated,
                            params=control_params,
                            heel_strike_delay_s=heel_strike_delay_s,
                            follow_heel_strikes=follow_heel_strikes)



def simulate(dataset, wearer, task: str, mode: str = "transparent", *, conflict=None,
             severity="medium", seconds: float = 20.0, seed=None, controller=None,
             noise: bool = True, dt: float = 1e-3, substeps: int = 4, sea=None,
             actuated=("knee_l", "knee_r"), support: bool | float | None = None,
             impedance: WearerImpedance | None = None, exo_params=None,
             reference=None, control_params=None, control_model: str = "exo",
             sensor_params: SensorParams | None = None, score_fn=None,
             heel_strike_delay_s: float = HEEL_STRIKE_DETECTION_DELAY_S,
             progress=None, transparent_options=None) -> SimulationLog:
    """Simulate ``seconds`` of ``wearer`` doing ``task`` in ``mode``.

    Parameters
    ----------
    dataset : exohil.data.Dataset
        The cohort holding the wearer's trials.
    wearer : int or str
        Index or id.
    task : str
        One of :data:`exohil.data.TASKS`.
    mode : str
        ``transparent``, ``motors_off``, ``noexo`` or a mode of ``exohil.control``.
    conflict : str or None
        A kind or group of :mod:`exohil.sim.conflicts` (seeded onset); None for none.
    severity : str or float
        ``low|medium|high`` or a number in the kind's unit.
    seconds, dt, substeps : float, float, int
        Duration, control period (1 kHz), plant sub-steps.
    seed : int or None
        Seeds the wearer's variability, the conflict draw and the sensor noise.
    controller : exohil.interfaces.Controller or None
        Overrides the mode's controller (ignored for ``noexo``). Its closed-loop metrics (if
        it exposes ``tau_hat, q_d, qd_d, w``) compare ``tau_hat`` with ``tau_ext`` (its model
        is unknown here; pass ``log.tau_int`` to ``closed_loop_metrics`` yourself for a
        controller built on the exo links).
    noise : bool
        Sensor noise and latency on (quantisation always on).
    sensor_params : SensorParams or None
        The sensor chain (overrides ``noise``; default ``SensorParams()``).
    support : bool, float or None
        Constant knee support (extension) torque added to the command during squat and
        sit-to-stand, as in the paper's data collection. None/True: 15 % of the wearer's peak
        quasi-static knee moment for the task (tuned per wearer); a float: N*m; False: none.
        The wearer is taken as adapted to it: its feed-forward knee extension torque is
        reduced by the support (otherwise the support would just push it off its intent).
    sea : exohil.dynamics.SEAParams or None
        The actuator (default ``SEAParams()``: K = 635 N*m/rad).
    actuated : tuple of str
        Joints with an SEA (default the knees; all four is the paper's robot).
    impedance : WearerImpedance or None
        The wearer's own joint impedance (default :class:`WearerImpedance`).
    exo_params : exohil.dynamics.ExoParams or None
        The exo's links (default ``ExoParams()``).
    reference : array (n_samples, n), exohil.control.Reference or None
        q_d source of the impedance modes. None: normative / fixed_impedance use the
        dataset's mean cycle (:func:`normative_cycle`), optimised the wearer's own mean
        cycle (:func:`wearer_cycle`, a stand-in for optimised weights).
    control_params : exohil.control.ControllerParams or None
        Gains of an exohil.control controller (default ``ControllerParams.simulator()``,
        tuned on this simulator; ``ControllerParams.paper()`` for the published values).
    control_model : {"exo", "full"}
        The rigid-body model an exohil.control controller (its DOB and eq. slow_controller)
        is given: ``"exo"`` (default) the exoskeleton's own links, as on a real robot, so
        its DOB estimates the cuff torque ``tau_int`` between wearer and robot (the paper's
        tau_e of eq. dynRobot); ``"full"`` the wearer's legs + exo links the plant
        integrates, so the DOB estimates ``tau_ext`` (the wearer's muscles as well). The
        closed-loop metrics compare ``tau_hat`` with the torque that matches the model.
    heel_strike_delay_s : float
        The heel-strike detection delay an exohil.control cycle reference compensates
        (default 30 ms, :data:`HEEL_STRIKE_DETECTION_DELAY_S`; 0 = phase 0 at the detection).
    score_fn : callable(controller, frame, t_s) -> float or None, optional
        An anomaly scorer called every tick before the controller steps; a returned number
        is passed to ``controller.set_score`` and the last one is logged as ``score``.
    progress : callable(int) or None
        Called with the number of periods done, now and then.
    transparent_options : dict or None
        :class:`TransparentController` options for ``mode="transparent"`` (default
        :data:`TRANSPARENT_OPTIONS`; ``TRANSPARENT_VARIANTS["difference"]`` = the earlier
        law). The impedance modes' own transparent law (fault fallback) is set by
        ``control_params`` (``ControllerParams.transparent_*``).
    """
    if not isinstance(mode, str):
        raise ParameterError(f"mode must be a string, got {mode!r}")
    if control_model not in ("exo", "full"):
        raise ParameterError(f"control_model must be 'exo' or 'full', got {control_model!r}")
    config = SimConfig(wearer=wearer, task=task, seconds=seconds, seed=seed,
                       conflict=conflict, severity=severity, exo=mode != "noexo",
                       noise=noise, dt=dt, substeps=substeps, sea=sea, actuated=actuated,
                       support=support, impedance=impedance, exo_params=exo_params,
                       sensor_params=sensor_params)
    if controller is None and mode not in MODES:
        raise ParameterError(f"unknown mode {mode!r}. Fix: use one of {', '.join(MODES)}")
    built = []

    def factory(setup: PlantSetup):
        if controller is not None:
            ctrl = controller
        else:
            ctrl = controller_for(
                mode, setup.plant, setup.dynamics, setup.wearer_dynamics, setup.sea,
                setup.plant.actuated, dataset=dataset, task=task, dt=setup.dt,
                period_s=setup.wearer.period_s_, reference=reference,
                wearer_id=setup.wearer.wearer_id, control_params=control_params,
                control_model=control_model, heel_strike_delay_s=heel_strike_delay_s,
                transparent_options=transparent_options)
        built.append((ctrl, setup.plant))
        return ctrl

    log = _simulate(dataset, config, factory if config.exo else None, score_fn=score_fn,
                    progress=progress)
    log.meta["mode"] = mode
    if built and log.tau_hat is not None:
        ctrl, plant = built[0]
        ref_tau = (log.tau_int if (control_model == "exo" and controller is None)
                   else log.tau_ext)
        ctl_log = {"tau_hat": log.tau_hat, "q_d": log.q_d, "qd_d": log.qd_d, "w": log.w}
        log.metrics.update(_control_metrics(plant, log.t, log.q, log.qd, ref_tau, log.u,
                                            ctl_log, ctrl))
        log.metrics["control_model"] = control_model if controller is None else "given"
    return log


def _control_metrics(plant, t, q, qd, tau_ext, u, ctl_log, ctrl) -> dict:
    """Issue 5's closed-loop numbers on the actuated joints (see
    :func:`exohil.control.closed_loop_metrics`), plus the controller's fault and saturation
    counts."""
    params = getattr(ctrl, "params", None)
    kw = {}
    if params is not None:
        kw = {"C_d": getattr(ctrl, "Cd", params.C_d), "K_d": getattr(ctrl, "Kd", params.K_d)}
    skip = min(2.0, 0.5 * float(t[-1] - t[0]))
    m = closed_loop_metrics({"t": t, "tau_ext": tau_ext, "q": q, "qd": qd, "u": u, **ctl_log},
                            joints=list(plant.act_idx), skip_s=skip, **kw)
    fault = int(getattr(ctrl, "fault", 0))
    out = {k: m[k] for k in ("impedance_residual_ratio", "dob_error_ratio", "w_min",
                             "nan_commands")}
    out["tau_ext_rms_nm"] = m["tau_e_rms"]
    out["control_joints"] = [plant.joints[i] for i in plant.act_idx]
    out["saturated_ticks"] = int(getattr(ctrl, "n_saturated", 0))
    out["faults"] = fault_names(fault)
    return out
