"""Benchmark: M, C, g and forward-dynamics call times of the analytic planar model.

Baselines measured in the same run:

- ``naive``: a textbook numpy implementation of the same legs (M from the COM Jacobians,
  ``sum m J^T J + I w w^T``; C from Christoffel symbols of a finite-difference dM/dq; g from the
  Jacobians; forward dynamics with ``np.linalg.solve``), computing all 4 joints and taking the
  active block;
- ``pinocchio``: :class:`exohil.dynamics.PinocchioModel` on the generated URDF of the same legs
  (C++ algorithms, Python call overhead), when pinocchio is installed.

Usage: ``python benchmarks/bench_dynamics.py [--json] [--quick]``. With ``--json`` the last
line is one JSON object ``{"benchmark": "dynamics", "machine": {...}, "cases": [...]}``; the
metric is the median time per call (us) and ``speedup = baseline_value / value``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from exohil.data import JOINTS
from exohil.dynamics import LegParams, PlanarLegModel
from exohil.dynamics.urdf import PinocchioModel, urdf_from_params
from exohil.machine import machine_info


class NaiveLegs:
    """Generic numpy rigid-body model of the same legs (the baseline)."""

    def __init__(self, params: LegParams, joints, fixed_q):
        self.p = params
        self.idx = [JOINTS.index(j) for j in joints]
        self.q_full = np.array([fixed_q.get(j, 0.0) for j in JOINTS])

    def _embed(self, q):
        qf = self.q_full.copy()
        qf[self.idx] = q
        return qf

    def _bodies(self, qf):
        th, sh = self.p.thigh, self.p.shank
        out = []
        for ih, ik in ((0, 1), (2, 3)):
            p1, p2 = qf[ih], qf[ih] - qf[ik]
            j1 = np.zeros((2, 4))
            j1[:, ih] = [th.com_m * math.cos(p1), th.com_m * math.sin(p1)]
            w1 = np.zeros(4)
            w1[ih] = 1.0
            j2 = np.zeros((2, 4))
            j2[:, ih] = [th.length_m * math.cos(p1) + sh.com_m * math.cos(p2),
                         th.length_m * math.sin(p1) + sh.com_m * math.sin(p2)]
            j2[:, ik] = [-sh.com_m * math.cos(p2), -sh.com_m * math.sin(p2)]
            w2 = np.zeros(4)
            w2[ih], w2[ik] = 1.0, -1.0
            out += [(th.mass_kg, th.inertia_kgm2, j1, w1), (sh.mass_kg, sh.inertia_kgm2, j2, w2)]
        return out

    def _M_full(self, qf):
        m = np.zeros((4, 4))
        for mass, inertia, j, w in self._bodies(qf):
            m += mass * j.T @ j + inertia * np.outer(w, w)
        return m

    def M(self, q):
        return self._M_full(self._embed(q))[np.ix_(self.idx, self.idx)]

    def C(self, q, qd, eps=1e-6):
        qf = self._embed(q)
        vf = np.zeros(4)
        vf[self.idx] = qd
        dm = np.empty((4, 4, 4))  # dm[k] = dM/dq_k
        for k in range(4):
            e = np.zeros(4)
            e[k] = eps
            dm[k] = (self._M_full(qf + e) - self._M_full(qf - e)) / (2 * eps)
        gamma = 0.5 * (np.transpose(dm, (1, 2, 0)) + np.transpose(dm, (1, 0, 2))
                       - dm)  # gamma[i, j, k]
        c = gamma @ vf
        return c[np.ix_(self.idx, self.idx)]

    def g(self, q):
        qf = self._embed(q)
        g = np.zeros(4)
        for mass, _, j, _ in self._bodies(qf):
            g += mass * self.p.gravity_m_per_s2 * j[1]
        return g[self.idx]

    def forward_dynamics(self, q, qd, tau):
        return np.linalg.solve(self.M(q), tau - self.C(q, qd) @ qd - self.g(q))


def per_call_us(fun, n_calls: int, repeats: int) -> float:
    fun()  # warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n_calls):
            fun()
        times.append((time.perf_counter() - t0) / n_calls * 1e6)
    return float(np.median(times))


def bench_joints(joints, params, have_pin, rng, n_calls, repeats) -> list[dict]:
    """Cases for one joint set: planar model vs each baseline."""
    cases = []
    planar = PlanarLegModel(params, joints)
    impls = {"naive": NaiveLegs(params, joints, planar.fixed_q)}
    if have_pin:
        impls["pinocchio"] = PinocchioModel(urdf_from_params(params), joints)
    n = planar.n
    q = rng.uniform(planar.q_min, planar.q_max)
    qd = rng.uniform(-5, 5, n)
    tau = rng.uniform(-20, 20, n)
    m_out, c_out, v_out = np.empty((n, n)), np.empty((n, n)), np.empty(n)
    # the baselines must compute the same numbers
    for name, other in impls.items():
        tol = 1e-5 if name == "naive" else 1e-8  # naive C uses finite differences
        if not (np.allclose(other.M(q), planar.M(q), atol=1e-10)
                and np.allclose(other.C(q, qd) @ qd, planar.C(q, qd) @ qd, atol=tol)
                and np.allclose(other.g(q), planar.g(q), atol=1e-9)):
            raise RuntimeError(f"baseline {name} disagrees with the planar model")
    ops = {
        "M": (lambda: planar.M(q, out=m_out), lambda o: (lambda: o.M(q))),
        "C": (lambda: planar.C(q, qd, out=c_out), lambda o: (lambda: o.C(q, qd))),
        "g": (lambda: planar.g(q, out=v_out), lambda o: (lambda: o.g(q))),
    }
    fd_planar = lambda: planar.forward_dynamics(q, qd, tau, out=v_out)  # noqa: E731
    for op, (mine, make_other) in ops.items():
        value = per_call_us(mine, n_calls, repeats)
        for name, other in impls.items():
            base = per_call_us(make_other(other), n_calls, repeats)
            cases.append({"name": f"{op}_{n}dof", "metric": "median", "unit": "us",
                          "value": value, "baseline": name, "baseline_value": base,
                          "speedup": base / value})
    value = per_call_us(fd_planar, n_calls, repeats)
    naive = impls["naive"]
    base = per_call_us(lambda: naive.forward_dynamics(q, qd, tau), n_calls, repeats)
    cases.append({"name": f"forward_dynamics_{n}dof", "metric": "median", "unit": "us",
                  "value": value, "baseline": "naive", "baseline_value": base,
                  "speedup": base / value})
    if have_pin:
        pm = impls["pinocchio"]

        def pin_fd():
            return np.linalg.solve(pm.M(q, out=m_out),
                                   tau - pm.C(q, qd, out=c_out) @ qd - pm.g(q, out=v_out))
        base = per_call_us(pin_fd, n_calls, repeats)
        cases.append({"name": f"forward_dynamics_{n}dof", "metric": "median", "unit": "us",
                      "value": value, "baseline": "pinocchio", "baseline_value": base,
                      "speedup": base / value})
    return cases


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    ap.add_argument("--quick", action="store_true", help="fewer calls (smoke run)")
    args = ap.parse_args(argv)
    n_calls, repeats = (200, 3) if args.quick else (2000, 7)
    params = LegParams.from_wearer()
    try:
        import pinocchio  # noqa: F401
        have_pin = True
    except ImportError:
        have_pin = False
    rng = np.random.default_rng(0)
    cases = []
    for joints in (("knee_l", "knee_r"), JOINTS):
        cases += bench_joints(joints, params, have_pin, rng, n_calls, repeats)
    print(f"{'case':<24}{'planar us':>12}{'baseline':>12}{'base us':>12}{'speedup':>10}",
          file=sys.stderr if args.json else sys.stdout)
    for c in cases:
        print(f"{c['name']:<24}{c['value']:>12.2f}{c['baseline']:>12}"
              f"{c['baseline_value']:>12.2f}{c['speedup']:>10.1f}",
              file=sys.stderr if args.json else sys.stdout)
    if args.json:
        machine = machine_info()
        print(json.dumps({"benchmark": "dynamics", "machine": machine, "cases": cases}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
