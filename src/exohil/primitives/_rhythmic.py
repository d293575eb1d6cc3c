r"""Rhythmic dynamic movement primitive: the paper's *output system* (section VI).

.. math::

    \dot\omega_i = -\Omega_o\Big[\alpha_o(\beta_o q_{di} + \omega_i)
                   + \frac{\sum_j \Psi_j w_{ij}}{\sum_j \Psi_j}\Big],\qquad
    \dot q_{di} = \Omega_o\,\omega_i,\qquad
    \Psi_j = \exp\big[h(\cos(\Omega_o t - c_j) - 1)\big]

("eq. output_system", Chen et al.; J von-Mises kernels, h = 2.5 J, centres evenly spaced on
[0, 2 pi]). Written in the phase :math:`\phi = \int\Omega\,dt` (``'`` = d/d phi) it is the
linear, periodically forced oscillator

.. math::

    q'' + \alpha q' + \alpha\beta q = \sigma\,f(\phi) + \alpha\beta g,\qquad
    f(\phi) = \frac{\sum_j \Psi_j(\phi) w_j}{\sum_j \Psi_j(\phi)},

with :math:`\sigma = -1, g = 0` in the paper's convention and :math:`\sigma = +1` and goal g
in the authors' code (``z' = Omega (alpha_z (beta_z (g - y) - z) + f)``, ``y' = Omega z``).
Its steady-state cycle is therefore linear in W and known in closed form harmonic by harmonic:
:math:`Q_k = (\sigma F_k + \alpha\beta g\,\delta_{k0}) / (\alpha\beta - k^2 + i\alpha k)`,
where :math:`F_k` are the Fourier coefficients of the normalised kernels. This module uses
that for :meth:`RhythmicDMP.trajectory` (no transient, no integration error) and for the
online :meth:`RhythmicDMP.step` (q_d and its time derivatives analytic given the external
phase and frequency). :meth:`RhythmicDMP.rollout` also offers the authors' explicit-Euler loop.

Conventions (``convention=``):

``"paper"`` (default)
    sign sigma = -1, no goal, centres ``c_j = 2 pi j / J`` for j = 0..J-1 (J distinct
    centres on the circle; the paper's "evenly spaced in [0, 2 pi]" read as a circle).
``"authors"``
    sign sigma = +1, goal g (default 0), centres ``linspace(0, 2 pi, J)`` *including both
    ends*, so kernels 0 and J-1 coincide (the authors' weights have w[0] == w[J-1]).

Default gains: beta = alpha / 4 (critically damped) in both; alpha = 30 in the authors'
convention (their code) and alpha = 10 in the paper's (the paper gives no value; with 10
the J = 20 fit of the authors' Mul_dof knee is closer than with 30 and within 0.5 deg RMSE
(``tests/primitives/test_primitives_rhythmic.py``), because the forcing then acts more like an
acceleration, which follows the demonstration's velocity kink at 90 % of the cycle; the
transient still decays as exp(-5 phi), to 1e-13 within one cycle). The DMP output is in whatever
unit the demonstration had (rad for exohil).
"""

from __future__ import annotations

import math

import numpy as np

from exohil.errors import DataError, ParameterError
from exohil.primitives._checks import (
    check_finite_array,
    check_n_joints,
    check_n_kernels,
    check_periodic_ends,
    check_positive,
    check_samples_per_kernel,
)
from exohil.primitives._fitting import least_squares

CONVENTIONS = ("paper", "authors")
#: Default alpha_z per convention. The paper gives no alpha_o; 10 (not the authors' 30) lets
#: J = 20 kernels follow the authors' own demonstration (whose knee has a velocity kink at
#: 90 % of the cycle) within 0.5 deg; see docs/decisions/index.md.
DEFAULT_ALPHA_Z = {"paper": 10.0, "authors": 30.0}
TWO_PI = 2.0 * math.pi
# Harmonics whose steady-state amplitude is below this fraction of the largest are dropped.
_HARMONIC_TOL = 1e-12


def kernel_centres(n_kernels: int, convention: str = "paper") -> np.ndarray:
    """Kernel centres c_j (rad), shape (J,), for ``convention`` (see module docstring)."""
    if convention == "authors":
        return np.linspace(0.0, TWO_PI, n_kernels)
    return TWO_PI * np.arange(n_kernels) / n_kernels


