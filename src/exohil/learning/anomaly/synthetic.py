"""A small synthetic stand-in for simulator recordings, for tests and a fallback benchmark.

Not the project's simulator (:mod:`exohil.sim`): a quasi-static two-impedance model of the
knees, enough to exercise windows, training and the conflict scenarios when the simulator is
absent. Per leg,

- the wearer intends ``q_h = A_h * shape(phi_h)`` (a task-specific harmonic curve of phase),
- the robot holds a reference ``q_r = shape(phi_r)`` with stiffness ``K_r`` (normal walking:
  ``phi_h = phi_r``, ``A_h = 1``),
- the joint settles at the stiffness-weighted mean ``q = (K_r q_r + k_h q_h + k_x q_x) /
  (K_r + k_h + k_x)`` (``k_x``: someone holding the leg at ``q_x``),
- the spring torque is what the robot applies, ``tau_spring = K_r (q_r - q) + I q''``, plus
  sensor noise; the phase reported is the robot's own ``phi_r``.

Conflicts (labelled per sample, two episodes per recording): ``"asynchronisation"`` shifts the
wearer's phase, ``"imbalance"`` collapses the intent amplitude and adds tremor, ``"holding"`` adds a
holding stiffness ``k_x`` towards a fixed posture. Severity scales each effect.
"""

from __future__ import annotations

import numpy as np

from exohil.data import TASKS

__all__ = ["SCENARIOS", "SEVERITIES", "synth_wearer", "synth_recording"]

SCENARIOS = ("asynchronisation", "imbalance", "holding")
SEVERITIES = ("low", "medium", "high")
_SEV = {"low": 0.35, "medium": 0.65, "high": 1.0}

# knee flexion shapes (rad) as (mean, [(cos_k, sin_k), ...]) harmonics of the phase
_SHAPES = {
    "walking": (0.45, [(-0.05, -0.30), (-0.17, 0.05), (0.02, 0.05)]),
    "stair_ascent": (0.70, [(0.25, -0.35), (-0.10, 0.05), (0.03, 0.02)]),
    "stair_descent": (0.60, [(-0.10, -0.40), (-0.15, -0.05), (0.04, 0.03)]),
    "squat": (0.75, [(-0.70, 0.0), (0.05, 0.0)]),
    "sit_to_stand": (0.80, [(0.75, 0.0), (-0.10, 0.02)]),
}
_FREQ_HZ = {"walking": 0.9, "stair_ascent": 0.75, "stair_descent": 0.8, "squat": 0.3,
            "sit_to_stand": 0.25}


def _shape(task: str, phi: np.ndarray) -> np.ndarray:
    mean, harm = _SHAPES[task]
    out = np.full_like(phi, mean)
    for k, (a, b) in enumerate(harm, start=1):
        out += a * np.cos(k * phi) + b * np.sin(k * phi)
    return out


def synth_wearer(seed: int) -> dict:
    """Random but plausible wearer parameters (seeded)."""
    rng = np.random.default_rng(seed)
    return {"freq_scale": float(rng.uniform(0.85, 1.15)),
            "amp_scale": float(rng.uniform(0.85, 1.15)),
            "k_h": float(rng.uniform(40.0, 70.0)),       # N*m/rad
            "k_r": float(rng.uniform(15.0, 25.0)),       # N*m/rad
            "inertia": float(rng.uniform(0.3, 0.6)),     # kg*m^2
            "offset": float(rng.normal(0.0, 0.03))}      # rad


def synth_recording(wearer: dict, task: str, *, conflict: str | None = None,
                    severity: str = "medium", seconds: float = 30.0, seed: int = 0,
                    sample_rate_hz: float = 1000.0, noise: bool = True) -> dict:
    """One recording of both knees.

    Returns
    -------
    dict with ``time_s`` (n,), ``q`` (n, 2) rad, ``tau_spring`` (n, 2) N*m, ``phase`` (n,) rad
    (the robot's phase estimate), ``label`` (n,) bool (True during a conflict), ``joints``.
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}")
    if conflict is not None and conflict not in SCENARIOS:
        raise ValueError(f"unknown conflict {conflict!r}")
    rng = np.random.default_rng(seed)
    dt = 1.0 / sample_rate_hz
    n = int(round(seconds * sample_rate_hz))
    t = np.arange(n) * dt
    f = _FREQ_HZ[task] * wearer["freq_scale"] * (1.0 + 0.02 * rng.standard_normal())
    # slow cadence wander, common to wearer and robot
    wander = np.cumsum(rng.standard_normal(n)) * np.sqrt(dt) * 0.05
    phi_r = 2 * np.pi * f * t + wander + rng.uniform(0, 2 * np.pi)
    label = np.zeros(n, dtype=bool)
    g = np.zeros(n)                                   # conflict envelope in [0, 1]
    if conflict is not None:
        for start_frac in (0.25, 0.65):
            t0 = start_frac * seconds + rng.uniform(-1.0, 1.0)
            t1 = t0 + rng.uniform(4.0, 6.0)
            m = (t >= t0) & (t < t1)
            label |= m
            ramp = np.clip(np.minimum(t - t0, t1 - t) / 0.3, 0.0, 1.0)
            g = np.maximum(g, np.where(m, ramp, 0.0))
    sev = _SEV[severity]
    legs = (0.0, np.pi) if task in ("walking", "stair_ascent", "stair_descent") else (0.0, 0.0)
    amp = wearer["amp_scale"]
    q = np.empty((n, 2))
    tau = np.empty((n, 2))
    for j, leg_shift in enumerate(legs):
        pr = phi_r + leg_shift
        ph = pr.copy()
        a_h = np.full(n, amp)
        k_x = np.zeros(n)
        extra = np.zeros(n)
        if conflict == "asynchronisation":
            ph = pr + g * 1.2 * sev * (1 if rng.random() < 0.5 else -1)
        elif conflict == "imbalance":
            a_h = amp * (1.0 - 0.6 * sev * g)
            extra = g * 0.08 * sev * np.sin(2 * np.pi * 7.0 * t + rng.uniform(0, 6.3))
        elif conflict == "holding":
            k_x = g * 60.0 * sev
        base_r = _shape(task, pr)
        mean_r = _SHAPES[task][0]
        q_r = mean_r + amp * (base_r - mean_r) + wearer["offset"]
        q_h = mean_r + a_h * (_shape(task, ph) - mean_r) + wearer["offset"] + extra
        q_x = mean_r - 0.25                            # held towards extension
        k_r, k_h = wearer["k_r"], wearer["k_h"]
        qj = (k_r * q_r + k_h * q_h + k_x * q_x) / (k_r + k_h + k_x)
        qdd = np.gradient(np.gradient(qj, dt), dt)
        tau[:, j] = k_r * (q_r - qj) + wearer["inertia"] * qdd
        q[:, j] = qj
    if noise:
        q += rng.normal(0.0, 0.002, q.shape)
        tau += rng.normal(0.0, 0.3, tau.shape)
        phi_r = phi_r + rng.normal(0.0, 0.01, n)
    return {"time_s": t, "q": q, "tau_spring": tau, "phase": np.mod(phi_r, 2 * np.pi),
            "label": label, "joints": ("knee_l", "knee_r")}
