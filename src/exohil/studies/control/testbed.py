"""A small, self-contained SEA leg testbed for verifying the controller.

This is **not** the project's simulator (:mod:`exohil.sim`); it is the independent plant the
controller's tests, the boundary-layer study and the impedance figure use, so they do not
depend on the simulator's state of development. It implements exactly the paper's model:

.. math::
    M(q)\\ddot q + C(q,\\dot q)\\dot q + g(q) &= K(\\theta - q) + \\tau_e
    \\quad\\text{(eq. dynRobot)}\\\\
    B\\ddot\\theta + D_m\\dot\\theta + K(\\theta - q) &= u \\quad\\text{(eq. dynSEA, plus
    rotor viscous friction } D_m)

with a swinging two-link leg (hip, knee; one or two legs), a wearer who applies
``tau_e = ff_gain tau_ff + K_h (q_h - q) + D_h (qd_h - qd) (+ a holding conflict)`` around an
intended gait ``q_h`` (``tau_ff`` = the leg's inverse dynamics along ``q_h``: the wearer drives
their own leg; ``ff_gain = 0`` with a stiff ``K_h`` makes the wearer a motion source, the
classic transparency test), and quantised encoders (``q``: 2048 lines quadrature;
``theta``: the motor encoder
behind a ``gear``:1 reduction). Integration: RK4, ``substeps`` per control tick, ``u`` and
``tau_e`` held over the tick (zero-order hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exohil.dynamics import Dynamics
from exohil.errors import ParameterError
from exohil.interfaces import SensorFrame
from exohil.units import GRAVITY_M_PER_S2, resolution_rad


@dataclass(frozen=True)
class LegSegments:
    """Combined wearer + exo thigh and shank (defaults: 1.75 m, 75 kg adult + exo links;
    knee-side inertia about the knee ``I2 + m2 c2^2 = 0.35 kg*m^2``)."""

    m1: float = 10.0
    l1: float = 0.42
    c1: float = 0.19
    I1: float = 0.17
    m2: float = 4.4
    c2: float = 0.25
    I2: float = 0.075


class TwoLinkLeg(Dynamics):
    """Planar hip-knee leg(s) hanging from a fixed pelvis; flexion positive.

    Joint order per leg: hip, knee (the shank's absolute angle is ``q_hip - q_knee``).
    ``legs=2`` stacks two identical legs (block-diagonal, joints hip_l, knee_l, hip_r,
    knee_r).
    """

    def __init__(self, seg: LegSegments = LegSegments(), legs: int = 1,
                 gravity_m_per_s2: float = GRAVITY_M_PER_S2, qd_max: float = 12.0):
        if legs not in (1, 2):
            raise ParameterError("legs must be 1 or 2")
        self.seg = seg
        self.legs = legs
        self.joints = ("hip_l", "knee_l", "hip_r", "knee_r")[: 2 * legs]
        self.q_min = np.tile([-0.6, -0.05], legs).astype(float)
        self.q_max = np.tile([1.6, 2.0], legs).astype(float)
        self.qd_max = float(qd_max)
        self.grav = float(gravity_m_per_s2)
        s = seg
        self._a = s.I1 + s.I2 + s.m1 * s.c1 ** 2 + s.m2 * (s.l1 ** 2 + s.c2 ** 2)
        self._b = s.m2 * s.l1 * s.c2
        self._d = s.I2 + s.m2 * s.c2 ** 2
        # sigma_2: max ||M|| over the knee range (M largest at full extension, cos = 1)
        k = np.linspace(self.q_min[1], self.q_max[1], 201)
        norms = [np.linalg.norm(self._M1(kk), 2) for kk in k]
        self._sigma_2 = float(max(norms))
        # ||Mdot|| <= b |qd_knee| ||[[2,1],[1,0]]|| = b qd_max (1 + sqrt 2)
        self._sigma_1 = float(self._b * self.qd_max * (1.0 + math.sqrt(2.0)))

    def _M1(self, qk: float) -> np.ndarray:
        c = math.cos(qk)
        m12 = -(self._d + self._b * c)
        return np.array([[self._a + 2 * self._b * c, m12], [m12, self._d]])

    @property
    def sigma_1(self) -> float:
        return self._sigma_1

    @property
    def sigma_2(self) -> float:
        return self._sigma_2

    def M(self, q, out=None):
        out = np.zeros((self.n, self.n)) if out is None else out
        a, b, d = self._a, self._b, self._d
        for k in range(self.legs):
            i = 2 * k
            c = math.cos(q[i + 1])
            m12 = -(d + b * c)
            out[i, i] = a + 2.0 * b * c
            out[i, i + 1] = m12
            out[i + 1, i] = m12
            out[i + 1, i + 1] = d
            if self.legs == 2:
                j = 2 - i
                out[i, j] = out[i, j + 1] = out[i + 1, j] = out[i + 1, j + 1] = 0.0
        return out

    def C(self, q, qd, out=None):
        # relative angle r = -q_knee; h = -b sin r = b sin q_knee (Christoffel form,
        # Mdot - 2C skew-symmetric); mapped to q with T = diag(1, -1).
        out = np.zeros((self.n, self.n)) if out is None else out
        b = self._b
        for k in range(self.legs):
            i = 2 * k
            h = b * math.sin(q[i + 1])
            th1, rd = qd[i], -qd[i + 1]
            # C in (theta1, r): [[h rd, h (th1 + rd)], [-h th1, 0]]; T C T
            out[i, i] = h * rd
            out[i, i + 1] = -h * (th1 + rd)
            out[i + 1, i] = h * th1
            out[i + 1, i + 1] = 0.0
            if self.legs == 2:
                j = 2 - i
                out[i, j] = out[i, j + 1] = out[i + 1, j] = out[i + 1, j + 1] = 0.0
        return out

    def g(self, q, out=None):
        out = np.zeros(self.n) if out is None else out
        s, gr = self.seg, self.grav
        for k in range(self.legs):
            i = 2 * k
            sh = math.sin(q[i] - q[i + 1])
            out[i] = gr * (s.m1 * s.c1 * math.sin(q[i]) + s.m2 * (s.l1 * math.sin(q[i])
                                                                   + s.c2 * sh))
            out[i + 1] = -gr * s.m2 * s.c2 * sh
        return out


def gait_cycle(phase, amplitude: float = 1.0, offset=(0.0, 0.0)) -> np.ndarray:
    """A smooth gait-like hip/knee cycle (rad) at ``phase`` (array (m,)) -> (m, 2).

    Hip about -0.2..0.5 rad, knee about 0.05..1.1 rad (flexion positive); two harmonics, a
    stand-in for a recorded mean cycle.
    """
    ph = np.asarray(phase, dtype=float)
    hip = 0.15 + amplitude * (0.33 * np.cos(ph) + 0.05 * np.sin(2 * ph))
    knee = 0.5 + amplitude * (0.32 * np.cos(ph - 4.4) + 0.18 * np.cos(2 * ph - 2.6))
    return np.stack([hip + offset[0], knee + offset[1]], axis=-1)


@dataclass(frozen=True)
class WearerSpec:
    """The testbed's wearer: intended cycle, own joint impedance, a holding conflict."""

    period_s: float = 1.1
    amplitude: float = 1.0
    K_h: float = 60.0          # N*m/rad, wearer's joint stiffness around the intent
    D_h: float = 3.0           # N*m*s/rad
    ff_gain: float = 1.0       # fraction of the leg's inverse dynamics fed forward
    hold_on_s: float = math.inf
    hold_off_s: float = math.inf
    hold_K: float = 80.0       # N*m/rad toward the posture at hold onset
    hold_D: float = 6.0
    hold_ramp_s: float = 0.3
    start_ramp_s: float = 1.5


class SEALegTestbed:
    """Plant + wearer + sensors; :meth:`run` closes the loop with a controller.

    Parameters
    ----------
    dyn : TwoLinkLeg
    K, B, D_m : float
        SEA stiffness (N*m/rad), rotor inertia (kg*m^2), rotor viscous friction.
    u_max : float
        Motor torque saturation (N*m).
    joint_lines, motor_lines, gear : int
        Encoder lines (quadrature) and the reduction behind the motor encoder.
    quantise : bool
        False = ideal sensors.
    """

    def __init__(self, dyn: TwoLinkLeg | None = None, *, K: float = 635.0, B: float = 0.1,
                 D_m: float = 0.2, u_max: float = 80.0, joint_lines: int = 2048,
                 motor_lines: int = 2048, gear: int = 50, quantise: bool = True,
                 wearer: WearerSpec = WearerSpec(), substeps: int = 2):
        self.dyn = TwoLinkLeg() if dyn is None else dyn
        self.n = self.dyn.n
        self.K, self.B, self.D_m, self.u_max = float(K), float(B), float(D_m), float(u_max)
        self.res_q = resolution_rad(joint_lines)
        self.res_th = resolution_rad(motor_lines) / gear
        self.quantise = quantise
        self.wearer = wearer
        self.substeps = int(substeps)
        n = self.n
        self._M = np.zeros((n, n))
        self._C = np.zeros((n, n))
        self._g = np.zeros(n)
        self._hold_q = np.zeros(n)

    def sea(self) -> dict:
        """SEA parameters in the mapping form :func:`exohil.control.sea_spec` reads."""
        return {"K": self.K, "B": self.B, "torque_limit": self.u_max,
                "speed_limit": self.dyn.qd_max}

    def intent_angle(self, t: float) -> np.ndarray:
        """The wearer's intended angles q_h(t) (n,): standing at the cycle's mean posture,
        the gait amplitude ramping in smoothly over ``start_ramp_s`` (right leg half a cycle
        behind)."""
        w = 2 * math.pi / self.wearer.period_s
        r = min(max(t / self.wearer.start_ramp_s, 0.0), 1.0) if self.wearer.start_ramp_s > 0 \
            else 1.0
        r = r * r * (3 - 2 * r)
        out = np.empty(self.n)
        for k in range(self.dyn.legs):
            ph = np.array([w * t + k * math.pi])
            out[2 * k:2 * k + 2] = gait_cycle(ph, self.wearer.amplitude * r)[0]
        return out

    def intent(self, t: float, out: np.ndarray) -> np.ndarray:
        """q_h, qd_h, qdd_h (3, n) of the wearer at time t (central differences of
        :meth:`intent_angle`, step 1e-4 s)."""
        e = 1e-4
        a, b, c = self.intent_angle(t - e), self.intent_angle(t), self.intent_angle(t + e)
        out[0] = b
        out[1] = (c - a) / (2 * e)
        out[2] = (c - 2 * b + a) / (e * e)
        return out

    def _accel(self, q, qd, th, thd, u, tau_e):
        d = self.dyn
        M = d.M(q, out=self._M)
        C = d.C(q, qd, out=self._C)
        g = d.g(q, out=self._g)
        tau_o = self.K * (th - q)
        qdd = np.linalg.solve(M, tau_o + tau_e - C @ qd - g)
        thdd = (u - tau_o - self.D_m * thd) / self.B
        return qdd, thdd

    def wearer_torque(self, t, q, qd, qh):
        """Interaction torque the wearer (and a holder) applies, (n,)."""
        w = self.wearer
        d = self.dyn
        tau_ff = (d.M(qh[0]) @ qh[2] + d.C(qh[0], qh[1]) @ qh[1] + d.g(qh[0]))
        tau = w.ff_gain * tau_ff + w.K_h * (qh[0] - q) + w.D_h * (qh[1] - qd)
        if w.hold_on_s <= t < w.hold_off_s + w.hold_ramp_s:
            r = min(1.0, (t - w.hold_on_s) / w.hold_ramp_s) if t < w.hold_off_s else max(
                0.0, 1.0 - (t - w.hold_off_s) / w.hold_ramp_s)
            r = r * r * (3 - 2 * r)
            tau = tau + r * (-w.hold_K * (q - self._hold_q) - w.hold_D * qd)
        elif t < w.hold_on_s:
            self._hold_q[:] = q
        return tau

    def run(self, controller, seconds: float, dt: float = 1e-3, *, motors_off: bool = False,
            score_fn=None, seed: int = 0, on_tick=None) -> dict:
        """Closed loop for ``seconds``; returns a log of time-major arrays.

        ``controller`` is an :class:`exohil.interfaces.Controller` (or None with
        ``motors_off``). ``score_fn(controller, t) -> raw score`` is called every 10 ms and
        passed to ``controller.set_score`` (a stand-in for the anomaly detector).

        Log keys: t (T,), q, qd, theta, tau_e, tau_hat, q_d, qd_d, z, u (T, n), w, score,
        fault (T,).
        """
        rng = np.random.default_rng(seed)
        n, T = self.n, int(round(seconds / dt))
        qh = np.zeros((3, n))
        self.intent(0.0, qh)
        q = qh[0].copy()
        qd = np.zeros(n)
        th = q.copy()
        thd = np.zeros(n)
        off_q = rng.uniform(0, self.res_q)
        off_t = rng.uniform(0, self.res_th)
        frame = SensorFrame.zeros(n)
        log = {k: np.zeros((T, n)) for k in ("q", "qd", "theta", "tau_e", "tau_hat", "q_d",
                                             "qd_d", "z", "u")}
        log.update({k: np.zeros(T) for k in ("t", "w", "score")})
        log["fault"] = np.zeros(T, dtype=np.int64)
        u = np.zeros(n)
        h = dt / self.substeps

        def sense(t):
            frame.t_s = t
            if self.quantise:
                qm = np.floor((q + off_q) / self.res_q) * self.res_q
                tm = np.floor((th + off_t) / self.res_th) * self.res_th
            else:
                qm, tm = q, th
            frame.q[:] = qm
            frame.theta[:] = tm
            frame.tau_spring[:] = self.K * (tm - qm)

        sense(0.0)
        if controller is not None:
            controller.reset(frame)
        for k in range(T):
            t = k * dt
            sense(t)
            if controller is not None and score_fn is not None and k % 10 == 0:
                controller.set_score(score_fn(controller, t))
            if motors_off or controller is None:
                u[:] = 0.0
            else:
                controller.step(frame, dt, u)
            if on_tick is not None:
                on_tick(k, t, frame, u)
            np.clip(u, -self.u_max, self.u_max, out=u)
            self.intent(t, qh)
            tau_e = self.wearer_torque(t, q, qd, qh)
            log["t"][k] = t
            log["q"][k] = q
            log["qd"][k] = qd
            log["theta"][k] = th
            log["tau_e"][k] = tau_e
            log["u"][k] = u
            if controller is not None:
                log["tau_hat"][k] = controller.tau_hat
                log["q_d"][k] = controller.q_d
                log["qd_d"][k] = controller.qd_d
                log["z"][k] = controller.z
                log["w"][k] = controller.w
                log["fault"][k] = controller.fault
                log["score"][k] = getattr(controller, "score_raw", 0.0)
            for _ in range(self.substeps):   # RK4, u and tau_e held
                k1 = self._accel(q, qd, th, thd, u, tau_e)
                q2, qd2, th2, thd2 = (q + 0.5 * h * qd, qd + 0.5 * h * k1[0],
                                      th + 0.5 * h * thd, thd + 0.5 * h * k1[1])
                k2 = self._accel(q2, qd2, th2, thd2, u, tau_e)
                q3, qd3, th3, thd3 = (q + 0.5 * h * qd2, qd + 0.5 * h * k2[0],
                                      th + 0.5 * h * thd2, thd + 0.5 * h * k2[1])
                k3 = self._accel(q3, qd3, th3, thd3, u, tau_e)
                q4, qd4, th4, thd4 = (q + h * qd3, qd + h * k3[0], th + h * thd3,
                                      thd + h * k3[1])
                k4 = self._accel(q4, qd4, th4, thd4, u, tau_e)
                q = q + h / 6 * (qd + 2 * qd2 + 2 * qd3 + qd4)
                qd = qd + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
                th = th + h / 6 * (thd + 2 * thd2 + 2 * thd3 + thd4)
                thd = thd + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        return log
