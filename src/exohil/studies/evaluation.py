"""Evaluation by mode and task: the paper's Figs. 14 and 16 on the simulator.

The paper (Chen et al., Sec. VIII-D/E and Table "Modes") compares four conditions:

===============  =====================================================================
mode             here
===============  =====================================================================
``transparent``  the controller in zero-impedance mode (no reference)
``normative``    impedance control towards the dataset mean trajectory of the task
                 (:func:`normative_reference`, computed over the *other* wearers)
``optimised``    impedance control towards a given reference: the HIL-optimised walking
                 weights for walking, the task translator's output for the other tasks
``noexo``        the wearer alone: the wearer's own legs (no exo links, no SEA, no motor)
===============  =====================================================================

and measures, per mode, the RMS of EMG from the quadriceps (QF) and tibialis anterior (TA),
and the average power the exoskeleton transfers per step. The simulator has no muscles; its
stand-ins (:func:`effort_metrics`, :func:`power_metrics`) are computed from the wearer's
*active knee torque* ``tau_act = tau_ff + tau_e`` (the wearer's feed-forward incl. stance
moment plus the interaction torque, flexion positive):

.. math::
    E_{ext} = \\sqrt{\\tfrac{1}{N}\\textstyle\\sum \\min(\\tau_{act}, 0)^2},\\qquad
    E_{flex} = \\sqrt{\\tfrac{1}{N}\\textstyle\\sum \\max(\\tau_{act}, 0)^2}

per knee and stride (left heel strike to left heel strike; per repetition for squat and
sit-to-stand), averaged over the two knees: the extensor-like effort stands in for QF, the
flexor-like effort for TA (the TA is an ankle muscle; the model has no ankle, so the knee
flexor moment is the nearest proxy - a departure, written down in docs/decisions/index.md). The
exo's power is :math:`P = \\sum_{knees} \\tau_o \\dot q` with the SEA output torque
:math:`\\tau_o = K(\\theta - q)` (positive: the exo does work on the leg), averaged over each
step (heel strike to the next heel strike of either leg; per repetition for discrete tasks).
Every number is reported as mean and SD over strides / steps / repetitions after a settling
time ``skip_s``.

The closed loop is run by :func:`run_closed_loop`: :func:`exohil.studies.session.simulate`
with the controller :func:`exohil.studies.session.controller_for` builds for the mode (the
same construction as the simulator's own sessions), wrapped to record its internals.

Departures, written down:

- the combined task "squat followed by sit-to-stand with a one-second pause" (paper Sec.
  VIII-E) is evaluated as two sessions, squat then sit-to-stand, whose repetitions are pooled:
  the simulator's wearer performs one task per session and a squat ends standing while a
  sit-to-stand starts seated, so the two cannot be joined without a transition the paper does
  not describe. :func:`combined_squat_sit_to_stand_reference` builds the joined reference
  (squat movement, 1 s pause, sit-to-stand movement) for plots and for a simulator that can
  play it.
- the reference of a discrete task is played as a periodic cycle with the wearer's own
  repetition schedule and movement duration (squat: 1 s standing, movement, 1 s standing;
  sit-to-stand: 1 s seated, rise, 1.5 s standing, rise reversed), phase-aligned with the
  wearer's start: the controller is told *when* the wearer moves (an oracle the paper's robot
  had through the operator starting the trajectory); only *what* q_d does differs between
  modes.
- reference joints missing from a given reference (the translator encodes hip_l and knee_l)
  are filled from the other leg, shifted by the wearer's contralateral heel-strike phase
  (rhythmic) or copied (discrete).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from exohil.data import JOINTS, check_task, is_rhythmic
from exohil.errors import DataError, ParameterError
from exohil.interfaces import Controller

__all__ = ["EVAL_MODES", "COMBINED_TASK", "AssistReference", "normative_reference",
           "reference_from_weights", "as_reference", "combined_squat_sit_to_stand_reference",
           "effort_metrics", "power_metrics", "run_closed_loop", "evaluate_modes",
           "evaluate_combined", "evaluate_tasks", "summarise_log", "default_skip_s",
           "controller_cycle", "finding", "fell_back", "caption_modes", "mode_results",
           "MODE_LABELS", "TASK_TITLES"]

EVAL_MODES: tuple[str, ...] = ("transparent", "normative", "optimised", "noexo")
#: Name of the combined task of the paper's Fig. 16 (g)-(i).
COMBINED_TASK = "squat_sit_to_stand"
_PAUSE_S = 1.0
_KNEES = ("knee_l", "knee_r")


# ----------------------------------------------------------------------------- references
@dataclass(frozen=True, eq=False)
class AssistReference:
    """A q_d source for one task, as a sampled normalised trajectory.

    Attributes
    ----------
    task : str
    joints : tuple of str
        Columns of ``q``.
    q : array (n_points, n_joints), rad
        Rhythmic tasks: one cycle at phases ``linspace(0, 1, n_points)`` of the stride (left
        heel strike to left heel strike; first and last sample both at heel strike).
        Discrete tasks: the movement from onset to end at ``linspace(0, 1, n_points)``.
    source : str
        Where it came from (``"normative"``, ``"rhythmic_dmp"``, ``"discrete_dmp"``, ...).
    duration_s : float
        Mean movement duration (discrete) or stride time (rhythmic) of the source; NaN when
        unknown (the assisted wearer's own timing is then used).
    """

    task: str
    joints: tuple[str, ...]
    q: np.ndarray
    source: str = ""
    duration_s: float = math.nan
    meta: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self):
        check_task(self.task)
        q = np.asarray(self.q, dtype=float)
        if q.ndim != 2 or q.shape[1] != len(self.joints) or q.shape[0] < 8:
            raise ParameterError(f"AssistReference.q must be (n_points >= 8, {len(self.joints)})"
                                 f", got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ParameterError("AssistReference.q must be finite")
        bad = [j for j in self.joints if j not in JOINTS]
        if bad:
            raise ParameterError(f"unknown joints {bad}; use {JOINTS}")
        q = q.copy()
        q.flags.writeable = False
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "joints", tuple(self.joints))

    @property
    def rhythmic(self) -> bool:
        return is_rhythmic(self.task)

    def dmp_weights(self, n_kernels: int | None = None) -> np.ndarray:
        """Encode as DMP parameters: rhythmic W (n_joints, J = 20 by default), or the
        discrete DMP's ``params_vector`` (J_d = 15 by default; movement time 1 s)."""
        from exohil import primitives
        if self.rhythmic:
            dmp = primitives.RhythmicDMP(len(self.joints), n_kernels=n_kernels or 20)
            q = self.q.copy()
            q[-1] = q[0]  # close the cycle exactly (the fit refuses gaps above 5 deg)
            return dmp.fit(q).get_weights()
        from exohil.primitives import DiscreteDMP
        dmp = DiscreteDMP(len(self.joints), n_kernels=n_kernels or 15)
        dmp.fit(np.linspace(0.0, 1.0, self.q.shape[0]), self.q)
        return dmp.params_vector()

    def column(self, joint: str) -> np.ndarray:
        return self.q[:, self.joints.index(joint)]


def _wearer_mean(dataset, wearer_id: str, task: str, n_points: int):
    """Mean cycle (rhythmic) or movement (discrete) of one wearer, (n_points, 4), and the
    mean stride time / movement duration (s)."""
    from exohil.data import segment
    trials = dataset.require(wearer_id, task)
    curves, durations = [], []
    for tr in trials:
        cols = [tr.joints.index(j) for j in JOINTS]
        if is_rhythmic(task):
            cs = segment.segment_cycles(tr, "l", n_points)
            if cs.data.size:
                curves.append(cs.data[:, :, cols])
                durations.extend((cs.ends_s - cs.starts_s).tolist())
        else:
            a, b, _ = segment.movement_bounds(tr)
            curves.append(segment.movement(tr, n_points)[None][:, :, cols])
            durations.append(b - a)
    if not curves:
        raise DataError(f"wearer {wearer_id!r} has no usable {task} cycles/movements")
    return np.concatenate(curves, axis=0).mean(axis=0), float(np.mean(durations))


def normative_reference(dataset, task: str, exclude_wearer=None, *, n_points: int = 101,
                        ) -> AssistReference:
    """The paper's "normative trajectory": the dataset mean trajectory of ``task``.

    Each wearer's mean cycle (walking, stairs: left heel strike to left heel strike) or mean
    movement (squat, sit-to-stand: onset to end) is computed first, then averaged over the
    wearers, so that every wearer counts once whatever its number of trials.

    Parameters
    ----------
    dataset : exohil.data.Dataset
    task : str
    exclude_wearer : str, int or None
        The wearer being assisted (id or index); left out of the mean.
    n_points : int
        Samples over the normalised cycle / movement.

    Returns
    -------
    AssistReference with all four joints (:data:`exohil.data.JOINTS`), ``duration_s`` the
    mean stride time / movement duration over the wearers used. ``dmp_weights()`` encodes it.
    """
    check_task(task)
    if int(n_points) < 8:
        raise ParameterError(f"n_points must be >= 8, got {n_points}")
    excl = None if exclude_wearer is None else dataset.wearer(exclude_wearer).wearer_id
    means, durs, used = [], [], []
    for wid in dataset.wearer_ids:
        if wid == excl or not dataset.select(wid, task):
            continue
        m, d = _wearer_mean(dataset, wid, task, int(n_points))
        means.append(m)
        durs.append(d)
        used.append(wid)
    if not means:
        raise DataError(f"no wearer other than {excl!r} has {task} trials: the normative "
                        "trajectory needs at least one", fix="use a cohort of >= 2 wearers")
    return AssistReference(task, JOINTS, np.mean(means, axis=0), "normative",
                           float(np.mean(durs)), {"wearers": tuple(used),
                                                  "excluded": excl})


def reference_from_weights(task: str, weights, *, joints: Sequence[str] = ("hip_l", "knee_l"),
                           n_points: int = 101, source: str | None = None) -> AssistReference:
    """Decode DMP parameters into an :class:`AssistReference`.

    ``weights``: rhythmic W (n_joints, J) or its flattened form (walking, stairs; the
    :class:`~exohil.primitives.RhythmicDMP` paper convention the translator uses), or the
    discrete DMP's ``params_vector`` ``[W.ravel(), y0, g]`` of length n_joints * (J_d + 2)
    (squat, sit-to-stand). ``joints`` names the encoded joints (default the translator's
    ``("hip_l", "knee_l")``).
    """
    check_task(task)
    joints = tuple(joints)
    nj = len(joints)
    v = np.asarray(weights, dtype=float)
    if v.ndim == 2 and v.shape[0] == 1:  # one row of a predict() output (1, d)
        v = v[0]
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"{task} weights contain NaN/inf")
    from exohil import primitives
    if is_rhythmic(task):
        if v.ndim == 1 and v.size % nj:
            raise ParameterError(f"{v.size} rhythmic weights cannot be split over {nj} "
                                 f"joints {joints}")
        W = v.reshape(nj, -1) if v.ndim == 1 else v
        if W.ndim != 2 or W.shape[0] != nj or W.shape[1] < 2:
            raise ParameterError(f"rhythmic weights of shape {v.shape} do not match "
                                 f"{nj} joints {joints}")
        dmp = primitives.RhythmicDMP(nj, n_kernels=W.shape[1])
        q = dmp.trajectory(n_points, W=W)
        return AssistReference(task, joints, q, source or "rhythmic_dmp")
    from exohil.primitives import DiscreteDMP
    v = v.ravel()
    jd = v.size // nj - 2
    if jd < 2 or nj * (jd + 2) != v.size:
        raise ParameterError(f"discrete params of length {v.size} do not match {nj} joints "
                             "([W.ravel(), y0, g] has n_joints * (J_d + 2) entries)")
    dmp = DiscreteDMP(nj, n_kernels=jd).from_params_vector(v)
    return AssistReference(task, joints, dmp.trajectory(n_points), source or "discrete_dmp")


