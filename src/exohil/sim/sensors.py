"""Sensor models of the simulated exoskeleton: what a controller is allowed to see.

The paper's robot (Sec. VIII) measures joint and motor angles with 2048-line encoders, the SEA
output torque from the spring deflection (difference of the two encoders times K), and the
gait phase with strain gauges. :class:`SensorModel` reproduces that chain:

1. **latency**: the reading at tick k is the true state of tick ``k - latency_ticks`` (default
   1 tick = 1 ms: one bus cycle between the slave boards and the main board);
2. **encoder noise** (electrical jitter / vibration) of ``encoder_noise_counts`` (default 0.3
   counts RMS, Gaussian) added *before* quantisation, so a still joint toggles one count now and
   then, as real encoders do at a count edge;
3. **quantisation**: 2048 lines read in 4x quadrature = 8192 counts per revolution
   (:func:`exohil.units.counts_from_lines`), i.e. 0.767 mrad (0.044 deg) per count, on the
   joint side (link) and the motor side. The motor-side encoder sits after the gearbox on the
   spring's input (``motor_encoder_at_joint=True``, default: the two encoders then have the
   same resolution and the spring torque resolution is K x 0.767 mrad = 0.49 N*m at K = 635);
   with ``False`` it sits on the motor shaft and its resolution is divided by the gear ratio;
4. **spring torque** ``tau_spring = K (theta_meas - q_meas)`` from the two quantised encoders
   (0 at joints without an SEA, where ``theta`` reports ``q``);
5. **strain gauges**: the true stance loading in [0, 1] plus Gaussian noise of
   ``stance_noise`` (default 0.03), clipped to [0, 1]; a heel strike is detected on the tick
   the signal rises above 0.6 after having been below 0.4 (hysteresis).

Noise is drawn from a seeded :class:`numpy.random.Generator` in blocks of ``block`` ticks, so
the per-tick path only indexes preallocated arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exohil.errors import ParameterError
from exohil.interfaces import SensorFrame
from exohil.units import resolution_rad

__all__ = ["SensorParams", "SensorModel", "quantise"]


@dataclass(frozen=True)
class SensorParams:
    """Parameters of the sensor chain (documented defaults, see the module docstring)."""

    encoder_lines: int = 2048
    quadrature: bool = True
    motor_encoder_at_joint: bool = True
    encoder_noise_counts: float = 0.3
    latency_ticks: int = 1
    stance_noise: float = 0.03
    heel_on: float = 0.6
    heel_off: float = 0.4

    def __post_init__(self):
        if not isinstance(self.encoder_lines, (int, np.integer)) or self.encoder_lines < 1:
            raise ParameterError(f"encoder_lines must be an integer >= 1, got "
                                 f"{self.encoder_lines!r}")
        if not isinstance(self.latency_ticks, (int, np.integer)) or self.latency_ticks < 0:
            raise ParameterError(f"latency_ticks must be an integer >= 0, got "
                                 f"{self.latency_ticks!r}")
        for name in ("encoder_noise_counts", "stance_noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be finite and >= 0, got {v!r}")
        if not 0.0 <= self.heel_off < self.heel_on <= 1.0:
            raise ParameterError("need 0 <= heel_off < heel_on <= 1")

    @property
    def joint_resolution_rad(self) -> float:
        """Joint-side encoder resolution (rad per count)."""
        return resolution_rad(self.encoder_lines, self.quadrature)

    @classmethod
    def ideal(cls) -> SensorParams:
        """No noise and no latency (quantisation stays)."""
        return cls(encoder_noise_counts=0.0, latency_ticks=0, stance_noise=0.0)


def quantise(x, resolution: float, out=None):
    """Round angles to whole encoder counts: ``round(x / resolution) * resolution``."""
    out = np.divide(x, resolution, out=out)
    np.rint(out, out=out)
    out *= resolution
    return out


class SensorModel:
    """Turns the plant's true state into :class:`SensorFrame` readings (see module doc)."""

    def __init__(self, params: SensorParams | None = None, *, block: int = 4096):
        self.params = SensorParams() if params is None else params
        self.block = int(block)
        self._rng = np.random.default_rng(0)

    def reset(self, plant, seed=None) -> None:
        p = self.params
        n = plant.n
        self.n = n
        self.K = plant.K
        act = np.zeros(n, dtype=bool)
        act[plant.act_idx] = True
        self.act_mask = act
        self._k_mask = np.where(act, plant.K, 0.0)
        self.res_q = p.joint_resolution_rad
        gear = float(getattr(plant.sea, "gear_ratio", 1.0)) if plant.sea is not None else 1.0
        self.res_th = self.res_q if p.motor_encoder_at_joint else self.res_q / gear
        # stacked [q (n), theta (n)]: per-entry resolution; theta = q where no SEA
        self._res = np.concatenate([np.full(n, self.res_q),
                                    np.where(act, self.res_th, self.res_q)])
        self._inv_res = 1.0 / self._res
        self._src = np.concatenate([np.arange(n), plant._theta_src])
        # selection of [q, theta] from the plant state, scaled to encoder counts
        self._sel = np.zeros((2 * n, plant.nz))
        self._sel[np.arange(2 * n), self._src] = self._inv_res
        # spring torque from the two encoders: K (theta - q) at the SEAs, 0 elsewhere
        self._tau_map = np.zeros((n, 2 * n))
        self._tau_map[np.arange(n), n + np.arange(n)] = self._k_mask
        self._tau_map[np.arange(n), np.arange(n)] = -self._k_mask
        self._rng = np.random.default_rng(seed)
        lat = p.latency_ticks
        self._lat = lat
        x0 = np.take(plant._z, self._src) * self._inv_res
        self._hist = np.repeat(x0[None, :], lat + 1, axis=0)
        self._hist_st = np.repeat(np.asarray(plant._stance, dtype=float)[None, :], lat + 1,
                                  axis=0)
        self._ring = 0
        self._k = self.block  # forces a refill on the first read
        self._x = np.zeros(2 * n)
        self._above = np.asarray(plant._stance) >= p.heel_on
        self._meas = np.zeros(2 * n)
        self.frame = SensorFrame(0.0, self._meas[:n], self._meas[n:], np.zeros(n))

    def _refill(self) -> None:
        p, n, b = self.params, self.n, self.block
        rng = self._rng
        noise = rng.standard_normal((b, 2 * n)) * p.encoder_noise_counts  # in counts
        # joints without an SEA: "theta" is the joint encoder itself
        noise[:, n:][:, ~self.act_mask] = noise[:, :n][:, ~self.act_mask]
        self._noise = noise
        self._nst = rng.standard_normal((b, 2)) * p.stance_noise
        self._k = 0

    def read(self, plant) -> SensorFrame:
        """Record the plant's current true state and return the (delayed) sensor frame."""
        if self._k >= self.block:
            self._refill()
        k = self._k
        self._k = k + 1
        lat = self._lat
        r = self._ring
        hist = self._hist
        np.dot(self._sel, plant._z, out=hist[r])
        self._hist_st[r] = plant._stance
        if lat:
            r = (r + 1) % (lat + 1)  # the oldest entry is the reading
            self._ring = r
        f = self.frame
        f.t_s = plant.t_s
        meas = self._meas
        np.add(hist[r], self._noise[k], out=meas)
        np.rint(meas, out=meas)
        meas *= self._res
        np.dot(self._tau_map, meas, out=f.tau_spring)
        st = f.stance
        np.add(self._hist_st[r], self._nst[k], out=st)
        p = self.params
        hs = f.heel_strike
        above = self._above
        for i in range(2):
            s = st[i]
            if s < 0.0:
                st[i] = s = 0.0
            elif s > 1.0:
                st[i] = s = 1.0
            if above[i]:
                hs[i] = False
                if s < p.heel_off:
                    above[i] = False
            else:
                hit = s > p.heel_on
                hs[i] = hit
                if hit:
                    above[i] = True
        return f
