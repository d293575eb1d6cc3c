"""Small helpers shared by several test files (``from tests._helpers import ...``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exohil.interfaces import SensorFrame
from exohil.studies.control.testbed import gait_cycle

#: the checkout, and ``../shared`` beside it (absent on a user's machine)
REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def push_stream(scorer, tau, q, ph):
    """Push a whole stream into a StreamingScorer; [(tick, score, valid)] of every emission."""
    out = []
    for k in range(ph.size):
        if scorer.push(tau[k], q[k], ph[k]):
            out.append((k, scorer.score, scorer.valid))
    return out


class WalkingFrames:
    """Synthetic 1 kHz walking frames for controller tests: ``n`` joints (pairs of hip/knee
    gait cycles, 1.1 s stride, 2e-5 rad noise) and spring torques (6 N*m at 1.3 Hz, 0.02 N*m
    noise, theta consistent with the spring of stiffness ``K``). ``fill(k)`` writes tick k
    into ``frame``."""

    def __init__(self, n_ticks: int, n: int, K: float, seed: int = 3):
        rng = np.random.default_rng(seed)
        self.t = (np.arange(n_ticks) + 1) * 1e-3
        self.q = (np.tile(gait_cycle(2 * np.pi * self.t / 1.1), (1, n // 2))
                  + rng.normal(0, 2e-5, (n_ticks, n)))
        self.tau = (6.0 * np.sin(2 * np.pi * 1.3 * self.t)[:, None] * np.linspace(0.5, 1.0, n)
                    + rng.normal(0, 0.02, (n_ticks, n)))
        self.K = float(K)
        self.frame = SensorFrame.zeros(n)

    def fill(self, k: int) -> SensorFrame:
        f = self.frame
        f.t_s = self.t[k]
        f.q[:] = self.q[k]
        f.theta[:] = self.q[k] + self.tau[k] / self.K
        f.tau_spring[:] = self.tau[k]
        f.valid = True
        return f


def exo_inverse_dynamics(dyn):
    """``f(q, qd, qdd, out) = M qdd + C qd + g`` of ``dyn`` (the exo-link inverse dynamics a
    :class:`~exohil.control._baseline.TransparentController` takes)."""
    n = dyn.n
    M, C, g = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)

    def f(q, qd, qdd, out):
        dyn.M(q, out=M)
        dyn.C(q, qd, out=C)
        dyn.g(q, out=g)
        out[:] = M @ qdd + C @ qd + g
        return out
    return f


def run_transparent_laws(base_kw=None, params_kw=None, n_ticks: int = 1500):
    """The compiled transparent torque loop (``ImpedanceController`` in transparent mode,
    ``transparent_law="torque_loop"`` with ``params_kw``) and ``TransparentController`` (with
    ``base_kw``) on the same synthetic walking frames of the 2-DoF testbed leg.

    Returns the two command series (n_ticks - 301, n) after the 0.2 s start-up ramp and the
    SEA's torque limit (N*m)."""
    from exohil.control import ControllerParams, build_controller
    from exohil.control._baseline import TransparentController
    from exohil.dynamics import SEAParams
    from exohil.studies.control.testbed import TwoLinkLeg
    dyn = TwoLinkLeg(legs=2)
    n = dyn.n
    sea = SEAParams()
    joints = tuple(f"j{i}" for i in range(n))
    params = ControllerParams().replace(motor_damping=sea.damping_nms_per_rad,
                                        transparent_law="torque_loop", **(params_kw or {}))
    ctl = build_controller("transparent", dyn, sea, params=params)
    base = TransparentController(sea, joints, joints,
                                 exo_gravity=lambda q, out: dyn.g(q, out=out),
                                 exo_inverse_dynamics=exo_inverse_dynamics(dyn),
                                 **(base_kw or {}))
    w = WalkingFrames(n_ticks, n, sea.K)
    frame = w.fill(0)
    ctl.reset(frame)
    base.reset(frame)
    u1, u2 = np.zeros(n), np.zeros(n)
    U1, U2 = [], []
    for k in range(1, len(w.t)):
        w.fill(k)
        U1.append(ctl.step(frame, 1e-3, u1).copy())
        U2.append(base.step(frame, 1e-3, u2).copy())
    return np.array(U1)[300:], np.array(U2)[300:], sea.torque_limit_nm