def as_reference(obj, task: str, *, joints: Sequence[str] | None = None) -> AssistReference:
    """Turn what a caller passes as a mode's reference into an :class:`AssistReference`.

    Accepted: an :class:`AssistReference`; a mapping ``{"weights"|"params": ..., "joints":
    ...}``; a fitted :class:`~exohil.primitives.RhythmicDMP` / ``DiscreteDMP``; DMP
    parameters (``(n_joints, J)`` or flat) with ``joints``; or a sampled trajectory
    ``(n_points >= 8, n_joints)`` over the normalised cycle with ``joints`` (default all four).
    """
    check_task(task)
    if isinstance(obj, AssistReference):
        if obj.task != task:
            raise ParameterError(f"reference is for {obj.task!r}, not {task!r}")
        return obj
    if isinstance(obj, Mapping):
        jn = tuple(obj.get("joints", joints or ("hip_l", "knee_l")))
        if "q" in obj:
            return AssistReference(task, jn, obj["q"], str(obj.get("source", "trajectory")))
        w = obj.get("weights", obj.get("params"))
        if w is None:
            raise ParameterError("a reference mapping needs 'weights', 'params' or 'q'")
        return reference_from_weights(task, w, joints=jn, source=obj.get("source"))
    if hasattr(obj, "params_vector") and hasattr(obj, "weights_"):
        jn = tuple(joints or (("hip_l", "knee_l") if obj.n_joints == 2 else JOINTS))
        return reference_from_weights(task, obj.params_vector(), joints=jn)
    if hasattr(obj, "get_weights") and hasattr(obj, "trajectory"):
        jn = tuple(joints or (("hip_l", "knee_l") if obj.n_joints == 2 else JOINTS))
        return AssistReference(task, jn, obj.trajectory(101), "rhythmic_dmp")
    a = np.asarray(obj, dtype=float)
    if a.ndim == 2 and a.shape[0] >= 8 and (joints is None and a.shape[1] == len(JOINTS)
                                            or joints is not None and a.shape[1] == len(joints)):
        return AssistReference(task, tuple(joints or JOINTS), a, "trajectory")
    if joints is None:
        joints = JOINTS if (a.ndim == 2 and a.shape[0] == len(JOINTS)) else ("hip_l", "knee_l")
    return reference_from_weights(task, a, joints=joints)


