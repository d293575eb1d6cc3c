"""The compiled control step (exohil.control._kernels) against reference commands of a
numpy implementation of the step on the same frame sequences (stored in
tests/fixtures/control_step_reference.npz by ``_record``), its allocation-free tick, and its
JIT compile cache."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from exohil.control import ControllerParams, CycleReference, SafetyParams, build_controller
from exohil.interfaces import SensorFrame
from exohil.studies.control.testbed import TwoLinkLeg, gait_cycle

DATA = Path(__file__).resolve().parents[1] / "fixtures" / "control_step_reference.npz"
N_TICKS = 600

SCENARIOS = {
    # name: (mode, ControllerParams kwargs, actuated (None = all), events)
    "default_normative": ("normative", {}, None, ()),
    "simulator_partial": ("normative", dict(K_z=18.0, beta=100.0, latency_s=1.5e-3,
                                            qdd_r_rate_term=False, motor_damping=0.1),
                          ("knee_l", "knee_r"), ("score",)),
    "paper_fixed": ("fixed_impedance", "paper", None, ()),
    # these two name the transparent law of the recording, "feedforward" (the class default;
    # tests/control/test_control_transparent.py checks the torque loop)
    "transparent_options": ("transparent", dict(transparent_accel_ff=0.5, motor_damping=0.1,
                                                uf_rate_ff=0.5, transparent_law="feedforward"),
                            None, ()),
    "events": ("normative", dict(uf_highpass_rad_s=20.0, scale_K_z_with_w=True,
                                 latency_s=1e-3, transparent_law="feedforward",
                                 safety=SafetyParams(predict_through_gaps=False)), None,
               ("score", "switch", "nan", "stale", "wall", "clear")),
}


def _frames(n: int, seed: int):
    rng = np.random.default_rng(seed)
    t = (np.arange(N_TICKS) + 1) * 1e-3
    legs = n // 2
    q = np.tile(gait_cycle(2 * np.pi * t / 1.1), (1, legs)) + rng.normal(0, 2e-4, (N_TICKS, n))
    tau = (6.0 * np.sin(2 * np.pi * 1.3 * t)[:, None] * np.linspace(0.5, 1.0, n)
           + rng.normal(0, 0.2, (N_TICKS, n)))
    return t, q, tau


def run_scenario(name: str):
    """Commands (N_TICKS, n), tau_hat (N_TICKS, n) and the fault code per tick."""
    mode, kw, actuated, events = SCENARIOS[name]
    dyn = TwoLinkLeg(legs=2)
    n = dyn.n
    params = ControllerParams.paper() if kw == "paper" else ControllerParams().replace(**kw)
    cyc = np.tile(gait_cycle(np.linspace(0, 2 * np.pi, 200, endpoint=False)), (1, 2))
    ref = CycleReference(cyc, 1.1, follow_heel_strikes=False)
    ctl = build_controller(mode, dyn, {"K": 635.0, "B": 0.1}, reference=ref, params=params,
                           actuated=actuated)
    t, q, tau = _frames(n, seed=len(name))
    frame = SensorFrame.zeros(n)
    frame.q[:] = q[0]
    frame.theta[:] = q[0] + tau[0] / 635.0
    frame.tau_spring[:] = tau[0]
    ctl.reset(frame)
    out = np.zeros(n)
    U = np.zeros((N_TICKS, n))
    TH = np.zeros((N_TICKS, n))
    F = np.zeros(N_TICKS, dtype=int)
    for k in range(N_TICKS):
        frame.t_s = t[k]
        frame.q[:] = q[k]
        frame.theta[:] = q[k] + tau[k] / 635.0
        frame.tau_spring[:] = tau[k]
        frame.valid = True
        if "score" in events and k in (150, 300):
            ctl.set_score(0.2 if k == 150 else 0.0)
        if "switch" in events and k == 200:
            ctl.set_mode("transparent")
        if "switch" in events and k == 260:
            ctl.set_mode("normative")
        if "nan" in events and k == 320:
            frame.q[1] = math.nan
        if "stale" in events and 350 <= k < 365:
            frame.t_s = t[349]
        if "wall" in events and 400 <= k < 450:
            frame.q[1] = dyn.q_max[1] + 0.05
        if "clear" in events and k in (330, 380, 470):
            ctl.clear_faults()
        ctl.step(frame, 1e-3, out)
        U[k] = out
        TH[k] = ctl.tau_hat
        F[k] = ctl.fault
    return U, TH, F


def _record(path: Path = DATA) -> None:  # pragma: no cover - run once, by hand
    path.parent.mkdir(parents=True, exist_ok=True)
    arrs = {}
    for name in SCENARIOS:
        U, TH, F = run_scenario(name)
        arrs[f"{name}__u"], arrs[f"{name}__tau_hat"], arrs[f"{name}__fault"] = U, TH, F
    np.savez_compressed(path, **arrs)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_step_equals_the_recorded_numpy_step(name):
    if not DATA.exists():
        pytest.skip(f"reference recording {DATA.name} absent")
    ref = np.load(DATA)
    U, TH, F = run_scenario(name)
    np.testing.assert_array_equal(F, ref[f"{name}__fault"])
    scale = max(1.0, float(np.max(np.abs(ref[f"{name}__u"]))))
    np.testing.assert_allclose(U, ref[f"{name}__u"], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(TH, ref[f"{name}__tau_hat"], rtol=0, atol=1e-12 * scale)


def test_interpreted_kernels_equal_the_compiled_ones(monkeypatch):
    """Without numba the same kernel functions run as plain Python: their commands must be
    the compiled ones (the fallback is the same code, not a second implementation)."""
    from exohil.control import _kernels
    if not _kernels.HAVE_NUMBA:
        pytest.skip("numba not installed: the kernels already run interpreted")
    U, TH, F = run_scenario("events")
    for name in ("estimate", "law_step", "dob_update", "kalman_update",
                 "filtered_derivative_update", "fourier_cycle", "ref_is_finite"):
        monkeypatch.setattr(_kernels, name, getattr(_kernels, name).py_func)
    U2, TH2, F2 = run_scenario("events")
    np.testing.assert_array_equal(F2, F)
    np.testing.assert_allclose(U2, U, rtol=0, atol=1e-11)
    np.testing.assert_allclose(TH2, TH, rtol=0, atol=1e-11)


def test_compiled_tick_with_cycle_reference_is_allocation_free(traced_growth):
    """The benchmark's configuration (4 joints, Fourier cycle reference, default gains):
    after warm-up, 2000 ticks allocate nothing that stays, and peak < 2 kB."""
    dyn = TwoLinkLeg(legs=2)
    cyc = np.tile(gait_cycle(np.linspace(0, 2 * np.pi, 200, endpoint=False)), (1, 2))
    ctl = build_controller("normative", dyn, {"K": 635.0, "B": 0.1}, reference=cyc,
                           cycle_period_s=1.1, follow_heel_strikes=True)
    t, q, tau = _frames(4, seed=3)
    frame = SensorFrame.zeros(4)
    frame.q[:] = q[0]
    ctl.reset(frame)
    out = np.zeros(4)

    def tick(k):
        i = k % N_TICKS
        frame.t_s = (k + 1) * 1e-3
        frame.q[:] = q[i]
        frame.tau_spring[:] = tau[i]
        frame.heel_strike[0] = (k % 1100) == 0
        ctl.step(frame, 1e-3, out)

    grown, peak = traced_growth(tick, 300, 2000)
    assert grown < 512
    assert peak < 2048
    assert np.all(np.isfinite(out))
