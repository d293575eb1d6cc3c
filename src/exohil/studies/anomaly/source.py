"""Where the detector's recordings come from: the simulator, or the synthetic stand-in.

A *recording* is a dict of per-sample arrays (time-major)::

    time_s (n,)  q (n, n_j) rad  tau_spring (n, n_j) N*m  phase (n,) rad  label (n,) bool
    tau_hat (n, n_j) N*m or None  joints (n_j names)  source (str)
    conflict_kind (str or None; simulator only: the kind drawn for the recording)

``tau_hat`` is the controller's disturbance-observer estimate, logged by the simulator in the
impedance modes (``normative``, ``optimised``, ...); None in transparent mode and for the
stand-in.

:class:`SimSource` drives :func:`exohil.studies.session.simulate` in a recording mode
(``transparent`` or an assistive mode such as ``normative``) on the wearers of a cohort
:class:`~exohil.data.Dataset`; :class:`SyntheticSource` uses
:mod:`exohil.learning.anomaly.synthetic`. :func:`make_source` picks the simulator when it is
importable (``"auto"``), and every result names its source, so a number measured on the
stand-in is never mistaken for one measured on the simulator.
"""

from __future__ import annotations

import zlib

import numpy as np

from exohil.errors import ParameterError
from exohil.learning.anomaly import oscillator_phase

# benchmark scenario names = the simulator's conflict group names
SCENARIO_NAMES = ("asynchronisation", "imbalance", "holding")


class SyntheticSource:
    """Recordings from the synthetic stand-in (not the simulator); wearers by index."""

    name = "synthetic stand-in (exohil.learning.anomaly.synthetic)"

    def __init__(self, n_wearers: int, seed: int = 0, sample_rate_hz: float = 1000.0,
                 wearer_ids=None):
        from exohil.learning.anomaly.synthetic import synth_wearer
        self.sample_rate_hz = sample_rate_hz
        self.joints = ("knee_l", "knee_r")
        self.wearer_ids = (list(wearer_ids) if wearer_ids is not None
                           else [f"S{k:02d}" for k in range(n_wearers)])
        # a cohort's wearer ids only name the stand-in wearers (seeded from their position)
        self._wearers = [synth_wearer(seed * 1000 + k) for k in range(len(self.wearer_ids))]

    def recording(self, wearer: int, task: str, *, conflict=None, severity="medium",
                  seconds=30.0, seed=0, mode=None) -> dict:
        """``mode`` is ignored: the stand-in's robot always holds a reference."""
        from exohil.learning.anomaly.synthetic import synth_recording
        rec = synth_recording(self._wearers[wearer], task, conflict=conflict,
                              severity=severity, seconds=seconds, seed=seed,
                              sample_rate_hz=self.sample_rate_hz)
        rec["source"] = self.name
        rec.setdefault("tau_hat", None)             # the stand-in has no observer
        return rec


class SimSource:
    """Recordings of cohort wearers from :mod:`exohil.sim` in a recording ``mode``.

    ``mode``: ``"transparent"`` (the robot follows the wearer) or an assistive impedance mode
    of :func:`exohil.studies.session.simulate` (``"normative"``: the robot tracks the dataset's
    mean cycle); :meth:`recording` may override it per call.
    """

    def __init__(self, dataset, joints=("knee_l", "knee_r"), warmup_s: float = 3.0,
                 mode: str = "transparent"):
        from exohil.studies.session import simulate  # noqa: F401  (fails early if absent)
        check_mode(mode)
        self.mode = mode
        self.dataset = dataset
        self.wearer_ids = dataset.wearer_ids
        self.joints = tuple(joints)
        self.warmup_s = warmup_s
        self.dt_s = 1e-3                          # the simulator's control period
        self.sample_rate_hz = 1.0 / self.dt_s

    @property
    def name(self) -> str:
        return f"exohil.sim ({self.mode} mode)"

    def recording(self, wearer: int, task: str, *, conflict=None, severity="medium",
                  seconds=30.0, seed=0, mode=None) -> dict:
        from exohil.sim import SimConfig
        from exohil.studies.session import simulate
        mode = self.mode if mode is None else check_mode(mode)
        config = SimConfig(wearer=self.wearer_ids[wearer], task=task, conflict=conflict,
                           severity=severity, seconds=seconds + self.warmup_s, seed=seed,
                           noise=True, dt=self.dt_s)
        log = simulate(self.dataset, config, mode)
        return recording_from_log(log, self.joints, f"exohil.sim ({mode} mode)",
                                  warmup_s=self.warmup_s)