def _complete_joints(ref: AssistReference, contra: float, fill: AssistReference | None
                     ) -> np.ndarray:
    """All four joints (n_points, 4): missing ones from the other leg (shifted by
    ``contra`` of a cycle for rhythmic tasks), else from ``fill``."""
    n = ref.q.shape[0]
    out = np.zeros((n, len(JOINTS)))
    x = np.linspace(0.0, 1.0, n)
    for i, j in enumerate(JOINTS):
        other = j[:-1] + ("r" if j.endswith("l") else "l")
        if j in ref.joints:
            out[:, i] = ref.column(j)
        elif other in ref.joints:
            src = ref.column(other)
            if ref.rhythmic:  # right leg = left leg delayed by the contralateral phase
                # x[-1] = 1 is the same phase as x[0]: interpolate on [0, 1) periodically
                out[:, i] = np.interp(np.mod(x - (contra if j.endswith("r") else -contra),
                                             1.0), x[:-1], src[:-1], period=1.0)
            else:
                out[:, i] = src
        elif fill is not None:
            xf = np.linspace(0.0, 1.0, fill.q.shape[0])
            out[:, i] = np.interp(x, xf, fill.column(j))
        else:
            raise ParameterError(f"reference for {ref.task} lacks {j} and {other}; pass a "
                                 "normative reference to fill it")
    return out


