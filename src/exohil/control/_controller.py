"""Variable impedance controller with DOB and singular-perturbation SEA control, plus the
safety layer (paper section VII; eqs. controlSection3, uf, slow_controller, vectorz, model2).

One tick of :meth:`ImpedanceController.step` (all in preallocated buffers, no clock):

1. safety checks of the frame (valid flag, finite values, advancing timestamp, ``dt``);
2. estimators: :class:`~exohil.control.KinematicKalman` on the joint encoder (angle,
   velocity, acceleration) and on the spring deflection ``tau_spring / K`` (its rate is
   ``theta_dot - q_dot`` of eq. uf); the DOB (eqs. dob_realization, dob_gain);
3. the weight ``w(s)`` from the last calibrated score, low-passed;
4. the reference ``q_d, qd_d, qdd_d`` (analytic derivatives) from a :class:`Reference`;
5. the control law of the active mode, the fast term, the joint-limit wall;
6. bumpless transfer (decaying offset) after a mode/reference change or a fault;
7. output guard: finite and within the torque limit, whatever happened above.
"""

from __future__ import annotations

import math

import numpy as np

from exohil.control._filters import FilteredDerivative, KinematicKalman
from exohil.control._observer import DisturbanceObserver
from exohil.control._params import MODES, ControllerParams, SEASpec, sea_spec
from exohil.control._references import ConstantReference, CycleReference, Reference
from exohil.control._weighting import weight_scalar
from exohil.dynamics import Dynamics
from exohil.errors import ParameterError, SafetyFault
from exohil.runtime.interfaces import Controller, SensorFrame
from exohil.units import resolution_rad

# Fault bits (``ImpedanceController.fault``), latched until ``clear_faults()``.
FAULT_INVALID = 1        # frame.valid False, non-finite sensor values or bad dt
FAULT_STALE = 2          # timestamp did not advance for stale_timeout_s
FAULT_JOINT = 4          # joint angle beyond the range + margin
FAULT_SPEED = 8          # estimated joint speed beyond the limit
FAULT_OUTPUT = 16        # the law produced a non-finite torque
FAULT_REFERENCE = 32     # the reference produced non-finite values
FAULT_NAMES = {FAULT_INVALID: "invalid_frame", FAULT_STALE: "stale_sensor",
               FAULT_JOINT: "joint_limit", FAULT_SPEED: "speed_limit",
               FAULT_OUTPUT: "nonfinite_output", FAULT_REFERENCE: "nonfinite_reference"}

_MODE_CODE = {m: i for i, m in enumerate(MODES)}
_TRANSPARENT = 0
_FIXED = 3


def fault_names(code: int) -> list[str]:
    """Names of the fault bits set in ``code``."""
    return [name for bit, name in FAULT_NAMES.items() if code & bit]


def check_mode(mode: str) -> str:
    """Return ``mode`` if it is one of :data:`MODES`, else raise ParameterError."""
    if mode not in _MODE_CODE:
        raise ParameterError(f"unknown control mode {mode!r}; use one of {', '.join(MODES)}")
    return mode


