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

from exohil.control import _kernels as K
from exohil.control._choices import AccelEstimator, Mode, TransparentLaw, VelocityEstimator
from exohil.control._choices import check_choice as _check_choice
from exohil.control._filters import KinematicKalman, polynomial_kalman_gains
from exohil.control._observer import DisturbanceObserver
from exohil.control._params import ControllerParams, SEASpec, sea_spec
from exohil.control._references import ConstantReference, CycleReference, Reference
from exohil.control._sea_estimator import SEAKalman
from exohil.control._weighting import weight_scalar
from exohil.dynamics import Dynamics
from exohil.errors import ParameterError, SafetyFault
from exohil.interfaces import Controller, SensorFrame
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

_MODE_LIST: tuple[Mode, ...] = tuple(Mode)
_MODE_CODE = {m: i for i, m in enumerate(_MODE_LIST)}
_TRANSPARENT = _MODE_CODE[Mode.TRANSPARENT]
_FIXED = _MODE_CODE[Mode.FIXED_IMPEDANCE]


def fault_names(code: int) -> list[str]:
    """Names of the fault bits set in ``code``."""
    return [name for bit, name in FAULT_NAMES.items() if code & bit]


def check_mode(mode: str | Mode) -> Mode:
    """``mode`` (a :class:`Mode` or its value) as a :class:`Mode`, else ParameterError
    listing the modes."""
    return _check_choice(Mode, mode, "control mode")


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

    ``qd, qdd`` are Kalman estimates (predicted over ``latency_s`` when set; at the SEA
    joints ``velocity_estimator="sea_model"`` takes ``q, qd`` from the SEA-model filter,
    :class:`exohil.control._sea_estimator.SEAKalman`, instead), ``d/dt[...]``
    a filtered derivative (time constant ``deriv_T_s``; dropped when ``qdd_r_rate_term`` is
    False), ``1/w`` uses the floored ``w``; ``C_d, K_d, K_z, K_v, B`` diagonal. Options
    (:class:`~exohil.control.SEALoopParams`): ``+ D theta_dot`` (``motor_damping``) and
    ``u_f`` relative to ``c d/dt(u_s)/K`` (``uf_rate_ff``) or on its high-passed rate
    (``uf_highpass_rad_s``).

    Transparent mode (zero impedance; not an equation of the paper, which only names it),
    with ``transparent_law="feedforward"`` (:class:`~exohil.control.TransparentParams`):

    .. math:: u_s = g(q) + C(q, \\dot q)\\dot q + k_t\\hat\\tau_e
              + a_{ff}(M + B)\\hat{\\ddot q}

    so the quasi-steady-state system (eq. substitute_SP4sec) becomes
    ``(M + B) qdd = (1 + k_t) tau_e`` (for ``a_ff = 0``): the inertia the wearer feels is
    divided by ``1 + k_t`` and gravity/Coriolis are compensated. With
    ``transparent_law="torque_loop"`` it is the SEA torque loop of
    :class:`~exohil.control.TransparentController` to the exo links' inverse dynamics.

    Parameters
    ----------
    dynamics : Dynamics
    sea : SEA parameters (see :func:`exohil.control.sea_spec`)
    params : ControllerParams
    reference : Reference, optional
        Needed by the impedance modes; transparent mode ignores it.
    mode : Mode or str
        One of :class:`Mode` (its values are :data:`MODES`).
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
    mode, active_mode : Mode
    n_saturated : int
        Ticks on which the torque limit clipped the command.
    """

    def __init__(self, dynamics: Dynamics, sea=None, params: ControllerParams | None = None,
                 reference: Reference | None = None, mode: str | Mode = Mode.NORMATIVE,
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
        # packed buffers of the compiled tick (exohil.control._kernels): per-joint vectors V,
        # per-joint state W, scalars P; the attributes below are views of their rows
        self._V = V = np.zeros((K.N_V, n))
        self._W = W = np.zeros((K.N_W, n))
        self._P = P = np.zeros(K.N_P)
        self.Cd = V[K.V_CD]
        imp, est, sl, tr = p.impedance, p.estimators, p.sea_loop, p.transparent
        self.Cd[:] = imp.diag("C_d", n)
        self.Kd = imp.diag("K_d", n)
        self.Kz = V[K.V_KZ]
        self.Kz[:] = imp.diag("K_z", n)
        self.Kv = V[K.V_KV]
        self.Kv[:] = sl.kv_vector(self.sea)
        self.lam = V[K.V_LAM]
        np.divide(self.Kd, self.Cd, out=self.lam)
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
        self._act = V[K.V_ACT]
        self._act[:] = act
        self._pas = V[K.V_PAS]
        np.subtract(1.0, self._act, out=self._pas)
        self._inv_w_nom = 1.0 / imp.weight.w_nominal
        self._w_dm = (imp.weight.w_nominal if imp.w_min_derivative is None
                      else float(imp.w_min_derivative))
        self.Bv = V[K.V_B]
        self.Bv[:] = self.sea.B
        s = p.safety
        self.umax = V[K.V_UMAX]
        self.umax[:] = (self.sea.torque_limit if s.torque_limit is None
                        else np.full(n, float(s.torque_limit)))
        self.qd_limit = float(np.min(self.sea.speed_limit) * s.speed_limit_factor
                              if s.speed_limit is None else s.speed_limit)
        self.q_min = V[K.V_QMIN]
        self.q_min[:] = np.broadcast_to(np.asarray(dynamics.q_min, float), (n,))
        self.q_max = V[K.V_QMAX]
        self.q_max[:] = np.broadcast_to(np.asarray(dynamics.q_max, float), (n,))
        self._q_lo = V[K.V_QLO]
        np.subtract(self.q_min, s.joint_margin_rad, out=self._q_lo)
        self._q_hi = V[K.V_QHI]
        np.add(self.q_max, s.joint_margin_rad, out=self._q_hi)
        self._K_inv = V[K.V_KINV]
        np.divide(1.0, self.sea.K, out=self._K_inv)
        # estimators
        # one Kalman bank, channels: [q for the law | q for the DOB | spring deflection]
        res_q = resolution_rad(est.encoder_lines)
        # the transparent torque loop's opt-in constant-jerk Kalman (measurement variance)
        self._tr_meas_var = res_q ** 2 * (1.0 / 12.0 + tr.transparent_noise_counts ** 2)
        self._tr_gains_nominal = None
        if tr.transparent_accel_estimator == AccelEstimator.KALMAN:
            self._tr_gains_nominal = polynomial_kalman_gains(dt, tr.transparent_snap_psd,
                                                             self._tr_meas_var, 4)
        psd_dob = est.jerk_psd if p.observer.dob_jerk_psd is None else p.observer.dob_jerk_psd
        self.kf = KinematicKalman(
            3 * n, dt,
            resolution_rad=np.repeat([res_q, res_q, est.deflection_resolution_rad], n),
            jerk_psd=np.repeat([est.jerk_psd, psd_dob, est.deflection_jerk_psd], n))
        self._meas = np.zeros(3 * n)
        X = self.kf._X
        self.q_hat, self.qd_hat, self.qdd_hat = X[0, :n], X[1, :n], X[2, :n]
        self._q_dob, self._qd_dob = X[0, n:2 * n], X[1, n:2 * n]
        self._defl_hat, self._defl_rate = X[0, 2 * n:], X[1, 2 * n:]
        # the law's angle/velocity, predicted over the known latency (copies when 0)
        self._L = float(est.latency_s)
        self._ql, self._vl = W[K.W_QL], W[K.W_VL]
        self.dob = DisturbanceObserver(dynamics, beta=p.observer.beta, gain=p.observer.dob_gain)
        # opt-in SEA-model estimator of the law's angle / velocity at the SEA joints
        self.sea_kf = None
        self._Xlaw = None
        if est.velocity_estimator == VelocityEstimator.SEA_MODEL:
            self.sea_kf = self._build_sea_estimator(p, act, dt, res_q)
            if est.sea_deflection_rate:
                self._Xlaw = np.zeros_like(self.kf._X)
        # buffers
        self._ref = np.zeros((3, n))
        self.q_d, self.qd_d, self.qdd_d = self._ref[0], self._ref[1], self._ref[2]
        self.z, self.qd_r, self.qdd_r = W[K.W_Z], W[K.W_QDR], W[K.W_QDDR]
        self._m, self._u = W[K.W_M], W[K.W_U]
        self._u_last, self._u_off = W[K.W_ULAST], W[K.W_UOFF]
        self._dd_lp = W[K.W_DDLP]   # low-passed deflection rate (uf_highpass_rad_s)
        self._defl = np.zeros(n)
        self._tau_last = np.zeros(n)   # last usable spring torque (the DOB through a gap)
        self._MB = np.zeros((n, n))
        self.tau_hat = self.dob.tau_hat
        # scalars of the compiled law
        P[K.P_L] = self._L
        P[K.P_QDLIM] = self.qd_limit
        P[K.P_ALL_ACT] = float(self._all_act)
        P[K.P_SCALE_KZ] = float(imp.scale_K_z_with_w)
        P[K.P_INV_WNOM] = self._inv_w_nom
        P[K.P_KG] = imp.k_g
        P[K.P_SCALE_KG] = float(imp.scale_k_g_with_w)
        P[K.P_PHIZ] = imp.phi_z
        P[K.P_RATE_TERM] = float(imp.qdd_r_rate_term)
        P[K.P_KT] = tr.transparent_gain
        P[K.P_AFF] = tr.transparent_accel_ff
        P[K.P_UF_FF] = sl.uf_rate_ff
        P[K.P_HP_ON] = float(sl.uf_highpass_rad_s > 0)
        P[K.P_DAMP] = sl.motor_damping
        P[K.P_WALL_K] = s.wall_stiffness
        P[K.P_WALL_D] = s.wall_damping
        P[K.P_SWITCH_S] = p.switch_s
        P[K.P_TR_LOOP] = float(tr.transparent_law == TransparentLaw.TORQUE_LOOP)
        P[K.P_TR_OMEGA] = tr.transparent_omega_rad_s
        P[K.P_TR_ZETA] = tr.transparent_zeta
        P[K.P_TR_KAL] = float(tr.transparent_accel_estimator == AccelEstimator.KALMAN)
        self._coef_dt = -1.0
        # state
        self.reference = reference
        self._req_mode = _MODE_CODE[check_mode(mode)]
        self._check_reference(self._req_mode, reference)
        self._active = self._req_mode
        self.fault = 0
        self.n_saturated = 0
        self.score_raw = 0.0
        self._w_score = weight_scalar(imp.score_scaling.apply_scalar(0.0), imp.weight)
        self.w = imp.weight.w_nominal
        self._pending = True
        self._ramp_t = 0.0
        self._t_last = -math.inf
        self._stale_t = 0.0
        self._gap_s = -1.0   # < 0: no usable frame since reset, nothing to predict
        self._reseed = False
        self._started = False
        self._w_dt = -1.0
        self._w_a = 1.0

    def _build_sea_estimator(self, p: ControllerParams, act: np.ndarray, dt: float,
                             res_q: float) -> SEAKalman:
        """:class:`SEAKalman` over the actuated joints (``velocity_estimator="sea_model"``):
        ``M_j`` = ``sea_joint_inertia_kgm2`` or the model's diagonal at ``q = 0`` (clipped to
        the range), the SEA's K, B, envelope, ``D = motor_damping``, horizon ``latency_s``."""
        idx = np.flatnonzero(act).astype(np.int64)
        est = p.estimators
        if est.sea_joint_inertia_kgm2 is None:
            q0 = np.clip(np.zeros(self.n), self.q_min, self.q_max)
            Mj = np.diag(np.asarray(self.dyn.M(q0), dtype=float))[idx]
        else:
            Mj = est.diag("sea_joint_inertia_kgm2", self.n)[idx]
        f = SEAKalman(idx.size, dt, inertia_kgm2=Mj, K=self.sea.K[idx], B=self.sea.B[idx],
                      D=p.sea_loop.motor_damping, resolution_q_rad=res_q,
                      resolution_theta_rad=(est.deflection_resolution_rad
                                            if est.sea_theta_resolution_rad is None
                                            else est.sea_theta_resolution_rad),
                      noise_counts=est.sea_noise_counts, d_psd=est.sea_d_psd,
                      motor_psd=est.sea_motor_psd, joint_psd=est.sea_joint_psd,
                      delay_ticks=int(est.sea_delay_ticks), horizon_s=self._L,
                      torque_limit=self.sea.torque_limit[idx],
                      speed_limit=self.sea.speed_limit[idx], envelope=est.sea_envelope)
        f.idx = idx
        return f

    # bumpless-transfer state lives in the compiled law's scalars
    @property
    def _pending(self) -> bool:
        return self._P[K.P_PENDING] != 0.0

    @_pending.setter
    def _pending(self, v: bool) -> None:
        self._P[K.P_PENDING] = 1.0 if v else 0.0

    @property
    def _ramp_t(self) -> float:
        return float(self._P[K.P_RAMP_T])

    @_ramp_t.setter
    def _ramp_t(self, v: float) -> None:
        self._P[K.P_RAMP_T] = v

    def _set_coefficients(self, dt: float) -> None:
        """dt-dependent coefficients of the filters (fixed-rate loops: once)."""
        imp, sl, tr = self.params.impedance, self.params.sea_loop, self.params.transparent
        P = self._P
        P[K.P_DT_DM_A] = 1.0 - math.exp(-dt / imp.deriv_T_s)
        P[K.P_DU_A] = 1.0 - math.exp(-dt / sl.uf_rate_T_s)
        P[K.P_HP_A] = (1.0 - math.exp(-dt * sl.uf_highpass_rad_s)
                       if sl.uf_highpass_rad_s > 0 else 0.0)
        P[K.P_TR_AV] = 1.0 - math.exp(-2.0 * math.pi * tr.transparent_velocity_cutoff_hz * dt)
        P[K.P_TR_AA] = 1.0 - math.exp(-2.0 * math.pi * tr.transparent_accel_cutoff_hz * dt)
        fe = tr.transparent_torque_rate_cutoff_hz
        P[K.P_TR_AE] = (P[K.P_TR_AV] if fe is None
                        else 1.0 - math.exp(-2.0 * math.pi * fe * dt))
        if P[K.P_TR_KAL] != 0.0:
            # the torque loop's constant-jerk Kalman gains at this dt (the tick never
            # raises: if the Riccati equation fails at an odd dt, the nominal dt's gains)
            try:
                k = polynomial_kalman_gains(dt, tr.transparent_snap_psd, self._tr_meas_var, 4)
            except (ParameterError, ValueError, ArithmeticError, np.linalg.LinAlgError):
                k = self._tr_gains_nominal
            P[K.P_TR_K0:K.P_TR_K3 + 1] = k
        self._coef_dt = dt

    # ------------------------------------------------------------------ configuration
    def _check_reference(self, mode: int, ref) -> None:
        if mode != _TRANSPARENT and ref is None:
            raise ParameterError(f"mode '{_MODE_LIST[mode]}' needs a reference (q_d source): "
                                 "pass reference=(a Reference, a posture or a mean cycle)")
        if ref is not None:
            if not (hasattr(ref, "evaluate") and hasattr(ref, "reset")):
                raise ParameterError("reference must have reset(frame) and "
                                     "evaluate(frame, dt, out)")
            if getattr(ref, "n", self.n) != self.n:
                raise ParameterError(f"reference has {ref.n} joints, the dynamics {self.n}")

    @property
    def mode(self) -> Mode:
        """The requested mode."""
        return _MODE_LIST[self._req_mode]

    @property
    def active_mode(self) -> Mode:
        """The mode actually running (transparent while a fault is latched)."""
        return _MODE_LIST[self._active]

    def set_mode(self, mode: str | Mode) -> None:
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
        """The detector's latest raw anomaly score (mapped by
        ``params.impedance.score_scaling``)."""
        self.score_raw = float(s_raw)
        imp = self.params.impedance
        self._w_score = weight_scalar(imp.score_scaling.apply_scalar(self.score_raw),
                                      imp.weight)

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
            self._tau_last[:] = frame.tau_spring
        else:
            self._defl[:] = 0.0
            self._tau_last[:] = 0.0
        m = self._meas
        m[: self.n] = q0
        m[self.n: 2 * self.n] = q0
        m[2 * self.n:] = self._defl
        self.kf.reset(m)
        self.dob.reset(q0, self.qd_hat)
        if self.sea_kf is not None:
            th = np.asarray(frame.theta, dtype=float)
            ix = self.sea_kf.idx
            self.sea_kf.reset(q0[ix], th[ix] if ok and np.all(np.isfinite(th)) else q0[ix])
        W = self._W
        for row in (K.W_DMXF, K.W_DMV, K.W_DUXF, K.W_DUV, K.W_DDLP):
            W[row] = 0.0
        self._P[K.P_DU_STARTED] = 0.0
        self._P[K.P_TR_STARTED] = 0.0
        if self.reference is not None:
            self.reference.reset(frame)
        imp = self.params.impedance
        self.w = (imp.fixed_w if self._req_mode == _FIXED
                  else weight_scalar(imp.score_scaling.apply_scalar(self.score_raw),
                                     imp.weight))
        self._u_last[:] = 0.0
        self._pending = True
        self._ramp_t = 0.0
        self._t_last = frame.t_s if math.isfinite(frame.t_s) else -math.inf
        self._stale_t = 0.0
        self._gap_s = -1.0   # < 0: no usable frame since reset, nothing to predict
        self._reseed = False
        self._started = True

    def _reseed_estimators(self, q: np.ndarray, tau_s: np.ndarray) -> None:
        """After a gap longer than the prediction allows: the estimators restart at this
        frame (angle and deflection measured, velocity and acceleration 0), as at reset."""
        n = self.n
        np.multiply(tau_s, self._K_inv, out=self._defl)
        m = self._meas
        m[:n] = q
        m[n:2 * n] = q
        m[2 * n:] = self._defl
        self.kf.reset(m)
        self.dob.reset(q, self.qd_hat)
        if self.sea_kf is not None:
            ix = self.sea_kf.idx
            # theta from the deflection (the frame's theta is not checked for finiteness)
            self.sea_kf.reset(q[ix], q[ix] + self._defl[ix])
        self._tau_last[:] = tau_s
        self._reseed = False

    def _fault(self, bit: int) -> None:
        if not self.fault & bit:
            self.fault |= bit
            if self._active != _TRANSPARENT:
                self._active = _TRANSPARENT
                self._pending = True

    def _hold(self, out: np.ndarray, dt: float, decay: bool,
              predict: bool = True) -> np.ndarray:
        # no usable measurement: keep (or decay towards 0) the last command. At the next
        # usable frame the law resumes through the bumpless ramp (from the held command),
        # and the transparent torque loop's finite differences restart (a difference over
        # the skipped ticks divided by one tick would be a velocity / acceleration spike).
        # The estimators predict through a short gap (SafetyParams.predict_through_gaps)
        # and restart from the next usable frame after a longer one.
        self._pending = True
        self._P[K.P_TR_STARTED] = 0.0
        s = self.params.safety
        # (not before the first usable frame after reset: the reset frame itself comes back
        # as "stale" on the first tick, and the estimators were just initialised from it)
        if predict and s.predict_through_gaps and self._gap_s >= 0.0 and 0.0 < dt < 1.0:
            self._gap_s += dt
            if self._gap_s <= s.stale_timeout_s:
                kf = self.kf
                if dt != kf._dt:
                    kf._set_dt(dt)
                K.kalman_predict(kf._F, kf._X, kf._Xp)
                if self.sea_kf is not None:
                    self.sea_kf.predict()
                # the observer integrates on with the predicted state and the last usable
                # spring torque (else its state lags the gap and tau_hat jumps after it)
                self.dob.step(self._q_dob, self._qd_dob, self._tau_last, dt)
            else:
                self._reseed = True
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
        sk = self.sea_kf
        if sk is not None:
            # the command emitted on the previous tick is the one applied since
            K.sea_push_command(sk.ring, self._u_last, sk.idx)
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
        q, tau_s, theta = frame.q, frame.tau_spring, frame.theta
        n = self.n
        if q.shape != (n,) or tau_s.shape != (n,) or theta.shape != (n,):
            self._fault(FAULT_INVALID)
            return self._hold(out, dt, True)
        if not frame.valid:
            self._fault(FAULT_INVALID)
            return self._hold(out, dt, True)
        if q.dtype != np.float64 or tau_s.dtype != np.float64 or theta.dtype != np.float64:
            # the compiled tick takes float64 (a copy: allocates, only for such frames)
            q, tau_s, theta = (np.ascontiguousarray(x, dtype=np.float64)
                               for x in (q, tau_s, theta))
        imp = self.params.impedance
        P = self._P
        if dt != self._coef_dt:
            self._set_coefficients(dt)
        kf = self.kf
        if dt != kf._dt:
            kf._set_dt(dt)
        # ---- 2. estimators (+ speed / range checks): NaN/inf/overflow -> invalid frame
        if self._reseed and math.isfinite(float(np.sum(q)) + float(np.sum(tau_s))) and max(
                float(np.max(np.abs(q))), float(np.max(np.abs(tau_s)))) <= K.MAX_READING:
            self._reseed_estimators(q, tau_s)   # (only after a long gap: may allocate)
        code = K.estimate(q, theta, tau_s, kf._X, kf._Xp, kf._F, kf._k, self._meas,
                          self._V, self._W, P)
        if code >= 0 and sk is not None:   # (estimate checked theta's finiteness)
            if dt != sk._dt:
                sk._set_dt(dt)
            code = K.sea_estimate(sk.Phi, sk.Gam, sk.gain, sk.PhiF, sk.GamF, sk.X, sk.Xl,
                                  sk._Xp, sk.ring, sk.env, q, theta, sk.idx, sk.n_full,
                                  self._V, self._W, P)
        if code < 0:
            self._fault(FAULT_INVALID)
            return self._hold(out, dt, True)
        self._t_last = t_s
        self._gap_s = 0.0
        if code & FAULT_SPEED:
            self._fault(FAULT_SPEED)
        if code & FAULT_JOINT:
            self._fault(FAULT_JOINT)
        dob = self.dob
        tau_hat = dob.step(self._q_dob, self._qd_dob, tau_s, dt)
        self._tau_last[:] = tau_s
        # ---- 3. weight
        if dt != self._w_dt:
            self._w_dt = dt
            self._w_a = 1.0 - math.exp(-dt / imp.w_tau_s) if imp.w_tau_s > 0 else 1.0
        w_t = imp.fixed_w if self._req_mode == _FIXED else self._w_score
        self.w += self._w_a * (w_t - self.w)
        w = self.w if self.w > imp.weight.w_floor else imp.weight.w_floor
        # ---- 4. reference
        ref = self._ref
        if self.reference is not None:
            try:
                self.reference.evaluate(frame, dt, ref)
                ok = K.ref_is_finite(ref)
            except (ValueError, ArithmeticError):   # a generator refusing its input
                ok = False
            if not ok:
                self._fault(FAULT_REFERENCE)
                ref[0] = self._ql
                ref[1:] = 0.0
        else:
            ref[0] = self._ql
            ref[1:] = 0.0
        # ---- 5-7. eq. vectorz, the mode's law, eq. uf, wall, bumpless, output guard
        P[K.P_W] = w
        P[K.P_WD] = w if w > self._w_dm else self._w_dm
        P[K.P_ACTIVE_TR] = 1.0 if self._active == _TRANSPARENT else 0.0
        if P[K.P_TR_LOOP] != 0.0:
            K.transparent_loop(dob._M, dob._C, dob._g, q, theta, tau_s, self._V, self._W, P,
                               dt)
        Xlaw = kf._X
        if self._Xlaw is not None:
            Xlaw = self._Xlaw
            K.sea_law_state(kf._X, Xlaw, sk.Xl, sk.idx, n)
        if K.law_step(dob._M, dob._C, dob._g, tau_hat, Xlaw, ref, self._MB, self._V,
                      self._W, P, dt, out):
            self._fault(FAULT_OUTPUT)
            return self._hold(out, dt, True, predict=False)   # the estimators ran
        if P[K.P_SATURATED] != 0.0:
            self.n_saturated += 1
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


def build_controller(mode: str | Mode, dynamics: Dynamics, sea=None, *, reference=None,
                     params: ControllerParams | None = None, dt: float = 1e-3,
                     cycle_period_s: float = 1.0, follow_heel_strikes: bool = True,
                     actuated=None, heel_strike_delay_s: float = 0.0,
                     **overrides) -> ImpedanceController:
    """The controller of ``mode`` for ``dynamics`` and ``sea``.

    Parameters
    ----------
    mode : Mode or str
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
        Groups or fields of :class:`ControllerParams`, as in :meth:`ControllerParams.replace`
        (e.g. ``beta=100``, ``K_v=1e-3``).
    """
    mode = check_mode(mode)
    p = ControllerParams() if params is None else params
    if not isinstance(p, ControllerParams):
        raise ParameterError(f"params must be a ControllerParams, got {type(p).__name__}")
    p = p.replace(**overrides)
    ref = _as_reference(reference, dynamics.n, cycle_period_s, follow_heel_strikes,
                        heel_strike_delay_s)
    return ImpedanceController(dynamics, sea, p, reference=ref, mode=mode, dt=dt,
                               actuated=actuated)
