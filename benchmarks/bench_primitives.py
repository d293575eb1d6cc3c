"""Benchmark: DMP + oscillator per-step time and batch DMP rollout throughput.

Cases (each against a baseline measured in the same run):

- ``step_2j`` / ``step_4j``: one control tick = ``AdaptiveOscillator.step(q, dt)`` followed by
  ``RhythmicDMP.step(phase, omega, dt, out)`` (q_d, qd_d, qdd_d), for 2 and 4 joints, J = 20,
  M = 5 harmonics. Metrics: median and p99 of the per-tick time (us). Baseline ``naive``: a
  straightforward per-sample pure-Python implementation of the same tick (the oscillator's
  equations in lists and ``math``; the DMP's output system integrated by explicit Euler with
  all J kernels evaluated every tick, as the authors' loop does).
- ``batch_rollout``: ``RhythmicDMP.trajectory_batch`` of B = 256 weight matrices (2 joints,
  101 points per cycle). Metric: throughput in cycles per second. Baseline ``naive``: per
  weight matrix, a per-sample Python Euler rollout at dt = 1 ms over two cycles (the first
  one discarded as transient), sampled at 101 points.

``speedup`` is > 1 when exohil is faster: ``baseline_value / value`` for times and
``value / baseline_value`` for throughput.

Usage: ``python benchmarks/bench_primitives.py [--json] [--quick]``. With ``--json`` the last
line is one JSON object ``{"benchmark": "primitives", "machine": {...}, "cases": [...]}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from exohil.machine import machine_info
from exohil.primitives import AdaptiveOscillator, RhythmicDMP

TWO_PI = 2.0 * math.pi
DT = 1e-3


class NaiveTick:
    """Pure-Python oscillator + Euler-integrated DMP, one sample at a time (the baseline)."""

    def __init__(self, W, n_harmonics=5, k1=10.0, k2=4.0, alpha=10.0):
        self.W = [list(map(float, row)) for row in W]
        self.nj, self.J = len(self.W), len(self.W[0])
        self.h = 2.5 * self.J
        self.c = [TWO_PI * j / self.J for j in range(self.J)]
        self.alpha, self.beta = alpha, alpha / 4.0
        self.M, self.k1, self.k2 = n_harmonics, k1, k2
        self.phi = [[0.0] * self.M for _ in range(self.nj)]
        self.A = [[0.0] * self.M for _ in range(self.nj)]
        self.off = [0.0] * self.nj
        self.om = [TWO_PI] * self.nj
        self.y = [0.0] * self.nj
        self.z = [0.0] * self.nj

    def step(self, q, dt):
        for i in range(self.nj):
            qh = self.off[i] + sum(a * math.cos(p)
                                   for a, p in zip(self.A[i], self.phi[i], strict=True))
            e = q[i] - qh
            s1 = math.sin(self.phi[i][0])
            for j in range(self.M):
                p = self.phi[i][j]
                self.A[i][j] += dt * self.k2 * e * math.cos(p)
                self.phi[i][j] = (p + dt * ((j + 1) * self.om[i] - self.k1 * e * math.sin(p))
                                  ) % TWO_PI
            self.off[i] += dt * self.k2 * e
            self.om[i] = min(max(self.om[i] - dt * self.k1 * e * s1, 0.25 * TWO_PI), 3 * TWO_PI)
        omega = sum(self.om) / self.nj
        phase = math.atan2(sum(math.sin(p[0]) for p in self.phi),
                           sum(math.cos(p[0]) for p in self.phi)) % TWO_PI
        psi = [math.exp(self.h * (math.cos(phase - cj) - 1.0)) for cj in self.c]
        spsi = sum(psi)
        out = []
        for i in range(self.nj):
            f = sum(p * w for p, w in zip(psi, self.W[i], strict=True)) / spsi
            zdot = -omega * (self.alpha * (self.beta * self.y[i] + self.z[i]) + f)
            out.append((self.y[i], omega * self.z[i], omega * zdot))
            self.y[i] += dt * omega * self.z[i]
            self.z[i] += dt * zdot
        return out


def _percentiles_us(samples_ns):
    a = np.asarray(samples_ns, dtype=np.float64) / 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def bench_step(n_joints, n_steps, rng):
    W = rng.normal(size=(n_joints, 20))
    dmp = RhythmicDMP(n_joints).set_weights(W)
    osc = AdaptiveOscillator(n_joints)
    naive = NaiveTick(W)
    t = np.arange(n_steps) * DT
    q = 0.4 * np.cos(TWO_PI * t[:, None] + np.arange(n_joints)[None, :]) + 0.2
    q += 0.01 * rng.normal(size=q.shape)
    out = np.empty((3, n_joints))
    qs = [q[i] for i in range(n_steps)]
    ql = [list(map(float, row)) for row in q]
    fast, slow = [], []
    clock = time.perf_counter_ns
    for i in range(n_steps):
        t0 = clock()
        ph, om = osc.step(qs[i], DT)
        dmp.step(ph, om, DT, out)
        t1 = clock()
        naive.step(ql[i], DT)
        t2 = clock()
        fast.append(t1 - t0)
        slow.append(t2 - t1)
    warm = n_steps // 10
    return _percentiles_us(fast[warm:]), _percentiles_us(slow[warm:])


def _naive_cycle(W, n_points=101, dt=DT, alpha=10.0):
    nj, J = len(W), len(W[0])
    h, beta = 2.5 * J, alpha / 4.0
    c = [TWO_PI * j / J for j in range(J)]
    n_per = int(round(1.0 / dt))
    y = [0.0] * nj
    z = [0.0] * nj
    keep = {int(round(n_per + k * n_per / (n_points - 1))): k for k in range(n_points)}
    out = [[0.0] * nj for _ in range(n_points)]
    for step in range(2 * n_per + 1):
        if step in keep:
            out[keep[step]] = list(y)
        phase = TWO_PI * step * dt
        psi = [math.exp(h * (math.cos(phase - cj) - 1.0)) for cj in c]
        spsi = sum(psi)
        for i in range(nj):
            f = sum(p * w for p, w in zip(psi, W[i], strict=True)) / spsi
            zdot = TWO_PI * (-alpha * (beta * y[i] + z[i]) - f)
            y[i] += dt * TWO_PI * z[i]
            z[i] += dt * zdot
    return out


def bench_batch(batch, n_naive, repeats, rng):
    dmp = RhythmicDMP(2)
    Wb = rng.normal(size=(batch, 2, 20))
    dmp.trajectory_batch(Wb, 101)                       # warm the basis cache
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = dmp.trajectory_batch(Wb, 101)
        times.append(time.perf_counter() - t0)
    fast = batch / float(np.median(times))
    t0 = time.perf_counter()
    naive = [_naive_cycle(Wb[b].tolist()) for b in range(n_naive)]
    slow = n_naive / (time.perf_counter() - t0)
    # the two agree up to the baseline's Euler error
    err = max(float(np.abs(np.asarray(naive[b]) - res[b]).max()) for b in range(n_naive))
    return fast, slow, err


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    ap.add_argument("--quick", action="store_true", help="fewer steps (smoke test)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    n_steps = 2000 if args.quick else 20000
    cases = []
    for nj in (2, 4):
        (f_med, f_p99), (s_med, s_p99) = bench_step(nj, n_steps, rng)
        for metric, v, b in (("median", f_med, s_med), ("p99", f_p99, s_p99)):
            cases.append({"name": f"step_{nj}j", "metric": metric, "unit": "us", "value": v,
                          "baseline": "naive", "baseline_value": b, "speedup": b / v})
    fast, slow, err = bench_batch(256, 2 if args.quick else 8, 5 if args.quick else 20, rng)
    cases.append({"name": "batch_rollout", "metric": "throughput", "unit": "cycles_per_s",
                  "value": fast, "baseline": "naive", "baseline_value": slow,
                  "speedup": fast / slow, "max_abs_diff_rad": err})
    print(f"{'case':<16}{'metric':>12}{'exohil':>14}{'naive':>14}{'speedup':>10}",
          file=sys.stderr if args.json else sys.stdout)
    for c in cases:
        print(f"{c['name']:<16}{c['metric']:>12}{c['value']:>14.2f}{c['baseline_value']:>14.2f}"
              f"{c['speedup']:>10.1f}  {c['unit']}",
              file=sys.stderr if args.json else sys.stdout)
    if args.json:
        machine = machine_info()
        print(json.dumps({"benchmark": "primitives", "machine": machine, "cases": cases}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