def _repetition(movement: np.ndarray, movement_s: float, task: str, dt: float = 0.005
                ) -> np.ndarray:
    """The wearer's repetition schedule around one movement (P, n) -> (N, n) at ``dt``.

    Same schedule as the simulator's wearer (``VirtualWearer``, documented there): squat 1 s
    standing, movement, 1 s standing; sit-to-stand 1 s seated, rise, 1.5 s standing, rise
    reversed; the last 0.3 s blended towards the first sample. A test checks the two agree.
    """
    from scipy.interpolate import CubicSpline
    n_mov = max(2, int(round(movement_s / dt)))
    u = np.linspace(0.0, 1.0, n_mov)
    mov = CubicSpline(np.linspace(0.0, 1.0, movement.shape[0]), movement, axis=0)(u)

    def hold(s, row):
        return np.repeat(row[None, :], int(round(s / dt)), axis=0)

    if task == "squat":
        parts = [hold(1.0, mov[0]), mov, hold(1.0, mov[-1])]
    else:
        parts = [hold(1.0, mov[0]), mov, hold(1.5, mov[-1]), mov[::-1]]
    rep = np.concatenate(parts, axis=0)
    nb = min(int(0.3 / dt), rep.shape[0] // 4)
    t = np.clip(np.linspace(0.0, 1.0, nb), 0.0, 1.0)
    w = (t * t * (3.0 - 2.0 * t))[:, None]
    rep[-nb:] = rep[-nb:] * (1.0 - w) + rep[0][None, :] * w
    return rep


def controller_cycle(ref: AssistReference, wearer, fill: AssistReference | None = None
                     ) -> tuple[np.ndarray, float]:
    """The cycle (n_samples, 4) and period (s) the controller plays for ``wearer``.

    Rhythmic: the reference cycle on ``[0, 1)`` of the stride (end point dropped), period the
    wearer's mean stride time. Discrete: the wearer's repetition schedule around the
    reference movement at the wearer's own movement duration, period the repetition's.
    ``wearer`` is a :class:`~exohil.sim._wearer.VirtualWearer`.
    """
    contra = float(getattr(wearer, "contra_", 0.5))
    q = _complete_joints(ref, contra, fill)
    cols = [JOINTS.index(j) for j in wearer.joints]
    q = q[:, cols]
    if ref.rhythmic:
        return q[:-1].copy(), float(wearer.stride_s_)
    rep = _repetition(q, float(wearer.movement_s_), ref.task)
    return rep, float(wearer.period_s_)


def combined_squat_sit_to_stand_reference(squat, sit_to_stand, *, pause_s: float = _PAUSE_S,
                                          squat_s: float = 2.0, sit_to_stand_s: float = 2.0,
                                          dt: float = 0.01) -> dict:
    """The paper's combined task: a squat, a ``pause_s`` pause, then a sit-to-stand.

    ``squat`` and ``sit_to_stand`` are anything :func:`as_reference` accepts for those tasks
    (e.g. the translator's outputs or :func:`normative_reference`). Returns a dict with
    ``t`` (N,) s, ``q`` (N, n_joints) rad (the joints of the squat reference), ``joints``,
    ``segments`` {name: (start_s, end_s)} and ``pause_s``. The pause holds the squat's last
    posture; the sit-to-stand then starts from its own first (seated) posture, so the joined
    trajectory jumps there unless the two meet - the simulator evaluates the parts as two
    sessions (see the module docstring).
    """
    if not (math.isfinite(pause_s) and pause_s >= 0):
        raise ParameterError(f"pause_s must be >= 0, got {pause_s}")
    for name, v in (("squat_s", squat_s), ("sit_to_stand_s", sit_to_stand_s), ("dt", dt)):
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(f"{name} must be > 0, got {v}")
    a = as_reference(squat, "squat")
    b = as_reference(sit_to_stand, "sit_to_stand")
    cols = [b.joints.index(j) for j in a.joints if j in b.joints]
    if len(cols) != len(a.joints):
        raise ParameterError(f"squat joints {a.joints} and sit-to-stand joints {b.joints} "
                             "differ")

    def resample(q, seconds):
        n = max(2, int(round(seconds / dt)) + 1)
        x = np.linspace(0.0, 1.0, q.shape[0])
        u = np.linspace(0.0, 1.0, n)
        return np.stack([np.interp(u, x, q[:, j]) for j in range(q.shape[1])], axis=1)

    qa = resample(a.q, squat_s)
    qp = np.repeat(qa[-1:], max(0, int(round(pause_s / dt))), axis=0)
    qb = resample(b.q[:, cols], sit_to_stand_s)
    q = np.concatenate([qa, qp, qb], axis=0)
    t = np.arange(q.shape[0]) * dt
    t1 = qa.shape[0] * dt
    t2 = t1 + qp.shape[0] * dt
    return {"t": t, "q": q, "joints": a.joints, "pause_s": float(pause_s),
            "segments": {"squat": (0.0, t1), "pause": (t1, t2),
                         "sit_to_stand": (t2, float(q.shape[0] * dt))}}


# ----------------------------------------------------------------------------- metrics
def _mean_sd(x) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": math.nan, "sd": math.nan, "n": 0}
    return {"mean": float(x.mean()), "sd": float(x.std(ddof=1)) if x.size > 1 else 0.0,
            "n": int(x.size)}


def _segments(starts: np.ndarray, n: int, first: int) -> list[tuple[int, int]]:
    """Complete [a, b) intervals between consecutive boundary indices, a >= first."""
    s = np.unique(np.asarray(starts, dtype=int))
    s = s[(s >= 0) & (s <= n)]
    return [(int(a), int(b)) for a, b in zip(s[:-1], s[1:], strict=True)
            if a >= first and b > a]


def effort_metrics(tau_active_knee, stride_start, *, first: int = 0) -> dict:
    """Extensor- and flexor-like effort per stride (the EMG stand-ins).

    Parameters
    ----------
    tau_active_knee : array (N, n_knees)
        The wearer's active knee torque (N*m, flexion positive) per tick.
    stride_start : array of int
        Tick indices where a stride (or repetition) starts; complete strides between
        consecutive starts are used.
    first : int
        Strides starting before this tick are skipped (settling).

    Returns
    -------
    dict: ``extensor_rms_nm`` and ``flexor_rms_nm`` ({mean, sd, n} over strides) and the
    per-stride values ``extensor_per_stride_nm``, ``flexor_per_stride_nm`` (lists).

    .. math:: E_{ext} = \\mathrm{RMS}(\\min(\\tau_{act}, 0)),\\quad
              E_{flex} = \\mathrm{RMS}(\\max(\\tau_{act}, 0))

    per knee over the samples of the stride, then averaged over the knees (the simulator's
    definition, :mod:`exohil.sim.session`).
    """
    tau = np.asarray(tau_active_knee, dtype=float)
    if tau.ndim == 1:
        tau = tau[:, None]
    ext, flex = [], []
    for a, b in _segments(stride_start, tau.shape[0], first):
        seg = tau[a:b]
        ext.append(float(np.mean(np.sqrt(np.mean(np.minimum(seg, 0.0) ** 2, axis=0)))))
        flex.append(float(np.mean(np.sqrt(np.mean(np.maximum(seg, 0.0) ** 2, axis=0)))))
    return {"extensor_rms_nm": _mean_sd(ext), "flexor_rms_nm": _mean_sd(flex),
            "extensor_per_stride_nm": ext, "flexor_per_stride_nm": flex}


def power_metrics(tau_spring_knee, qd_knee, step_start, *, first: int = 0) -> dict:
    """The exo's mean transferred power per step.

    ``tau_spring_knee``, ``qd_knee`` (N, n_knees): SEA output torque (N*m) and joint velocity
    (rad/s); ``step_start``: tick indices where a step starts. Per step,
    :math:`\\bar P = \\mathrm{mean}_t \\sum_{knees} \\tau_o \\dot q` (W, positive = the exo
    does work on the leg) and its positive part's mean. Returns {``power_per_step_w``,
    ``positive_power_per_step_w``: {mean, sd, n}, ``power_per_step_values_w``: list}.
    """
    p = np.sum(np.asarray(tau_spring_knee, float) * np.asarray(qd_knee, float), axis=1)
    vals, pos = [], []
    for a, b in _segments(step_start, p.shape[0], first):
        vals.append(float(p[a:b].mean()))
        pos.append(float(np.maximum(p[a:b], 0.0).mean()))
    return {"power_per_step_w": _mean_sd(vals), "positive_power_per_step_w": _mean_sd(pos),
            "power_per_step_values_w": vals}


def _step_starts(heel_strike: np.ndarray, stride_start: np.ndarray, rhythmic: bool
                 ) -> np.ndarray:
    if rhythmic and heel_strike is not None and np.asarray(heel_strike).ndim == 2:
        hs = np.asarray(heel_strike, dtype=bool)
        return np.unique(np.flatnonzero(hs.any(axis=1)))
    return np.asarray(stride_start, dtype=int)


def default_skip_s(task: str) -> float:
    """Settling time excluded from the metrics: 2 s for walking and stairs (observer, filters
    and the soft start of the torque), 0 for squat and sit-to-stand, whose repetitions start
    with at least 1 s of quiet standing or sitting."""
    return 2.0 if is_rhythmic(task) else 0.0


def summarise_log(log: Mapping, *, task: str, skip_s: float | None = None) -> dict:
    """Metrics of one session log (a mapping of time-major arrays).

    Needed keys: ``t`` (N,), ``joints``, ``tau_active`` (N, n) wearer's active torque,
    ``tau_spring`` (N, n), ``qd`` (N, n), ``stride_start`` (indices), ``heel_strike``
    (N, 2) bool; optional ``u`` (N, n) commands, ``w`` (N,).
    """
    skip_s = default_skip_s(task) if skip_s is None else float(skip_s)
    t = np.asarray(log["t"], dtype=float)
    joints = tuple(log["joints"])
    kn = [joints.index(j) for j in _KNEES if j in joints]
    if not kn:
        raise DataError(f"the log has no knee joints ({joints})")
    first = int(np.searchsorted(t, t[0] + skip_s))
    rhythmic = is_rhythmic(task)
    stride_start = np.asarray(log["stride_start"], dtype=int)
    eff = effort_metrics(np.asarray(log["tau_active"])[:, kn], stride_start, first=first)
    steps = _step_starts(log.get("heel_strike"), stride_start, rhythmic)
    pw = power_metrics(np.asarray(log["tau_spring"])[:, kn], np.asarray(log["qd"])[:, kn],
                       steps, first=first)
    u = log.get("u")
    w = log.get("w")
    wk = np.asarray(w, float)[first:] if w is not None else np.zeros(0)
    n_nan = int(np.count_nonzero(~np.isfinite(np.asarray(u, float)))) if u is not None else 0
    out = {**eff, **pw,
           "nan_commands": n_nan + int(log.get("nan_commands", 0)),
           "w_min": float(np.min(wk[np.isfinite(wk)])) if np.any(np.isfinite(wk)) else None,
           "n_strides": eff["extensor_rms_nm"]["n"], "n_steps": pw["power_per_step_w"]["n"],
           "seconds": float(t[-1] - t[0] + (t[1] - t[0] if t.size > 1 else 0.0))}
    if out["n_strides"] == 0:
        raise DataError(f"no complete stride/repetition after skip_s = {skip_s} s in a "
                        f"{out['seconds']:.1f} s session", fix="simulate longer")
    return out


# ----------------------------------------------------------------------------- closed loop
class _Recording(Controller):
    """Wraps a controller: records ``w`` and ``q_d`` per tick and counts (and zeroes)
    non-finite commands, so that a NaN is counted instead of stopping the plant."""

    def __init__(self, inner, n_steps: int, n: int):
        self.inner = inner
        self.w = np.full(n_steps, np.nan)
        self.q_d = np.full((n_steps, n), np.nan)
        self.nan_commands = 0
        self.fault_tick = -1   # first tick with a latched safety fault (-1: none)
        self._k = 0
        self._n_steps = n_steps
        self._has_qd = getattr(inner, "reference", None) is not None

    def reset(self, frame) -> None:
        self.inner.reset(frame)

    def step(self, frame, dt: float, out: np.ndarray) -> np.ndarray:
        self.inner.step(frame, dt, out)
        k = self._k
        if k < self._n_steps:
            self.w[k] = getattr(self.inner, "w", np.nan)
            if self._has_qd:
                self.q_d[k] = self.inner.q_d
        if self.fault_tick < 0 and getattr(self.inner, "fault", 0):
            self.fault_tick = k
        self._k = k + 1
        c = out.sum()
        if not (c - c == 0.0):
            bad = ~np.isfinite(out)
            self.nan_commands += int(np.count_nonzero(bad))
            out[bad] = 0.0
        return out


def _stride_starts(phase: np.ndarray) -> np.ndarray:
    """Tick indices where the wearer's phase wraps (a new stride / repetition starts)."""
    ph = np.asarray(phase, dtype=float)
    # the wearer starts at phase 0 (a heel strike / the start of a repetition) at t = 0
    return np.concatenate([[0], np.flatnonzero(np.diff(ph) < -0.5) + 1]).astype(int)


def run_closed_loop(dataset, wearer, task: str, *, mode: str = "transparent",
                    reference=None, seconds: float = 10.0, seed: int = 0, noise: bool = True,
                    dt: float = 1e-3, controller_overrides: Mapping | None = None,
                    fill: AssistReference | None = None) -> dict:
    """Simulate one session of ``mode`` with :func:`exohil.studies.session.simulate`;
    return its log as a dict of arrays.

    ``mode``: transparent, normative, optimised (these two need ``reference``, anything
    :func:`as_reference` accepts), fixed_impedance (needs ``reference``) - all run by
    :func:`exohil.control.build_controller` on the plant's dynamics and SEA - or noexo (the
    wearer alone). The simulator's constant squat / sit-to-stand support torque is off
    (``support=False``): every exo mode differs from the others by its controller only.
    ``fill`` supplies joints the reference lacks (see :func:`controller_cycle`).

    Returns
    -------
    dict with ``t`` (N,), ``joints``, ``q``, ``qd``, ``tau_spring``, ``tau_e``,
    ``tau_active`` (the wearer's active torque tau_ff + tau_e), ``u`` (applied), each (N, n);
    ``w`` (N,) and ``q_d`` (N, n) (NaN where the mode has none); ``stride_start``;
    ``heel_strike`` (N, 2); ``nan_commands``; ``fault`` (int); ``simulator_metrics``; ``mode``;
    ``task``; ``wearer_id``.
    """
    from exohil.sim import SimConfig, VirtualWearer, build_plant
    from exohil.studies import session as _session

    check_task(task)
    if mode not in EVAL_MODES and mode != "fixed_impedance":
        raise ParameterError(f"unknown mode {mode!r}; use {', '.join(EVAL_MODES)}")
    n_steps = int(round(seconds / dt))
    rec = None
    if mode != "noexo":
        from exohil.control import ControllerParams
        vw = VirtualWearer(dataset, wearer, task, seed=0)
        plant, dyn, wearer_dyn, sea = build_plant(vw, exo=True)
        cyc, period = None, 1.0
        if mode != "transparent":
            if reference is None:
                raise ParameterError(f"mode {mode!r} needs a reference")
            cyc, period = controller_cycle(as_reference(reference, task), vw, fill)
        # The same controller construction as the simulator's own sessions: the exo links'
        # model for the observer (it estimates the cuff torque), knees actuated, the gains
        # tuned for the simulator; transparent mode is the baseline transparent controller.
        params = ControllerParams.simulator(
            motor_damping=float(getattr(sea, "damping_nms_per_rad", 0.0)),
            **dict(controller_overrides or {}))
        inner = _session.controller_for(
            mode, plant, dyn, wearer_dyn, sea, ("knee_l", "knee_r"),
            control=_session.ControlSetup(reference=cyc, params=params), dataset=dataset,
            task=task, dt=dt, period_s=period, follow_heel_strikes=is_rhythmic(task))
        rec = _Recording(inner, n_steps, len(vw.joints))
    config = SimConfig(wearer=wearer, task=task, seconds=seconds, seed=seed, noise=noise,
                       dt=dt, support=False)
    log = _session.simulate(dataset, config, mode, controller=rec)
    joints = tuple(log.joints)
    n = len(joints)
    out = {"t": np.asarray(log.t), "joints": joints, "q": log.q, "qd": log.qd,
           "tau_spring": log.tau_spring, "tau_e": log.tau_e, "tau_active": log.tau_wearer,
           "u": log.u, "q_h": log.q_h, "heel_strike": log.heel_strike,
           "stride_start": _stride_starts(log.phase),
           "w": rec.w if rec is not None else np.full(n_steps, np.nan),
           "q_d": rec.q_d if rec is not None and mode != "transparent"
           else np.full((n_steps, n), np.nan),
           "nan_commands": rec.nan_commands if rec is not None else 0,
           "fault": int(getattr(rec.inner, "fault", 0)) if rec is not None else 0,
           "fault_t_s": (float((rec.fault_tick + 1) * dt) if rec is not None
                         and rec.fault_tick >= 0 else None),
           "simulator_metrics": dict(log.metrics), "mode": mode, "task": task,
           "wearer_id": log.meta.get("wearer_id")}
    return out


# ----------------------------------------------------------------------------- evaluation
def _check_modes(modes) -> tuple[str, ...]:
    modes = tuple(modes)
    bad = [m for m in modes if m not in EVAL_MODES]
    if bad or not modes:
        raise ParameterError(f"unknown evaluation mode(s) {bad}; use {', '.join(EVAL_MODES)}")
    return modes


def _summary_row(metrics: dict) -> dict:
    """The compact per-mode numbers (means and SDs), JSON-friendly."""
    keys = ("extensor_rms_nm", "flexor_rms_nm", "power_per_step_w",
            "positive_power_per_step_w")
    row = {k: metrics[k] for k in keys}
    for k in ("nan_commands", "w_min", "n_strides", "n_steps", "seconds", "fault",
              "fault_t_s", "tau_e_rms_nm"):
        if k in metrics:
            row[k] = metrics[k]
    if "fault" in row:
        from exohil.control import fault_names
        row["fault_names"] = fault_names(int(row["fault"]))
    return row


def evaluate_modes(dataset, wearer, task: str, *, references: Mapping | None = None,
                   modes: Sequence[str] = EVAL_MODES, seconds: float = 30.0, seed: int = 0,
                   noise: bool = True, skip_s: float | None = None, dt: float = 1e-3,
                   progress: Callable[[int], None] | None = None,
                   keep_logs: bool = False, controller_overrides: Mapping | None = None
                   ) -> dict:
    """Run the closed loop in each mode and return the effort and power metrics per mode.

    Parameters
    ----------
    dataset : exohil.data.Dataset
        The cohort; the wearer's trials drive the simulated wearer, the *other* wearers' mean
        trajectory is the normative reference.
    wearer : str or int
    task : str
        One of :data:`exohil.data.TASKS`, or ``"squat_sit_to_stand"`` (:data:`COMBINED_TASK`,
        delegated to :func:`evaluate_combined`).
    references : mapping mode -> reference, optional
        ``"optimised"`` is required when that mode is evaluated (HIL-optimised walking weights
        or the translator's output; anything :func:`as_reference` accepts). ``"normative"``
        defaults to :func:`normative_reference` ``(dataset, task, exclude_wearer=wearer)``.
    modes : sequence of str
        Subset of :data:`EVAL_MODES`.
    seconds : float
        Simulated time per mode (> skip_s + two strides / repetitions).
    seed : int
        Seeds the wearer's variability and the sensor noise; the same seed gives the same
        numbers. Every mode sees the same wearer trajectory.
    noise : bool
        Sensor noise and quantisation (False: ideal sensors).
    skip_s : float or None
        Settling time excluded from the metrics (default :func:`default_skip_s`).
    progress : callable(int) or None
        Called with 1 after each mode.
    keep_logs : bool
        Also return the raw logs under ``"logs"`` (large).
    controller_overrides : mapping, optional
        Groups or fields of :class:`exohil.control.ControllerParams` for every exo mode, as
        in :meth:`~exohil.control.ControllerParams.replace` (e.g. ``{"speed_limit": 15.0}``
        or ``{"safety": SafetyParams(speed_limit=15.0)}``).

    Returns
    -------
    dict: ``task``, ``wearer_id``, ``seconds``, ``seed``, ``modes`` {mode: {``extensor_rms_nm``,
    ``flexor_rms_nm``, ``power_per_step_w``, ``positive_power_per_step_w`` (each {mean, sd,
    n}), ``nan_commands``, ``w_min``, ``n_strides``, ``n_steps``, ``fault``,
    ``tau_e_rms_nm``, ``fault``, ``fault_names``, ``fault_t_s``}}, ``per_stride`` {mode:
    {extensor, flexor, power lists}}, ``references`` {mode: source}, ``simulator_metrics``
    {mode: the simulator's own metrics}, ``finding`` (whether optimised / normative lower the
    extensor- and flexor-like effort against transparent, :func:`finding`), ``notes`` (list
    of str: e.g. a mode whose controller latched a safety fault and ran transparent).
    """
    if task == COMBINED_TASK:
        return evaluate_combined(dataset, wearer, references=references, modes=modes,
                                 seconds=seconds, seed=seed, noise=noise, skip_s=skip_s, dt=dt,
                                 progress=progress, keep_logs=keep_logs,
                                 controller_overrides=controller_overrides)
    check_task(task)
    modes = _check_modes(modes)
    skip_s = default_skip_s(task) if skip_s is None else float(skip_s)
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > skip_s):
        raise ParameterError(f"seconds must be > skip_s = {skip_s}, got {seconds!r}")
    wid = dataset.wearer(wearer).wearer_id
    refs = dict(references or {})
    bad = [k for k in refs if k not in ("normative", "optimised")]
    if bad:
        raise ParameterError(f"references are for the modes normative and optimised, got {bad}")
    norm = normative_reference(dataset, task, exclude_wearer=wid) if (
        "normative" in modes or "optimised" in modes) else None
    if "normative" in modes and refs.get("normative") is None:
        refs["normative"] = norm
    if "optimised" in modes and refs.get("optimised") is None:
        raise ParameterError("mode 'optimised' needs references['optimised'] (HIL-optimised "
                             "walking weights or the translator's output for this task)")
    out = {"task": task, "wearer_id": wid, "seconds": float(seconds), "seed": int(seed),
           "noise": bool(noise), "skip_s": float(skip_s), "modes": {}, "per_stride": {},
           "references": {}, "simulator_metrics": {}}
    logs = {}
    for mode in modes:
        ref = refs.get(mode)
        log = run_closed_loop(dataset, wid, task, mode=mode, reference=ref, seconds=seconds,
                              seed=seed, noise=noise, dt=dt, fill=norm,
                              controller_overrides=controller_overrides)
        m = summarise_log(log, task=task, skip_s=skip_s)
        first = int(np.searchsorted(log["t"], log["t"][0] + skip_s))
        out["simulator_metrics"][mode] = _jsonable(log["simulator_metrics"])
        m["fault"] = int(log["fault"])
        m["fault_t_s"] = log.get("fault_t_s")
        m["tau_e_rms_nm"] = float(np.sqrt(np.mean(np.asarray(log["tau_e"])[first:][
            :, [log["joints"].index(j) for j in _KNEES]] ** 2)))
        out["modes"][mode] = _summary_row(m)
        out["per_stride"][mode] = {"extensor_nm": m["extensor_per_stride_nm"],
                                   "flexor_nm": m["flexor_per_stride_nm"],
                                   "power_w": m["power_per_step_values_w"]}
        if ref is not None:
            out["references"][mode] = as_reference(ref, task).source
        if keep_logs:
            logs[mode] = log
        if progress is not None:
            progress(1)
    out["finding"] = finding(out["modes"], out["per_stride"])
    out["notes"] = _fault_notes(out["modes"])
    if keep_logs:
        out["logs"] = logs
    return out


