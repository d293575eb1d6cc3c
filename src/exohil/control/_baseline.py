"""Simple controllers for the simulator: a transparent-mode SEA torque controller and a joint PD.

These are baselines to run the simulator before (and to compare with) the paper's variable
impedance controller in :mod:`exohil.control`. Both implement
:class:`exohil.interfaces.Controller`: they see :class:`SensorFrame` readings only,
take ``dt``, preallocate in ``__init__``/``reset`` and write into ``out``.

Transparent mode (zero commanded impedance)
-------------------------------------------
Goal: the exoskeleton should not load the wearer, i.e. the spring torque should equal the
torque that moves the exo's own links, ``tau_d = M_exo(q) qdd + C_exo qd + g_exo(q)`` (the
inverse dynamics of the exo links alone at the estimated velocity and acceleration; with
``exo_inverse_dynamics=None`` only their gravity ``g_exo``). With ``e = tau_s - tau_d`` measured
from the two encoders, the motor acceleration is commanded as

.. math::
    u = \\tau_s + D\\hat{\\dot\\theta} + B\\left(\\hat{\\ddot q} -
        \\frac{k_p e + k_d \\dot e}{B}\\right)

so that, with a perfect model, the torque error obeys
:math:`(B/K)\\ddot e + k_d\\dot e + k_p e = 0` (a classic SEA torque loop:
:math:`\\omega^2 = K k_p / B`). ``tau_s`` feed-forward cancels the spring, ``D thetadot``
the motor damping (friction compensation), ``B qddot`` the rotor inertia (the main drag a
wearer feels with the motors off). Defaults: ``omega = 120 rad/s``, ``zeta = 0.7``.
Velocities and accelerations are estimated from the quantised encoders by finite differences
and first-order low-pass filters (``velocity_cutoff_hz`` 40 Hz, ``accel_cutoff_hz`` 15 Hz;
the simulator's sessions (:func:`exohil.studies.session.controller_for`) use 50 Hz when only
the knees are actuated: on wearer 0 walking the knees' cuff torque RMS then falls from
1.05 N*m to 0.67, 4.7x below motors off instead of 3.0x, while with the hips actuated too
50 Hz is worse, 1.9x instead of 6.8x in the simulator's tau_e, the hips' ``B qddot`` term
amplifying the noise).
Opt-in estimator (``accel_estimator="kalman"``, default ``"difference"``): the joint's
velocity and acceleration from a steady-state Kalman filter of a constant-jerk model (states
``q, qd, qdd, dddot q``, white snap of spectral density ``snap_psd``; measurement variance
``resolution_rad**2 (1/12 + noise_counts**2)``, gains from the discrete Riccati equation,
:func:`constant_jerk_gains`) instead of the two cascaded first-order filters. Reason (found
by splitting the residual cuff torque by band, docs/results/control.md): the cascade's
acceleration lags the gait by ~8 ms (the 0-5 Hz band) and passes the encoder's quantisation
at 22-60 Hz through ``B qdd``; the constant-jerk filter has less lag for the same noise.
``torque_rate_cutoff_hz`` (default None = the velocity corner) sets the corner of the torque
error's filtered difference ``edot`` on its own: with the Kalman acceleration a faster one
(100-200 Hz) helps, with the difference estimator it does not.

The exo links' gravity ``g_exo`` comes from a planar model of the exo links alone
(:func:`exohil.sim.session.exo_gravity_function`); gravity is linear in the segments'
mass moments, so it equals the full model's minus the wearer's.
"""

from __future__ import annotations

import math

import numpy as np

from exohil.control._choices import AccelEstimator, check_choice
from exohil.errors import ParameterError
from exohil.interfaces import Controller, SensorFrame

__all__ = ["TransparentController", "JointPD", "ZeroTorque", "constant_jerk_gains",
           "constant_jerk_process_noise", "constant_jerk_transition", "ACCEL_ESTIMATORS"]

#: acceleration estimators of :class:`TransparentController` (and of the controller's
#: compiled torque loop, ``TransparentParams.transparent_accel_estimator``): the values of
#: :class:`~exohil.control.AccelEstimator`
ACCEL_ESTIMATORS: tuple[str, ...] = tuple(m.value for m in AccelEstimator)


def constant_jerk_process_noise(dt: float, snap_psd: float) -> np.ndarray:
    """Process noise (4, 4) of the constant-jerk model ``[q, qd, qdd, qddd]`` over ``dt``,
    continuous white snap of spectral density ``snap_psd`` (exact, van Loan):
    :func:`exohil.control._filters.polynomial_model` with 4 states."""
    from exohil.control._filters import polynomial_model
    return polynomial_model(dt, snap_psd, 4)[1]