def normalised_kernels(phase_rad, centres: np.ndarray, width: float) -> np.ndarray:
    r"""Normalised von-Mises kernels :math:`\Psi_j / \sum_k \Psi_k`, shape (n, J).

    ``phase_rad`` has shape (n,). Computed with the largest kernel factored out so that it
    never underflows to 0/0 (h up to several hundred).
    """
    phi = np.asarray(phase_rad, dtype=np.float64).reshape(-1, 1)
    log_psi = width * (np.cos(phi - centres[None, :]) - 1.0)
    log_psi -= log_psi.max(axis=1, keepdims=True)
    psi = np.exp(log_psi)
    psi /= psi.sum(axis=1, keepdims=True)
    return psi


def _transient_coefficients(alpha: float, kappa: float, s: float):
    r"""``(E, c, S)`` with :math:`e^{Ms} = E\,[c I + S (M + \tfrac{\alpha}{2} I)]`.

    M = [[0, 1], [-kappa, -alpha]] is the homogeneous output system in the phase variable.
    """
    gamma2 = 0.25 * alpha * alpha - kappa
    big_e = math.exp(-0.5 * alpha * s)
    if abs(gamma2) <= 1e-12 * (alpha * alpha + kappa):
        return big_e, 1.0, s
    if gamma2 > 0.0:
        g = math.sqrt(gamma2)
        return big_e, math.cosh(g * s), math.sinh(g * s) / g
    g = math.sqrt(-gamma2)
    return big_e, math.cos(g * s), math.sin(g * s) / g


