"""Model-based joint-velocity estimator: a Kalman filter of the two-mass SEA with known input.

The kinematic filter (:class:`~exohil.control.KinematicKalman`) sees only the joint encoder
and models the joint's jerk as white noise; with a 2048-line encoder at 1 kHz its velocity
has 0.07-0.08 rad/s RMS error on the simulator (noise + lag). This estimator uses what else
the robot knows: the motor-side encoder, the spring, the rotor and the motor command.

Model per SEA joint (states ``x = [q, qd, theta, theta_dot, d]``; not an equation of the
paper, whose eqs. dynRobot / dynSEA it restates for one joint):

.. math::
    M_j \\ddot q &= K(\\theta - q) + d + w_j,\\qquad
    B\\ddot\\theta + D\\dot\\theta = u - K(\\theta - q) + w_m,\\qquad
    \\dot d = w_d

``M_j`` is a constant joint inertia (see :class:`SEAKalman`), ``d`` everything on the joint
side that the spring does not explain (the cuff torque, the inertia beyond ``M_j``,
gravity, Coriolis) as a random walk, ``u`` the motor torque the controller commanded,
``w_m, w_j, w_d`` white noises of spectral densities ``motor_psd`` ((N*m)^2 s),
``joint_psd`` ((N*m)^2 s) and ``d_psd`` ((N*m/s)^2 s). Measurements ``q`` and ``theta``
(quantised: variance ``res^2/12 + (noise_counts res)^2``).

Discretisation is exact for a piecewise-constant ``u`` (matrix exponential of the augmented
system; process noise by van Loan's method); the gain is the steady state of the filter's
Riccati equation (:func:`scipy.linalg.solve_discrete_are`) at the nominal ``dt``.

Timing: the reading used at a tick is ``delay_ticks`` old, so the update propagates with
the command applied over the tick before the reading (``delay_ticks + 1`` ticks ago), and
the output is predicted over ``horizon_s`` from the reading with the commands applied since
(the newest one for the fraction of a tick beyond the known ones): the same prediction the
kinematic filter does with its acceleration (``ControllerParams.latency_s``).

Envelope: with ``envelope=True`` the propagated command is first limited like the plant's
actuator (``|u| <= u_max``, and ``|u| <= u_max (1 - |theta_dot| / w_max)`` in the direction
of motion) at the estimated ``theta_dot``: a real drive knows its commanded current, not
what the torque-speed limit cut from it, but its datasheet gives the curve.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from exohil.control import _kernels as _K
from exohil.errors import ParameterError

NX = _K.SEA_NX
H_MEAS = np.array([[1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0, 0.0]])


def sea_model(M_j: float, K: float, B: float, D: float = 0.0):  # noqa: N803
    """Continuous model ``x' = A x + b u + E w`` of one SEA joint.

    Returns ``A`` (5, 5), ``b`` (5,), ``E`` (5, 3) (noise inputs: motor torque, joint torque,
    rate of ``d``), for the state ``[q, qd, theta, theta_dot, d]``.
    """
    A = np.zeros((NX, NX))
    A[0, 1] = 1.0
    A[1, 0], A[1, 2], A[1, 4] = -K / M_j, K / M_j, 1.0 / M_j
    A[2, 3] = 1.0
    A[3, 0], A[3, 2], A[3, 3] = K / B, -K / B, -D / B
    b = np.zeros(NX)
    b[3] = 1.0 / B
    E = np.zeros((NX, 3))
    E[3, 0] = 1.0 / B
    E[1, 1] = 1.0 / M_j
    E[4, 2] = 1.0
    return A, b, E


def discretise(A: np.ndarray, b: np.ndarray, Qc: np.ndarray, dt: float):  # noqa: N803
    """Exact discretisation over ``dt`` for a piecewise-constant input.

    Returns ``Phi = e^{A dt}`` (5, 5), ``Gamma = int_0^dt e^{A s} ds b`` (5,) and the process
    noise ``Qd = int_0^dt e^{A s} Qc e^{A^T s} ds`` (5, 5) (van Loan).
    """
    nx = A.shape[0]
    aug = np.zeros((nx + 1, nx + 1))
    aug[:nx, :nx] = A
    aug[:nx, nx] = b
    e = expm(aug * dt)
    Phi, Gam = e[:nx, :nx], e[:nx, nx].copy()
    vl = np.zeros((2 * nx, 2 * nx))
    vl[:nx, :nx] = -A
    vl[:nx, nx:] = Qc
    vl[nx:, nx:] = A.T
    f = expm(vl * dt)
    Qd = f[nx:, nx:].T @ f[:nx, nx:]
    return Phi.copy(), Gam, 0.5 * (Qd + Qd.T)


def sea_kalman_design(dt: float, M_j: float, K: float, B: float, D: float = 0.0, *,  # noqa: N803
                      d_psd: float, motor_psd: float, joint_psd: float,
                      meas_var_q: float, meas_var_theta: float):
    """Steady-state filter of :func:`sea_model` sampled at ``dt``.

    Returns ``(Phi, Gamma, gain, P)``: ``gain`` (5, 2) for the innovation of ``[q, theta]``,
    ``P`` (5, 5) the steady-state prior (predicted) covariance, the solution of

    .. math:: P = \\Phi P \\Phi^T - \\Phi P H^T (H P H^T + R)^{-1} H P \\Phi^T + Q_d,
              \\qquad L = P H^T (H P H^T + R)^{-1}
    """
    for name, v in (("dt", dt), ("M_j", M_j), ("K", K), ("B", B), ("meas_var_q", meas_var_q),
                    ("meas_var_theta", meas_var_theta)):
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(f"sea_kalman_design: {name} must be finite and > 0, got {v}")
    for name, v in (("D", D), ("d_psd", d_psd), ("motor_psd", motor_psd),
                    ("joint_psd", joint_psd)):
        if not (math.isfinite(v) and v >= 0):
            raise ParameterError(f"sea_kalman_design: {name} must be finite and >= 0, got {v}")
    if not d_psd > 0:
        raise ParameterError("sea_kalman_design: d_psd must be > 0 (d is otherwise a "
                             "constant the filter cannot follow)")
    A, b, E = sea_model(M_j, K, B, D)
    Qc = E @ np.diag([motor_psd, joint_psd, d_psd]) @ E.T
    Phi, Gam, Qd = discretise(A, b, Qc, dt)
    R = np.diag([meas_var_q, meas_var_theta])
    P = solve_discrete_are(Phi.T, H_MEAS.T, Qd, R)
    S = H_MEAS @ P @ H_MEAS.T + R
    gain = P @ H_MEAS.T @ np.linalg.inv(S)
    return Phi, Gam, gain, P


class SEAKalman:
    """Steady-state Kalman filter of the SEA model for ``ns`` joints (see module docstring).

    Parameters
    ----------
    ns : int
        Number of SEA joints.
    dt : float
        Nominal tick (s); the gains are designed for it (another ``dt`` redesigns: allocates).
    inertia_kgm2, K, B : float or array (ns,)
        Joint inertia ``M_j``, spring stiffness, rotor inertia.
    D : float or array (ns,)
        Motor-side viscous damping (N*m*s/rad).
    resolution_q_rad, resolution_theta_rad : float
        Encoder quantisation steps (rad).
    noise_counts : float
        Encoder noise before quantisation (counts RMS).
    d_psd, motor_psd, joint_psd : float
        Process-noise spectral densities (see module docstring).
    delay_ticks : int
        Age of a reading in ticks (the sensor latency).
    horizon_s : float
        Prediction from the reading's time to the output (s), >= 0.
    torque_limit, speed_limit : float or array (ns,)
        The actuator's envelope (used when ``envelope``).
    envelope : bool
        Limit the propagated command like the actuator's torque-speed envelope.

    Attributes (views, updated in place)
    ----------
    X : array (ns, 5)
        Filtered state at the reading's time.
    Xl : array (ns, 5)
        The state predicted over ``horizon_s``; ``q_hat = Xl[:, 0]``, ``qd_hat = Xl[:, 1]``.
    """

    def __init__(self, ns: int, dt: float = 1e-3, *, inertia_kgm2, K, B, D=0.0,
                 resolution_q_rad: float, resolution_theta_rad: float,
                 noise_counts: float = 0.3, d_psd: float = 1e5, motor_psd: float = 1e-2,
                 joint_psd: float = 0.0, delay_ticks: int = 1, horizon_s: float = 1.5e-3,
                 torque_limit=np.inf, speed_limit=np.inf, envelope: bool = True):
        if int(ns) < 1:
            raise ParameterError(f"SEAKalman needs ns >= 1, got {ns}")
        if not (isinstance(delay_ticks, (int, np.integer)) and 0 <= delay_ticks <= 50):
            raise ParameterError(f"SEAKalman delay_ticks must be an integer in [0, 50], "
                                 f"got {delay_ticks!r}")
        if not (math.isfinite(horizon_s) and 0 <= horizon_s < 0.05):
            raise ParameterError(f"SEAKalman horizon_s must be in [0, 0.05) s, got {horizon_s}")
        for name, v in (("resolution_q_rad", resolution_q_rad),
                        ("resolution_theta_rad", resolution_theta_rad)):
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"SEAKalman {name} must be finite and > 0, got {v}")
        if not (math.isfinite(noise_counts) and noise_counts >= 0):
            raise ParameterError(f"SEAKalman noise_counts must be >= 0, got {noise_counts}")
        self.ns = ns = int(ns)

        def vec(x, name):
            a = np.broadcast_to(np.asarray(x, dtype=float), (ns,)).copy()
            if np.any(np.isnan(a)):
                raise ParameterError(f"SEAKalman {name} must not be NaN")
            return a

        self.M_j = vec(inertia_kgm2, "inertia_kgm2")
        self.K = vec(K, "K")
        self.B = vec(B, "B")
        self.D = vec(D, "D")
        self.meas_var_q = resolution_q_rad ** 2 * (1.0 / 12.0 + noise_counts ** 2)
        self.meas_var_theta = resolution_theta_rad ** 2 * (1.0 / 12.0 + noise_counts ** 2)
        self.psd = (float(d_psd), float(motor_psd), float(joint_psd))
        self.delay_ticks = int(delay_ticks)
        self.horizon_s = float(horizon_s)
        self.env = np.zeros((3, ns))
        self.env[0] = vec(torque_limit, "torque_limit")
        self.env[1] = vec(speed_limit, "speed_limit")
        if np.any(self.env[:2] <= 0):
            raise ParameterError("SEAKalman torque_limit and speed_limit must be > 0")
        self.env[2] = 1.0 if envelope else 0.0
        self.env[:2][~np.isfinite(self.env[:2])] = 1e300
        self.Phi = np.zeros((ns, NX, NX))
        self.Gam = np.zeros((ns, NX))
        self.PhiF = np.zeros((ns, NX, NX))
        self.GamF = np.zeros((ns, NX))
        self.gain = np.zeros((ns, NX, 2))
        self.X = np.zeros((ns, NX))
        self.Xl = np.zeros((ns, NX))
        self._Xp = np.zeros((ns, NX))
        self.ring = np.zeros((self.delay_ticks + 1, ns))
        self.idx = np.arange(ns, dtype=np.int64)
        self.q_hat, self.qd_hat = self.Xl[:, 0], self.Xl[:, 1]
        self._dt = -1.0
        self.n_full = 0
        self._set_dt(float(dt))

    def _set_dt(self, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ParameterError(f"SEAKalman dt must be finite and > 0, got {dt}")
        d_psd, motor_psd, joint_psd = self.psd
        self.n_full = min(self.delay_ticks, int(math.floor(self.horizon_s / dt + 1e-9)))
        frac = max(self.horizon_s - self.n_full * dt, 0.0)
        for c in range(self.ns):
            Phi, Gam, gain, _ = sea_kalman_design(
                dt, self.M_j[c], self.K[c], self.B[c], self.D[c], d_psd=d_psd,
                motor_psd=motor_psd, joint_psd=joint_psd, meas_var_q=self.meas_var_q,
                meas_var_theta=self.meas_var_theta)
            self.Phi[c], self.Gam[c], self.gain[c] = Phi, Gam, gain
            A, b, _ = sea_model(self.M_j[c], self.K[c], self.B[c], self.D[c])
            if frac > 0:
                PhiF, GamF, _ = discretise(A, b, np.zeros((NX, NX)), frac)
            else:
                PhiF, GamF = np.eye(NX), np.zeros(NX)
            self.PhiF[c], self.GamF[c] = PhiF, GamF
        self._dt = dt

    def reset(self, q, theta, qd=None, d=None) -> None:
        """Start at angles ``q, theta`` (ns,), joint and rotor velocity ``qd`` (default 0),
        ``d`` (default ``-K (theta - q)``: at rest), no command history."""
        q = np.asarray(q, dtype=float)
        th = np.asarray(theta, dtype=float)
        X = self.X
        X[:, 0] = q
        X[:, 2] = th
        X[:, 1] = 0.0 if qd is None else qd
        X[:, 3] = X[:, 1]
        X[:, 4] = -self.K * (th - q) if d is None else d
        self.Xl[...] = X
        self.ring[...] = 0.0

    def push_command(self, u_last: np.ndarray, idx: np.ndarray | None = None) -> None:
        """Record the command emitted on the previous tick (``u_last[idx]``)."""
        _K.sea_push_command(self.ring, u_last, self.idx if idx is None else idx)

    def predict(self) -> None:
        """A tick without a reading: propagate the state (and the output) only."""
        _K.sea_kalman_predict(self.Phi, self.Gam, self.X, self._Xp, self.ring, self.env)
        _K.sea_latency_predict(self.Phi, self.Gam, self.PhiF, self.GamF, self.X, self.Xl,
                               self._Xp, self.ring, self.env, self.n_full)

    def step(self, q: np.ndarray, theta: np.ndarray, u_last: np.ndarray, dt: float,
             idx: np.ndarray | None = None) -> np.ndarray:
        """One tick: record ``u_last`` (the previous tick's command), fuse the reading
        ``q[idx], theta[idx]``, predict over the horizon. Returns ``qd_hat`` (ns,)."""
        if dt != self._dt:
            self._set_dt(dt)
        ix = self.idx if idx is None else idx
        _K.sea_push_command(self.ring, u_last, ix)
        _K.sea_kalman_update(self.Phi, self.Gam, self.gain, self.X, self._Xp, self.ring,
                             self.env, q, theta, ix)
        _K.sea_latency_predict(self.Phi, self.Gam, self.PhiF, self.GamF, self.X, self.Xl,
                               self._Xp, self.ring, self.env, self.n_full)
        return self.qd_hat