def fell_back(mode: str, row: Mapping) -> bool:
    """True when a mode's numbers are not that mode's: its controller latched a fault that
    switched it to transparent (or held the torque). A speed or joint-limit fault in
    transparent mode changes nothing."""
    if not row.get("fault"):
        return False
    names = set(row.get("fault_names", ()))
    return not (mode == "transparent" and names and names <= {"speed_limit", "joint_limit"})


def _fault_notes(rows: Mapping[str, Mapping]) -> list[str]:
    """Human-readable warnings for modes whose controller latched a safety fault (it then
    runs transparent, so the mode's numbers are not the mode's)."""
    notes = []
    for mode, row in rows.items():
        if row.get("fault"):
            when = row.get("fault_t_s")
            at = f" at t = {when:.3f} s" if when is not None else ""
            names = row["fault_names"]
            if not fell_back(mode, row):
                # already transparent: these faults change the mode, not the torque law
                notes.append(f"{mode}: the controller latched {', '.join(names)}{at}; the "
                             "mode is transparent already, so its torque is unchanged")
            else:
                notes.append(f"{mode}: the controller latched {', '.join(names)}{at} and "
                             "fell back to transparent mode for the rest of the session")
    return notes


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def finding(mode_metrics: Mapping[str, Mapping], per_stride: Mapping | None = None) -> dict:
    """Does optimised (and normative) lower the effort proxies against transparent?

    Returns {``<a>_vs_<b>``: {``extensor_change_pct``, ``flexor_change_pct``,
    ``lower_extensor``, ``lower_flexor``}} for the pairs (optimised, transparent), (normative,
    transparent), (optimised, normative) and (transparent, noexo) present (negative change =
    less effort in ``a``). With ``per_stride`` (the :func:`evaluate_modes` layout) and equal
    stride counts - every mode replays the same seeded wearer, so stride k is the same intended
    stride in every mode - also the paired per-stride differences ``a - b``
    ``extensor_paired_diff_nm`` and ``flexor_paired_diff_nm`` ({mean, sd, n}).
    """
    res = {}

    def cmp(a, b):
        d = {}
        for k, name in (("extensor_rms_nm", "extensor"), ("flexor_rms_nm", "flexor")):
            x, y = mode_metrics[a][k]["mean"], mode_metrics[b][k]["mean"]
            ch = 100.0 * (x - y) / y if y and math.isfinite(y) else math.nan
            d[f"{name}_change_pct"] = ch
            d[f"lower_{name}"] = bool(x < y)
            if per_stride is not None and a in per_stride and b in per_stride:
                xa = np.asarray(per_stride[a][f"{name}_nm"], dtype=float)
                xb = np.asarray(per_stride[b][f"{name}_nm"], dtype=float)
                if xa.size == xb.size and xa.size:
                    d[f"{name}_paired_diff_nm"] = _mean_sd(xa - xb)
        return d

    for a, b in (("optimised", "transparent"), ("normative", "transparent"),
                 ("optimised", "normative"), ("transparent", "noexo")):
        if a in mode_metrics and b in mode_metrics:
            res[f"{a}_vs_{b}"] = cmp(a, b)
    return res