def constant_jerk_transition(dt: float) -> np.ndarray:
    """Transition (4, 4) of the constant-jerk model ``[q, qd, qdd, qddd]`` over ``dt``."""
    from exohil.control._filters import polynomial_model
    return polynomial_model(dt, 1.0, 4)[0]


def constant_jerk_gains(dt: float, snap_psd: float, meas_var: float) -> np.ndarray:
    """Steady-state Kalman gain (4,) of the constant-jerk model, angle measured with variance
    ``meas_var`` (rad^2); ``snap_psd`` in (rad/s^4)^2/Hz. One tick is ``x- = F x``,
    ``x = x- + k (q_meas - x-[0])``. :func:`exohil.control._filters.polynomial_kalman_gains`
    with 4 states (the filter design lives once, beside the impedance law's 3-state one)."""
    from exohil.control._filters import polynomial_kalman_gains
    return polynomial_kalman_gains(dt, snap_psd, meas_var, 4)


class _Differentiator:
    """Filtered finite-difference velocity and acceleration of a signal (n,)."""

    def __init__(self, n: int, velocity_cutoff_hz: float, accel_cutoff_hz: float):
        self.fv = float(velocity_cutoff_hz)
        self.fa = float(accel_cutoff_hz)
        self.prev = np.zeros(n)
        self.v = np.zeros(n)
        self.v_prev = np.zeros(n)
        self.a = np.zeros(n)
        self._tmp = np.zeros(n)
        self._dt = -1.0

    def reset(self, x: np.ndarray) -> None:
        self.prev[:] = x
        self.v.fill(0.0)
        self.v_prev.fill(0.0)
        self.a.fill(0.0)

    def update(self, x: np.ndarray, dt: float) -> None:
        if dt != self._dt:
            self._dt = dt
            self._av = 1.0 - math.exp(-2.0 * math.pi * self.fv * dt)
            self._aa = 1.0 - math.exp(-2.0 * math.pi * self.fa * dt)
        tmp = self._tmp
        self.v_prev[:] = self.v
        np.subtract(x, self.prev, out=tmp)
        tmp *= 1.0 / dt
        tmp -= self.v
        tmp *= self._av
        self.v += tmp
        self.prev[:] = x
        np.subtract(self.v, self.v_prev, out=tmp)
        tmp *= 1.0 / dt
        tmp -= self.a
        tmp *= self._aa
        self.a += tmp


