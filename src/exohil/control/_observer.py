"""Nonlinear disturbance observer of the interaction torque (paper eqs. dob_realization,
dob_gain; Mohammadi et al. 2013).

Only the encoders are used: the spring torque ``K (theta - q)`` from the two encoders, the
joint angle and an estimated joint velocity. No acceleration, no torque sensor.
"""

from __future__ import annotations

import math

import numpy as np

from exohil.control import _kernels as _K
from exohil.control._choices import DobGain, check_choice
from exohil.dynamics import Dynamics
from exohil.errors import ParameterError


def observer_gain_scalar(sigma_1: float, sigma_2: float, beta: float) -> float:
    """The scalar ``a`` of ``A^{-1} = a I`` (paper, after Proposition 1).

    .. math:: A^{-1} = \\tfrac{1}{2}(\\sigma_1 + 2\\beta\\sigma_2) I,\\quad
              \\|\\dot M(q)\\| \\le \\sigma_1,\\ \\|M(q)\\| \\le \\sigma_2
    """
    if not (sigma_1 >= 0 and sigma_2 > 0 and beta > 0):
        raise ParameterError(f"observer gain needs sigma_1 >= 0, sigma_2 > 0, beta > 0; got "
                             f"{sigma_1}, {sigma_2}, {beta}")
    return 0.5 * (sigma_1 + 2.0 * beta * sigma_2)


def proposition1_radius(zeta: float, sigma_1: float, sigma_2: float, beta: float,
                        lambda_max_M: float | None = None, rho: float = 0.5) -> float:
    """Ultimate bound of the observer error ``||tau_hat - tau_e||`` (Proposition 1).

    .. math:: \\|\\tilde\\tau_e\\| \\to \\frac{2\\zeta\\lambda_{max}(M)\\|A\\|^2}
              {\\varrho\\,\\lambda_{min}(\\Gamma)},\\quad
              \\Gamma = A + A^T - A^T \\dot M A

    With ``A = I / a`` the worst case over ``||Mdot|| <= sigma_1`` is
    ``lambda_min(Gamma) = 2/a - sigma_1/a^2`` (positive because ``a > sigma_1/2``).

    Parameters
    ----------
    zeta : float
        Bound on ``||d tau_e / dt||`` (N*m/s).
    lambda_max_M : float, optional
        Bound on ``lambda_max(M)``; default ``sigma_2``.
    rho : float in (0, 1)
        The proof's splitting constant; a larger ``rho`` gives a smaller ball reached more
        slowly.
    """
    a = observer_gain_scalar(sigma_1, sigma_2, beta)
    lam_M = sigma_2 if lambda_max_M is None else float(lambda_max_M)
    gamma_min = 2.0 / a - sigma_1 / (a * a)
    if not 0.0 < rho < 1.0:
        raise ParameterError(f"rho must be in (0, 1), got {rho}")
    return 2.0 * zeta * lam_M / (a * a) / (rho * gamma_min)


