"""Small helpers shared by several test files (imported as ``_helpers``: pytest puts the
tests directory on ``sys.path``)."""

from __future__ import annotations

import numpy as np

from exohil.control._testbed import gait_cycle
from exohil.runtime.interfaces import SensorFrame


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
