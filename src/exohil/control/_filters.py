"""Signal conditioning for the 1 kHz loop: velocity estimation and filtered derivatives.

Encoders are quantised (2048 lines, quadrature: 7.7e-4 rad per count); at 1 kHz a plain
difference turns one count into 0.77 rad/s of velocity noise, larger than the impedance
vector the controller regulates. :class:`KinematicKalman` estimates angle, velocity and
acceleration per joint with a steady-state Kalman filter of a constant-acceleration model
(white jerk of spectral density ``jerk_psd``, measurement noise = uniform quantisation
``resolution**2 / 12`` plus ``noise_rad**2``). The steady-state gains come from the discrete
algebraic Riccati equation for the nominal ``dt``; a tick with a different ``dt`` recomputes
them (this allocates; fixed-rate loops never do).

:class:`FilteredDerivative` is the first-order "dirty" derivative used for
``d/dt (tau_hat / w)`` in the reference acceleration: transfer function ``s / (T s + 1)``,
discretised exactly for a piecewise-constant input.

Every ``step`` writes into preallocated buffers and returns views of them; nothing reads a
clock.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_are

from exohil.control import _kernels as _K
from exohil.errors import ParameterError


def kalman_gains(dt: float, jerk_psd: float, meas_var: float) -> np.ndarray:
    """Steady-state Kalman gain (3,) of the constant-acceleration model sampled at ``dt``.

    Process noise: continuous white jerk with spectral density ``jerk_psd``
    ((rad/s^3)^2 / Hz), discretised exactly (van Loan). Measurement: the angle with
    variance ``meas_var`` (rad^2).
    """
    if not (dt > 0 and jerk_psd > 0 and meas_var > 0):
        raise ParameterError(f"kalman_gains needs dt, jerk_psd, meas_var > 0, "
                             f"got {dt}, {jerk_psd}, {meas_var}")
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q = jerk_psd
    Q = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                      [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                      [dt**3 / 6, dt**2 / 2, dt]])
    H = np.array([[1.0, 0.0, 0.0]])
    # Prior covariance P from the filtering DARE (dual of the control DARE).
    P = solve_discrete_are(F.T, H.T, Q, np.array([[meas_var]]))
    S = float((H @ P @ H.T)[0, 0]) + meas_var
    return (P @ H.T / S).ravel()


class KinematicKalman:
    """Steady-state Kalman estimator of angle, velocity, acceleration (n joints).

    Parameters
    ----------
    n : int
        Number of channels.
    dt : float
        Nominal sample time (s).
    resolution_rad : float or array (n,)
        Encoder quantisation step (rad); 0 for an ideal sensor.
    jerk_psd : float or array (n,)
        Spectral density of the white-jerk model; larger = faster, noisier.
    noise_rad : float
        Additional white measurement noise (rad, standard deviation).

    Attributes (views, updated in place by :meth:`step`)
    ----------
    pos, vel, acc : array (n,)
    """

    def __init__(self, n: int, dt: float = 1e-3, *, resolution_rad=0.0,
                 jerk_psd=1e6, noise_rad: float = 1e-5):
        if n < 1:
            raise ParameterError(f"KinematicKalman needs n >= 1, got {n}")
        self.n = int(n)
        # per-channel noise model (scalars broadcast): channels can differ in resolution/psd
        self.jerk_psd = np.broadcast_to(np.asarray(jerk_psd, float), (self.n,)).copy()
        res = np.broadcast_to(np.asarray(resolution_rad, float), (self.n,))
        self.meas_var = res ** 2 / 12.0 + float(noise_rad) ** 2
        if np.any(self.meas_var <= 0) or np.any(self.jerk_psd <= 0):
            raise ParameterError("KinematicKalman needs resolution_rad > 0 or noise_rad > 0, "
                                 "and jerk_psd > 0")
        self._X = np.zeros((3, self.n))        # rows: angle, velocity, acceleration
        self._Xp = np.zeros((3, self.n))
        self._KE = np.zeros((3, self.n))
        self._F = np.eye(3)
        self._k = np.zeros((3, self.n))
        self._e = np.zeros((1, self.n))
        self.pos, self.vel, self.acc = self._X[0], self._X[1], self._X[2]
        self._dt = -1.0
        self._set_dt(float(dt))

    def _set_dt(self, dt: float) -> None:
        cache = {}
        for j in range(self.n):
            key = (self.jerk_psd[j], self.meas_var[j])
            if key not in cache:
                cache[key] = kalman_gains(dt, *key)
            self._k[:, j] = cache[key]
        self._F[...] = [[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]]
        self._dt = dt

    def reset(self, pos: np.ndarray, vel: np.ndarray | None = None) -> None:
        """Start at angle ``pos`` (n,), velocity ``vel`` (default 0), zero acceleration."""
        self.pos[:] = pos
        if vel is None:
            self.vel[:] = 0.0
        else:
            self.vel[:] = vel
        self.acc[:] = 0.0

    def step(self, meas: np.ndarray, dt: float) -> np.ndarray:
        """Fuse one angle measurement (n,); returns ``vel`` (the buffer)."""
        if dt != self._dt:
            self._set_dt(dt)
        # predict X = F X, correct with the gains times the innovation (compiled)
        _K.kalman_update(self._F, self._k, self._X, self._Xp, meas)
        return self.vel


class FilteredDerivative:
    """First-order filtered derivative ``s / (T s + 1)`` of an (n,) signal.

    Parameters
    ----------
    n : int
    T_s : float
        Filter time constant (s); the derivative is accurate below ``1 / T_s`` rad/s.

    Attributes
    ----------
    value : array (n,)
        The last derivative estimate (updated in place).
    """

    def __init__(self, n: int, T_s: float = 0.01):  # noqa: N803
        if not T_s > 0:
            raise ParameterError(f"FilteredDerivative needs T_s > 0, got {T_s}")
        self.n = int(n)
        self.T_s = float(T_s)
        self._xf = np.zeros(self.n)
        self.value = np.zeros(self.n)
        self._dt = -1.0
        self._a = 0.0

    def reset(self, x: np.ndarray) -> None:
        """Start at rest at ``x`` (derivative 0)."""
        self._xf[:] = x
        self.value[:] = 0.0

    def step(self, x: np.ndarray, dt: float) -> np.ndarray:
        """Derivative estimate (n,) after input ``x``; returns ``value``."""
        if dt != self._dt:
            self._dt = dt
            self._a = 1.0 - math.exp(-dt / self.T_s)
        # low-passed state follows x; the derivative is its slope over the tick
        # (continuous: (x - x_f) / T; this discrete form is exact for a ramp)
        _K.filtered_derivative_update(x, self._xf, self.value, self._a, dt)
        return self.value