class TransparentController(Controller):
    """SEA torque control to the exo links' gravity torque (see module doc).

    Implemented as one discrete linear filter: with the stacked measurement
    ``x = [q, theta, e, tau_d]`` (4n) and the filter state ``xi = [prev, v, a]`` over
    ``[q, theta, e]`` (9n), a tick is ``xi <- A [xi; x]`` and ``u = G [xi; x]``: two small
    matrix-vector products (plus the gravity model), no allocation.

    Parameters
    ----------
    sea : exohil.dynamics.SEAParams
        Actuator parameters (K, B, D) used by the model-based terms.
    joints : tuple of str
        Joint order of the frames (``Plant.joints``).
    actuated : tuple of str
        Joints with an SEA (others get u = 0).
    exo_gravity : callable or None
        ``exo_gravity(q, out)`` writing the exo links' gravity torque (n,); None = 0.
    omega_rad_s, zeta : float
        Torque-loop natural frequency and damping ratio.
    velocity_cutoff_hz, accel_cutoff_hz : float
        Corners of the filtered differences (velocity of ``q, theta, e``; acceleration of
        ``q`` with ``accel_estimator="difference"``).
    accel_estimator : {"difference", "kalman"}
        ``"difference"`` (default): the cascaded filtered differences. ``"kalman"``: the
        joint velocity and acceleration (for ``tau_d`` and ``B qdd``) from the steady-state
        constant-jerk Kalman filter (module doc); ``accel_cutoff_hz`` is then unused.
    snap_psd : float
        White-snap spectral density of the ``"kalman"`` estimator ((rad/s^4)^2/Hz).
    resolution_rad, noise_counts : float
        Joint-encoder resolution (rad per count) and its noise (counts RMS), the
        ``"kalman"`` estimator's measurement variance ``res^2 (1/12 + noise^2)``; defaults:
        the simulator's 2048-line quadrature encoders with 0.3 counts.
    torque_rate_cutoff_hz : float or None
        Corner of the filtered difference of the torque error ``e`` (``edot``); None (the
        default) = ``velocity_cutoff_hz``.
    """

    def __init__(self, sea, joints, actuated=("knee_l", "knee_r"), *, exo_gravity=None,
                 exo_inverse_dynamics=None, omega_rad_s: float = 120.0, zeta: float = 0.7,
                 velocity_cutoff_hz: float = 40.0, accel_cutoff_hz: float = 15.0,
                 inertia_compensation: bool = True, accel_estimator: str = "difference",
                 snap_psd: float = 2e6, resolution_rad: float = 2.0 * math.pi / 8192,
                 noise_counts: float = 0.3, torque_rate_cutoff_hz: float | None = None):
        for name, v in (("omega_rad_s", omega_rad_s), ("zeta", zeta),
                        ("velocity_cutoff_hz", velocity_cutoff_hz),
                        ("accel_cutoff_hz", accel_cutoff_hz), ("snap_psd", snap_psd),
                        ("resolution_rad", resolution_rad)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be finite and > 0, got {v!r}")
        if not (isinstance(noise_counts, (int, float)) and math.isfinite(noise_counts)
                and noise_counts >= 0):
            raise ParameterError(f"noise_counts must be finite and >= 0, got {noise_counts!r}")
        if torque_rate_cutoff_hz is not None and not (
                isinstance(torque_rate_cutoff_hz, (int, float))
                and math.isfinite(torque_rate_cutoff_hz) and torque_rate_cutoff_hz > 0):
            raise ParameterError(f"torque_rate_cutoff_hz must be None or finite and > 0, got "
                                 f"{torque_rate_cutoff_hz!r}")
        accel_estimator = check_choice(AccelEstimator, accel_estimator, "accel_estimator")
        self.sea = sea
        self.joints = tuple(joints)
        self.actuated = tuple(actuated)
        n = self.n = len(self.joints)
        self.idx = np.array([self.joints.index(j) for j in self.actuated], dtype=int)
        K, B = sea.stiffness_nm_per_rad, sea.inertia_kgm2
        self.K, self.B, self.D = K, B, sea.damping_nms_per_rad
        self.kp = B * omega_rad_s ** 2 / K
        self.kd = 2.0 * zeta * omega_rad_s * B / K
        self.fv, self.fa = float(velocity_cutoff_hz), float(accel_cutoff_hz)
        self.fe = None if torque_rate_cutoff_hz is None else float(torque_rate_cutoff_hz)
        self.accel_estimator = accel_estimator
        self.snap_psd = float(snap_psd)
        self.meas_var = float(resolution_rad) ** 2 * (1.0 / 12.0 + float(noise_counts) ** 2)
        self._kal = accel_estimator == AccelEstimator.KALMAN
        self._X = np.zeros((4, n))          # constant-jerk Kalman state [q, qd, qdd, qddd]
        self._Xp = np.zeros((4, n))
        self._kx = np.zeros((4, n))
        self._kgain = np.zeros((4, 1))
        self._F = np.eye(4)
        self._innov = np.zeros(n)
        self.exo_gravity = exo_gravity
        self.exo_id = exo_inverse_dynamics
        self.inertia_compensation = bool(inertia_compensation)
        self._w = np.zeros(13 * n)          # [prev(3n), v(3n), a(3n), q, theta, e, tau_d]
        self._xi = self._w[:9 * n]
        self._x = self._w[9 * n:]
        self._q, self._th = self._x[:n], self._x[n:2 * n]
        self._e, self.tau_d = self._x[2 * n:3 * n], self._x[3 * n:]
        self._xi_new = np.zeros(9 * n)
        self._dt = -1.0

    def _matrices(self, dt: float) -> None:
        """Filter matrices for period dt: v' = (1-al) v + al/dt (x - prev),
        a' = (1-be) a + be/dt (v' - v), prev' = x; u = G w."""
        n, m3 = self.n, 3 * self.n
        al = 1.0 - math.exp(-2.0 * math.pi * self.fv * dt)
        be = 1.0 - math.exp(-2.0 * math.pi * self.fa * dt)
        nw = 13 * n
        A = np.zeros((9 * n, nw))
        eye = np.eye(m3)
        ip, iv, ia, ix = slice(0, m3), slice(m3, 2 * m3), slice(2 * m3, 3 * m3), \
            slice(9 * n, 12 * n)
        # per-channel velocity coefficient: [q, theta] at the velocity corner, e at
        # torque_rate_cutoff_hz (None: the velocity corner, the same number)
        ale = al if self.fe is None else 1.0 - math.exp(-2.0 * math.pi * self.fe * dt)
        alv = np.concatenate([np.full(2 * n, al), np.full(n, ale)])
        A[ip, ix] = eye                                  # prev' = x
        A[iv, iv] = np.diag(1.0 - alv)                   # v' = (1-al) v + al/dt (x - prev)
        A[iv, ix] = np.diag(alv / dt)
        A[iv, ip] = np.diag(-alv / dt)
        # a' = (1-be) a + be/dt (v' - v) = (1-be) a + be/dt (-al v + al/dt (x - prev))
        A[ia, ia] = (1.0 - be) * eye
        A[ia, iv] = np.diag(-be * alv / dt)
        A[ia, ix] = np.diag(be * alv / dt ** 2)
        A[ia, ip] = np.diag(-be * alv / dt ** 2)
        self._A = A
        if self._kal:
            self._F[:] = constant_jerk_transition(dt)
            self._kgain[:, 0] = constant_jerk_gains(dt, self.snap_psd, self.meas_var)
        # u = tau_s + D thd + B qdd - kp e - kd edot, tau_s = e + tau_d; rows of the SEAs only.
        # G acts on w_new = [prev', v', a', x]: v', a' are the new estimates.
        G = np.zeros((n, nw))
        for i in self.idx:
            G[i, 9 * n + 2 * n + i] = 1.0 - self.kp       # e
            G[i, 9 * n + 3 * n + i] = 1.0                 # tau_d
            G[i, m3 + n + i] = self.D                      # v of theta
            G[i, m3 + 2 * n + i] = -self.kd                # v of e
            if self.inertia_compensation:
                G[i, 2 * m3 + i] = self.B                  # a of q
        self._G = G
        self._dt = dt

    def reset(self, frame: SensorFrame) -> None:
        self._q[:] = frame.q
        self._th[:] = frame.theta
        self.tau_d.fill(0.0)
        if self.exo_gravity is not None:
            self.exo_gravity(frame.q, self.tau_d)
        np.subtract(frame.tau_spring, self.tau_d, out=self._e)
        n = self.n
        self._xi.fill(0.0)
        self._xi[:3 * n] = self._x[:3 * n]  # prev = first reading
        self._X.fill(0.0)
        self._X[0] = frame.q                # Kalman: at the first reading, at rest

    def step(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray:
        if dt != self._dt:
            self._matrices(dt)
        self._q[:] = frame.q
        self._th[:] = frame.theta
        if self.exo_gravity is not None and self.exo_id is None:
            self.exo_gravity(frame.q, self.tau_d)
        np.subtract(frame.tau_spring, self.tau_d, out=self._e)
        np.dot(self._A, self._w, out=self._xi_new)
        self._xi[:] = self._xi_new
        if self._kal:
            # constant-jerk Kalman: x- = F x, x = x- + k (q - x-[0]); its velocity and
            # acceleration replace the filtered differences of q
            n = self.n
            X, Xp = self._X, self._Xp
            np.dot(self._F, X, out=Xp)
            np.subtract(self._q, Xp[0], out=self._innov)
            np.multiply(self._kgain, self._innov, out=self._kx)
            np.add(Xp, self._kx, out=X)
            self._xi[3 * n:4 * n] = X[1]
            self._xi[6 * n:7 * n] = X[2]
        if self.exo_id is not None:
            # the exo links' own inverse dynamics at the estimated velocity / acceleration;
            # the torque error's derivative above used the previous tick's tau_d
            n = self.n
            self.exo_id(self._q, self._xi[3 * n:4 * n], self._xi[6 * n:7 * n], self.tau_d)
            np.subtract(frame.tau_spring, self.tau_d, out=self._e)
        np.dot(self._G, self._w, out=out)
        return out


class JointPD(Controller):
    """Joint PD to a fixed or time-varying reference through the SEAs (benchmark baseline).

    ``u = kp (q_ref - q) - kd qdot_hat`` at the actuated joints (``q_ref`` set with
    :meth:`set_reference`, default: the first frame's angles).
    """

    def __init__(self, joints, actuated=("knee_l", "knee_r"), *, kp_nm_per_rad: float = 60.0,
                 kd_nms_per_rad: float = 2.0, velocity_cutoff_hz: float = 40.0):
        self.joints = tuple(joints)
        n = len(self.joints)
        self.mask = np.zeros(n)
        self.mask[[self.joints.index(j) for j in actuated]] = 1.0
        self.kp = float(kp_nm_per_rad)
        self.kd = float(kd_nms_per_rad)
        self.q_ref = np.zeros(n)
        self._q = _Differentiator(n, velocity_cutoff_hz, 15.0)
        self._tmp = np.zeros(n)

    def set_reference(self, q_ref) -> None:
        self.q_ref[:] = q_ref

    def reset(self, frame: SensorFrame) -> None:
        self._q.reset(frame.q)
        self.q_ref[:] = frame.q

    def step(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray:
        self._q.update(frame.q, dt)
        np.subtract(self.q_ref, frame.q, out=out)
        out *= self.kp
        np.multiply(self._q.v, self.kd, out=self._tmp)
        out -= self._tmp
        out *= self.mask
        return out


class ZeroTorque(Controller):
    """Motors off: u = 0 (the comparison for transparency)."""

    def reset(self, frame: SensorFrame) -> None:
        pass

    def step(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray:
        out.fill(0.0)
        return out