def _pool(parts: Sequence[dict], mode: str) -> dict:
    """Pool the per-stride values of several sessions of one mode."""
    ext = sum((p["per_stride"][mode]["extensor_nm"] for p in parts), [])
    flex = sum((p["per_stride"][mode]["flexor_nm"] for p in parts), [])
    pw = sum((p["per_stride"][mode]["power_w"] for p in parts), [])
    row = {"extensor_rms_nm": _mean_sd(ext), "flexor_rms_nm": _mean_sd(flex),
           "power_per_step_w": _mean_sd(pw)}
    pos = [p["modes"][mode]["positive_power_per_step_w"] for p in parts]
    n = sum(x["n"] for x in pos)
    row["positive_power_per_step_w"] = {
        "mean": float(sum(x["mean"] * x["n"] for x in pos) / n) if n else math.nan,
        "sd": math.nan, "n": n}
    row["nan_commands"] = int(sum(p["modes"][mode]["nan_commands"] for p in parts))
    wm = [p["modes"][mode]["w_min"] for p in parts if p["modes"][mode]["w_min"] is not None]
    row["w_min"] = float(min(wm)) if wm else None
    row["n_strides"] = len(ext)
    row["n_steps"] = len(pw)
    row["fault"] = int(np.bitwise_or.reduce([p["modes"][mode]["fault"] for p in parts]))
    row["fault_names"] = sorted({f for p in parts for f in p["modes"][mode]["fault_names"]})
    row["fault_t_s"] = None
    row["seconds"] = float(sum(p["modes"][mode]["seconds"] for p in parts))
    return row, {"extensor_nm": ext, "flexor_nm": flex, "power_w": pw}


