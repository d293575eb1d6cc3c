"""Studies of the controller on the SEA leg testbed: the holding-conflict run behind
``exohil control holding``, the beta x B sweep behind ``exohil control sweep`` and the
boundary-layer table. All seeded, no clock."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from exohil.control import (
    ControllerParams,
    boundary_layer_eigenvalues,
    build_controller,
    calibrate_score_scaling,
    damping_ratio,
)
from exohil.control.metrics import closed_loop_metrics
from exohil.studies.control.testbed import SEALegTestbed, WearerSpec, gait_cycle

_PH = np.linspace(0.0, 2.0 * np.pi, 200, endpoint=False)


class StandInScore:
    """A stand-in for the anomaly detector on the testbed (no trained detector there).

    Every call (10 ms apart) stores ``tau_hat``; the score is the mean over the last
    ``window`` calls of ``||tau_hat(t) - tau_hat(t - period)||^2``: how much the estimated
    interaction differs from the same phase one gait cycle earlier. A holding conflict makes
    it rise; steady walking keeps it small.
    """

    def __init__(self, period_s: float, n: int, call_dt_s: float = 0.01, window: int = 20):
        self.L = max(2, int(round(period_s / call_dt_s)))
        self.buf = np.zeros((self.L, n))
        self.d2 = np.zeros(window)
        self.k = 0

    def __call__(self, controller, t: float) -> float:
        i = self.k % self.L
        if self.k >= 2 * self.L:          # after two cycles (start-up and gait ramp-in)
            e = controller.tau_hat - self.buf[i]
            self.d2[self.k % self.d2.size] = float(e @ e)
        self.buf[i] = controller.tau_hat
        self.k += 1
        return float(self.d2.mean())


def holding_conflict_run(seconds: float = 14.0, *, hold_on_s: float = 8.0,
                         hold_off_s: float = 10.5, calib_s: tuple = (3.0, 7.5),
                         seed: int = 0, params: ControllerParams | None = None) -> dict:
    """Normative walking on the testbed with a holding conflict, the weight driven by the
    stand-in score, calibrated (:func:`calibrate_score_scaling`) on a first conflict-free
    run (fixed impedance at the nominal weight) over ``calib_s``. Returns the testbed log
    plus ``score_cal`` and ``calibration``."""
    wearer = WearerSpec(hold_on_s=hold_on_s, hold_off_s=hold_off_s)
    cyc = gait_cycle(_PH, 0.9, (0.02, 0.03))

    def run(p, scoring):
        tb = SEALegTestbed(wearer=wearer if scoring == "hold" else WearerSpec())
        # the calibration run holds w at its nominal value (the score is only recorded)
        mode = "normative" if scoring == "hold" else "fixed_impedance"
        ctl = build_controller(mode, tb.dyn, tb.sea(), reference=cyc, params=p,
                               cycle_period_s=wearer.period_s, follow_heel_strikes=False)
        score = StandInScore(wearer.period_s, tb.n)
        return tb.run(ctl, seconds if scoring == "hold" else calib_s[1], score_fn=score,
                      seed=seed), ctl

    p0 = ControllerParams() if params is None else params
    wp = p0.impedance.weight
    normal, _ = run(p0.replace(fixed_w=wp.w_nominal), "normal")
    k = (normal["t"] >= calib_s[0]) & (normal["t"] < calib_s[1])
    scaling = calibrate_score_scaling(normal["score"][k][::10], wp)
    log, ctl = run(p0.replace(score_scaling=scaling), "hold")
    log["score_cal"] = scaling.apply(log["score"])
    log["calibration"] = {"gain": scaling.gain, "offset": scaling.offset}
    log["hold"] = (hold_on_s, hold_off_s)
    log["C_d"], log["K_d"] = ctl.Cd, ctl.Kd
    return log


def sweep(betas: Sequence[float] = (25.0, 50.0, 100.0), Bs: Sequence[float] = (0.05, 0.1, 0.2),
          seconds: float = 8.0, *, seed: int = 0, quantise: bool = True,
          progress: Callable[[int], None] | None = None) -> list[dict]:
    """Closed-loop metrics on the testbed as functions of the DOB's ``beta`` and the rotor
    inertia ``B`` (``K_v`` follows ``B`` through ``zeta_bl``): impedance residual and observer
    error ratios in normative mode, and the transparent-mode interaction-torque reduction vs
    motors off (wearer as a stiff motion source)."""
    rows = []
    cyc = gait_cycle(_PH, 0.9, (0.02, 0.03))
    stiff = WearerSpec(ff_gain=0.0, K_h=300.0, D_h=10.0)
    for B in Bs:
        tb_t = SEALegTestbed(B=B, quantise=quantise, wearer=stiff)
        off = tb_t.run(None, seconds, motors_off=True, seed=seed)
        k_off = off["t"] > 2.0
        rms_off = float(np.sqrt(np.mean(off["tau_e"][k_off] ** 2)))
        for beta in betas:
            tb = SEALegTestbed(B=B, quantise=quantise)
            ctl = build_controller("normative", tb.dyn, tb.sea(), reference=cyc, beta=beta,
                                   cycle_period_s=tb.wearer.period_s,
                                   follow_heel_strikes=False)
            m = closed_loop_metrics(tb.run(ctl, seconds, seed=seed))
            tr = build_controller("transparent", tb_t.dyn, tb_t.sea(), beta=beta)
            on = tb_t.run(tr, seconds, seed=seed)
            rms_on = float(np.sqrt(np.mean(on["tau_e"][on["t"] > 2.0] ** 2)))
            rows.append({"beta": float(beta), "B_kgm2": float(B),
                         "K_v": float(ctl.Kv[0]),
                         "impedance_residual_ratio": m["impedance_residual_ratio"],
                         "dob_error_ratio": m["dob_error_ratio"],
                         "transparent_reduction": rms_off / rms_on if rms_on > 0 else math.inf,
                         "faults": int(ctl.fault | tr.fault)})
            if progress is not None:
                progress(1)
    return rows


def boundary_layer_table(K: float = 635.0, Bs: Sequence[float] = (0.02, 0.05, 0.1, 0.2, 0.5),
                         K_v: float | None = None, zeta_bl: float = 0.7) -> list[dict]:
    """Boundary-layer eigenvalues vs rotor inertia for the paper's ``K_v = 1e-3`` and for
    ``K_v`` (default ``2 zeta_bl sqrt(K B)``)."""
    rows = []
    for B in Bs:
        kv = 2.0 * zeta_bl * math.sqrt(K * B) if K_v is None else float(K_v)
        for name, v in (("paper", 1e-3), ("chosen", kv)):
            lam = boundary_layer_eigenvalues(K, B, v)[0]
            rows.append({"B_kgm2": float(B), "K_v_name": name, "K_v": float(v),
                         "omega_n_rad_s": math.sqrt(K / B),
                         "damping_ratio": float(damping_ratio(K, B, v)),
                         "max_real_part": float(lam.real.max()),
                         "settling_time_s": float(4.0 / -lam.real.max())})
    return rows
