"""Reference trajectories for the impedance controller.

A reference is anything with ``reset(frame)`` and ``evaluate(frame, dt, out)`` that writes
``q_d, qd_d, qdd_d`` (rows of ``out``, shape (3, n)) for the current tick. The derivatives
must be analytic (the reference acceleration ``qdd_r`` of eq. vectorz uses ``qdd_d``;
differentiating a sampled reference twice would inject noise into the torque).

Implementations: :class:`ConstantReference` (a posture), :class:`CycleReference` (a recorded
mean gait cycle, e.g. the dataset mean trajectory of normative mode, turned into a truncated
Fourier series so its derivatives are analytic) and :class:`PhaseReference` (any phase-driven
generator such as ``exohil.primitives.RhythmicDMP`` with an ``AdaptiveOscillator``).
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from exohil.control import _kernels as _K
from exohil.errors import ParameterError
from exohil.interfaces import SensorFrame


@runtime_checkable
class Reference(Protocol):
    """Trajectory source of the controller. ``out`` rows: q_d, qd_d, qdd_d (rad, rad/s,
    rad/s^2), each (n,)."""

    n: int

    def reset(self, frame: SensorFrame) -> None: ...

    def evaluate(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray: ...


class ConstantReference:
    """Hold a posture ``q_d`` (n,) with zero velocity and acceleration."""

    def __init__(self, q_d):
        self.q_d = np.array(q_d, dtype=float).ravel()
        if not np.all(np.isfinite(self.q_d)):
            raise ParameterError("ConstantReference: q_d must be finite")
        self.n = self.q_d.size

    def reset(self, frame: SensorFrame) -> None:
        pass

    def evaluate(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray:
        out[0] = self.q_d
        out[1:] = 0.0
        return out


class CycleReference:
    """A periodic reference from one sampled cycle, as a truncated Fourier series.

    .. math:: q_d(\\phi) = a_0 + \\sum_{h=1}^{H} a_h \\cos(h\\phi) + b_h \\sin(h\\phi),\\quad
              \\dot q_d = \\omega\\, \\partial_\\phi q_d,\\quad
              \\ddot q_d = \\omega^2 \\partial^2_\\phi q_d

    The phase advances as ``phi += omega dt`` (no clock). ``omega`` is fixed at
    ``2 pi / period_s`` unless ``follow_heel_strikes`` is set: then each heel strike of
    ``leg`` (``frame.heel_strike``) updates the stride-period estimate (mean of the last
    intervals) and pulls the phase toward 0 with a first-order correction of time constant
    ``phase_tau_s`` spread over ticks (no phase jump, hence no torque step). Time-varying
    omega makes ``qdd_d`` omit the ``omega_dot`` term (small: omega changes per stride).

    Parameters
    ----------
    cycle : array (n_samples, n)
        One cycle, uniformly sampled on [0, 2 pi) (the last sample is not a repeat of the
        first; if it is, it is dropped).
    period_s : float
        Nominal cycle duration.
    harmonics : int
        Fourier harmonics kept (default 8: gait angles are smooth below ~8 Hz).
    phase0_rad : float
        Phase at reset.
    heel_strike_delay_s : float
        Known delay of the heel-strike detection after the true heel strike (s): the phase at
        a detection is pulled to ``omega * delay`` instead of 0 (the simulator's strain-gauge
        threshold detects about 30 ms late).
    """

    def __init__(self, cycle, period_s: float, harmonics: int = 8, *, phase0_rad: float = 0.0,
                 follow_heel_strikes: bool = False, leg: int = 0, phase_tau_s: float = 0.3,
                 heel_strike_delay_s: float = 0.0):
        c = np.asarray(cycle, dtype=float)
        if c.ndim == 1:
            c = c[:, None]
        if c.ndim != 2 or c.shape[0] < 8 or not np.all(np.isfinite(c)):
            raise ParameterError(f"CycleReference: cycle must be a finite (n_samples>=8, n) "
                                 f"array, got shape {c.shape}")
        if np.allclose(c[0], c[-1], atol=1e-9):
            c = c[:-1]
        if not (math.isfinite(period_s) and period_s > 0):
            raise ParameterError(f"CycleReference: period_s must be > 0, got {period_s}")
        H = int(min(harmonics, (c.shape[0] - 1) // 2))
        F = np.fft.rfft(c, axis=0) / c.shape[0]
        self.n = c.shape[1]
        self.H = H
        self._a0 = F[0].real.copy()
        self._a = 2.0 * F[1:H + 1].real        # (H, n) cos coefficients
        self._b = -2.0 * F[1:H + 1].imag       # (H, n) sin coefficients
        self._h = np.arange(1, H + 1, dtype=float)
        self._h2 = self._h ** 2
        self.period_s = float(period_s)
        self.omega0 = 2.0 * math.pi / self.period_s
        self.phase0 = float(phase0_rad)
        self.follow = bool(follow_heel_strikes)
        self.leg = int(leg)
        self.phase_tau_s = float(phase_tau_s)
        if not (math.isfinite(heel_strike_delay_s) and 0.0 <= heel_strike_delay_s < period_s):
            raise ParameterError(f"CycleReference: heel_strike_delay_s must be in [0, "
                                 f"period_s), got {heel_strike_delay_s}")
        self.hs_delay_s = float(heel_strike_delay_s)
        self.phase = self.phase0
        self.omega = self.omega0
        # rows: mean, cosine (H), sine (H) coefficients
        self._coef = np.ascontiguousarray(np.vstack([self._a0[None, :], self._a, self._b]))
        self._t_since_hs = 0.0
        self._seen_hs = False
        self._phase_err = 0.0

    def reset(self, frame: SensorFrame) -> None:
        self.phase = self.phase0
        self.omega = self.omega0
        self._t_since_hs = 0.0
        self._seen_hs = False
        self._phase_err = 0.0

    def value_at(self, phase_rad, out: np.ndarray | None = None) -> np.ndarray:
        """Evaluate ``q_d, dq_d/dphi, d2q_d/dphi2`` at one phase; returns (3, n)."""
        out = np.zeros((3, self.n)) if out is None else out
        _K.fourier_cycle(self._h, float(phase_rad), self._coef, 1.0, out)
        return out

    def evaluate(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray:
        if self.follow:
            self._t_since_hs += dt
            if frame.heel_strike[self.leg]:
                if self._seen_hs and 0.3 * self.period_s < self._t_since_hs < 3 * self.period_s:
                    # stride-period estimate: exponential mean over strides
                    T = 0.7 * (2.0 * math.pi / self.omega) + 0.3 * self._t_since_hs
                    self.omega = 2.0 * math.pi / T
                # phase error wrapped to (-pi, pi]: the true heel strike (phase 0) was
                # heel_strike_delay_s before its detection
                e = -math.remainder(self.phase - self.omega * self.hs_delay_s, 2.0 * math.pi)
                self._phase_err = e
                self._seen_hs = True
                self._t_since_hs = 0.0
            # spread the correction: d(phase) = omega dt + err * dt / tau
            k = dt / self.phase_tau_s
            corr = self._phase_err * k
            self._phase_err -= corr
            self.phase += corr
        self.phase += self.omega * dt
        if self.phase > 2.0 * math.pi:
            self.phase -= 2.0 * math.pi
        # the series and its analytic derivatives (compiled, exohil.control._kernels)
        _K.fourier_cycle(self._h, self.phase, self._coef, self.omega, out)
        return out


class PhaseReference:
    """Adapter for a phase-driven generator (DMP) and a phase estimator (oscillator).

    ``generator.step(phase_rad, omega_rad_s, dt, out)`` fills ``out`` (3, n) with q_d, qd_d,
    qdd_d (e.g. :class:`exohil.primitives.RhythmicDMP`);
    ``phase_source.step(q_sub, dt) -> (phase_rad, omega_rad_s)`` estimates the gait phase
    from the joint angles ``frame.q[phase_joints]`` (e.g.
    :class:`exohil.primitives.AdaptiveOscillator` built for ``len(phase_joints)`` joints).
    Without ``phase_source`` the phase advances at ``omega_rad_s``.
    """

    def __init__(self, generator, n: int, *, phase_source=None, phase_joints=None,
                 omega_rad_s: float = 2.0 * math.pi, phase0_rad: float = 0.0):
        self.gen = generator
        self.n = int(n)
        self.src = phase_source
        self._sel = (np.arange(self.n) if phase_joints is None
                     else np.asarray(phase_joints, dtype=int).ravel())
        self._qsub = np.zeros(self._sel.size)
        self.omega0 = float(omega_rad_s)
        self.phase0 = float(phase0_rad)
        self.phase = self.phase0
        self.omega = self.omega0

    def reset(self, frame: SensorFrame) -> None:
        self.phase = self.phase0
        self.omega = self.omega0
        for obj in (self.src, self.gen):
            if obj is not None and hasattr(obj, "reset"):
                obj.reset()

    def evaluate(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray:
        if self.src is not None:
            np.take(frame.q, self._sel, out=self._qsub)
            self.phase, self.omega = self.src.step(self._qsub, dt)
        else:
            self.phase = math.fmod(self.phase + self.omega * dt, 2.0 * math.pi)
        self.gen.step(self.phase, self.omega, dt, out)
        return out