def diagonal_inertia_bounds(dynamics: Dynamics, n_samples: int = 256, seed: int = 0
                            ) -> np.ndarray:
    """Upper bounds (n,) of the diagonal entries ``M_ii(q)`` over the joint range, from the
    range corners and ``n_samples`` seeded random configurations (times 1.05)."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(dynamics.q_min, float), np.asarray(dynamics.q_max, float)
    qs = [lo, hi, 0.5 * (lo + hi)] + list(rng.uniform(lo, hi, size=(n_samples, dynamics.n)))
    d = np.max([np.diag(dynamics.M(q)) for q in qs], axis=0)
    return 1.05 * d


class DisturbanceObserver:
    """Interaction-torque observer (paper eqs. dob_realization, dob_gain).

    .. math::
        \\dot y = -L y - L\\,[K(\\theta - q) - C(q, \\dot q)\\dot q - g(q) + p],\\qquad
        \\hat\\tau_e = y + p,

        L = A^{-1} M^{-1}(q),\\quad p = A^{-1}\\dot q,\\quad
        A^{-1} = \\tfrac{1}{2}(\\sigma_1 + 2\\beta\\sigma_2) I

    so that ``d tau_hat/dt = L (tau_e - tau_hat)``: a first-order tracker whose bandwidth
    on joint ``i`` is about ``a / M_ii`` rad/s.

    ``gain="per_joint"`` (a documented departure, default off) uses a diagonal
    ``A^{-1} = diag(a_i)``, ``a_i = (sigma_1 + 2 beta m_i) / 2`` with ``m_i`` a bound of
    ``M_ii``: every joint then gets a bandwidth near ``beta`` instead of the light knee
    getting ``sigma_2 / M_knee`` (about 8x) more than the hip, which with quantised encoders
    mostly adds noise. Proposition 1 still holds: ``Gamma = 2A - A Mdot A > 0`` whenever
    ``min a_i > sigma_1 / 2``, true by construction.

    Discretisation (documented choice; the paper is continuous): one implicit-Euler step per
    tick with ``q, qd, tau_spring`` held. With ``y = A^{-1} eta`` it reads
    ``(M + dt A^{-1}) eta+ = M eta - dt b``, ``b = tau_spring - C qd - g + A^{-1} qd``, a
    symmetric positive-definite system solved in place by a Cholesky factorisation (no
    inverse of ``M``; compiled, :func:`exohil.control._kernels.dob_update`; a matrix that is
    not positive definite leaves ``eta`` unchanged for the tick). It is stable for every
    ``beta`` and ``dt`` (explicit Euler diverges once ``dt a / lambda_min(M) > 2``, which the
    light knee link reaches near beta = 200 at 1 kHz) and exact in steady state.

    Parameters
    ----------
    dynamics : Dynamics
        Rigid-body model (robot side, eq. dynRobot); provides ``M, C, g, sigma_1, sigma_2``.
    beta : float
        Convergence-rate constant of ``A``.
    gain : DobGain or {"paper", "per_joint"}

    Attributes
    ----------
    tau_hat : array (n,)
        The latest estimate (N*m), updated in place.
    a : array (n,)
        Diagonal of ``A^{-1}`` (all equal for ``gain="paper"``).
    """

    def __init__(self, dynamics: Dynamics, beta: float = 200.0,
                 gain: DobGain | str = DobGain.PAPER):
        self.dyn = dynamics
        self.n = n = dynamics.n
        self.beta = float(beta)
        if not (math.isfinite(self.beta) and self.beta > 0):
            raise ParameterError(f"DOB beta must be finite and > 0, got {beta}")
        s1, s2 = float(dynamics.sigma_1), float(dynamics.sigma_2)
        gain = check_choice(DobGain, gain, "DOB gain")
        if gain == DobGain.PAPER:
            self.a = np.full(n, observer_gain_scalar(s1, s2, self.beta))
        else:
            m = diagonal_inertia_bounds(dynamics)
            self.a = 0.5 * (s1 + 2.0 * self.beta * m)
        self.gain = gain
        # packed buffers of the compiled update (rows a, eta, tau_hat, scratch b, r, t)
        a = self.a
        self._W = np.zeros((_K.N_D, n))
        self._W[_K.D_A] = a
        self.a = self._W[_K.D_A]
        self.eta = self._W[_K.D_ETA]
        self.tau_hat = self._W[_K.D_TAU]
        self._M = np.zeros((n, n))
        self._S = np.zeros((n, n))
        self._C = np.zeros((n, n))
        self._g = np.zeros(n)

    def reset(self, q: np.ndarray, qd: np.ndarray, tau_e0: np.ndarray | None = None) -> None:
        """Start with estimate ``tau_e0`` (default 0) at state ``q, qd``."""
        if tau_e0 is None:
            self.tau_hat[:] = 0.0
        else:
            self.tau_hat[:] = tau_e0
        # tau_hat = A^{-1} (eta + qd)  =>  eta = A tau_hat - qd
        np.divide(self.tau_hat, self.a, out=self.eta)
        self.eta -= qd

    def step(self, q: np.ndarray, qd: np.ndarray, tau_spring: np.ndarray, dt: float
             ) -> np.ndarray:
        """Advance one tick; returns ``tau_hat`` (n,), the buffer.

        Shapes: ``q, qd, tau_spring`` (n,). Unchecked (hot path).
        """
        d = self.dyn
        M = d.M(q, out=self._M)
        C = d.C(q, qd, out=self._C)
        g = d.g(q, out=self._g)
        _K.dob_update(M, C, g, qd, tau_spring, self._W, self._S, dt)
        return self.tau_hat