#: Recording modes of the benchmark and of training (the simulator has more).
RECORDING_MODES = ("transparent", "normative")


def check_mode(mode) -> str:
    """A recording mode of :data:`RECORDING_MODES`, else ParameterError."""
    if mode not in RECORDING_MODES:
        raise ParameterError(f"recording mode must be one of {RECORDING_MODES}, got {mode!r}")
    return mode


def recording_from_log(log, joints, source: str, *, phase_joint: str = "knee_l",
                       warmup_s: float = 0.0) -> dict:
    """Adapt a :class:`exohil.sim.session.SimulationLog` to a recording dict.

    Uses what the robot measures: ``q_meas`` and ``tau_spring_meas`` of ``joints`` (the true
    state and the wearer's intent phase are not observable and are not used); the phase is
    :func:`oscillator_phase` of the measured ``phase_joint`` angle; the label is
    ``conflict_code > 0``; ``tau_hat`` is the controller's disturbance-observer estimate of
    ``joints`` when the log has one (impedance modes), else None. The first ``warmup_s``
    seconds (oscillator lock-in, start-up of the plant) are dropped.
    """
    t = np.asarray(log.t, dtype=np.float64)
    log_joints = tuple(log.joints)
    for j in (*joints, phase_joint):
        if j not in log_joints:
            raise ParameterError(f"the simulation log has joints {log_joints}, not {j!r}")
    cols = [log_joints.index(j) for j in joints]
    q_all = np.asarray(log.q_meas, dtype=np.float64)
    tau = np.asarray(log.tau_spring_meas, dtype=np.float64)[:, cols]
    dt = float(log.meta.get("dt_s", np.median(np.diff(t))))
    phase = oscillator_phase(q_all[:, log_joints.index(phase_joint)], dt)
    label = np.asarray(log.conflict_code).reshape(-1) > 0
    k0 = int(round(warmup_s / dt))
    th = getattr(log, "tau_hat", None)
    th = None if th is None else np.asarray(th, dtype=np.float64)[k0:, cols]
    kind = log.conflicts[0].get("kind") if getattr(log, "conflicts", None) else None
    return {"time_s": t[k0:], "q": q_all[k0:, cols], "tau_spring": tau[k0:],
            "phase": phase[k0:], "label": label[k0:], "tau_hat": th, "joints": tuple(joints),
            "conflict_kind": kind, "source": source}


def make_source(kind: str, *, n_wearers: int, seed: int, dataset=None, warmup_s: float = 3.0,
                mode: str = "transparent"):
    """``kind`` in {"auto", "sim", "synthetic"}; "auto" = the simulator if importable.

    ``mode``: the simulator's default recording mode (:data:`RECORDING_MODES`; ignored by the
    stand-in).
    """
    check_mode(mode)
    if kind not in ("auto", "sim", "synthetic"):
        raise ParameterError(f"source must be auto, sim or synthetic, got {kind!r}")
    if kind in ("auto", "sim"):
        try:
            import exohil.sim.session  # noqa: F401
        except ImportError:
            if kind == "sim":
                raise ParameterError("the simulator (exohil.sim.session) is not available",
                                     ) from None
        else:
            if dataset is None:
                from exohil.data.cohort import generate_cohort
                dataset = generate_cohort(n_wearers, seed)
            return SimSource(dataset, warmup_s=warmup_s, mode=mode)
    return SyntheticSource(n_wearers, seed=seed,
                           wearer_ids=None if dataset is None else dataset.wearer_ids)


def recording_seed(*parts) -> int:
    """A stable seed from names and numbers (independent of PYTHONHASHSEED)."""
    return zlib.crc32("/".join(str(p) for p in parts).encode()) & 0x7FFFFFFF
