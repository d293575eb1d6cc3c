"""Physical conflicts between the wearer and the robot, with labelled onset, end and severity.

The paper's detector (Sec. V) is trained on transparent-mode data and must flag three kinds of
conflict. The simulator produces each as a change of the *wearer* (or of the world), never of
the robot, with a label ``(kind, severity, onset_s, end_s)``:

Kinds, physical definition and the severity levels (low / medium / high):

- ``phase_lag`` / ``phase_lead`` (asynchronisation): the wearer's gait phase falls behind /
  runs ahead of its own rhythm by a phase offset, ramped in over 0.25 s, held, ramped out:
  3 / 8 / 15 % cycle;
- ``stop`` (asynchronisation): sudden stop then sudden start, the phase rate falls to 0 within
  the given time, stays 0, and restarts within that time: 1.0 / 0.5 / 0.2 s;
- ``amplitude`` (imbalance/fatigue): intent amplitude collapse, the excursion around the cycle
  mean shrinks by the given share (ramped over 1 s): 10 / 25 / 45 %;
- ``tremor`` (imbalance/fatigue): 7 Hz oscillation of the intended knee angle (hip 0.5x):
  0.5 / 1.5 / 3 deg;
- ``stumble`` (imbalance/fatigue): a 0.3 s flexion bump of one leg's knee (hip 0.5x) with a
  4 % cycle phase hiccup: 3 / 8 / 15 deg;
- ``holding`` (holding): an external torque resisting the robot's actuated joints,
  ``-H tanh(qd / 0.2 rad/s)``, H as a share of the wearer's peak knee moment for the task:
  5 / 15 / 30 %.

``low`` is meant to be hard to notice: 3 % of a 1.1 s cycle is 33 ms, within stride-to-stride
timing variability (CV about 2-3 %); a 10 % amplitude loss is within the cohort's between-trial
spread; 0.5 deg tremor is at the joint encoder's noise level after filtering; 5 % of the peak
knee moment is about 1.5 N*m for a 70 kg wearer walking.

A severity may also be a number, read in the kind's unit (``SEVERITY_UNITS``): e.g.
``phase_lag`` with 10 means 10 % cycle. The group names ``asynchronisation`` and ``imbalance``
pick one of their kinds with the seed; ``fatigue`` names the ``imbalance`` group too.

Timing: the onset is drawn uniformly in [35 %, 55 %] of the session (at least 3 s in, or half
the session when it is shorter than 6 s), the duration is the kind's (``DURATION_S``),
clipped to end 0.5 s before the session's end.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from exohil.errors import ParameterError

__all__ = ["KINDS", "GROUPS", "SEVERITIES", "SEVERITY_TABLE", "SEVERITY_UNITS", "DURATION_S",
           "Conflict", "make_conflict", "check_kind", "kind_code", "CODES"]

KINDS: tuple[str, ...] = ("phase_lag", "phase_lead", "stop", "amplitude", "tremor", "stumble",
                          "holding")
GROUPS: dict[str, tuple[str, ...]] = {
    "asynchronisation": ("phase_lag", "phase_lead", "stop"),
    "imbalance": ("amplitude", "tremor", "stumble"),
    "fatigue": ("amplitude", "tremor", "stumble"),
    "holding": ("holding",),
}
GROUP_OF: dict[str, str] = {"phase_lag": "asynchronisation", "phase_lead": "asynchronisation",
                            "stop": "asynchronisation", "amplitude": "imbalance",
                            "tremor": "imbalance", "stumble": "imbalance",
                            "holding": "holding"}
SEVERITIES: tuple[str, ...] = ("low", "medium", "high")
SEVERITY_TABLE: dict[str, tuple[float, float, float]] = {
    "phase_lag": (3.0, 8.0, 15.0),
    "phase_lead": (3.0, 8.0, 15.0),
    "stop": (1.0, 0.5, 0.2),
    "amplitude": (10.0, 25.0, 45.0),
    "tremor": (0.5, 1.5, 3.0),
    "stumble": (3.0, 8.0, 15.0),
    "holding": (5.0, 15.0, 30.0),
}
SEVERITY_UNITS: dict[str, str] = {
    "phase_lag": "pct_cycle", "phase_lead": "pct_cycle", "stop": "s_to_stop",
    "amplitude": "pct_amplitude_loss", "tremor": "deg", "stumble": "deg",
    "holding": "pct_peak_knee_moment",
}
DURATION_S: dict[str, float] = {"phase_lag": 3.0, "phase_lead": 3.0, "stop": 3.0,
                                "amplitude": 4.0, "tremor": 3.0, "stumble": 0.3,
                                "holding": 3.0}
#: Integer code per kind in per-sample labels (0 = no conflict).
CODES: dict[str, int] = {k: i + 1 for i, k in enumerate(KINDS)}
TREMOR_HZ = 7.0


def check_kind(kind: str) -> str:
    """A kind or group name, else :class:`~exohil.errors.ParameterError` listing them."""
    if kind not in KINDS and kind not in GROUPS:
        raise ParameterError(f"unknown conflict kind {kind!r}. Fix: use one of "
                             f"{', '.join(KINDS)} or a group {', '.join(GROUPS)}")
    return kind


def kind_code(kind: str) -> int:
    return CODES[kind]


@dataclass(frozen=True)
class Conflict:
    """One labelled conflict.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    severity : str
        ``low``, ``medium``, ``high`` or ``"custom"`` for a number.
    value : float
        The severity in the kind's physical unit (``unit``).
    unit : str
        See :data:`SEVERITY_UNITS`.
    onset_s, end_s : float
        Labelled interval (s of session time). The effect is inside it (ramps included).
    leg : str
        ``"l"`` or ``"r"``: the leg of a stumble (both legs otherwise).
    """

    kind: str
    severity: str
    value: float
    unit: str
    onset_s: float
    end_s: float
    leg: str = "l"

    @property
    def group(self) -> str:
        return GROUP_OF[self.kind]

    @property
    def code(self) -> int:
        return CODES[self.kind]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["group"] = self.group
        return d

    # -- effects on a time grid t (N,) -------------------------------------------------
    def _window(self, t: np.ndarray, ramp_s: float) -> np.ndarray:
        """Smooth 0 -> 1 -> 0 over [onset, end] with ramps of ``ramp_s``."""
        a, b = self.onset_s, self.end_s
        r = max(min(ramp_s, 0.5 * (b - a)), 1e-6)
        up = _smoothstep((t - a) / r)
        down = _smoothstep((b - t) / r)
        return up * down

    def mask(self, t: np.ndarray) -> np.ndarray:
        return (t >= self.onset_s) & (t < self.end_s)

    def phase_offset(self, t: np.ndarray) -> np.ndarray:
        """Offset added to the wearer's phase (cycles), shape (N,)."""
        if self.kind == "phase_lag":
            return -self.value / 100.0 * self._window(t, 0.25)
        if self.kind == "phase_lead":
            return self.value / 100.0 * self._window(t, 0.25)
        if self.kind == "stumble":
            return -0.04 * self._window(t, 0.5 * (self.end_s - self.onset_s))
        return np.zeros_like(t)

    def rate_scale(self, t: np.ndarray) -> np.ndarray:
        """Multiplier of the wearer's phase rate, shape (N,) (0 while stopped)."""
        if self.kind == "stop":
            return 1.0 - self._window(t, self.value)
        return np.ones_like(t)

    def amplitude_scale(self, t: np.ndarray) -> np.ndarray:
        """Multiplier of the intent's excursion around its cycle mean, shape (N,)."""
        if self.kind == "amplitude":
            return 1.0 - self.value / 100.0 * self._window(t, 1.0)
        return np.ones_like(t)

    def angle_offset(self, t: np.ndarray, joints: tuple[str, ...]) -> np.ndarray:
        """Added intent angle (rad), shape (N, n_joints)."""
        out = np.zeros((t.size, len(joints)))
        if self.kind == "tremor":
            w = self._window(t, 0.3) * math.radians(self.value)
            s = np.sin(2.0 * math.pi * TREMOR_HZ * (t - self.onset_s))
            for i, j in enumerate(joints):
                out[:, i] = w * s * (1.0 if j.startswith("knee") else 0.5)
        elif self.kind == "stumble":
            mid = 0.5 * (self.onset_s + self.end_s)
            sd = (self.end_s - self.onset_s) / 6.0
            bump = math.radians(self.value) * np.exp(-0.5 * ((t - mid) / sd) ** 2)
            for i, j in enumerate(joints):
                if j.endswith("_" + self.leg):
                    out[:, i] = bump * (1.0 if j.startswith("knee") else 0.5)
        return out

    def hold_level(self, t: np.ndarray, peak_knee_moment_nm: float) -> np.ndarray:
        """Holding torque level H(t) (N*m), shape (N,); 0 outside a holding conflict."""
        if self.kind == "holding":
            return self.value / 100.0 * peak_knee_moment_nm * self._window(t, 0.2)
        return np.zeros_like(t)


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def make_conflict(kind: str, severity="medium", *, seconds: float, seed=None,
                  onset_s: float | None = None, duration_s: float | None = None) -> Conflict:
    """Draw one conflict of ``kind`` (a kind or a group) for a session of ``seconds``.

    ``severity`` is ``low|medium|high`` or a number in the kind's unit. ``onset_s`` and
    ``duration_s`` override the seeded draw.
    """
    check_kind(kind)
    rng = np.random.default_rng(seed)
    if kind in GROUPS:
        options = GROUPS[kind]
        kind = options[int(rng.integers(len(options)))]
    if isinstance(severity, str):
        if severity not in SEVERITIES:
            try:
                value = float(severity)
            except ValueError:
                raise ParameterError(f"unknown severity {severity!r}. Fix: use low, medium, "
                                     "high or a number in the kind's unit "
                                     f"({SEVERITY_UNITS[kind]} for {kind})") from None
            label = "custom"
        else:
            value = SEVERITY_TABLE[kind][SEVERITIES.index(severity)]
            label = severity
    else:
        value = float(severity)
        label = "custom"
    if not math.isfinite(value) or value < 0 or (kind == "stop" and value <= 0):
        raise ParameterError(f"severity {value!r} of {kind} must be finite and "
                             f"{'> 0' if kind == 'stop' else '>= 0'} ({SEVERITY_UNITS[kind]})")
    if not (math.isfinite(seconds) and seconds > 0):
        raise ParameterError(f"seconds must be > 0, got {seconds!r}")
    dur = DURATION_S[kind] if duration_s is None else float(duration_s)
    if onset_s is None:
        lo = max(min(3.0, 0.5 * seconds), 0.35 * seconds)
        hi = max(lo, 0.55 * seconds)
        onset_s = float(rng.uniform(lo, hi))
    onset_s = float(onset_s)
    end_s = min(onset_s + dur, seconds - 0.5)
    if not end_s > onset_s:
        raise ParameterError(
            f"a {kind} conflict does not fit in a {seconds:g} s session (onset {onset_s:.2f} s, "
            f"duration {dur:g} s). Fix: simulate at least {onset_s + 0.5 + min(dur, 0.3):.1f} s.")
    leg = "l" if rng.random() < 0.5 else "r"
    return Conflict(kind=kind, severity=label, value=value, unit=SEVERITY_UNITS[kind],
                    onset_s=onset_s, end_s=float(end_s), leg=leg)
