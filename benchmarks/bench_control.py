"""Benchmark: one controller + observer tick (exohil.control.ImpedanceController.step) for 2
and 4 joints, against a naive numpy implementation of the same law measured in the same run
(fresh arrays every tick, ``np.linalg.inv(M)``, explicit-Euler DOB, finite-difference
velocity, no safety layer). Target: p99 <= 50 us. The controller's tick runs the compiled
kernels of exohil.control._kernels (numba; compiled on first use and cached); without numba
the same kernels run interpreted and this benchmark is ~20x slower.

Usage: python benchmarks/bench_control.py [--json] [--steps N]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from exohil.control import build_controller
from exohil.interfaces import SensorFrame
from exohil.machine import machine_info
from exohil.studies.control.testbed import TwoLinkLeg, gait_cycle


class NaiveController:
    """The same control law written the obvious way (baseline only)."""

    def __init__(self, dyn, K=635.0, B=0.1, beta=200.0):
        self.dyn, self.n = dyn, dyn.n
        self.K, self.B = K, B
        self.a = 0.5 * (dyn.sigma_1 + 2 * beta * dyn.sigma_2)
        self.Cd, self.Kd, self.Kz = 15.0, 13.0, 25.0
        self.Kv = 2 * 0.7 * np.sqrt(K * B)
        self.y = np.zeros(self.n)
        self.q_last = None
        self.d_last = None
        self.m_last = np.zeros(self.n)

    def step(self, frame, dt, ref):
        q = frame.q.copy()
        qd = np.zeros(self.n) if self.q_last is None else (q - self.q_last) / dt
        d = frame.tau_spring / self.K
        dd = np.zeros(self.n) if self.d_last is None else (d - self.d_last) / dt
        self.q_last, self.d_last = q, d
        M, C, g = self.dyn.M(q), self.dyn.C(q, qd), self.dyn.g(q)
        L = self.a * np.linalg.inv(M)
        p = self.a * qd
        self.y = self.y + dt * (-L @ self.y - L @ (frame.tau_spring - C @ qd - g + p))
        tau_hat = self.y + p
        w = np.tanh(12.0) + 1.0
        m = tau_hat / (w * self.Cd)
        dm = (m - self.m_last) / dt
        self.m_last = m
        qd_r = ref[1] - self.Kd / self.Cd * (q - ref[0]) + m
        qdd_r = ref[2] - self.Kd / self.Cd * (qd - ref[1]) + dm
        z = qd - qd_r
        u = (-self.Kz * z - tau_hat - 0.5 * np.clip(z / 0.2, -1, 1)
             + (M + self.B * np.eye(self.n)) @ qdd_r + C @ qd_r + g - self.Kv * dd)
        return np.clip(u, -60.0, 60.0)


def _frames(n, steps, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 1e-3
    base = np.tile(gait_cycle(2 * np.pi * t), (1, n // 2))
    q = base + rng.normal(0, 1e-4, base.shape)
    tau = 5 * np.sin(2 * np.pi * t)[:, None] * np.ones(n)
    return t, q, tau


def _time_ns(fn, steps):
    out = np.empty(steps)
    for k in range(steps):
        t0 = time.perf_counter_ns()
        fn(k)
        out[k] = time.perf_counter_ns() - t0
    return out


def _case(legs: int, steps: int) -> list[dict]:
    dyn = TwoLinkLeg(legs=legs)
    n = dyn.n
    t, q, tau = _frames(n, steps + 500)
    ph = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    cyc = np.tile(gait_cycle(ph), (1, legs))
    ctl = build_controller("normative", dyn, {"K": 635.0, "B": 0.1}, reference=cyc,
                           follow_heel_strikes=False)
    frame = SensorFrame.zeros(n)
    frame.q[:] = q[0]
    ctl.reset(frame)
    out = np.zeros(n)
    naive = NaiveController(dyn, beta=ctl.dob.beta)
    ref = np.zeros((3, n))

    def ours(k):
        frame.t_s = t[k] + 1e-3
        frame.q[:] = q[k]
        frame.tau_spring[:] = tau[k]
        ctl.step(frame, 1e-3, out)

    def base(k):
        frame.t_s = t[k] + 1e-3
        frame.q[:] = q[k]
        frame.tau_spring[:] = tau[k]
        ctl.reference.evaluate(frame, 1e-3, ref)
        naive.step(frame, 1e-3, ref)

    with np.errstate(all="ignore"):
        _time_ns(ours, 500)
        _time_ns(base, 500)
        a = _time_ns(lambda k: ours(k + 500), steps) / 1e3
        b = _time_ns(lambda k: base(k + 500), steps) / 1e3
    cases = []
    for metric, fn in (("median", np.median), ("p99", lambda x: np.percentile(x, 99))):
        v, bv = float(fn(a)), float(fn(b))
        cases.append({"name": f"controller_observer_step_{n}dof", "metric": metric,
                      "unit": "us", "value": v, "baseline": "naive_numpy",
                      "baseline_value": bv, "speedup": bv / v})
    return cases


def run(steps: int = 5000) -> dict:
    cases = []
    for legs in (1, 2):
        cases += _case(legs, steps)
    machine = machine_info()
    return {"benchmark": "control", "machine": machine, "cases": cases}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    ap.add_argument("--steps", type=int, default=5000)
    args = ap.parse_args()
    res = run(args.steps)
    for c in res["cases"]:
        print(f"{c['name']:34s} {c['metric']:6s} {c['value']:8.1f} us   naive "
              f"{c['baseline_value']:8.1f} us   speedup {c['speedup']:.2f}x")
    print("target: p99 <= 50 us")
    if args.json:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
