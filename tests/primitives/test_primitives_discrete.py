"""Discrete DMP: fitting accuracy (minimum jerk, virtual-cohort squat / sit-to-stand),
the stored responses against an independent integrator, stepping, scaling, errors."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from exohil.errors import DataError, ParameterError, TimeAxisError
from exohil.primitives import DiscreteDMP


def _min_jerk(n=201, duration=2.0):
    t = np.linspace(0.0, duration, n)
    s = t / duration
    mj = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    # sit-to-stand-like: hip and knee extend from ~90 deg to ~5 deg, knee with a bump
    q = np.column_stack([np.radians(90.0) - np.radians(85.0) * mj,
                         np.radians(95.0) - np.radians(90.0) * mj
                         + np.radians(8.0) * np.sin(np.pi * s) ** 2])
    return t, q


def test_min_jerk_fit_below_one_degree_and_stores_start_goal_duration():
    t, q = _min_jerk()
    dmp = DiscreteDMP(2, n_kernels=15).fit(t, q)
    rmse = np.degrees(np.sqrt(np.mean((dmp.trajectory(201) - q) ** 2, axis=0)))
    assert np.all(rmse <= 1.0), rmse
    np.testing.assert_allclose(dmp.y0_, q[0])
    np.testing.assert_allclose(dmp.g_, q[-1])
    assert dmp.tau_ == pytest.approx(2.0)


def _cohort_movements(task):
    cohort = pytest.importorskip("exohil.data.cohort")
    ds = cohort.generate_cohort(2, seed=7, tasks=(task,), trials_per_task=1)
    out = []
    for tr in ds.trials:
        on, end = float(tr.events["onset"][0]), float(tr.events["end"][0])
        m = (tr.time_s >= on) & (tr.time_s <= end)
        out.append((tr.time_s[m], tr.angles_rad[m]))
    assert out
    return out


@pytest.mark.parametrize("task", ["sit_to_stand", "squat"])
def test_cohort_discrete_fit_below_one_degree(task):
    for t, q in _cohort_movements(task):
        dmp = DiscreteDMP(q.shape[1], n_kernels=15).fit(t, q)
        s = (t - t[0]) / (t[-1] - t[0])
        # independent check: re-evaluate through the time-driven rollout at the sample times
        r = dmp.rollout(len(t), float(np.median(np.diff(t))))
        rmse_traj = np.degrees(np.sqrt(np.mean((r - q) ** 2, axis=0)))
        assert np.all(rmse_traj <= 1.0), (task, rmse_traj)
        assert np.all(np.degrees(dmp.fit_rmse_) <= 1.0)
        assert s[-1] == 1.0


def test_stored_responses_match_solve_ivp():
    from scipy.integrate import solve_ivp
    rng = np.random.default_rng(2)
    dmp = DiscreteDMP(1, n_kernels=8)
    w = rng.normal(scale=50.0, size=8)
    y0, g = 0.3, 1.1
    dmp.from_params_vector(np.concatenate([w, [y0], [g]]))
    a, b, ax = dmp.alpha_z, dmp.beta_z, dmp.alpha_x

    def rhs(s, st):
        x = math.exp(-ax * s)
        psi = np.exp(-dmp.widths * (x - dmp.centres) ** 2)
        f = x * float(psi @ w) / float(psi.sum())
        return [st[1], a * (b * (g - st[0]) - st[1]) + f]

    s_eval = np.linspace(0, 1, 51)
    sol = solve_ivp(rhs, (0, 1), [y0, 0.0], t_eval=s_eval, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(dmp.trajectory(51)[:, 0], sol.y[0], atol=1e-8)


def test_step_temporal_scaling_and_derivatives():
    t, q = _min_jerk()
    dmp = DiscreteDMP(2).fit(t, q)
    tau = 3.0                              # slower than the 2 s demonstration
    dt = 1e-3
    n = int(round(tau / dt)) + 1
    r = dmp.rollout(n, dt, tau_s=tau, derivatives=True)
    # position at time k dt equals the normalised trajectory at s = k dt / tau
    np.testing.assert_allclose(r[::300, 0], dmp.trajectory(11), atol=1e-9)
    fd1 = np.gradient(r[:, 0], dt, axis=0)
    fd2 = np.gradient(r[:, 1], dt, axis=0)
    scale1, scale2 = np.abs(r[:, 1]).max(), np.abs(r[:, 2]).max()
    np.testing.assert_allclose(r[2:-2, 1], fd1[2:-2], atol=1e-4 * scale1)
    np.testing.assert_allclose(r[2:-2, 2], fd2[2:-2], atol=1e-3 * scale2)


def test_after_the_end_settles_on_goal_smoothly():
    t, q = _min_jerk()
    dmp = DiscreteDMP(2).fit(t, q)
    dt = 1e-3
    r = dmp.rollout(6001, dt, derivatives=True)         # three times the movement
    n1 = 2000
    jump = np.abs(r[n1 + 1, 0] - r[n1, 0]).max()
    assert jump < 2 * dt * np.abs(r[:, 1]).max()         # continuous position
    np.testing.assert_allclose(r[-1, 0], dmp.g_, atol=1e-6)
    np.testing.assert_allclose(r[-1, 1:], 0.0, atol=1e-5)


def test_start_and_goal_generalise_linearly():
    t, q = _min_jerk()
    dmp = DiscreteDMP(2).fit(t, q)
    base = dmp.trajectory(101)
    y0, g = dmp.y0_ + 0.1, dmp.g_ - 0.2
    moved = dmp.trajectory(101, y0=y0, g=g)
    np.testing.assert_allclose(moved[0], y0, atol=1e-12)
    # linear in (y0, g): the change is the response to the shift of start and goal alone
    zero_w = np.zeros_like(dmp.weights_)
    delta = (dmp.trajectory(101, W=zero_w, y0=y0, g=g)
             - dmp.trajectory(101, W=zero_w, y0=dmp.y0_, g=dmp.g_))
    np.testing.assert_allclose(moved - base, delta, atol=1e-12)


def test_params_vector_round_trip_and_batch():
    rng = np.random.default_rng(3)
    dmp = DiscreteDMP(3, n_kernels=15)
    v = rng.normal(size=3 * 15 + 6)
    dmp.from_params_vector(v)
    np.testing.assert_array_equal(dmp.params_vector(), v)
    np.testing.assert_array_equal(dmp.get_weights(), v[:45].reshape(3, 15))
    P = rng.normal(size=(4, 51))
    got = dmp.trajectory_batch(P, 21)
    for b in range(4):
        ref = DiscreteDMP(3).from_params_vector(P[b]).trajectory(21)
        np.testing.assert_allclose(got[b], ref, atol=1e-12)


def test_step_is_allocation_free():
    t, q = _min_jerk()
    dmp = DiscreteDMP(2).fit(t, q)
    out = np.empty((3, 2))
    for _ in range(2):                      # warm-up pass, then measure
        dmp.reset()
        tracemalloc.start()
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for _ in range(4000):               # crosses the end of the movement at 2000
            dmp.step(1e-3, out)
        now, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert now - base <= 64
    assert peak - base < 600, peak - base


def test_bad_inputs():
    with pytest.raises(ParameterError, match=">= 2"):
        DiscreteDMP(2, n_kernels=1)
    dmp = DiscreteDMP(2)
    t, q = _min_jerk()
    bad = q.copy()
    bad[10, 0] = np.inf
    with pytest.raises(DataError, match="NaN or inf"):
        dmp.fit(t, bad)
    with pytest.raises(DataError, match="too few"):
        dmp.fit(t[:20], q[:20])
    t2 = t.copy()
    t2[50] = t2[49]
    with pytest.raises(TimeAxisError):
        dmp.fit(t2, q)
    with pytest.raises(DataError, match="shape"):
        dmp.fit(t, q[:, :1].repeat(3, axis=1))
    out = np.empty((3, 2))
    for dt in (0.0, -1e-3, math.nan):
        with pytest.raises(ParameterError):
            dmp.step(dt, out)
    with pytest.raises(ParameterError):
        dmp.step(1e-3, out, tau_s=-1.0)
    with pytest.raises(ParameterError):
        dmp.from_params_vector(np.zeros(5))
