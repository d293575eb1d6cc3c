"""The simulated plant: rigid legs + exoskeleton links driven by series elastic actuators.

Model (paper eqs. dynRobot and dynSEA, Sec. III) for the joints ``q`` of a
:class:`~exohil.dynamics.Dynamics` model, of which the ``actuated`` ones carry an SEA:

.. math::
    M(q)\\ddot q + C(q, \\dot q)\\dot q + g(q) = P^T K (\\theta - P q) + \\tau_w + \\tau_x

    B\\ddot\\theta + D\\dot\\theta + K(\\theta - P q) = u

``P`` selects the actuated joints, :math:`\\tau_o = K(\\theta - P q)` is the SEA output torque.
The wearer's torque is a joint impedance around the intended motion plus a feed-forward torque,

.. math:: \\tau_w = K_h (q_h - q) + D_h (\\dot q_h - \\dot q) + \\tau_{ff},

and :math:`\\tau_x` collects other external torques (ground-reaction moments, a person holding
the robot). The simulator's interaction torque (the paper's :math:`\\tau_e`) is the impedance
part, see :mod:`exohil.sim._wearer`. Unactuated joints (the hips by default) have no SEA: they
move under the wearer's torque and the rigid-body coupling alone (the exo's hip is passive).

Departures from the paper, on purpose:

- the motor-side viscous damping ``D`` of :class:`~exohil.dynamics.SEAParams` (the paper has
  none; ``D = 0`` gives the paper's dynSEA);
- motor limits: ``|u| <= torque_limit_nm`` and a linear torque-speed envelope, the torque
  available in the direction of motion falling to zero at ``speed_limit_rad_s``.

Integration scheme (fixed step)
-------------------------------
The control period ``dt`` (1 ms at 1 kHz) is split into ``substeps`` sub-steps
``h = dt / substeps`` (default 4, h = 0.25 ms). Within one control period the configuration
dependent terms M(q), C(q, qd) and g(q) are evaluated **once**, at the predicted mid-point
``q + qd dt/2 + qdd dt^2/8``, ``qd + qdd dt/2`` (qdd of the previous period), and held
(Coriolis as the velocity-proportional force ``-C(q_mid, qd_mid) qd``); everything that is
stiff (the spring K, the rotor B, the wearer's impedance, the damping) is integrated at the
sub-step by velocity Verlet (kick-drift-kick,
second order, symplectic for the undamped spring). Because the frozen system is linear, the
sub-step is one affine map ``z <- S z`` of the stacked state ``z = [q, theta, qd, theta_d, 1]``
built once per control period, so a sub-step costs one small matrix-vector product.
The rigid-body time scale (gait, > 100 ms) is two orders of magnitude slower than ``dt``;
holding M, C, g over a period leaves a first-order error in ``dt`` in the slow part (energy
drift 2e-4 of |E| over 10 s at 1 ms, halving with ``dt``; tests/test_sim.py checks it and the
convergence against a 10x finer step).

Stability limit: the sub-step of velocity Verlet on the linearised frozen system is stable while
the spectral radius of ``S`` stays <= 1, i.e. ``h * omega < 2`` for an undamped mode
(less with damping). :attr:`Plant.h_max_s` is found by bisection on the spectral radius at the
configuration of smallest inertia in the model's joint range, with the spring, the wearer's
impedance and the dampings included (a controller's own gains are not: they act at the control
rate, outside the sub-step). :meth:`Plant.step` refuses ``dt / substeps > h_max_s``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from exohil.errors import ParameterError
from exohil.interfaces import SensorFrame

__all__ = ["Plant", "PlantState"]

try:  # numpy's gufunc behind np.linalg.inv, without its per-call Python overhead
    from numpy.linalg import _umath_linalg as _ul

    def _inv(a, out):
        _ul.inv(a, out=out, signature="d->d")
except (ImportError, AttributeError):  # pragma: no cover - other numpy versions
    def _inv(a, out):
        out[:] = np.linalg.inv(a)


@dataclass(frozen=True, eq=False)
class PlantState:
    """A copy of the true state of the plant (for tests and metrics, never for controllers).

    Attributes
    ----------
    t_s : float
        Simulated time (s).
    q, qd : array (n,)
        Joint angles (rad) and velocities (rad/s), all joints in ``Plant.joints`` order.
    theta, theta_d : array (n,)
        Rotor angles reflected to the joint (rad) and their rates; equal to ``q``, ``qd`` at
        unactuated joints (no SEA there).
    tau_spring : array (n,)
        SEA output torque K (theta - q) (N*m), 0 at unactuated joints.
    tau_e : array (n,)
        True interaction torque K_h (q_h - q) + D_h (qd_h - qd) at the end of the step (N*m).
    u : array (n,)
        Motor torque actually applied after the limits (N*m), 0 at unactuated joints.
    """

    t_s: float
    q: np.ndarray
    qd: np.ndarray
    theta: np.ndarray
    theta_d: np.ndarray
    tau_spring: np.ndarray
    tau_e: np.ndarray
    u: np.ndarray


def _as_vector(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ParameterError(f"{name} must be a scalar or have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{name} must be finite, got {a}")
    return a.copy()


class Plant:
    """The SEA-driven exoskeleton coupled to the wearer (or the wearer alone).

    Parameters
    ----------
    dynamics : exohil.dynamics.Dynamics
        Rigid-body model of legs + exo links (``n`` joints). For "no exo" pass the wearer-only
        model and ``sea=None``.
    sea : exohil.dynamics.SEAParams or None
        The actuator of every actuated joint; ``None`` means no SEA at all (``actuated`` is
        then ignored).
    actuated : sequence of str
        Joints with an SEA, a subset of ``dynamics.joints``. Default: the knees (the paper's
        experiment).
    substeps : int
        Sub-steps per control period (>= 1).
    wearer_stiffness_nm_per_rad, wearer_damping_nms_per_rad : float or array (n,)
        The wearer's joint impedance K_h, D_h (>= 0). Default 0 (no wearer).
    sensors : exohil.sim.sensors.SensorModel or None
        Turns the true state into the :class:`SensorFrame` that :meth:`step` returns; ``None``
        gives ideal sensors (no quantisation, noise or latency).
    """

    def __init__(self, dynamics, sea=None, actuated: Sequence[str] = ("knee_l", "knee_r"), *,
                 substeps: int = 4, wearer_stiffness_nm_per_rad=0.0,
                 wearer_damping_nms_per_rad=0.0, sensors=None):
        self.dynamics = dynamics
        self.joints = tuple(dynamics.joints)
        n = self.n = len(self.joints)
        if sea is None:
            actuated = ()
        actuated = tuple(actuated)
        for j in actuated:
            if j not in self.joints:
                raise ParameterError(f"actuated joint {j!r} is not a joint of the dynamics "
                                     f"model {self.joints}")
        if len(set(actuated)) != len(actuated):
            raise ParameterError(f"duplicate actuated joints {actuated}")
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ParameterError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.sea = sea
        self.actuated = actuated
        self.act_idx = np.array([self.joints.index(j) for j in actuated], dtype=int)
        na = self.na = len(actuated)
        self.substeps = int(substeps)
        self.k_h = _as_vector(wearer_stiffness_nm_per_rad, n, "wearer_stiffness_nm_per_rad")
        self.d_h = _as_vector(wearer_damping_nms_per_rad, n, "wearer_damping_nms_per_rad")
        if np.any(self.k_h < 0) or np.any(self.d_h < 0):
            raise ParameterError("the wearer's stiffness and damping must be >= 0")
        if sea is not None:
            self.K = float(sea.stiffness_nm_per_rad)
            self.B = float(sea.inertia_kgm2)
            self.D = float(sea.damping_nms_per_rad)
            self.u_max = float(sea.torque_limit_nm)
            self.w_max = float(sea.speed_limit_rad_s)
        else:
            self.K = self.B = 1.0
            self.D = 0.0
            self.u_max = self.w_max = math.inf
        self.sensors = sensors

        m = self.m = n + na
        self.nz = 2 * m + 1
        # Constant parts of the force map F z, z = [q, theta, qd, theta_d, 1] (m rows).
        self._f_const = np.zeros((m, self.nz))
        f = self._f_const
        for a, i in enumerate(self.act_idx):
            f[i, i] -= self.K
            f[i, n + a] += self.K
            f[n + a, i] += self.K
            f[n + a, n + a] -= self.K
            f[n + a, m + n + a] -= self.D
        f[np.arange(n), np.arange(n)] -= self.k_h
        f[np.arange(n), m + np.arange(n)] -= self.d_h
        self._f = self._f_const.copy()
        self._fv_const = self._f_const[:n, m:m + n].copy()
        self._minv = np.zeros((m, m))
        self._minv[np.arange(n, m), np.arange(n, m)] = 1.0 / self.B
        self._acc = np.zeros((m, self.nz))
        self._eye_m = np.eye(m)
        self._kick = np.eye(self.nz)
        self._drift = np.eye(self.nz)
        self._tmp = np.zeros((self.nz, self.nz))
        self._S = np.eye(self.nz)
        # extended state [z, qdd]: z = [q, theta, qd, theta_d, 1]; qdd of the last period
        self._zx = np.zeros(self.nz + n)
        self._z = self._zx[:self.nz]
        self._qdd = self._zx[self.nz:]
        self._z2 = np.zeros(self.nz)
        self._qv = np.zeros(2 * n)
        self._qm = self._qv[:n]
        self._vm = self._qv[n:]
        self._dt_mid = -1.0
        self._eye_v = np.zeros((m, self.nz))
        self._eye_v[:, m:2 * m] = np.eye(m)
        self._theta_src = np.arange(n)
        for a, i in enumerate(self.act_idx):
            self._theta_src[i] = n + a
        # selections as small matrix products (cheaper than np.take with out=)
        self._sel_theta = np.zeros((n, self.nz))
        self._sel_theta[np.arange(n), self._theta_src] = 1.0
        self._sel_u = np.zeros((na, n))
        self._sel_u[np.arange(na), self.act_idx] = 1.0
        # views created once (slicing per call costs as much as the arithmetic)
        self._f_cv = self._f[:n, m:m + n]
        self._f_cq = self._f[:n, -1]
        self._f_cu = self._f[n:m, -1]
        self._minv_qv = self._minv[:n, :n]
        self._kv = self._kick[m:2 * m]
        self._acc_q = self._acc[:n]
        self._thd = self._z[m + n:2 * m]
        self._M = np.zeros((n, n))
        self._C = np.zeros((n, n))
        self._g = np.zeros(n)
        self._h = -1.0
        self._u_eff = np.zeros(na)
        self._u_shape = (n,)
        # wearer / external inputs, held over a control period
        self._q_h = np.zeros(n)
        self._qd_h = np.zeros(n)
        self._drive = np.zeros(n)
        self._stance = np.zeros(2)
        self._heel = np.zeros(2, dtype=bool)
        # outputs
        self._theta_full = np.zeros(n)
        self.frame = SensorFrame.zeros(n)
        self.t_s = 0.0
        self._dt_ok = -1.0
        self.h_max_s = self._stability_limit()
        self.reset()

    # -- stability ------------------------------------------------------------------------
    def _verlet_matrix(self, minv_q: np.ndarray, h: float) -> np.ndarray:
        """The sub-step map S for a given M^-1 (n x n) and step h (linear part only)."""
        n, m, nz = self.n, self.m, self.nz
        minv = np.zeros((m, m))
        minv[:n, :n] = minv_q
        minv[n:, n:] = np.eye(self.na) / self.B
        acc = minv @ self._f_const
        kick = np.eye(nz)
        kick[m:2 * m] += 0.5 * h * acc
        drift = np.eye(nz)
        drift[:m, m:2 * m] += h * np.eye(m)
        return kick @ drift @ kick

    def _stability_limit(self) -> float:
        dyn = self.dynamics
        lo = np.asarray(getattr(dyn, "q_min", np.full(self.n, -1.0)), dtype=float)
        hi = np.asarray(getattr(dyn, "q_max", np.full(self.n, 1.0)), dtype=float)
        # configuration with the smallest inertia eigenvalue on a coarse grid of the range
        best, q_best = math.inf, 0.5 * (lo + hi)
        levels = [np.linspace(lo[i], hi[i], 3) for i in range(self.n)]
        for combo in itertools.product(*levels) if self.n <= 4 else [tuple(q_best)]:
            lam = float(np.linalg.eigvalsh(dyn.M(np.array(combo)))[0])
            if lam < best:
                best, q_best = lam, np.array(combo)
        if not best > 0:
            raise ParameterError(f"the inertia matrix is not positive definite at q={q_best}")
        minv_q = np.linalg.inv(dyn.M(q_best))
        self.q_stiffest = q_best  # where the limit was found (smallest inertia)

        def radius(h):
            s = self._verlet_matrix(minv_q, h)[:-1, :-1]
            return float(np.max(np.abs(np.linalg.eigvals(s))))

        lo_h, hi_h = 0.0, 1e-3
        while radius(hi_h) <= 1.0 + 1e-6:
            lo_h, hi_h = hi_h, hi_h * 2.0
            if hi_h > 10.0:  # nothing stiff at all
                return math.inf
        for _ in range(40):
            mid = 0.5 * (lo_h + hi_h)
            if radius(mid) <= 1.0 + 1e-6:
                lo_h = mid
            else:
                hi_h = mid
        return lo_h

    def check_dt(self, dt: float) -> float:
        """Validate a control period: finite, > 0 and ``dt / substeps <= h_max_s``."""
        if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
            raise ParameterError(f"dt must be a finite number > 0 (s), got {dt!r}")
        h = dt / self.substeps
        if h > self.h_max_s:
            raise ParameterError(
                f"dt = {dt:.6g} s with {self.substeps} substeps gives a sub-step of {h:.4g} s, "
                f"above the stable limit h_max = {self.h_max_s:.4g} s of this plant "
                f"(velocity Verlet, spring K={self.K:g} N*m/rad, rotor B={self.B:g} kg*m^2). "
                f"Fix: use dt <= {self.substeps * self.h_max_s:.4g} s or more substeps "
                f"(>= {math.ceil(dt / self.h_max_s)}).")
        return float(dt)

    # -- state ----------------------------------------------------------------------------
    def reset(self, seed=None, q0=None, qd0=None, theta0=None, theta_d0=None,
              stance0=None) -> SensorFrame:
        """Reset to ``q0`` (default 0), at rest, springs relaxed unless ``theta0`` is given.

        ``seed`` seeds the sensor model's noise; ``stance0`` (2,) is the initial strain-gauge
        loading (default unloaded). Returns the first sensor frame.
        """
        n, na, m = self.n, self.na, self.m
        q = np.zeros(n) if q0 is None else _as_vector(q0, n, "q0")
        qd = np.zeros(n) if qd0 is None else _as_vector(qd0, n, "qd0")
        th = q[self.act_idx].copy() if theta0 is None else _as_vector(theta0, na, "theta0")
        thd = (qd[self.act_idx].copy() if theta_d0 is None
               else _as_vector(theta_d0, na, "theta_d0"))
        z = self._z
        z[:n] = q
        z[n:m] = th
        z[m:m + n] = qd
        z[m + n:2 * m] = thd
        z[-1] = 1.0
        self.t_s = 0.0
        self._f_cu[:] = 0.0
        self._q_h = q.copy()
        self._qd_h = qd.copy()
        self._drive = self.k_h * q + self.d_h * qd
        self._stance = (np.zeros(2) if stance0 is None
                        else np.clip(np.asarray(stance0, dtype=float).reshape(2), 0.0, 1.0))
        self._heel = np.zeros(2, dtype=bool)
        self._qdd.fill(0.0)
        self._update_outputs()
        if self.sensors is not None:
            self.sensors.reset(self, seed=seed)
        return self._read()

    def set_wearer_input(self, q_h, qd_h, tau_x, stance=None, heel_strike=None) -> None:
        """Hold the wearer's intent ``q_h, qd_h`` (n,) and external torque ``tau_x`` (n,)
        (feed-forward + any other external torque, N*m) over the next :meth:`step`.

        ``stance`` (2,) in [0, 1] and ``heel_strike`` (2,) bool feed the strain-gauge model.
        Unchecked (hot path). Copies its inputs; see :meth:`set_drive` for the faster form.
        """
        self._q_h = np.array(q_h, dtype=float)
        self._qd_h = np.array(qd_h, dtype=float)
        drive = self.k_h * self._q_h + self.d_h * self._qd_h + tau_x
        self._drive = drive
        if stance is not None:
            self._stance = np.array(stance, dtype=float)
        if heel_strike is not None:
            self._heel = np.array(heel_strike, dtype=bool)

    def set_drive(self, drive, q_h, qd_h, stance, heel_strike) -> None:
        """Hot-path form of :meth:`set_wearer_input`: ``drive = K_h q_h + D_h qd_h + tau_x``
        precomputed by the caller. Stores references (no copy): do not modify the arrays
        before the next :meth:`step` has run."""
        self._drive = drive
        self._q_h = q_h
        self._qd_h = qd_h
        self._stance = stance
        self._heel = heel_strike

    def _update_outputs(self) -> None:
        """Refresh the full-length rotor angle (theta = q at joints without an SEA)."""
        np.dot(self._sel_theta, self._z, out=self._theta_full)

    @property
    def tau_spring(self) -> np.ndarray:
        """True SEA torque K (theta - q) (N*m), shape (n,), 0 without an SEA."""
        n = self.n
        z = self._z
        out = np.zeros(n)
        if self.na:
            out[self.act_idx] = self.K * (z[n:self.m] - z[:n][self.act_idx])
        return out

    @property
    def state(self) -> PlantState:
        """The true state (copies). For tests and metrics only: controllers see sensors."""
        n, m = self.n, self.m
        z = self._z
        theta_d = np.take(z, self._theta_src + m)
        return PlantState(self.t_s, z[:n].copy(), z[m:m + n].copy(), self._theta_full.copy(),
                          theta_d, self.tau_spring, self.tau_e, self.u_applied)

    # hot-path views of the true state (no copies; do not write)
    @property
    def q(self) -> np.ndarray:
        return self._z[:self.n]

    @property
    def qd(self) -> np.ndarray:
        return self._z[self.m:self.m + self.n]

    @property
    def theta(self) -> np.ndarray:
        """True rotor angles, theta = q where no SEA (rad), shape (n,)."""
        np.dot(self._sel_theta, self._z, out=self._theta_full)
        return self._theta_full

    @property
    def tau_e(self) -> np.ndarray:
        """True interaction torque K_h (q_h - q) + D_h (qd_h - qd) now (N*m), shape (n,)."""
        n, m = self.n, self.m
        z = self._z
        return self.k_h * (self._q_h - z[:n]) + self.d_h * (self._qd_h - z[m:m + n])

    @property
    def u_applied(self) -> np.ndarray:
        """Motor torque applied in the last period after the limits (N*m), shape (n,)."""
        out = np.zeros(self.n)
        if self.na:
            out[self.act_idx] = self._f_cu
        return out

    @property
    def u_actuated(self) -> np.ndarray:
        """The same for the actuated joints only, shape (na,) (a view: copy what you keep)."""
        return self._f_cu

    def energy(self) -> float:
        """Rigid-body + spring + rotor kinetic energy (J) of the true state."""
        n, m = self.n, self.m
        z = self._z
        e = float(self.dynamics.energy(z[:n], z[m:m + n]))
        if self.na:
            th, thd = z[n:m], z[m + n:2 * m]
            dq = th - z[:n][self.act_idx]
            e += 0.5 * self.K * float(dq @ dq) + 0.5 * self.B * float(thd @ thd)
        return e

    # -- stepping -------------------------------------------------------------------------
    def step(self, u, dt: float) -> SensorFrame:
        """Advance one control period with motor torques ``u`` held (zero-order hold).

        Parameters
        ----------
        u : array (n,)
            Motor torque command (N*m at the joint) for every joint in ``joints`` order;
            entries at unactuated joints are ignored. NaN/inf is refused
            (:class:`~exohil.errors.ParameterError`) before anything is integrated.
        dt : float
            Control period (s); refused above ``substeps * h_max_s``.

        Returns
        -------
        SensorFrame
            The sensor reading at the end of the step (the same object every call).
        """
        if dt != self._dt_ok:
            self._dt_ok = self.check_dt(dt)
        if not isinstance(u, np.ndarray):
            u = np.asarray(u, dtype=float)
        if u.shape != self._u_shape:
            raise ParameterError(f"motor command must have shape ({self.n},) for joints "
                                 f"{self.joints}, got {u.shape}")
        if not math.isfinite(np.dot(u, u)):  # NaN and inf both propagate into u.u
            raise ParameterError(
                f"motor command contains NaN or inf: {np.asarray(u)!r}; the plant refuses "
                "to integrate it (the state is unchanged)")
        z = self._z
        dyn = self.dynamics
        # rigid-body terms at the predicted mid-point of the period:
        # qm = q + qd dt/2 + qdd dt^2/8, vm = qd + qdd dt/2 (qdd of the previous period)
        if dt != self._dt_mid:
            self._set_mid(dt)
        np.dot(self._pmid, self._zx, out=self._qv)
        qm = self._qm
        dyn.M(qm, out=self._M)
        dyn.C(qm, self._vm, out=self._C)
        dyn.g(qm, out=self._g)
        _inv(self._M, self._minv_qv)
        # Coriolis as a velocity-proportional force inside the period: -C(q_mid, qd_mid) qd
        np.subtract(self._fv_const, self._C, out=self._f_cv)
        # constant column: drive - g, drive = K_h q_h + D_h qd_h + tau_x
        np.subtract(self._drive, self._g, out=self._f_cq)
        # motor limits: saturation and a linear torque-speed envelope (in the force column)
        if self.na:
            ue = self._u_eff
            np.dot(self._sel_u, u, out=ue)
            uc = self._f_cu
            np.minimum(ue, self.u_max, out=uc)
            np.maximum(uc, -self.u_max, out=uc)
            thd = self._thd
            w_max, u_max = self.w_max, self.u_max
            for a in range(self.na):
                ua = uc[a]
                wa = thd[a]
                if ua * wa > 0.0:
                    # the envelope is a limit: |u| <= u_max (1 - |theta_dot| / w_max) in the
                    # direction of motion; a command inside it is delivered unchanged
                    lim = u_max * max(0.0, 1.0 - abs(wa) / w_max)
                    if abs(ua) > lim:
                        uc[a] = math.copysign(lim, ua)
        # sub-step map S = kick . drift . kick (velocity Verlet on the frozen linear system)
        h = dt / self.substeps
        if h != self._h:
            self._h = h
            self._drift[:self.m, self.m:2 * self.m] = self._eye_m * h
        acc = self._acc
        np.dot(self._minv, self._f, out=acc)
        kv = self._kv
        np.multiply(acc, 0.5 * h, out=kv)
        kv += self._eye_v
        tmp = self._tmp
        S = self._S
        np.dot(self._drift, self._kick, out=tmp)
        np.dot(self._kick, tmp, out=S)
        z2 = self._z2
        k = self.substeps
        if k == 4:
            np.dot(S, S, out=tmp)
            np.dot(tmp, z, out=z2)
            np.dot(tmp, z2, out=z)
        else:
            for _ in range(k >> 1):
                np.dot(S, z, out=z2)
                np.dot(S, z2, out=z)
            if k & 1:
                np.dot(S, z, out=z2)
                z[:] = z2
        # acceleration at the end of the period, for the next mid-point prediction
        np.dot(self._acc_q, z, out=self._qdd)
        self.t_s += dt
        if self.sensors is not None:
            return self.sensors.read(self)
        return self._read()

    def _set_mid(self, dt: float) -> None:
        n, m, nz = self.n, self.m, self.nz
        p = np.zeros((2 * n, nz + n))
        p[np.arange(n), np.arange(n)] = 1.0
        p[np.arange(n), m + np.arange(n)] = 0.5 * dt
        p[np.arange(n), nz + np.arange(n)] = 0.125 * dt * dt
        p[n + np.arange(n), m + np.arange(n)] = 1.0
        p[n + np.arange(n), nz + np.arange(n)] = 0.5 * dt
        self._pmid = p
        self._dt_mid = dt

    def _read(self) -> SensorFrame:
        if self.sensors is not None:
            return self.sensors.read(self)
        np.dot(self._sel_theta, self._z, out=self._theta_full)
        f = self.frame
        f.t_s = self.t_s
        f.q[:] = self.q
        f.theta[:] = self._theta_full
        f.tau_spring[:] = self.tau_spring
        f.stance[:] = self._stance
        f.heel_strike[:] = self._heel
        return f
