r"""Discrete DMP for squat and sit-to-stand: the paper's :math:`f_d(t, W)`.

("eq. overall_output_system", discrete branch.)

The paper only says discrete movements are "represented using DMP within a unified framework"
(Ijspeert et al. 2013). exohil uses Ijspeert's discrete system with canonical decay, per joint:

.. math::

    \tau\dot x = -\alpha_x x,\qquad
    \tau\dot z = \alpha_z(\beta_z(g - y) - z) + f(x),\qquad
    \tau\dot y = z,\qquad
    f(x) = x\,\frac{\sum_i \psi_i(x) w_i}{\sum_i \psi_i(x)},\quad
    \psi_i = \exp(-h_i (x - c_i)^2)

with x(0) = 1, start y(0) = y0, z(0) = 0, goal g, J_d kernels whose centres
:math:`c_i = \exp(-\alpha_x\,i/(J_d-1))` are evenly spaced in normalised time s = t / tau and
widths :math:`h_i = 1/(c_{i+1}-c_i)^2`. Temporal scaling: tau is the duration.

Departure (documented in docs/decisions/index.md): Ijspeert multiplies f by (g - y0) for spatial
scaling; exohil does not, because a squat starts and ends standing (g ~ y0), which makes that
factor vanish and the weights explode. Start and goal still generalise exactly: the
trajectory is linear in (y0, g, W).

Because the system is linear with a known forcing, its responses to y0, g and each kernel
are integrated once (RK4, 2000 steps over the movement, s in [0, 1]) and stored;
:meth:`DiscreteDMP.trajectory` and :meth:`DiscreteDMP.step` then evaluate
``y(s) = a(s) y0 + b(s) g + G(s) W^T`` by cubic Hermite interpolation of the exact nodal
values and slopes (interpolation error below 1e-10 of the amplitude).

Second departure: after the movement (s > 1) the forcing is switched off. Left on, the
normalised kernel mixture hands the whole forcing to the last kernel as x keeps decaying,
and a fitted last weight of a few hundred then pushes the output far past the goal; with f
off the output settles on g from its end state (the demonstration ends at rest, so the end
state is already at g and the switch is smooth).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from exohil.errors import DataError, ParameterError, TimeAxisError
from exohil.primitives._checks import (
    check_finite_array,
    check_n_joints,
    check_n_kernels,
    check_positive,
    check_samples_per_kernel,
)
from exohil.primitives._fitting import least_squares
from exohil.primitives._rhythmic import _transient_coefficients

#: Normalised time covered by the stored responses (the movement); after it f is switched off.
S_MAX = 1.0
_STEPS_PER_UNIT = 2000


def _forcing_basis(s, centres, widths, alpha_x) -> np.ndarray:
    s = np.asarray(s, dtype=np.float64).reshape(-1, 1)
    x = np.exp(-alpha_x * s)
    log_psi = -widths[None, :] * (x - centres[None, :]) ** 2
    log_psi -= log_psi.max(axis=1, keepdims=True)
    psi = np.exp(log_psi)
    return x * psi / psi.sum(axis=1, keepdims=True)


def _kernels(n_kernels: int, alpha_x: float):
    centres = np.exp(-alpha_x * np.arange(n_kernels) / (n_kernels - 1))
    d = np.diff(centres)
    widths = np.concatenate([1.0 / d ** 2, [1.0 / d[-1] ** 2]])
    return centres, widths


@functools.lru_cache(maxsize=32)
def _responses(n_kernels: int, alpha_z: float, beta_z: float, alpha_x: float):
    """RK4 responses (values, slopes, curvatures at the nodes) of the columns [y0, g, w_i].

    A pure function of the gains, memoised because the integration takes ~0.2 s; the
    returned arrays are read-only.
    """
    centres, widths = _kernels(n_kernels, alpha_x)
    n = int(round(S_MAX * _STEPS_PER_UNIT))
    h = S_MAX / n
    ncol = n_kernels + 2                      # columns: y0, g, kernels
    forcing = np.zeros((2 * n + 1, ncol))
    forcing[:, 2:] = _forcing_basis(np.arange(2 * n + 1) * (0.5 * h), centres, widths,
                                    alpha_x)
    goal = np.zeros(ncol)
    goal[1] = 1.0
    a, b = alpha_z, beta_z

    def acc(y, z, f):
        return a * (b * (goal - y) - z) + f

    y = np.zeros(ncol)
    y[0] = 1.0
    z = np.zeros(ncol)
    ys = np.empty((n + 1, ncol))
    zs = np.empty((n + 1, ncol))
    for i in range(n):
        ys[i], zs[i] = y, z
        f0, f1, f2 = forcing[2 * i], forcing[2 * i + 1], forcing[2 * i + 2]
        k1y, k1z = z, acc(y, z, f0)
        k2y, k2z = z + 0.5 * h * k1z, acc(y + 0.5 * h * k1y, z + 0.5 * h * k1z, f1)
        k3y, k3z = z + 0.5 * h * k2z, acc(y + 0.5 * h * k2y, z + 0.5 * h * k2z, f1)
        k4y, k4z = z + h * k3z, acc(y + h * k3y, z + h * k3z, f2)
        y = y + (h / 6.0) * (k1y + 2 * k2y + 2 * k3y + k4y)
        z = z + (h / 6.0) * (k1z + 2 * k2z + 2 * k3z + k4z)
    ys[n], zs[n] = y, z
    aas = a * (b * (goal[None, :] - ys) - zs) + forcing[0::2]
    for arr in (ys, zs, aas):
        arr.flags.writeable = False
    return ys, zs, aas


class DiscreteDMP:
    r"""Discrete DMP for ``n_joints`` joints, weights W of shape (n_joints, J_d).

    Parameters
    ----------
    n_joints : int
    n_kernels : int, default 15
        J_d >= 2 (the paper selects 15).
    alpha_z : float, default 25.0
    beta_z : float, optional
        default ``alpha_z / 4`` (critically damped).
    alpha_x : float, default 1.0
        Canonical decay, x(1) = exp(-alpha_x). With 1.0 the weights of a squat are about
        ten times smaller than with the common 4.0 (x(1) = 0.018) for the same fit error,
        which conditions the optimiser and translator better.

    Attributes
    ----------
    weights_ : array (n_joints, J_d)
        Fitted weights.
    y0_, g_ : array (n_joints,)
        Start and goal, rad.
    tau_ : float
        Duration, s.
    fit_rmse_ : array (n_joints,)
        Fit RMSE, rad.
    """

    def __init__(self, n_joints: int, n_kernels: int = 15, alpha_z: float = 25.0,
                 beta_z: float | None = None, alpha_x: float = 1.0):
        self.n_joints = check_n_joints(n_joints)
        self.n_kernels = check_n_kernels(n_kernels)
        self.alpha_z = check_positive("alpha_z", alpha_z)
        self.beta_z = check_positive("beta_z", self.alpha_z / 4.0 if beta_z is None else beta_z)
        self.alpha_x = check_positive("alpha_x", alpha_x)
        j = self.n_kernels
        self.centres, self.widths = _kernels(j, self.alpha_x)
        self._integrate_responses()
        self.weights_ = np.zeros((self.n_joints, j))
        self.y0_ = np.zeros(self.n_joints)
        self.g_ = np.zeros(self.n_joints)
        self.tau_ = 1.0
        self._buf = [np.empty(self.n_joints) for _ in range(4)]
        self._update_nodes()
        self.reset()

    # ------------------------------------------------------------------ responses
    def forcing_basis(self, s) -> np.ndarray:
        """Forcing of each kernel at normalised times ``s`` (n,): x psi_i / sum psi, (n, J)."""
        return _forcing_basis(s, self.centres, self.widths, self.alpha_x)

    def _integrate_responses(self) -> None:
        ys, zs, aas = _responses(self.n_kernels, self.alpha_z, self.beta_z, self.alpha_x)
        self._h = S_MAX / (ys.shape[0] - 1)
        self._n_nodes = ys.shape[0]
        self._ys, self._zs, self._as = ys, zs, aas     # (n_nodes, J + 2) each, read-only

    def _params_matrix(self, W, y0, g) -> np.ndarray:
        return np.vstack([np.asarray(y0)[None, :], np.asarray(g)[None, :], np.asarray(W).T])

    def _update_nodes(self) -> None:
        p = self._params_matrix(self.weights_, self.y0_, self.g_)
        self._ny = self._ys @ p                                  # (n_nodes, n_joints)
        self._nz = self._zs @ p
        self._na = self._as @ p
        # state at the end of the movement, where the forcing is switched off
        self._e_end = self._ny[-1] - self.g_
        self._de_end = self._nz[-1].copy()

    def _hermite(self, s: np.ndarray, ys, zs, aas, derivatives: bool):
        s = np.clip(s, 0.0, S_MAX)
        i = np.minimum((s / self._h).astype(np.int64), self._n_nodes - 2)
        u = (s - i * self._h) / self._h
        h = self._h
        u2, u3 = u * u, u * u * u
        h00, h10 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u
        h01, h11 = -2 * u3 + 3 * u2, u3 - u2
        c = [x[:, None] for x in (h00, h10, h01, h11)]
        y = c[0] * ys[i] + c[1] * h * zs[i] + c[2] * ys[i + 1] + c[3] * h * zs[i + 1]
        if not derivatives:
            return y
        z = c[0] * zs[i] + c[1] * h * aas[i] + c[2] * zs[i + 1] + c[3] * h * aas[i + 1]
        a = (1 - u)[:, None] * aas[i] + u[:, None] * aas[i + 1]
        return y, z, a

    def basis_trajectory(self, s) -> np.ndarray:
        """Responses at normalised times ``s`` (n,) of the columns [y0, g, w_0..w_{J-1}],
        shape (n, J + 2): ``y(s) = B[:, 0] y0 + B[:, 1] g + B[:, 2:] @ W.T``."""
        s = check_finite_array("s", s, ndim=(0, 1), error=ParameterError).reshape(-1)
        return self._hermite(s, self._ys, self._zs, self._as, False)

    # ------------------------------------------------------------------ parameters
    def get_weights(self) -> np.ndarray:
        """Copy of W, shape (n_joints, J_d)."""
        return self.weights_.copy()

    def set_weights(self, W) -> DiscreteDMP:
        """Set W (n_joints, J_d); returns self."""
        self.weights_ = check_finite_array("W", W, shape=(self.n_joints, self.n_kernels),
                                           error=ParameterError).copy()
        self._update_nodes()
        return self

    def params_vector(self) -> np.ndarray:
        """``[W.ravel(), y0, g]``, shape (n_joints * J_d + 2 n_joints,) (row-major W)."""
        return np.concatenate([self.weights_.ravel(), self.y0_, self.g_])

    def from_params_vector(self, v) -> DiscreteDMP:
        """Inverse of :meth:`params_vector`; returns self."""
        nj, j = self.n_joints, self.n_kernels
        v = check_finite_array("v", v, shape=(nj * j + 2 * nj,), error=ParameterError)
        self.weights_ = v[: nj * j].reshape(nj, j).copy()
        self.y0_ = v[nj * j: nj * j + nj].copy()
        self.g_ = v[nj * j + nj:].copy()
        self._update_nodes()
        return self

    # ------------------------------------------------------------------ fitting
    def fit(self, t_s, q, ridge: float = 0.0) -> DiscreteDMP:
        """Fit to one movement sampled at times ``t_s`` (n,) s, angles ``q`` (n, n_joints).

        Stores ``y0_ = q[0]``, ``g_ = q[-1]``, ``tau_ = t_s[-1] - t_s[0]`` and W by least
        squares on the DMP's own trajectory (minimum norm, optional relative ``ridge``).
        """
        t = check_finite_array("t_s", t_s, ndim=1)
        q = check_finite_array("q", q, ndim=(1, 2))
        if q.ndim == 1:
            q = q[:, None]
        if q.shape != (t.shape[0], self.n_joints):
            raise DataError(f"q must have shape ({t.shape[0]}, {self.n_joints}), got {q.shape}")
        check_samples_per_kernel(t.shape[0], self.n_kernels)
        if np.any(np.diff(t) <= 0.0):
            raise TimeAxisError("t_s must be strictly increasing",
                                fix="sort the samples and drop duplicated times")
        self.tau_ = float(t[-1] - t[0])
        s = (t - t[0]) / self.tau_
        self.y0_ = q[0].copy()
        self.g_ = q[-1].copy()
        basis = self._hermite(s, self._ys, self._zs, self._as, False)   # (n, J+2)
        target = q - np.outer(basis[:, 0], self.y0_) - np.outer(basis[:, 1], self.g_)
        self.weights_ = least_squares(basis[:, 2:], target, ridge=ridge).T.copy()
        self._update_nodes()
        pred = self._hermite(s, self._ny, self._nz, self._na, False)
        self.fit_rmse_ = np.sqrt(np.mean((q - pred) ** 2, axis=0))
        self.reset()
        return self

    # ------------------------------------------------------------------ evaluation
    def trajectory(self, n_points: int = 101, W=None, y0=None, g=None,
                   derivatives: bool = False):
        """The movement over normalised time ``linspace(0, 1, n_points)``, (n_points, n_joints).

        ``W``, ``y0``, ``g`` override the stored ones. ``derivatives=True`` returns
        ``(q, dq/ds, d2q/ds2)``; divide by tau and tau**2 for time derivatives.
        """
        n_points = int(n_points)
        if n_points < 2:
            raise ParameterError(f"n_points must be >= 2, got {n_points}")
        s = np.linspace(0.0, 1.0, n_points)
        if W is None and y0 is None and g is None:
            return self._hermite(s, self._ny, self._nz, self._na, derivatives)
        W = self.weights_ if W is None else check_finite_array(
            "W", W, shape=(self.n_joints, self.n_kernels), error=ParameterError)
        y0 = self.y0_ if y0 is None else check_finite_array(
            "y0", np.broadcast_to(y0, (self.n_joints,)), error=ParameterError)
        g = self.g_ if g is None else check_finite_array(
            "g", np.broadcast_to(g, (self.n_joints,)), error=ParameterError)
        p = self._params_matrix(W, y0, g)
        return self._hermite(s, self._ys @ p, self._zs @ p, self._as @ p, derivatives)

    def evaluate(self, s, derivatives: bool = False):
        """The movement at normalised times ``s`` (n,) in [0, 1] -> (n, n_joints) (see
        :meth:`trajectory`; values outside [0, 1] are clipped)."""
        s = check_finite_array("s", s, ndim=(0, 1), error=ParameterError).reshape(-1)
        return self._hermite(s, self._ny, self._nz, self._na, derivatives)

    def trajectory_batch(self, P_batch, n_points: int = 101) -> np.ndarray:
        """Movements of a batch of parameter vectors (:meth:`params_vector` layout).

        ``P_batch`` (B, n_joints * J_d + 2 n_joints) -> (B, n_points, n_joints).
        """
        nj, j = self.n_joints, self.n_kernels
        P = check_finite_array("P_batch", P_batch, ndim=2, error=ParameterError)
        if P.shape[1] != nj * j + 2 * nj:
            raise ParameterError(f"P_batch must have {nj * j + 2 * nj} columns, got {P.shape}")
        basis = self._hermite(np.linspace(0.0, 1.0, int(n_points)), self._ys, self._zs,
                              self._as, False)
        W = P[:, : nj * j].reshape(-1, nj, j)
        out = np.einsum("pj,bij->bpi", basis[:, 2:], W, optimize=True)
        out += basis[None, :, 0:1] * P[:, None, nj * j: nj * j + nj]
        out += basis[None, :, 1:2] * P[:, None, nj * j + nj:]
        return out

    # ------------------------------------------------------------------ online stepping
    def reset(self, y0=None, g=None, tau_s: float | None = None) -> DiscreteDMP:
        """Start a new execution at s = 0, optionally from a new start / goal / duration.

        ``y0``, ``g`` (n_joints,) rad replace the stored start and goal (the movement
        generalises linearly); ``tau_s`` the duration (temporal scaling). Returns self.
        """
        changed = False
        if y0 is not None:
            self.y0_ = check_finite_array("y0", np.broadcast_to(y0, (self.n_joints,)),
                                          error=ParameterError).copy()
            changed = True
        if g is not None:
            self.g_ = check_finite_array("g", np.broadcast_to(g, (self.n_joints,)),
                                         error=ParameterError).copy()
            changed = True
        if tau_s is not None:
            self.tau_ = check_positive("tau_s", tau_s)
        if changed:
            self._update_nodes()
        self.phase_ = 0.0
        return self

    @property
    def done(self) -> bool:
        """True once the normalised time has reached 1 (the movement's nominal end)."""
        return self.phase_ >= 1.0

    def step(self, dt: float, out: np.ndarray, tau_s: float | None = None) -> np.ndarray:
        r"""Advance the movement by ``dt`` seconds; allocation-free.

        The normalised time advances by dt / tau (``tau_s`` changes the duration from this
        step on: temporal scaling). ``out`` (3, n_joints) receives q_d, qd_d, qdd_d at the
        new time, with :math:`\dot q = y'(s)/\tau`, :math:`\ddot q = y''(s)/\tau^2`. After the
        movement (s > 1) the forcing is switched off and the output converges to g as the
        critically damped attractor does (exact solution). Returns ``out``.
        """
        if not (0.0 < dt < math.inf):
            raise ParameterError(f"dt must be finite and > 0, got {dt!r}")
        if tau_s is not None:
            if not (0.0 < tau_s < math.inf):
                raise ParameterError(f"tau_s must be finite and > 0, got {tau_s!r}")
            self.tau_ = float(tau_s)
        tau = self.tau_
        s = self.phase_ + dt / tau
        self.phase_ = s
        if s >= S_MAX:
            return self._after_end(s - S_MAX, tau, out)
        h = self._h
        i = int(s / h)
        if i > self._n_nodes - 2:
            i = self._n_nodes - 2
        u = (s - i * h) / h
        u2 = u * u
        u3 = u2 * u
        h00 = 2.0 * u3 - 3.0 * u2 + 1.0
        h10 = (u3 - 2.0 * u2 + u) * h
        h01 = -2.0 * u3 + 3.0 * u2
        h11 = (u3 - u2) * h
        b0, b1, b2, b3 = self._buf
        ny, nz, na = self._ny, self._nz, self._na
        # q = h00 y_i + h10 z_i + h01 y_i+1 + h11 z_i+1
        np.multiply(ny[i], h00, out=b0)
        np.multiply(nz[i], h10, out=b1)
        b0 += b1
        np.multiply(ny[i + 1], h01, out=b1)
        b0 += b1
        np.multiply(nz[i + 1], h11, out=b1)
        b0 += b1
        np.copyto(out[0], b0)
        # dq/ds by Hermite of (z, a); d2q/ds2 linear in a
        np.multiply(nz[i], h00, out=b2)
        np.multiply(na[i], h10, out=b1)
        b2 += b1
        np.multiply(nz[i + 1], h01, out=b1)
        b2 += b1
        np.multiply(na[i + 1], h11, out=b1)
        b2 += b1
        np.multiply(b2, 1.0 / tau, out=out[1])
        np.multiply(na[i], (1.0 - u) / (tau * tau), out=b3)
        np.multiply(na[i + 1], u / (tau * tau), out=b1)
        np.add(b3, b1, out=out[2])
        return out

    def _after_end(self, sigma: float, tau: float, out: np.ndarray) -> np.ndarray:
        # (e, e') of y - g under the homogeneous attractor, sigma after the end (in s units)
        kappa = self.alpha_z * self.beta_z
        big_e, c, sh = _transient_coefficients(self.alpha_z, kappa, sigma)
        half = 0.5 * self.alpha_z
        b0, b1, b2, b3 = self._buf
        np.multiply(self._e_end, big_e * (c + sh * half), out=b0)
        np.multiply(self._de_end, big_e * sh, out=b1)
        b0 += b1                                           # e
        np.multiply(self._de_end, big_e * (c - sh * half), out=b2)
        np.multiply(self._e_end, -big_e * sh * kappa, out=b1)
        b2 += b1                                           # e'
        np.add(b0, self.g_, out=out[0])
        np.multiply(b2, 1.0 / tau, out=out[1])
        np.multiply(b2, -self.alpha_z, out=b3)             # e'' = -alpha e' - kappa e
        np.multiply(b0, -kappa, out=b1)
        b3 += b1
        np.multiply(b3, 1.0 / (tau * tau), out=out[2])
        return out

    def rollout(self, n_steps: int, dt: float, tau_s: float | None = None,
                derivatives: bool = False):
        """Time-driven execution from s = 0: row k at t = k dt, (n_steps, n_joints) (or
        (n_steps, 3, n_joints) with ``derivatives``). ``tau_s`` defaults to the fitted
        duration; the online state (``phase_``, ``tau_``) is left untouched."""
        n_steps = int(n_steps)
        if n_steps < 1:
            raise ParameterError(f"n_steps must be >= 1, got {n_steps}")
        dt = check_positive("dt", dt)
        saved = (self.tau_, self.phase_)
        self.reset(tau_s=tau_s)
        out = np.empty((n_steps, 3, self.n_joints))
        s0 = self._hermite(np.zeros(1), self._ny, self._nz, self._na, True)
        out[0, 0], out[0, 1], out[0, 2] = s0[0][0], s0[1][0] / self.tau_, s0[2][0] / self.tau_ ** 2
        for k in range(1, n_steps):
            self.step(dt, out[k])
        self.tau_, self.phase_ = saved          # leave the online state as it was
        return out if derivatives else out[:, 0, :].copy()