class RhythmicDMP:
    r"""Rhythmic DMP for ``n_joints`` joints with a weight matrix W of shape (n_joints, J).

    Parameters
    ----------
    n_joints : int
    n_kernels : int, default 20
        J >= 2. The paper and the authors use 20.
    convention : {"paper", "authors"}, default "paper"
        See the module docstring (sign of f, goal, kernel centres).
    alpha_z : float, optional
        alpha_o of the paper (alpha_z of the authors' code); default
        :data:`DEFAULT_ALPHA_Z` (10 paper, 30 authors).
    beta_z : float, optional
        beta_o; default ``alpha_z / 4`` (critically damped).
    width : float, optional
        Kernel width h; default ``2.5 * J``.
    goal : float or array (n_joints,), default 0.0
        The authors' goal g (an offset of the whole cycle). Must be 0 in the paper's
        convention, whose output system has no goal (the offset lives in the weights).

    Notes
    -----
    The steady state is represented by its Fourier series up to the harmonic where the
    amplitude falls below 1e-12 of the largest (about 100 harmonics for J = 20); the
    truncation error is therefore at round-off level.
    """

    def __init__(self, n_joints: int, n_kernels: int = 20, convention: str = "paper",
                 alpha_z: float | None = None, beta_z: float | None = None,
                 width: float | None = None, goal=0.0):
        self.n_joints = check_n_joints(n_joints)
        self.n_kernels = check_n_kernels(n_kernels)
        if convention not in CONVENTIONS:
            raise ParameterError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
        self.convention = convention
        if alpha_z is None:
            alpha_z = DEFAULT_ALPHA_Z[convention]
        self.alpha_z = check_positive("alpha_z", alpha_z)
        self.beta_z = check_positive("beta_z", self.alpha_z / 4.0 if beta_z is None else beta_z)
        self.width = check_positive("width", 2.5 * self.n_kernels if width is None else width)
        goal_arr = check_finite_array("goal", np.broadcast_to(
            np.asarray(goal, dtype=np.float64), (self.n_joints,)), error=ParameterError).copy()
        if convention == "paper" and np.any(goal_arr != 0.0):
            raise ParameterError("the paper's output system has no goal; use goal=0 or "
                                 "convention='authors'")
        self.goal = goal_arr
        self.centres = kernel_centres(self.n_kernels, convention)
        self._sign = -1.0 if convention == "paper" else 1.0
        self._kappa = self.alpha_z * self.beta_z
        self._build_harmonics()
        self.weights_ = np.zeros((self.n_joints, self.n_kernels))
        self._alloc_step_buffers()
        self._update_joint_coefficients()
        self.reset()

    # ------------------------------------------------------------------ spectral model
    def _build_harmonics(self) -> None:
        j = self.n_kernels
        # kernels are ~Gaussian of std 1/sqrt(h): 32 samples per std resolve them exactly
        n_fft = 1 << max(10, int(math.ceil(math.log2(32.0 * math.sqrt(self.width) * 2 * math.pi))))
        phi = TWO_PI * np.arange(n_fft) / n_fft
        basis = normalised_kernels(phi, self.centres, self.width)     # (n_fft, J)
        f_k = np.fft.rfft(basis, axis=0) / n_fft                       # (n_fft/2+1, J)
        k = np.arange(f_k.shape[0], dtype=np.float64)
        h_k = self._sign / (self._kappa - k * k + 1j * self.alpha_z * k)
        q_k = f_k * h_k[:, None]
        amp = np.abs(q_k).max(axis=1)
        keep = np.nonzero(amp > _HARMONIC_TOL * amp.max())[0]
        n_harm = int(keep.max()) if keep.size else 0
        n_harm = min(max(n_harm, 1), f_k.shape[0] - 2)
        q_k = q_k[: n_harm + 1]
        # y(phi) = sum_k ca[k] cos(k phi) + cb[k] sin(k phi), per kernel column
        self._ca = np.empty((n_harm + 1, j))
        self._cb = np.empty((n_harm + 1, j))
        self._ca[0] = q_k[0].real
        self._cb[0] = 0.0
        self._ca[1:] = 2.0 * q_k[1:].real
        self._cb[1:] = -2.0 * q_k[1:].imag
        self.n_harmonics = n_harm
        self._k = np.arange(n_harm + 1, dtype=np.float64)
        self._k2 = self._k * self._k
        # interleaved (cos, sin) coefficients of the kernel responses, for features(out=)
        mb = np.empty((j, 2 * (n_harm + 1)))
        mb[:, 0::2] = self._ca.T
        mb[:, 1::2] = self._cb.T
        self._mbasis = mb
        self._farg = np.empty(n_harm + 1, dtype=np.complex128)
        self._fexp = np.empty(n_harm + 1, dtype=np.complex128)
        self._fexp_real = self._fexp.view(np.float64)

    def basis_trajectory(self, phase_rad) -> np.ndarray:
        """Steady-state response to each normalised kernel, shape (n, J).

        ``trajectory = basis_trajectory(phase) @ W.T + goal``; ``phase_rad`` shape (n,). These
        are the regressors of batch and recursive least squares.
        """
        phi = np.asarray(phase_rad, dtype=np.float64).reshape(-1, 1)
        arg = phi * self._k[None, :]
        return np.cos(arg) @ self._ca + np.sin(arg) @ self._cb

    def features(self, phase_rad: float, out: np.ndarray | None = None) -> np.ndarray:
        """Regressor row of one phase, shape (J,) (see :meth:`basis_trajectory`).

        With ``out`` (float64 (J,)) it is written in place without allocating, for online
        RLS in the control loop (``rls.update(dmp.features(phase, buf), q)``).
        """
        if out is None:
            return self.basis_trajectory(np.array([float(phase_rad)]))[0]
        if not (-math.inf < phase_rad < math.inf):
            raise ParameterError(f"phase must be finite, got {phase_rad!r}")
        np.multiply(self._ik, phase_rad + 0j, out=self._farg)
        np.exp(self._farg, out=self._fexp)
        np.dot(self._mbasis, self._fexp_real, out=out)
        return out

    def _update_joint_coefficients(self) -> None:
        self._a = self.weights_ @ self._ca.T          # (n_joints, K+1)
        self._b = self.weights_ @ self._cb.T
        self._a[:, 0] += self.goal
        # Q(phi) = Re sum_k Z_k exp(i k phi) with Z_k = a_k - i b_k; the step evaluates rows
        # Q, Q', Q'' as one real matrix product with the interleaved (cos, sin) vector.
        z = self._a - 1j * self._b
        z3 = np.concatenate([z, z * (1j * self._k)[None, :], z * (-self._k2)[None, :]], axis=0)
        m = np.empty((z3.shape[0], 2 * z3.shape[1]))
        m[:, 0::2] = z3.real
        m[:, 1::2] = -z3.imag
        self._m3 = m

    # ------------------------------------------------------------------ weights
    def get_weights(self) -> np.ndarray:
        """Copy of W, shape (n_joints, J)."""
        return self.weights_.copy()

    def set_weights(self, W) -> RhythmicDMP:
        """Set W (n_joints, J); returns self."""
        self.weights_ = check_finite_array("W", W, shape=(self.n_joints, self.n_kernels),
                                           error=ParameterError).copy()
        self._update_joint_coefficients()
        return self

    def weights_vector(self) -> np.ndarray:
        """W flattened row-major, shape (n_joints * J,): joint 0's J weights first."""
        return self.weights_.ravel().copy()

    def set_weights_vector(self, v) -> RhythmicDMP:
        """Inverse of :meth:`weights_vector`; returns self."""
        v = check_finite_array("v", v, ndim=1, shape=(self.n_joints * self.n_kernels,),
                               error=ParameterError)
        return self.set_weights(v.reshape(self.n_joints, self.n_kernels))

    def mask(self, n_fixed: int = 10, per_joint: bool = False) -> np.ndarray:
        """Boolean vector (n_joints * J,): False for the elements an optimiser keeps fixed.

        The paper fixes "the first 10 elements of the weight vectors" to the data mean. With
        ``per_joint=False`` (default) these are the first ``n_fixed`` elements of
        :meth:`weights_vector`: for a 2-joint knee-only DMP (joint 0 = one knee, joint 1 = the
        other) and J = 20 that is ``W[0, 0:10]``, joint 0's kernels 0..9, centred at phases
        ``0 .. 0.9 pi`` rad (0-45 % of the cycle, the stance phase; ``0 .. 9/19 * 2 pi`` in the
        authors' convention); joint 1 stays free. ``per_joint=True`` fixes the first
        ``n_fixed`` kernels of every joint instead.
        """
        n_fixed = int(n_fixed)
        if n_fixed < 0 or n_fixed > (self.n_kernels if per_joint else
                                     self.n_joints * self.n_kernels):
            raise ParameterError(f"n_fixed={n_fixed} out of range")
        m = np.ones((self.n_joints, self.n_kernels), dtype=bool)
        if per_joint:
            m[:, :n_fixed] = False
        else:
            m.reshape(-1)[:n_fixed] = False
        return m.reshape(-1)

    # ------------------------------------------------------------------ fitting
    def _as_cycles(self, q_cycles) -> np.ndarray:
        q = check_finite_array("q_cycles", q_cycles, ndim=(2, 3))
        if q.ndim == 2:
            q = q[None]
        if q.shape[2] != self.n_joints:
            raise DataError(f"q_cycles has {q.shape[2]} joints, the DMP {self.n_joints}")
        check_samples_per_kernel(q.shape[1], self.n_kernels)
        return q

    def fit(self, q_cycles, method: str = "trajectory", ridge: float = 0.0) -> RhythmicDMP:
        """Fit W by batch least squares to one or several time-normalised cycles.

        Parameters
        ----------
        q_cycles : array (n_points, n_joints) or (n_cycles, n_points, n_joints)
            Samples at phases ``linspace(0, 2 pi, n_points)`` (first and last sample both
            at heel strike, as in Bovi's 0..100 % tables). The ends must meet: a gap above
            0.5 deg warns (:class:`PeriodicityWarning`), above 5 deg raises DataError.
        method : {"trajectory", "forcing"}
            ``"trajectory"`` (default) minimises the squared error between the DMP's own
            steady-state cycle and the samples, the quantity the RMSE acceptance measures.
            ``"forcing"`` is Ijspeert's classic fit of f to the target forcing
            ``sigma (q'' + alpha q' + alpha beta (q - g))`` (spectral derivatives).
        ridge : float
            Tikhonov term relative to the mean diagonal of the normal matrix (0 = plain
            minimum-norm least squares).

        Returns
        -------
        self ; sets ``weights_`` (n_joints, J) and ``fit_rmse_`` (n_joints,) rad.
        """
        q = self._as_cycles(q_cycles)
        check_periodic_ends(q)
        n_cycles, n_points, _ = q.shape
        phases = np.linspace(0.0, TWO_PI, n_points)
        if method == "trajectory":
            design = self.basis_trajectory(phases)                       # (n_points, J)
            target = (q - self.goal[None, None, :]).reshape(n_cycles * n_points, -1)
            design = np.tile(design, (n_cycles, 1))
        elif method == "forcing":
            design, target = self._forcing_targets(q)
        else:
            raise ParameterError(f"method must be 'trajectory' or 'forcing', got {method!r}")
        self.weights_ = least_squares(design, target, ridge=ridge).T.copy()
        self._update_joint_coefficients()
        pred = self.trajectory(n_points)
        self.fit_rmse_ = np.sqrt(np.mean((q - pred[None]) ** 2, axis=(0, 1)))
        return self

    def _forcing_targets(self, q: np.ndarray):
        n_cycles, n_points, _ = q.shape
        m = n_points - 1                       # drop the repeated end point (phase 2 pi)
        phases = TWO_PI * np.arange(m) / m
        k = np.fft.rfftfreq(m, d=1.0 / m)
        spec = np.fft.rfft(q[:, :m, :], axis=1)
        d1 = np.fft.irfft(spec * (1j * k)[None, :, None], n=m, axis=1)
        d2 = np.fft.irfft(spec * (-(k * k))[None, :, None], n=m, axis=1)
        f_target = self._sign * (d2 + self.alpha_z * d1
                                 + self._kappa * (q[:, :m, :] - self.goal[None, None, :]))
        design = np.tile(normalised_kernels(phases, self.centres, self.width), (n_cycles, 1))
        return design, f_target.reshape(n_cycles * m, -1)

    # ------------------------------------------------------------------ evaluation
    def _coefficients_for(self, W):
        if W is None:
            return self._a, self._b
        W = check_finite_array("W", W, shape=(self.n_joints, self.n_kernels),
                               error=ParameterError)
        a = W @ self._ca.T
        a[:, 0] += self.goal
        return a, W @ self._cb.T

    def trajectory(self, n_points: int = 101, W=None, derivatives: bool = False):
        """Steady-state cycle over one normalised period, shape (n_points, n_joints).

        Phases ``linspace(0, 2 pi, n_points)``; analytic (converged, no transient). ``W``
        (n_joints, J) overrides the stored weights. With ``derivatives=True`` returns
        ``(q, dq/dphi, d2q/dphi2)``, each (n_points, n_joints); multiply by Omega and Omega**2
        for time derivatives.
        """
        n_points = int(n_points)
        if n_points < 2:
            raise ParameterError(f"n_points must be >= 2, got {n_points}")
        a, b = self._coefficients_for(W)
        return self._evaluate(np.linspace(0.0, TWO_PI, n_points), a, b, derivatives)

    def evaluate(self, phase_rad, W=None, derivatives: bool = False):
        """Steady-state cycle at arbitrary phases (n,) -> (n, n_joints) (see trajectory)."""
        phi = check_finite_array("phase_rad", phase_rad, ndim=(0, 1),
                                 error=ParameterError).reshape(-1)
        a, b = self._coefficients_for(W)
        return self._evaluate(phi, a, b, derivatives)

    def _evaluate(self, phi, a, b, derivatives):
        arg = phi[:, None] * self._k[None, :]
        c, s = np.cos(arg), np.sin(arg)
        q = c @ a.T + s @ b.T
        if not derivatives:
            return q
        dq = (s * -self._k) @ a.T + (c * self._k) @ b.T
        ddq = (c * -self._k2) @ a.T + (s * -self._k2) @ b.T
        return q, dq, ddq

    def trajectory_batch(self, W_batch, n_points: int = 101) -> np.ndarray:
        """Steady-state cycles of a batch of weight matrices.

        ``W_batch`` (B, n_joints, J) -> (B, n_points, n_joints), vectorised (one matrix
        product); used to decode translator predictions and score optimiser proposals.
        """
        W_batch = check_finite_array("W_batch", W_batch, ndim=3, error=ParameterError)
        if W_batch.shape[1:] != (self.n_joints, self.n_kernels):
            raise ParameterError(f"W_batch must have shape (B, {self.n_joints}, "
                                 f"{self.n_kernels}), got {W_batch.shape}")
        n_points = int(n_points)
        if n_points < 2:
            raise ParameterError(f"n_points must be >= 2, got {n_points}")
        g = self._basis_grid(n_points)                                    # (n_points, J)
        out = np.matmul(g[None, :, :], W_batch.transpose(0, 2, 1))   # (B, n_points, nj)
        out += self.goal[None, None, :]
        return out

    def _basis_grid(self, n_points: int) -> np.ndarray:
        cache = self.__dict__.setdefault("_grid_cache", {})
        g = cache.get(n_points)
        if g is None:
            g = cache[n_points] = self.basis_trajectory(np.linspace(0.0, TWO_PI, n_points))
        return g

    # ------------------------------------------------------------------ online stepping
    def _alloc_step_buffers(self) -> None:
        nh = self.n_harmonics + 1
        nj = self.n_joints
        self._ik = 1j * self._k
        self._carg = np.empty(nh, dtype=np.complex128)
        self._cexp = np.empty(nh, dtype=np.complex128)
        self._cexp_real = self._cexp.view(np.float64)  # (2 nh,) cos0, sin0, cos1, ...
        self._res_flat = np.empty(3 * nj)
        self._res = self._res_flat.reshape(3, nj)      # a view: no copy per step
        self._res_q = self._res[0]
        self._res_dq = self._res[1]
        self._trans = np.zeros((3, nj))                # transient e, e', e''
        self._e = self._trans[0]
        self._de = self._trans[1]
        self._dde = self._trans[2]
        self._tmp = np.empty(nj)
        self._e_tmp = np.empty(nj)
        self._scale = np.ones((3, nj))

    def reset(self, q0=None) -> RhythmicDMP:
        """Reset the online state; returns self.

        ``q0=None``: the first :meth:`step` starts on the steady-state cycle at its phase (no
        transient). ``q0`` (n_joints,): the output starts at q0 at rest (z = 0) and converges
        to the cycle as the paper's output system does (exact homogeneous solution, decay
        ``exp(-alpha/2 * phase)``).
        """
        if q0 is None:
            self._q0 = None
        else:
            self._q0 = check_finite_array("q0", q0, shape=(self.n_joints,),
                                          error=ParameterError).copy()
        self._started = False
        self._transient = False
        self._e[:] = 0.0
        self._de[:] = 0.0
        return self

    def step(self, phase_rad: float, omega_rad_s: float, dt: float, out: np.ndarray
             ) -> np.ndarray:
        r"""One control tick driven by an external phase and frequency; allocation-free.

        Parameters
        ----------
        phase_rad : float
            Gait phase phi >= 0 (e.g. :class:`AdaptiveOscillator` output, in [0, 2 pi)).
        omega_rad_s : float
            Its rate Omega_c >= 0 (rad/s); 2 pi for a 1 s cycle.
        dt : float
            Time since the previous step (s); advances the transient (if any) by Omega dt.
        out : float64 array (3, n_joints)
            Written in place: q_d, qd_d, qdd_d with

            .. math:: \dot q_d = Q'(\phi)\,\Omega,\qquad \ddot q_d = Q''(\phi)\,\Omega^2

            (Q the steady cycle plus the transient; the term :math:`Q'\dot\Omega` is
            neglected: the oscillator's Omega changes slowly).

        Returns
        -------
        out
        """
        if not (0.0 <= phase_rad < math.inf and 0.0 <= omega_rad_s < math.inf
                and 0.0 < dt < math.inf):                          # also rejects NaN
            raise ParameterError(
                f"step needs finite phase >= 0, omega >= 0 and dt > 0, got phase="
                f"{phase_rad!r}, omega={omega_rad_s!r}, dt={dt!r}")
        np.multiply(self._ik, phase_rad + 0j, out=self._carg)
        np.exp(self._carg, out=self._cexp)                   # interleaved cos, sin
        np.dot(self._m3, self._cexp_real, out=self._res_flat)
        res = self._res                                      # rows Q, Q', Q'' (3, n_joints)
        if not self._started:
            self._started = True
            if self._q0 is not None:
                np.subtract(self._q0, self._res_q, out=self._e)
                np.negative(self._res_dq, out=self._de)
                self._transient = True
        elif self._transient:
            self._advance_transient(omega_rad_s * dt)
        if self._transient:
            # e'' = -alpha e' - alpha beta e
            np.multiply(self._de, -self.alpha_z, out=self._dde)
            np.multiply(self._e, -self._kappa, out=self._tmp)
            self._dde += self._tmp
            res += self._trans
        self._scale[1] = omega_rad_s
        self._scale[2] = omega_rad_s * omega_rad_s
        np.multiply(res, self._scale, out=out)
        return out

    def _advance_transient(self, s: float) -> None:
        big_e, c, sh = _transient_coefficients(self.alpha_z, self._kappa, s)
        e, de, tmp, t1 = self._e, self._de, self._e_tmp, self._tmp
        half = 0.5 * self.alpha_z
        # new e  = E (c e + S (alpha/2 e + e'))
        np.multiply(e, c + sh * half, out=tmp)
        np.multiply(de, sh, out=t1)
        tmp += t1
        # new e' = E (c e' + S (-kappa e - alpha/2 e'))
        np.multiply(de, c - sh * half, out=de)
        np.multiply(e, -sh * self._kappa, out=t1)
        de += t1
        np.multiply(de, big_e, out=de)
        np.multiply(tmp, big_e, out=e)

    # ------------------------------------------------------------------ time-driven rollout
    def rollout(self, n_steps: int, dt: float, omega: float = TWO_PI, method: str = "euler",
                q0=None, phase0_rad: float = 0.0, derivatives: bool = False):
        """Time-driven rollout at constant frequency ``omega`` (rad/s).

        Row k is the state at t = k dt (row 0 = the initial state), phase
        ``phase0_rad + omega t``. ``method="euler"``: the authors' loop, explicit Euler on
        (y, z) from y = q0 (default 0), z = 0 with the kernels evaluated at the current
        phase; ``method="exact"``: :meth:`step` (steady cycle plus exact transient; with
        ``q0=None`` no transient at all). Returns (n_steps, n_joints), or (n_steps, 3,
        n_joints) = q, qd, qdd with ``derivatives=True``. The online state of
        :meth:`step` is left untouched.
        """
        n_steps = int(n_steps)
        if n_steps < 1:
            raise ParameterError(f"n_steps must be >= 1, got {n_steps}")
        dt = check_positive("dt", dt)
        omega = float(omega)
        if not (math.isfinite(omega) and omega >= 0.0):
            raise ParameterError(f"omega must be finite and >= 0, got {omega!r}")
        phase0_rad = float(phase0_rad)
        if not (math.isfinite(phase0_rad) and phase0_rad >= 0.0):
            raise ParameterError(f"phase0_rad must be finite and >= 0, got {phase0_rad!r}")
        out = np.empty((n_steps, 3, self.n_joints))
        if method == "exact":
            saved = (self._q0, self._started, self._transient, self._trans.copy())
            self.reset(q0)
            for i in range(n_steps):
                self.step(phase0_rad + omega * dt * i, omega, dt, out[i])
            # leave the online state (reset/step) as it was
            self._q0, self._started, self._transient = saved[:3]
            self._trans[:] = saved[3]
        elif method == "euler":
            y = (np.zeros(self.n_joints) if q0 is None else
                 check_finite_array("q0", q0, shape=(self.n_joints,),
                                    error=ParameterError).copy())
            z = np.zeros(self.n_joints)
            phases = phase0_rad + omega * dt * np.arange(n_steps)
            forcing = normalised_kernels(phases, self.centres, self.width) @ self.weights_.T
            a, b, g, sgn = self.alpha_z, self.beta_z, self.goal, self._sign
            for i in range(n_steps):
                # paper: zdot = -Om (a (b q + z) + f); authors: zdot = Om (a (b (g - y) - z) + f)
                zdot = omega * (a * (b * (g - y) - z) + sgn * forcing[i])
                out[i, 0] = y
                out[i, 1] = omega * z
                out[i, 2] = omega * zdot
                y = y + dt * omega * z
                z = z + dt * zdot
        else:
            raise ParameterError(f"method must be 'euler' or 'exact', got {method!r}")
        return out if derivatives else out[:, 0, :].copy()
