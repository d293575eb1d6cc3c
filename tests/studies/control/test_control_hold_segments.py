"""The holding run's per-segment impedance residual (``_hold_segments`` of
:mod:`exohil.studies.control.simulated`) against :func:`exohil.control.closed_loop_metrics`,
a second implementation of the impedance residual
``C_d(t)(qd - qd_d) + K_d(t)(q - q_d) - tau_hat`` (the segment code gets it as ``w C_d z``
through eq. vectorz's identity)."""

from types import SimpleNamespace

import numpy as np
import pytest

from exohil.control import closed_loop_metrics
from exohil.studies.control.simulated import _hold_segments


def _log(seed=0, T=4000, n=4, dt=1e-3):
    rng = np.random.default_rng(seed)
    t = (np.arange(T) + 1) * dt
    q, qd, q_d, qd_d = (rng.normal(size=(T, n)) for _ in range(4))
    tau_hat = 5 * rng.normal(size=(T, n))
    tau_int = 4 * rng.normal(size=(T, n))
    w = np.clip(2.0 - 1.4 * (t > 2.0) * (t < 3.0) + 0.01 * rng.normal(size=T), 0.6, 2.0)
    return SimpleNamespace(t=t, q=q, qd=qd, q_d=q_d, qd_d=qd_d, tau_hat=tau_hat,
                           tau_int=tau_int, w=w, joints=["a", "b", "c", "d"])


@pytest.mark.parametrize("cd", [15.0, np.array([10.0, 15.0, 20.0, 25.0])])
def test_segment_residual_matches_closed_loop_metrics(cd):
    log = _log()
    kd = 13.0 if np.ndim(cd) == 0 else np.array([11.0, 13.0, 17.0, 19.0])
    act = [1, 3]
    cdv, kdv = np.broadcast_to(cd, (4,)), np.broadcast_to(kd, (4,))
    wl = log.w[:, None]
    z = ((log.qd - log.qd_d) + (kdv / cdv) * (log.q - log.q_d)
         - log.tau_hat / (wl * cdv))[:, act]
    seg = _hold_segments(log, z, wl, cd, act,
                         {"tail": (1.5, 99.0), "low": (0.0, 99.0, log.w <= 1.0)})
    m = closed_loop_metrics({"t": log.t, "tau_e": log.tau_int, "tau_hat": log.tau_hat,
                             "q": log.q, "qd": log.qd, "q_d": log.q_d, "qd_d": log.qd_d,
                             "w": log.w}, C_d=cd, K_d=kd, skip_s=1.5 - log.t[0],
                            joints=act)
    assert seg["tail"]["residual_ratio"] == pytest.approx(m["impedance_residual_ratio"],
                                                          rel=1e-9)
    assert seg["tail"]["tau_e_rms_nm"] == pytest.approx(m["tau_e_rms"], rel=1e-9)
    assert seg["tail"]["ticks"] == m["n_samples"]
    # z is the residual over the admittance w C_d (tick by tick)
    k = log.w <= 1.0
    r = wl[k] * cdv[act] * z[k]
    assert seg["low"]["residual_rms_nm"] == pytest.approx(np.sqrt(np.mean(r ** 2)), rel=1e-12)
    assert seg["low"]["ticks"] == int(k.sum()) > 0


def test_empty_segment_is_nan_not_zero():
    log = _log(T=500)
    z = np.zeros((500, 2))
    seg = _hold_segments(log, z, log.w[:, None], 15.0, [0, 1], {"none": (9.0, 10.0)})
    assert seg["none"]["ticks"] == 0 and np.isnan(seg["none"]["residual_ratio"])

