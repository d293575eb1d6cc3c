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


def polynomial_model(dt: float, psd: float, n_states: int) -> tuple[np.ndarray, np.ndarray]:
    r"""Transition ``F`` and process noise ``Q`` (n_states, n_states) of the integrated
    white-noise model ``[x, x', ..., x^(n-1)]`` over ``dt``: the highest derivative is a
    random walk driven by continuous white noise of spectral density ``psd`` (the
    constant-acceleration model for 3 states, white jerk; constant-jerk for 4, white snap),
    discretised exactly (van Loan):

    .. math:: F_{ij} = \frac{\Delta t^{j-i}}{(j-i)!},\qquad
              Q_{ij} = S \frac{\Delta t^{a+b+1}}{a!\,b!\,(a+b+1)},\ a = n-1-i,\ b = n-1-j
    """
    n = int(n_states)
    F = np.zeros((n, n))
    Q = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            F[i, j] = dt ** (j - i) / math.factorial(j - i) if j > i else 1.0
        for j in range(n):
            a, b = n - 1 - i, n - 1 - j
            Q[i, j] = dt ** (a + b + 1) / (math.factorial(a) * math.factorial(b) * (a + b + 1))
    return F, psd * Q


def polynomial_kalman_gains(dt: float, psd: float, meas_var: float,
                            n_states: int) -> np.ndarray:
    """Steady-state Kalman gain (n_states,) of :func:`polynomial_model` with the first state
    (the angle) measured with variance ``meas_var`` (rad^2): the prior covariance from the
    filtering DARE, gain ``P H^T / (H P H^T + r)``. One tick is ``x- = F x``,
    ``x = x- + k (meas - x-[0])``."""
    if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0
               for v in (dt, psd, meas_var)) or int(n_states) < 2:
        raise ParameterError(f"polynomial_kalman_gains needs finite dt, psd, meas_var > 0 and "
                             f"n_states >= 2, got {dt!r}, {psd!r}, {meas_var!r}, {n_states!r}")
    F, Q = polynomial_model(dt, psd, n_states)
    H = np.zeros((1, int(n_states)))
    H[0, 0] = 1.0
    # Prior covariance P from the filtering DARE (dual of the control DARE).
    P = solve_discrete_are(F.T, H.T, Q, np.array([[meas_var]]))
    S = float((H @ P @ H.T)[0, 0]) + meas_var
    k = (P @ H.T / S).ravel()
    if not np.all(np.isfinite(k)):
        raise ParameterError(f"polynomial_kalman_gains: the Riccati solution is not finite for "
                             f"dt={dt}, psd={psd}, meas_var={meas_var}")
    return k


def kalman_gains(dt: float, jerk_psd: float, meas_var: float) -> np.ndarray:
    """Steady-state Kalman gain (3,) of the constant-acceleration model sampled at ``dt``.

    Process noise: continuous white jerk with spectral density ``jerk_psd``
    ((rad/s^3)^2 / Hz), discretised exactly (van Loan). Measurement: the angle with
    variance ``meas_var`` (rad^2). (:func:`polynomial_kalman_gains` with 3 states.)
    """
    return polynomial_kalman_gains(dt, jerk_psd, meas_var, 3)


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