def evaluate_combined(dataset, wearer, *, references: Mapping | None = None,
                      modes: Sequence[str] = EVAL_MODES, seconds: float = 30.0, seed: int = 0,
                      noise: bool = True, skip_s: float | None = None, dt: float = 1e-3,
                      progress=None, keep_logs: bool = False,
                      controller_overrides: Mapping | None = None) -> dict:
    """The combined task (squat, 1 s pause, sit-to-stand; paper Sec. VIII-E) by mode.

    Simulated as two sessions of ``seconds`` each, squat then sit-to-stand (see the module
    docstring for why), whose repetitions are pooled. ``references["optimised"]`` is a
    mapping ``{"squat": ..., "sit_to_stand": ...}`` (or a dict from
    :func:`combined_squat_sit_to_stand_reference` is *not* accepted: the parts are needed).
    Returns the :func:`evaluate_modes` layout with ``task = "squat_sit_to_stand"`` and the two
    parts' results under ``parts``.
    """
    refs = dict(references or {})
    parts = {}
    for i, sub in enumerate(("squat", "sit_to_stand")):
        sub_refs = {}
        for mode, r in refs.items():
            if r is None:
                continue
            if not (isinstance(r, Mapping) and sub in r):
                raise ParameterError(f"references[{mode!r}] for the combined task must map "
                                     "'squat' and 'sit_to_stand' to their references")
            sub_refs[mode] = r[sub]
        parts[sub] = evaluate_modes(dataset, wearer, sub, references=sub_refs, modes=modes,
                                    seconds=seconds, seed=seed + i, noise=noise,
                                    skip_s=skip_s, dt=dt, progress=progress,
                                    keep_logs=keep_logs,
                                    controller_overrides=controller_overrides)
    first = parts["squat"]
    out = {"task": COMBINED_TASK, "wearer_id": first["wearer_id"], "seconds": float(seconds),
           "seed": int(seed), "noise": bool(noise), "skip_s": first["skip_s"], "modes": {},
           "per_stride": {}, "references": {}, "parts": parts, "pause_s": _PAUSE_S,
           "notes": ["squat and sit-to-stand simulated as two sessions, repetitions pooled"]}
    for mode in _check_modes(modes):
        out["modes"][mode], out["per_stride"][mode] = _pool(list(parts.values()), mode)
        srcs = {s: p["references"].get(mode) for s, p in parts.items()}
        if any(srcs.values()):
            out["references"][mode] = srcs
    out["finding"] = finding(out["modes"], out["per_stride"])
    for sub, p in parts.items():
        out["notes"] += [f"{sub}: {x}" for x in p["notes"]]
    return out


