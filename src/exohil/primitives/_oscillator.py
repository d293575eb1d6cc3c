r"""Adaptive oscillator: the paper's *canonical system* (section VI) and eq. omega.

Per joint i and harmonic j = 1..M ("eq. canonical_ome"):

.. math::

    \dot\phi_{ij} = j\,\Omega_i - k_{c1} e_i \sin\phi_{ij},\qquad
    \dot\Omega_i = -k_{c1} e_i \sin\phi_{i1},\qquad
    \dot A_{ij} = k_{c2} e_i \cos\phi_{ij},

.. math::

    \tilde q_{di} = A_{i0} + \sum_{j=1}^{M} A_{ij}\cos\phi_{ij},\qquad
    e_i = q_i - \tilde q_{di},\qquad
    \Omega_c = \frac{1}{N_a}\sum_{i}^{N_a}\Omega_i \quad\text{("eq. omega")}.

Departures, each for a stated reason (also in docs/decisions/index.md):

* **Offset term** :math:`A_{i0}` with :math:`\dot A_{i0} = k_{c2} e_i` (Righetti / Ronsse
  form). The paper's sum has no constant term, but joint angles have a large mean (hip about
  0.3 rad); without it e_i carries that mean and drags the phases.
* **Stop guard.** A running (exponential, time constant ``amplitude_tau_s``) estimate of each
  joint's oscillation amplitude sqrt(2 var(q)) is kept; while it is below
  ``min_amplitude_rad`` the joint is *not moving*: its Omega, A and offset are frozen and its
  phases run freely at the frozen Omega. This stops the known failure of adaptive oscillators
  when the wearer stands still (the error no longer carries frequency information, Omega
  drifts or collapses and the amplitudes decay to zero, so restarting takes long). Hysteresis:
  a joint counts as moving again above 1.25 x the threshold.
* **Frequency band.** Omega_i is clamped to [``omega_min_rad_s``, ``omega_max_rad_s``]
  (default 0.25..3 Hz, the range of human stride frequencies with margin), so noise or a
  stop can never drive it to zero, negative or runaway values.
* **Gait phase.** The DMP needs phase 0 at heel strike, the oscillator's phi_i1 is the phase
  of the fundamental cosine. :meth:`AdaptiveOscillator.set_phase_reference` takes a reference
  cycle and stores the offset between the two; the reported phase is then the circular mean
  over the moving active joints of phi_i1 + offset_i (+ pi where A_i1 < 0). Without a
  reference it is the phase of the first moving active joint alone (joints in anti-phase, such
  as the two knees, would cancel in a mean). Omega_c and the phase hold / free-run at the
  last Omega_c when no active joint moves.

Integration: explicit Euler at the caller's dt (the paper's gains are stable for dt <= 5 ms).
"""

from __future__ import annotations

import math

import numpy as np

from exohil.errors import DataError, ParameterError
from exohil.primitives._checks import check_finite_array, check_n_joints, check_positive

TWO_PI = 2.0 * math.pi