class ImpedanceController(Controller):
    """The paper's controller ``u = u_f + u_s`` with modes, DOB and safety layer.

    Impedance modes (normative, optimised, fixed_impedance):

    .. math::
        z &= \\dot q - \\dot q_r,\\quad
        \\dot q_r = \\dot q_d - C_d^{-1}K_d(q - q_d) + \\frac{1}{w(s)} C_d^{-1}\\hat\\tau_e
        \\quad\\text{(eq. vectorz)}\\\\
        \\ddot q_r &= \\ddot q_d - C_d^{-1}K_d(\\dot q - \\dot q_d)
        + \\frac{d}{dt}\\Big[\\frac{1}{w} C_d^{-1}\\hat\\tau_e\\Big]\\\\
        u_s &= -K_z(t) z - \\hat\\tau_e - k_g\\,\\mathrm{sat}(z/\\phi_z) + (M + B)\\ddot q_r
        + C\\dot q_r + g \\quad\\text{(eq. slow\\_controller)}\\\\
        u_f &= -K_v(\\dot\\theta - \\dot q) \\quad\\text{(eq. uf)},\\qquad u = u_f + u_s
        \\quad\\text{(eq. controlSection3)}

    ``qd, qdd`` are Kalman estimates (predicted over ``latency_s`` when set), ``d/dt[...]``
    a filtered derivative (time constant ``deriv_T_s``; dropped when ``qdd_r_rate_term`` is
    False), ``1/w`` uses the floored ``w``; ``C_d, K_d, K_z, K_v, B`` diagonal. Options:
    ``+ D theta_dot`` (``motor_damping``) and ``u_f`` relative to ``c d/dt(u_s)/K``
    (``uf_rate_ff``) or on its high-passed rate (``uf_highpass_rad_s``), see
    :class:`ControllerParams`.

    Transparent mode (zero impedance; not an equation of the paper, which only names it):

    .. math:: u_s = g(q) + C(q, \\dot q)\\dot q + k_t\\hat\\tau_e
              + a_{ff}(M + B)\\hat{\\ddot q}

    so the quasi-steady-state system (eq. substitute_SP4sec) becomes
    ``(M + B) qdd = (1 + k_t) tau_e`` (for ``a_ff = 0``): the inertia the wearer feels is
    divided by ``1 + k_t`` and gravity/Coriolis are compensated.

    Parameters
    ----------
    dynamics : Dynamics
    sea : SEA parameters (see :func:`exohil.control.sea_spec`)
    params : ControllerParams
    reference : Reference, optional
        Needed by the impedance modes; transparent mode ignores it.
    mode : str
        One of :data:`MODES`.
    dt : float
        Nominal tick (s) for the estimators' gains (another ``dt`` is accepted per tick).
    actuated : sequence of str, optional
        Joints with an SEA (default all); see :func:`build_controller`.

    Attributes (updated in place every tick; read them for logging)
    ----------
    tau_hat, z, q_hat, qd_hat : array (n,)
    q_d, qd_d, qdd_d : array (n,) (views of the reference buffer)
    w : float
    fault : int (bit mask, see :func:`fault_names`)
    active_mode : str
    n_saturated : int
        Ticks on which the torque limit clipped the command.
    """

    def __init__(self, dynamics: Dynamics, sea=None, params: ControllerParams | None = None,
                 reference: Reference | None = None, mode: str = "normative",
                 dt: float = 1e-3, actuated=None):
        if not isinstance(dynamics, Dynamics):
            raise ParameterError(f"dynamics must be an exohil.dynamics.Dynamics, got "
                                 f"{type(dynamics).__name__}")
        p = ControllerParams() if params is None else params
        if not isinstance(p, ControllerParams):
            raise ParameterError("params must be a ControllerParams")
        if not (math.isfinite(dt) and 0 < dt <= 0.05):
            raise ParameterError(f"dt must be in (0, 0.05] s, got {dt}")
        self.dyn = dynamics
        self.n = n = dynamics.n
        self.params = p
        self.sea: SEASpec = sea_spec(sea, n)
        self.Cd = p.diag("C_d", n)
        self.Kd = p.diag("K_d", n)
        self.Kz = p.diag("K_z", n)
        self.Kv = p.kv_vector(self.sea)
        self.lam = self.Kd / self.Cd
        if actuated is None:
            act = np.ones(n, dtype=bool)
        else:
            names = tuple(actuated)
            bad = [j for j in names if j not in dynamics.joints]
            if bad or not names:
                raise ParameterError(f"actuated joints {bad or names} not in the model's "
                                     f"joints {dynamics.joints}")
            act = np.array([j in names for j in dynamics.joints])
        self.actuated = tuple(j for j, a in zip(dynamics.joints, act, strict=True) if a)
        self._all_act = bool(act.all())
        self._act = act.astype(float)
        self._pas = 1.0 - self._act
        self._inv_w_nom = 1.0 / p.weight.w_nominal
        self._w_dm = (p.weight.w_nominal if p.w_min_derivative is None
                      else float(p.w_min_derivative))
        self.Bv = self.sea.B.copy()
        s = p.safety
        self.umax = (self.sea.torque_limit.copy() if s.torque_limit is None
                     else np.full(n, float(s.torque_limit)))
        self.qd_limit = float(np.min(self.sea.speed_limit) * s.speed_limit_factor
                              if s.speed_limit is None else s.speed_limit)
        self.q_min = np.broadcast_to(np.asarray(dynamics.q_min, float), (n,)).copy()
        self.q_max = np.broadcast_to(np.asarray(dynamics.q_max, float), (n,)).copy()
        self._q_lo = self.q_min - s.joint_margin_rad
        self._q_hi = self.q_max + s.joint_margin_rad
        # estimators
        # one Kalman bank, channels: [q for the law | q for the DOB | spring deflection]
        res_q = resolution_rad(p.encoder_lines)
        psd_dob = p.jerk_psd if p.dob_jerk_psd is None else p.dob_jerk_psd
        self.kf = KinematicKalman(
            3 * n, dt,
            resolution_rad=np.repeat([res_q, res_q, p.deflection_resolution_rad], n),
            jerk_psd=np.repeat([p.jerk_psd, psd_dob, p.deflection_jerk_psd], n))
        self._meas = np.zeros(3 * n)
        X = self.kf._X
        self.q_hat, self.qd_hat, self.qdd_hat = X[0, :n], X[1, :n], X[2, :n]
        self._q_dob, self._qd_dob = X[0, n:2 * n], X[1, n:2 * n]
        self._defl_hat, self._defl_rate = X[0, 2 * n:], X[1, 2 * n:]
        # the law's angle/velocity, predicted over the known latency
        self._L = float(p.latency_s)
        self._ql = np.zeros(n) if self._L > 0 else self.q_hat
        self._vl = np.zeros(n) if self._L > 0 else self.qd_hat
        self.dob = DisturbanceObserver(dynamics, beta=p.beta, gain=p.dob_gain)
        self.dm = FilteredDerivative(n, p.deriv_T_s)
        self.du = FilteredDerivative(n, p.uf_rate_T_s)     # d/dt (u_s / K) for eq. uf
        self._K_inv = 1.0 / self.sea.K
        # buffers
        self._ref = np.zeros((3, n))
        self.q_d, self.qd_d, self.qdd_d = self._ref[0], self._ref[1], self._ref[2]
        self.z = np.zeros(n)
        self.qd_r = np.zeros(n)
        self.qdd_r = np.zeros(n)
        self._m = np.zeros(n)
        self._u = np.zeros(n)
        self._u_last = np.zeros(n)
        self._u_off = np.zeros(n)
        self._t1 = np.zeros(n)
        self._dd_lp = np.zeros(n)   # low-passed deflection rate (uf_highpass_rad_s)
        self._hp_dt = -1.0
        self._hp_a = 0.0
        self._t2 = np.zeros(n)
        self._defl = np.zeros(n)
        self._b1 = np.zeros(n, dtype=bool)
        self._MB = np.zeros((n, n))
        self._MB_diag = self._MB.reshape(-1)[:: n + 1]      # writable view of the diagonal
        self._ones = np.ones(n)
        self._mones = -np.ones(n)
        self._ones3 = np.ones(3 * n)
        self.tau_hat = self.dob.tau_hat
        # state
        self.reference = reference
        self._req_mode = _MODE_CODE[check_mode(mode)]
        self._check_reference(self._req_mode, reference)
        self._active = self._req_mode
        self.fault = 0
        self.n_saturated = 0
        self.score_raw = 0.0
        self.w = p.weight.w_nominal
        self._pending = True
        self._ramp_t = 0.0
        self._t_last = -math.inf
        self._stale_t = 0.0
        self._started = False
        self._w_dt = -1.0
        self._w_a = 1.0

    # ------------------------------------------------------------------ configuration
    def _check_reference(self, mode: int, ref) -> None:
        if mode != _TRANSPARENT and ref is None:
            raise ParameterError(f"mode {MODES[mode]!r} needs a reference (q_d source): "
                                 "pass reference=(a Reference, a posture or a mean cycle)")
        if ref is not None:
            if not (hasattr(ref, "evaluate") and hasattr(ref, "reset")):
                raise ParameterError("reference must have reset(frame) and "
                                     "evaluate(frame, dt, out)")
            if getattr(ref, "n", self.n) != self.n:
                raise ParameterError(f"reference has {ref.n} joints, the dynamics {self.n}")

    @property
    def mode(self) -> str:
        """The requested mode."""
        return MODES[self._req_mode]

    @property
    def active_mode(self) -> str:
        """The mode actually running (transparent while a fault is latched)."""
        return MODES[self._active]

    def set_mode(self, mode: str) -> None:
        """Switch mode; the torque is blended over ``switch_s`` (bumpless)."""
        code = _MODE_CODE[check_mode(mode)]
        self._check_reference(code, self.reference)
        if code != self._req_mode:
            self._req_mode = code
            if not self.fault:
                self._active = code
                self._pending = True

    def set_reference(self, reference: Reference, frame: SensorFrame | None = None) -> None:
        """Swap the trajectory source (e.g. new DMP weights); bumpless over ``switch_s``.

        ``frame`` (optional) is passed to ``reference.reset``.
        """
        self._check_reference(self._req_mode, reference)
        if frame is not None:
            reference.reset(frame)
        self.reference = reference
        self._pending = True

    def set_score(self, s_raw: float) -> None:
        """The detector's latest raw anomaly score (mapped by ``params.score_scaling``)."""
        self.score_raw = float(s_raw)

    def clear_faults(self) -> None:
        """Unlatch faults and return to the requested mode (bumpless)."""
        self.fault = 0
        self._stale_t = 0.0
        if self._active != self._req_mode:
            self._active = self._req_mode
            self._pending = True

    def raise_if_faulted(self) -> None:
        """Outside the loop: raise :class:`SafetyFault` if a fault is latched."""
        if self.fault:
            raise SafetyFault(f"controller faulted: {', '.join(fault_names(self.fault))}; "
                              "it fell back to transparent mode")

    # ------------------------------------------------------------------ loop
    def reset(self, frame: SensorFrame) -> None:
        """Initialise the estimators from ``frame``; the torque ramps in from 0."""
        q = np.asarray(frame.q, dtype=float)
        ok = bool(np.all(np.isfinite(q)) and np.all(np.isfinite(frame.tau_spring)))
        q0 = q if ok else np.zeros(self.n)
        if ok:
            np.multiply(frame.tau_spring, self._K_inv, out=self._defl)
        else:
            self._defl[:] = 0.0
        m = self._meas
        m[: self.n] = q0
        m[self.n: 2 * self.n] = q0
        m[2 * self.n:] = self._defl
        self.kf.reset(m)
        self.dob.reset(q0, self.qd_hat)
        self.dm.reset(np.zeros(self.n))
        self.du.reset(np.zeros(self.n))
        self._du_started = False
        self._dd_lp[:] = 0.0
        if self.reference is not None:
            self.reference.reset(frame)
        self.w = (self.params.fixed_w if self._req_mode == _FIXED
                  else weight_scalar(self.params.score_scaling.apply_scalar(self.score_raw),
                                     self.params.weight))
        self._u_last[:] = 0.0
        self._pending = True
        self._ramp_t = 0.0
        self._t_last = frame.t_s if math.isfinite(frame.t_s) else -math.inf
        self._stale_t = 0.0
        self._started = True

    def _fault(self, bit: int) -> None:
        if not self.fault & bit:
            self.fault |= bit
            if self._active != _TRANSPARENT:
                self._active = _TRANSPARENT
                self._pending = True

    def _hold(self, out: np.ndarray, dt: float, decay: bool) -> np.ndarray:
        # no usable measurement: keep (or decay towards 0) the last command
        if decay:
            f = math.exp(-dt / self.params.safety.off_tau_s) if (
                dt == dt and 0 < dt < 1.0 and self.params.safety.off_tau_s > 0) else 0.0
            self._u_last *= f
        out[:] = self._u_last
        return out

    def step(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray:
        """Motor torques (n,) into ``out``; always finite and within the torque limit."""
        if not self._started:
            self.reset(frame)
        # ---- 1. frame checks
        if not (dt == dt and 0.0 < dt < 1.0):
            self._fault(FAULT_INVALID)
            return self._hold(out, 0.0, True)
        t_s = frame.t_s
        if not (t_s == t_s and abs(t_s) < 1e12):
            self._fault(FAULT_INVALID)
            return self._hold(out, dt, True)
        if t_s <= self._t_last:
            self._stale_t += dt
            if self._stale_t > self.params.safety.stale_timeout_s:
                self._fault(FAULT_STALE)
                return self._hold(out, dt, True)
            return self._hold(out, dt, False)
        self._stale_t = 0.0
        q, tau_s = frame.q, frame.tau_spring
        if q.shape != self._ones.shape or tau_s.shape != q.shape or frame.theta.shape != q.shape:
            self._fault(FAULT_INVALID)
            return self._hold(out, dt, True)
        # dot products with ones: NaN/inf/overflow propagate; no reduction buffers
        chk = (np.dot(self._ones, q) + np.dot(self._ones, tau_s)
               + np.dot(self._ones, frame.theta))
        if not frame.valid or not (chk - chk == 0.0):
            self._fault(FAULT_INVALID)
            return self._hold(out, dt, True)
        self._t_last = t_s
        p = self.params
        t1, t2 = self._t1, self._t2
        # ---- 2. estimators
        n = self.n
        meas = self._meas
        meas[:n] = q
        meas[n:2 * n] = q
        np.multiply(tau_s, self._K_inv, out=meas[2 * n:])
        self.kf.step(meas, dt)
        dd = self._defl_rate                                    # dd = theta_dot - q_dot
        if self._L > 0:
            L = self._L
            np.multiply(self.qdd_hat, L, out=t1)
            np.add(self.qd_hat, t1, out=self._vl)
            t1 *= 0.5 * L
            t1 += self.qd_hat
            t1 *= L
            np.add(self.q_hat, t1, out=self._ql)
        qh, vh = self._ql, self._vl
        # ---- safety: speed and range (on the estimates)
        np.abs(vh, out=t1)
        if np.count_nonzero(np.greater(t1, self.qd_limit, out=self._b1)):
            self._fault(FAULT_SPEED)
        if np.count_nonzero(np.less(qh, self._q_lo, out=self._b1)) or np.count_nonzero(
                np.greater(qh, self._q_hi, out=self._b1)):
            self._fault(FAULT_JOINT)
        tau_hat = self.dob.step(self._q_dob, self._qd_dob, tau_s, dt)
        M, C, g = self.dob._M, self.dob._C, self.dob._g
        # ---- 3. weight
        if dt != self._w_dt:
            self._w_dt = dt
            self._w_a = 1.0 - math.exp(-dt / p.w_tau_s) if p.w_tau_s > 0 else 1.0
        if self._req_mode == _FIXED:
            w_t = p.fixed_w
        else:
            w_t = weight_scalar(p.score_scaling.apply_scalar(self.score_raw), p.weight)
        self.w += self._w_a * (w_t - self.w)
        w = self.w if self.w > p.weight.w_floor else p.weight.w_floor
        # ---- 4. reference
        ref = self._ref
        if self.reference is not None:
            try:
                self.reference.evaluate(frame, dt, ref)
                chk = np.dot(self._ones3, ref.reshape(-1))
            except (ValueError, ArithmeticError):   # a generator refusing its input
                chk = math.nan
            if not (chk - chk == 0.0):
                self._fault(FAULT_REFERENCE)
                ref[0] = qh
                ref[1:] = 0.0
        else:
            ref[0] = qh
            ref[1:] = 0.0
        # ---- 5. impedance vector and reference velocity/acceleration (eq. vectorz)
        m = self._m
        np.divide(tau_hat, self.Cd, out=m)
        wd = w if w > self._w_dm else self._w_dm
        m *= 1.0 / wd
        dm = self.dm.step(m, dt)             # d/dt [tau_hat / (max(w, w_min_derivative) C_d)]
        m *= wd / w
        qd_r, qdd_r, z, u = self.qd_r, self.qdd_r, self.z, self._u
        np.subtract(qh, self.q_d, out=t1)
        t1 *= self.lam
        np.subtract(self.qd_d, t1, out=qd_r)
        qd_r += m
        np.subtract(vh, self.qd_d, out=t1)
        t1 *= self.lam
        np.subtract(self.qdd_d, t1, out=qdd_r)
        if p.qdd_r_rate_term:
            qdd_r += dm
        if not self._all_act:
            # unactuated joints (no SEA): follow their measured motion, z = 0 there, so the
            # coupling terms of the actuated rows use the actual motion
            qd_r *= self._act
            np.multiply(vh, self._pas, out=t1)
            qd_r += t1
            qdd_r *= self._act
            np.multiply(self.qdd_hat, self._pas, out=t1)
            qdd_r += t1
        np.subtract(vh, qd_r, out=z)
        MB = self._MB
        if self._active != _TRANSPARENT:
            # eq. slow_controller
            np.multiply(self.Kz, z, out=u)
            if p.scale_K_z_with_w:
                u *= w * self._inv_w_nom
            u += tau_hat
            np.negative(u, out=u)
            if p.k_g > 0:
                if p.phi_z > 0:
                    np.multiply(z, 1.0 / p.phi_z, out=t1)
                    np.minimum(t1, self._ones, out=t1)
                    np.maximum(t1, self._mones, out=t1)
                else:
                    np.sign(z, out=t1)
                t1 *= p.k_g
                u -= t1
            MB[...] = M
            self._MB_diag += self.Bv
            np.dot(MB, qdd_r, out=t1)
            u += t1
            np.dot(C, qd_r, out=t1)
            u += t1
            u += g
        else:
            np.dot(C, vh, out=u)
            u += g
            np.multiply(tau_hat, p.transparent_gain, out=t1)
            u += t1
            if p.transparent_accel_ff > 0:
                MB[...] = M
                self._MB_diag += self.Bv
                np.dot(MB, self.qdd_hat, out=t1)
                t1 *= p.transparent_accel_ff
                u += t1
        # eq. uf: fast term on the spring-deflection rate (relative to the slow manifold's
        # rate d/dt(u_s)/K when uf_rate_ff)
        if p.uf_rate_ff:
            np.multiply(u, self._K_inv, out=t2)
            if not self._du_started:
                self.du.reset(t2)
                self._du_started = True
            r = self.du.step(t2, dt)
            np.multiply(r, p.uf_rate_ff, out=t1)
            np.subtract(dd, t1, out=t1)
            t1 *= self.Kv
        elif p.uf_highpass_rad_s > 0:
            # eq. uf on the high-passed deflection rate (departure): dd - LP(dd)
            if dt != self._hp_dt:
                self._hp_dt = dt
                self._hp_a = 1.0 - math.exp(-dt * p.uf_highpass_rad_s)
            np.subtract(dd, self._dd_lp, out=t1)
            t1 *= self._hp_a
            self._dd_lp += t1
            np.subtract(dd, self._dd_lp, out=t1)
            t1 *= self.Kv
        else:
            np.multiply(self.Kv, dd, out=t1)
        u -= t1
        if p.motor_damping > 0:
            np.add(vh, dd, out=t1)           # theta_dot estimate
            t1 *= p.motor_damping
            u += t1
        # joint-limit wall (all modes)
        s = p.safety
        if (s.wall_stiffness > 0 or s.wall_damping > 0) and (
                np.count_nonzero(np.greater(qh, self.q_max, out=self._b1))
                or np.count_nonzero(np.less(qh, self.q_min, out=self._b1))):
            np.subtract(qh, self.q_max, out=t1)
            np.maximum(t1, 0.0, out=t1)
            np.subtract(qh, self.q_min, out=t2)
            np.minimum(t2, 0.0, out=t2)
            t1 += t2
            np.not_equal(t1, 0.0, out=self._b1)
            np.multiply(vh, self._b1, out=t2)     # damping only while beyond the range
            t1 *= s.wall_stiffness
            t2 *= s.wall_damping
            t1 += t2
            u -= t1
        if not self._all_act:
            u *= self._act                   # no torque on joints without an SEA
        # ---- 6. bumpless transfer
        if self._pending:
            np.subtract(self._u_last, u, out=self._u_off)
            self._ramp_t = 0.0
            self._pending = False
        if self._ramp_t < p.switch_s:
            x = self._ramp_t / p.switch_s
            self._ramp_t += dt
            np.multiply(self._u_off, 1.0 - x * x * (3.0 - 2.0 * x), out=t1)
            u += t1
        # ---- 7. output guard
        chk = np.dot(self._ones, u)
        if not (chk - chk == 0.0):
            self._fault(FAULT_OUTPUT)
            return self._hold(out, dt, True)
        np.abs(u, out=t1)
        if np.count_nonzero(np.greater(t1, self.umax, out=self._b1)):
            self.n_saturated += 1
            np.negative(self.umax, out=t2)
            np.minimum(u, self.umax, out=u)
            np.maximum(u, t2, out=u)
        self._u_last[:] = u
        out[:] = u
        return out


def _as_reference(reference, n: int, period_s: float, follow_heel_strikes: bool,
                  heel_strike_delay_s: float = 0.0):
    if reference is None:
        return None
    if hasattr(reference, "evaluate"):
        return reference
    a = np.asarray(reference, dtype=float)
    if a.ndim == 1 and a.size == n:
        return ConstantReference(a)
    if a.ndim == 2 and a.shape[1] == n:
        return CycleReference(a, period_s, follow_heel_strikes=follow_heel_strikes,
                              heel_strike_delay_s=heel_strike_delay_s)
    raise ParameterError(f"reference must be a Reference, a posture (n,) or a cycle "
                         f"(n_samples, n) with n = {n}; got shape {a.shape}")


def build_controller(mode: str, dynamics: Dynamics, sea=None, *, reference=None,
                     params: ControllerParams | None = None, dt: float = 1e-3,
                     cycle_period_s: float = 1.0, follow_heel_strikes: bool = True,
                     actuated=None, heel_strike_delay_s: float = 0.0,
                     **overrides) -> ImpedanceController:
    """The controller of ``mode`` for ``dynamics`` and ``sea``.

    Parameters
    ----------
    mode : str
        transparent, normative, optimised or fixed_impedance.
    dynamics : Dynamics
    sea : SEA parameters (object or mapping; see :func:`sea_spec`)
    reference : Reference, or array
        The q_d source. An (n,) array is a posture; an (n_samples, n) array is one gait cycle
        (normative mode: the dataset mean cycle; optimised: the cycle of the given weights)
        played as a :class:`CycleReference` of period ``cycle_period_s``, phase-locked to
        heel strikes when ``follow_heel_strikes``. Transparent mode needs none.
    params : ControllerParams, optional
    actuated : sequence of str, optional
        Joints that carry an SEA (default all). Unactuated joints get no torque; their
        reference follows their measured motion so the actuated rows of eq. slow_controller
        use the actual coupling.
    heel_strike_delay_s : float
        For a cycle given as an array: the heel-strike detection's known delay (s), see
        :class:`CycleReference`.
    **overrides
        Fields of :class:`ControllerParams` (e.g. ``beta=100``, ``K_v=1e-3``).
    """
    check_mode(mode)
    p = ControllerParams() if params is None else params
    if overrides:
        bad = [k for k in overrides if k not in ControllerParams.__dataclass_fields__]
        if bad:
            raise ParameterError(f"unknown controller parameter(s) {bad}; known: "
                                 f"{', '.join(ControllerParams.__dataclass_fields__)}")
        import dataclasses
        p = dataclasses.replace(p, **overrides)
    ref = _as_reference(reference, dynamics.n, cycle_period_s, follow_heel_strikes,
                        heel_strike_delay_s)
    return ImpedanceController(dynamics, sea, p, reference=ref, mode=mode, dt=dt,
                               actuated=actuated)