def evaluate_tasks(dataset, wearer, *, references: Mapping[str, Mapping] | None = None,
                   tasks: Sequence[str] = ("stair_ascent", "stair_descent", COMBINED_TASK),
                   **kwargs) -> dict:
    """:func:`evaluate_modes` over several tasks (Fig. 16): {task: result}.

    ``references[task]`` is that task's mode -> reference mapping (for the combined task:
    mode -> {"squat": ..., "sit_to_stand": ...}).
    """
    refs = dict(references or {})
    return {t: evaluate_modes(dataset, wearer, t, references=refs.get(t), **kwargs)
            for t in tasks}


MODE_LABELS = {"transparent": "Transparent", "normative": "Normative",
               "optimised": "Optimised", "noexo": "W/O exo"}
TASK_TITLES = {"walking": "Walking", "stair_ascent": "Stair ascent",
               "stair_descent": "Stair descent", "squat": "Squat",
               "sit_to_stand": "Sit-to-stand", "squat_sit_to_stand": "Squat + sit-to-stand"}

def mode_results(results) -> dict:
    """``{task: evaluate_modes result}`` from one result or such a mapping (checked)."""
    if isinstance(results, Mapping) and "modes" in results and "task" in results:
        return {results["task"]: results}
    if not isinstance(results, Mapping) or not results:
        raise ParameterError("plot_modes needs an evaluate_modes result or a non-empty "
                             "mapping task -> result")
    for t, r in results.items():
        if not (isinstance(r, Mapping) and "modes" in r):
            raise ParameterError(f"results[{t!r}] is not an evaluate_modes result")
    return dict(results)


def caption_modes(results, *, figure: str = "Fig. 14") -> str:
    """The figure's caption: what is shown, and that the wearers are a virtual cohort."""
    res = mode_results(results)
    tasks = ", ".join(TASK_TITLES.get(t, t) for t in res)
    r0 = next(iter(res.values()))
    n = {t: {m: r["modes"][m]["n_strides"] for m in r["modes"]} for t, r in res.items()}
    n_txt = "; ".join(f"{TASK_TITLES.get(t, t)}: " + ", ".join(
        f"{MODE_LABELS.get(m, m)} {k}" for m, k in d.items()) for t, d in n.items())
    combined = (" Squat + sit-to-stand: the two were simulated as two sessions and their "
                "repetitions pooled (the paper joins them with a 1 s pause)."
                if "squat_sit_to_stand" in res else "")
    faulted = [f"{TASK_TITLES.get(t, t)} {MODE_LABELS.get(m, m)}" for t, r in res.items()
               for m, row in r["modes"].items() if fell_back(m, row)]
    fault_txt = (" Hatched bars: the controller latched a safety fault and ran in transparent "
                 f"mode for the rest of the session ({', '.join(faulted)})." if faulted else "")
    return (f"Analogue of the paper's {figure}: effort and assistance by mode ({tasks}). "
            "(a) flexor-like effort, RMS per stride of the positive (flexion) part of the "
            "wearer's active knee torque - the stand-in for the paper's tibialis-anterior EMG; "
            "(b) extensor-like effort, RMS of the negative (extension) part - the stand-in for "
            "quadriceps-femoris EMG; (c) the exo's mean transferred power per step "
            "(sum over the knee SEAs of tau_o * qd; positive = the exo does work on the leg). "
            "Bars: mean over strides (or repetitions), whiskers: +/- 1 SD. "
            f"Wearer {r0['wearer_id']}, {r0['seconds']:g} s simulated per mode, seed "
            f"{r0['seed']}. The wearers are a VIRTUAL cohort built on group-level reference "
            "data (Bovi et al. 2011 adult gait), simulated with the exohil plant and wearer "
            "model - not recordings of people, and effort is a torque, not EMG. "
            f"Strides per mode: {n_txt}.{combined}{fault_txt}")