class AdaptiveOscillator:
    """Adaptive frequency oscillators, one per joint, giving a gait phase and frequency.

    Parameters
    ----------
    n_joints : int
    n_harmonics : int, default 5
        M (the authors use 5).
    k_c1 : float, default 10.0
        Phase/frequency coupling (the authors' K); assumes angles in radians.
    k_c2 : float, default 4.0
        Amplitude learning rate (the authors' eta).
    omega0_rad_s : float, default 2 pi
        Initial Omega_i (1 Hz stride).
    active : sequence of bool (n_joints,), optional
        The N_a actuated joints averaged in eq. omega (default all).
    omega_min_rad_s, omega_max_rad_s : float
        Clamp band of Omega_i (default 2 pi x 0.25 and 2 pi x 3.0).
    min_amplitude_rad : float, default 0.05
        Stop guard threshold (about 3 deg of oscillation amplitude).
    amplitude_tau_s : float, default 0.3
        Time constant of the amplitude estimate.
    """

    def __init__(self, n_joints: int, n_harmonics: int = 5, k_c1: float = 10.0,
                 k_c2: float = 4.0, omega0_rad_s: float = TWO_PI, active=None,
                 omega_min_rad_s: float = TWO_PI * 0.25, omega_max_rad_s: float = TWO_PI * 3.0,
                 min_amplitude_rad: float = 0.05, amplitude_tau_s: float = 0.3):
        self.n_joints = check_n_joints(n_joints)
        if isinstance(n_harmonics, bool) or int(n_harmonics) != n_harmonics or n_harmonics < 1:
            raise ParameterError(f"n_harmonics must be an integer >= 1, got {n_harmonics!r}")
        self.n_harmonics = int(n_harmonics)
        self.k_c1 = check_positive("k_c1", k_c1)
        self.k_c2 = check_positive("k_c2", k_c2)
        self.omega_min_rad_s = check_positive("omega_min_rad_s", omega_min_rad_s)
        self.omega_max_rad_s = check_positive("omega_max_rad_s", omega_max_rad_s)
        if self.omega_max_rad_s <= self.omega_min_rad_s:
            raise ParameterError("omega_max_rad_s must exceed omega_min_rad_s")
        self.omega0_rad_s = check_positive("omega0_rad_s", omega0_rad_s)
        if not self.omega_min_rad_s <= self.omega0_rad_s <= self.omega_max_rad_s:
            raise ParameterError(f"omega0_rad_s={omega0_rad_s} is outside the band "
                                 f"[{self.omega_min_rad_s:.3f}, {self.omega_max_rad_s:.3f}]")
        self.min_amplitude_rad = check_positive("min_amplitude_rad", min_amplitude_rad)
        self.amplitude_tau_s = check_positive("amplitude_tau_s", amplitude_tau_s)
        act = (np.ones(self.n_joints, dtype=bool) if active is None
               else np.asarray(active, dtype=bool).reshape(-1))
        if act.shape != (self.n_joints,) or not act.any():
            raise ParameterError("active must be n_joints booleans with at least one True")
        self.active = act
        self._active = [bool(a) for a in act]
        self.phase_offset_rad = np.zeros(self.n_joints)
        self._offset_ref = [0.0] * self.n_joints
        self._has_reference = False
        self.reset()

    # The state lives in Python lists of floats: for the few joints and harmonics of a leg
    # (2-4 x 5) scalar math is several times faster than numpy's per-call overhead, and it
    # allocates nothing that outlives the step. The array views below are for inspection.
    @property
    def phi_(self) -> np.ndarray:
        """Phases phi_ij (rad), shape (n_joints, M) (a copy)."""
        return np.array(self._phi)

    @property
    def A_(self) -> np.ndarray:
        """Amplitudes A_ij (rad), shape (n_joints, M) (a copy)."""
        return np.array(self._amp)

    @property
    def offset_(self) -> np.ndarray:
        """Learned offsets A_i0 (rad), shape (n_joints,)."""
        return np.array(self._off)

    @property
    def omega_(self) -> np.ndarray:
        """Per-joint frequencies Omega_i (rad/s), shape (n_joints,)."""
        return np.array(self._om)

    @property
    def amplitude_(self) -> np.ndarray:
        """Running oscillation amplitude estimate sqrt(2 var q_i) (rad), (n_joints,)."""
        return np.sqrt(2.0 * np.array(self._var))

    @property
    def moving_(self) -> np.ndarray:
        """Stop guard state per joint (True = adapting), (n_joints,) bool."""
        return np.array(self._moving, dtype=bool)

    def reset(self) -> AdaptiveOscillator:
        """Back to the initial state (Omega = omega0, zero amplitudes); returns self."""
        nj, m = self.n_joints, self.n_harmonics
        self._phi = [[0.0] * m for _ in range(nj)]
        self._amp = [[0.0] * m for _ in range(nj)]
        self._off = [0.0] * nj
        self._om = [self.omega0_rad_s] * nj
        self._mean = [0.0] * nj
        self._var = [0.0] * nj
        self._moving = [False] * nj
        self._qbuf = [0.0] * nj
        self._started = False
        self.omega_c_ = self.omega0_rad_s
        self.phase_ = 0.0
        return self

    def set_phase_reference(self, q_cycle) -> AdaptiveOscillator:
        """Align the reported phase with a reference cycle's phase (0 = its first sample).

        ``q_cycle`` (n_points, n_joints): one cycle at phases ``linspace(0, 2 pi, n)`` (e.g.
        ``RhythmicDMP.trajectory()``). Each joint's offset is the phase of the cycle's
        fundamental: q ~ R cos(phase - theta) means phi_i1 ~ phase - theta. Returns self.
        """
        q = check_finite_array("q_cycle", q_cycle, ndim=2)
        if q.shape[1] != self.n_joints or q.shape[0] < 8:
            raise DataError(f"q_cycle must be (n_points >= 8, {self.n_joints}), got {q.shape}")
        m = q.shape[0] - 1
        phase = TWO_PI * np.arange(m) / m
        a1 = 2.0 / m * (q[:m] * np.cos(phase)[:, None]).sum(axis=0)
        b1 = 2.0 / m * (q[:m] * np.sin(phase)[:, None]).sum(axis=0)
        self.phase_offset_rad = np.arctan2(b1, a1)
        self._offset_ref = [float(v) for v in self.phase_offset_rad]
        self._has_reference = True
        return self

    def step(self, q, dt: float):
        """Feed one sample ``q`` (n_joints,) rad taken ``dt`` s after the previous one.

        Returns ``(phase_rad, omega_rad_s)``: the gait phase in [0, 2 pi) and Omega_c (eq.
        omega). Allocation-free (scalar state, no arrays made). NaN/inf in q or a
        non-positive dt raise DataError / ParameterError (the state is left unchanged).
        """
        if not (0.0 < dt < math.inf):
            raise ParameterError(f"dt must be finite and > 0, got {dt!r}")
        nj = self.n_joints
        try:
            n_q = len(q)
        except TypeError:
            raise DataError(f"q must be a sequence of {nj} angles, got {q!r}") from None
        if n_q != nj:
            raise DataError(f"q must have shape ({nj},), got length {n_q}")
        qs = self._qbuf
        for i in range(nj):
            v = float(q[i])
            if not (-math.inf < v < math.inf):
                raise DataError("oscillator input contains NaN or inf",
                                fix="hold the last valid sample or reset the oscillator")
            qs[i] = v
        if not self._started:
            self._started = True
            for i in range(nj):
                self._mean[i] = qs[i]
                self._off[i] = qs[i]
        a_mon = min(dt / self.amplitude_tau_s, 1.0)
        thr_stop = self.min_amplitude_rad
        thr_stop2 = 0.5 * thr_stop * thr_stop                  # var = amplitude^2 / 2
        thr_go2 = 0.5 * (1.25 * thr_stop) ** 2                 # hysteresis: 1.25 x
        k1dt, k2dt = self.k_c1 * dt, self.k_c2 * dt
        om_lo, om_hi = self.omega_min_rad_s, self.omega_max_rad_s
        m = self.n_harmonics
        s_sin = s_cos = s_om = 0.0
        n_act = n_om = 0
        for i in range(nj):
            qi = qs[i]
            # amplitude monitor (stop guard) with hysteresis
            d = qi - self._mean[i]
            self._mean[i] += a_mon * d
            var = self._var[i] + a_mon * (d * d - self._var[i])
            self._var[i] = var
            if self._moving[i]:
                if var < thr_stop2:
                    self._moving[i] = False
            elif var > thr_go2:
                self._moving[i] = True
            phi, amp = self._phi[i], self._amp[i]
            om = self._om[i]
            if self._moving[i]:
                qh = self._off[i]
                for j in range(m):
                    qh += amp[j] * math.cos(phi[j])
                e = qi - qh                                    # e_i = q_i - q~_i
                g1, g2 = k1dt * e, k2dt * e
                s1 = math.sin(phi[0])
                for j in range(m):
                    p = phi[j]
                    amp[j] += g2 * math.cos(p)                 # A' = k_c2 e cos(phi)
                    phi[j] = (p + (j + 1) * om * dt - g1 * math.sin(p)) % TWO_PI
                self._off[i] += g2
                om -= g1 * s1                                  # Omega' = -k_c1 e sin(phi_1)
                om = om_lo if om < om_lo else (om_hi if om > om_hi else om)
                self._om[i] = om
                if self._active[i] and (self._has_reference or n_act == 0):
                    ph = phi[0] + self._offset_ref[i]
                    if amp[0] < 0.0:
                        ph += math.pi
                    s_sin += math.sin(ph)
                    s_cos += math.cos(ph)
                    n_act += 1
                if self._active[i]:
                    s_om += om
                    n_om += 1
            else:                                              # frozen: free-running phases
                for j in range(m):
                    phi[j] = (phi[j] + (j + 1) * om * dt) % TWO_PI
        if n_act:
            self.omega_c_ = s_om / n_om
            self.phase_ = math.atan2(s_sin, s_cos) % TWO_PI
        else:
            self.phase_ = (self.phase_ + self.omega_c_ * dt) % TWO_PI
        return self.phase_, self.omega_c_
