"""Simulator speed: simulated seconds per wall second, exohil's Plant vs a naive solve_ivp.

Cases (1 kHz control period, zero-order hold of the command):

- ``plant_2j`` / ``plant_4j``: the plant alone (constant motor torque), 2 joints (knees, hips
  locked) or 4 joints (hips and knees), every joint with an SEA;
- ``pd_2j`` / ``pd_4j``: closed loop with a joint PD tracking a 1 Hz sinusoid through the
  sensor model (quantised, noisy, delayed encoders).

Baseline, measured in the same run: the same equations (dynRobot + dynSEA, same dynamics
model) integrated by ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-6, atol 1e-9) over each
control period, the PD computed from the exact state. ``speedup`` = value / baseline_value
(throughput: higher is better).

Usage: ``python benchmarks/bench_sim.py [--json] [--seconds S]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from exohil.machine import machine_info


def _models(n_joints: int):
    from exohil.dynamics import LegParams, PlanarLegModel, SEAParams
    joints = ("knee_l", "knee_r") if n_joints == 2 else ("hip_l", "knee_l", "hip_r", "knee_r")
    dyn = PlanarLegModel(LegParams.from_wearer(1.75, 75.0), joints)
    return dyn, SEAParams(), joints


def _reference(t, n):
    """A 1 Hz sinusoid around 0.3 rad for every joint: (len(t), n) or (n,) for scalar t."""
    r = 0.3 + 0.2 * np.sin(2 * np.pi * 1.0 * np.asarray(t, dtype=float))
    return r[..., None] * np.ones(n)


def run_exohil(n_joints: int, closed_loop: bool, seconds: float) -> float:
    from exohil.control import JointPD
    from exohil.sim import Plant, SensorModel
    dyn, sea, joints = _models(n_joints)
    plant = Plant(dyn, sea, joints, sensors=SensorModel())
    frame = plant.reset(seed=0, q0=np.full(len(joints), 0.3))
    ctrl = JointPD(joints, joints, kp_nm_per_rad=60.0, kd_nms_per_rad=2.0)
    ctrl.reset(frame)
    dt = 1e-3
    u = np.full(len(joints), 2.0)
    n_steps = int(round(seconds / dt))
    refs = _reference(np.arange(n_steps) * dt, len(joints)) if closed_loop else None
    t0 = time.perf_counter()
    for k in range(n_steps):
        if closed_loop:
            ctrl.set_reference(refs[k])
            ctrl.step(frame, dt, u)
        frame = plant.step(u, dt)
    wall = time.perf_counter() - t0
    return seconds / wall


def run_naive(n_joints: int, closed_loop: bool, seconds: float) -> float:
    from scipy.integrate import solve_ivp
    dyn, sea, joints = _models(n_joints)
    n = len(joints)
    K, B, D = sea.stiffness_nm_per_rad, sea.inertia_kgm2, sea.damping_nms_per_rad

    def rhs(_t, x, u):
        q, th, qd, thd = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        tau_s = K * (th - q)
        qdd = np.linalg.solve(dyn.M(q), tau_s - dyn.C(q, qd) @ qd - dyn.g(q))
        thdd = (np.clip(u, -sea.torque_limit_nm, sea.torque_limit_nm) - tau_s - D * thd) / B
        return np.concatenate([qd, thd, qdd, thdd])

    x = np.concatenate([np.full(n, 0.3), np.full(n, 0.3), np.zeros(n), np.zeros(n)])
    dt = 1e-3
    u = np.full(n, 2.0)
    n_steps = int(round(seconds / dt))
    t0 = time.perf_counter()
    for k in range(n_steps):
        if closed_loop:
            u = 60.0 * (_reference(k * dt, n) - x[:n]) - 2.0 * x[2 * n:3 * n]
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), x, args=(u,), rtol=1e-6, atol=1e-9)
        x = sol.y[:, -1]
    wall = time.perf_counter() - t0
    return seconds / wall


def machine() -> dict:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    return machine_info(load_avg_1min=load)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    ap.add_argument("--seconds", type=float, default=3.0,
                    help="simulated seconds per exohil case (the baseline runs a tenth)")
    args = ap.parse_args(argv)
    cases = []
    for closed in (False, True):
        for nj in (2, 4):
            name = f"{'pd' if closed else 'plant'}_{nj}j"
            v = run_exohil(nj, closed, args.seconds)
            b = run_naive(nj, closed, max(args.seconds / 10.0, 0.05))
            cases.append({"name": name, "metric": "throughput", "unit": "sim_s_per_s",
                          "value": v, "baseline": "scipy_solve_ivp_rk45",
                          "baseline_value": b, "speedup": v / b})
    print(f"{'case':10s} {'exohil sim s/s':>15s} {'solve_ivp sim s/s':>18s} {'speedup':>8s}",
          file=sys.stderr if args.json else sys.stdout)
    for c in cases:
        print(f"{c['name']:10s} {c['value']:15.1f} {c['baseline_value']:18.2f} "
              f"{c['speedup']:8.1f}", file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps({"benchmark": "sim", "machine": machine(), "cases": cases}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
