"""Simulator physics: plant integration, stability limit, limits, sensors, conflicts, wearer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exohil.errors import ParameterError
from exohil.interfaces import Backend
from exohil.sim import Plant, SensorModel, SensorParams, SimBackend, VirtualWearer, conflicts
from exohil.units import resolution_rad

dyn_mod = pytest.importorskip("exohil.dynamics")
PlanarLegModel, LegParams, SEAParams = (dyn_mod.PlanarLegModel, dyn_mod.LegParams,
                                        dyn_mod.SEAParams)

Q0 = np.array([0.5, 0.8, -0.2, 0.3])


@pytest.fixture(scope="module")
def dyn():
    return PlanarLegModel(LegParams.from_wearer(1.75, 75.0))


@pytest.fixture(scope="module")
def cohort():
    from exohil.data.cohort import generate_cohort
    return generate_cohort(1, 7, trials_per_task=2, cycles_per_trial=5)


def _free_plant(dyn, substeps=4, damping=0.0):
    p = Plant(dyn, SEAParams(damping_nms_per_rad=damping), substeps=substeps)
    p.reset(q0=Q0, theta0=[0.85, 0.25])  # springs pre-deflected: the stiff mode is excited
    return p


def _run(p, seconds, dt, u=None):
    u = np.zeros(p.n) if u is None else u
    for _ in range(int(round(seconds / dt))):
        p.step(u, dt)
    return p.state


def test_energy_drift_below_0p1_percent_over_10s(dyn):
    """u = 0, no damping, no wearer: E is conserved to < 0.1 % of |E| (and of E - E_rest)."""
    p = _free_plant(dyn)
    e0 = p.energy()
    e_rest = dyn.energy(np.zeros(4), np.zeros(4))  # hanging still, springs relaxed
    es, springs = [], []
    for k in range(10000):
        p.step(np.zeros(4), 1e-3)
        if k % 50 == 0:
            es.append(p.energy())
            springs.append(p.state.tau_spring[1])
    drift = np.max(np.abs(np.array(es) - e0))
    assert drift / abs(e0) < 1e-3
    assert drift / (e0 - e_rest) < 1e-2
    # energy really moved between its forms: the spring torque swung both ways, legs moved
    assert min(springs) < -5.0 < 5.0 < max(springs)
    assert not np.allclose(p.state.q, Q0, atol=0.05)


def test_convergence_against_10x_finer_step(dyn):
    """1 ms vs 0.1 ms control period: close, and the error shrinks with the step."""
    ref = _run(_free_plant(dyn), 0.5, 1e-4)
    s1 = _run(_free_plant(dyn), 0.5, 1e-3)
    s2 = _run(_free_plant(dyn), 0.5, 2e-3)
    e1 = np.max(np.abs(s1.q - ref.q))
    e2 = np.max(np.abs(s2.q - ref.q))
    assert e1 < 2e-3  # rad
    assert e1 < e2
    assert np.max(np.abs(s1.tau_spring - ref.tau_spring)) < 2.0  # N*m of a +-30 N*m swing


def test_nan_command_refused_state_unchanged(dyn):
    p = _free_plant(dyn)
    p.step(np.zeros(4), 1e-3)
    before = p.state
    for bad in (np.array([0.0, np.nan, 0.0, 0.0]), np.array([np.inf, 0, 0, 0])):
        with pytest.raises(ParameterError, match="NaN or inf"):
            p.step(bad, 1e-3)
    with pytest.raises(ParameterError, match="shape"):
        p.step(np.zeros(2), 1e-3)
    after = p.state
    np.testing.assert_array_equal(before.q, after.q)
    np.testing.assert_array_equal(before.theta, after.theta)
    assert np.all(np.isfinite(after.qd))


def test_dt_above_stability_limit_refused_with_the_limit(dyn):
    p = Plant(dyn, SEAParams(), substeps=1)
    h = p.h_max_s
    assert 1e-4 < h < 0.1
    with pytest.raises(ParameterError, match=r"h_max = ") as exc:
        p.step(np.zeros(4), 2.0 * h)
    assert f"{h:.4g}" in str(exc.value)
    with pytest.raises(ParameterError):
        p.step(np.zeros(4), -1e-3)


def test_stability_limit_is_real():
    """Just below h_max the free plant stays bounded; above it (guard bypassed) it blows up.
    Gravity off, so the legs stay at the configuration where the limit was found."""
    dyn0 = PlanarLegModel(LegParams.from_wearer(1.75, 75.0, gravity_m_per_s2=0.0))
    sea = SEAParams(damping_nms_per_rad=0.0)
    p = Plant(dyn0, sea, substeps=1)
    h = p.h_max_s
    q0 = p.q_stiffest  # the configuration of smallest inertia, where the limit was found
    th0 = q0[[1, 3]] + 0.01
    p.reset(q0=q0, theta0=th0)
    _run(p, 300 * 0.9 * h, 0.9 * h)
    assert np.max(np.abs(p.state.theta - p.state.q)) < 0.05
    p.reset(q0=q0, theta0=th0)
    p.h_max_s = math.inf  # bypass the guard to show what it prevents
    with np.errstate(all="ignore"):
        for _ in range(400):
            p.step(np.zeros(4), 1.6 * h)
    assert not np.all(np.abs(p.state.theta - p.state.q) < 1.0)


def test_torque_limit_and_speed_envelope(dyn):
    sea = SEAParams()
    p = Plant(dyn, sea)
    p.reset(q0=np.zeros(4))
    p.step(np.array([0.0, 1e4, 0.0, -1e4]), 1e-3)
    u = p.state.u
    assert u[1] == pytest.approx(sea.torque_limit_nm)
    assert u[3] == pytest.approx(-sea.torque_limit_nm)
    assert u[0] == 0.0 and u[2] == 0.0  # no SEA at the hips
    # at the speed limit, torque in the direction of motion vanishes
    p.reset(q0=np.zeros(4), theta_d0=[sea.speed_limit_rad_s, -sea.speed_limit_rad_s])
    p.step(np.array([0.0, 10.0, 0.0, 10.0]), 1e-3)
    u = p.state.u
    assert u[1] == pytest.approx(0.0, abs=1e-9)
    assert u[3] == pytest.approx(10.0)  # opposing the motion: available


def test_spring_static_equilibrium(dyn):
    """Knees at rest, a constant motor torque: the spring settles to K (theta - q) = u when the
    link is held by a stiff wearer impedance (closed-form steady state)."""
    sea = SEAParams(damping_nms_per_rad=2.0)
    p = Plant(dyn, sea, wearer_stiffness_nm_per_rad=3000.0, wearer_damping_nms_per_rad=60.0)
    p.reset(q0=np.zeros(4))
    u = np.array([0.0, 5.0, 0.0, -3.0])
    _run(p, 3.0, 1e-3, u)
    st = p.state
    np.testing.assert_allclose(st.tau_spring[[1, 3]], [5.0, -3.0], atol=1e-3)
    # link side: K_h q = -(g) + tau_spring, i.e. q = tau_spring / K_h up to gravity of a
    # straight leg (0 at q = 0, small here)
    np.testing.assert_allclose(st.q[[1, 3]], np.array([5.0, -3.0]) / 3000.0, atol=2e-4)


def test_sensors_quantised_and_spring_torque_from_encoders(dyn):
    sens = SensorModel(SensorParams.ideal())
    p = Plant(dyn, SEAParams(), sensors=sens)
    frame = p.reset(q0=Q0, theta0=[0.85, 0.25], seed=1)
    res = resolution_rad(2048, True)
    assert res == pytest.approx(2 * math.pi / 8192)
    for _ in range(20):
        frame = p.step(np.zeros(4), 1e-3)
    counts_q = frame.q / res
    counts_th = frame.theta / res
    np.testing.assert_allclose(counts_q, np.round(counts_q), atol=1e-9)
    np.testing.assert_allclose(counts_th, np.round(counts_th), atol=1e-9)
    st = p.state
    assert np.max(np.abs(frame.q - st.q)) <= res / 2 + 1e-12
    K = SEAParams().stiffness_nm_per_rad
    np.testing.assert_allclose(frame.tau_spring[[1, 3]],
                               K * (frame.theta[[1, 3]] - frame.q[[1, 3]]))
    assert frame.tau_spring[0] == 0.0 and frame.tau_spring[2] == 0.0
    np.testing.assert_array_equal(frame.theta[[0, 2]], frame.q[[0, 2]])


def test_motor_encoder_on_the_motor_shaft_is_finer(dyn):
    sea = SEAParams()
    params = SensorParams(motor_encoder_at_joint=False, encoder_noise_counts=0.0,
                          latency_ticks=0)
    p = Plant(dyn, sea, sensors=SensorModel(params))
    f = p.reset(q0=Q0, theta0=[0.85 + 1e-5, 0.25])
    res_m = params.joint_resolution_rad / sea.gear_ratio
    counts = f.theta[[1, 3]] / res_m
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert abs(f.theta[1] - (0.85 + 1e-5)) <= res_m / 2 + 1e-12


def test_heel_strikes_from_the_strain_gauges(cohort, dyn):
    vw = VirtualWearer(cohort, 0, "walking", seed=0)
    tr = vw.trajectory(6.0)
    p = Plant(dyn, SEAParams(), sensors=SensorModel())
    be = SimBackend(p, tr, seed=1)
    detected = []
    for _ in range(tr.q_h.shape[0]):
        be.write(np.zeros(4))
        detected.append(be.read().heel_strike.copy())
    detected = np.array(detected)
    true_l = np.flatnonzero(tr.heel_strike[:, 0])
    det_l = np.flatnonzero(detected[:, 0])
    assert det_l.size == true_l.size
    # detected a few ms after the true strike (load ramp to 0.6 plus 1 tick latency)
    lag = det_l - true_l
    assert np.all((lag >= 0) & (lag < 40))


def test_sensor_latency_and_noise_seeded(dyn):
    params = SensorParams(latency_ticks=2, encoder_noise_counts=0.0)
    p = Plant(dyn, SEAParams(), sensors=SensorModel(params))
    p.reset(q0=Q0, seed=3)
    res = params.joint_resolution_rad
    truth = []
    frames = []
    for _ in range(30):
        f = p.step(np.zeros(4), 1e-3)
        truth.append(p.state.q)
        frames.append(f.q.copy())
    for k in range(2, 30):
        np.testing.assert_allclose(frames[k], np.round(truth[k - 2] / res) * res, atol=1e-12)
    # noise: same seed -> same readings, other seed -> different
    def readings(seed):
        pl = Plant(dyn, SEAParams(), sensors=SensorModel(SensorParams()))
        pl.reset(q0=Q0, seed=seed)
        return np.array([pl.step(np.zeros(4), 1e-3).q.copy() for _ in range(200)])
    a, b, c = readings(5), readings(5), readings(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_hot_path_does_not_allocate(dyn):
    import tracemalloc
    p = Plant(dyn, SEAParams(), sensors=SensorModel())
    p.reset(q0=Q0, seed=0)
    u = np.zeros(4)
    for _ in range(5000):  # past the first noise refill
        p.step(u, 1e-3)
    tracemalloc.start()
    snap0 = tracemalloc.take_snapshot()
    for _ in range(3000):
        p.step(u, 1e-3)
    snap1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in snap1.compare_to(snap0, "filename")
                if "exohil" in str(s.traceback) and s.size_diff > 0)
    assert grown < 200_000  # only the periodic noise refill (4096 x 8 floats), no per-step


def test_simbackend_is_a_backend(dyn, cohort):
    vw = VirtualWearer(cohort, 0, "walking", seed=0)
    tr = vw.trajectory(0.2)
    p = Plant(dyn, SEAParams(), wearer_stiffness_nm_per_rad=vw.stiffness,
              wearer_damping_nms_per_rad=vw.damping, sensors=SensorModel())
    be = SimBackend(p, tr, seed=0)
    assert isinstance(be, Backend)
    f = be.read()
    for _ in range(tr.q_h.shape[0]):
        be.write(np.zeros(4))
    assert be.read() is f  # same frame object, updated in place
    assert be.t_s == pytest.approx(0.2)
    be.write(np.zeros(4))  # past the end: the wearer holds its last input
    assert be.steps_past_end == 1
    be.close()
    with pytest.raises(ParameterError, match="closed"):
        be.write(np.zeros(4))


def test_simbackend_under_the_runtime_loop(dyn, cohort):
    """The same loop that drives a robot drives the simulator (simulated clock)."""
    from exohil.control import TransparentController
    from exohil.runtime.loop import RealTimeLoop
    vw = VirtualWearer(cohort, 0, "walking", seed=0)
    tr = vw.trajectory(0.3)
    sea = SEAParams()
    p = Plant(dyn, sea, wearer_stiffness_nm_per_rad=vw.stiffness,
              wearer_damping_nms_per_rad=vw.damping, sensors=SensorModel())
    be = SimBackend(p, tr, seed=0)
    stats = RealTimeLoop(be, TransparentController(sea, p.joints), realtime=False).run(
        max_ticks=tr.q_h.shape[0])
    assert stats.ticks == tr.q_h.shape[0] and stats.nonfinite_commands == 0
    assert be.t_s == pytest.approx(0.3 + 1e-3)  # + the loop's final zero-torque write
    assert np.all(np.isfinite(p.state.q))


def test_plant_with_the_pinocchio_model_matches_the_planar_one(dyn):
    """Any Dynamics implementation drives the plant; the URDF model gives the same motion."""
    pytest.importorskip("pinocchio")
    try:
        from exohil.dynamics import PinocchioModel
    except ImportError:
        pytest.skip("exohil.dynamics.PinocchioModel not available")
    pm = PinocchioModel()  # the shipped URDF: the default 1.75 m, 75 kg wearer + exo
    out = []
    for d in (dyn, pm):
        p = Plant(d, SEAParams(), substeps=4)
        p.reset(q0=Q0, theta0=[0.85, 0.25])
        _run(p, 0.3, 1e-3, np.array([0.0, 3.0, 0.0, -2.0]))
        out.append(p.state)
    np.testing.assert_allclose(out[0].q, out[1].q, atol=1e-9)
    np.testing.assert_allclose(out[0].theta, out[1].theta, atol=1e-9)


def test_bad_plant_parameters(dyn):
    with pytest.raises(ParameterError):
        Plant(dyn, SEAParams(), actuated=("ankle_l",))
    with pytest.raises(ParameterError):
        Plant(dyn, SEAParams(), substeps=0)
    with pytest.raises(ParameterError):
        Plant(dyn, SEAParams(), wearer_stiffness_nm_per_rad=-1.0)
    with pytest.raises(ParameterError):
        SEAParams(stiffness_nm_per_rad=0.0)


# -- conflicts --------------------------------------------------------------------------

def test_unknown_conflict_and_severity_refused():
    with pytest.raises(ParameterError, match="unknown conflict kind"):
        conflicts.make_conflict("sneeze", seconds=20)
    with pytest.raises(ParameterError, match="unknown severity"):
        conflicts.make_conflict("phase_lag", "extreme", seconds=20)
    with pytest.raises(ParameterError, match="does not fit"):
        conflicts.make_conflict("tremor", seconds=1.0, onset_s=0.8)


def test_conflict_draw_is_seeded_and_inside_session():
    a = conflicts.make_conflict("asynchronisation", seconds=20, seed=4)
    b = conflicts.make_conflict("asynchronisation", seconds=20, seed=4)
    assert a == b
    assert a.kind in conflicts.GROUPS["asynchronisation"]
    for seed in range(10):
        c = conflicts.make_conflict("imbalance", "low", seconds=20, seed=seed)
        assert 3.0 <= c.onset_s < c.end_s <= 19.5
        assert c.value == conflicts.SEVERITY_TABLE[c.kind][0]
    assert conflicts.make_conflict("phase_lag", 12, seconds=20).value == 12.0


@pytest.mark.parametrize("kind", conflicts.KINDS)
def test_each_conflict_is_labelled_and_acts(cohort, kind):
    """Labels exactly on [onset, end); the effect grows with severity, nothing outside."""
    vw = VirtualWearer(cohort, 0, "walking", seed=2)
    base = vw.trajectory(12.0)
    effects = []
    for sev in conflicts.SEVERITIES:
        c = conflicts.make_conflict(kind, sev, seconds=12.0, onset_s=5.0, seed=0)
        tr = vw.trajectory(12.0, conflict=c)
        inside = (tr.t >= c.onset_s) & (tr.t < c.end_s)
        assert np.all(tr.conflict_code[inside] == conflicts.CODES[kind])
        assert np.all(tr.conflict_code[~inside] == 0)
        assert np.all(tr.conflict_value[inside] == c.value)
        before = tr.t < c.onset_s
        np.testing.assert_allclose(tr.q_h[before][:4000], base.q_h[before][:4000], atol=1e-3)
        if kind == "holding":
            effects.append(tr.hold_level.max())
            np.testing.assert_allclose(tr.hold_level.max(),
                                       c.value / 100 * tr.peak_knee_moment_nm, rtol=1e-6)
        elif kind == "stop":
            # time spent with the phase (almost) frozen
            effects.append(np.sum(np.abs(np.diff(tr.phase)) < 1e-6))
        else:
            effects.append(np.max(np.abs(tr.q_h - base.q_h)))
    assert effects[0] < effects[1] < effects[2], effects


def test_phase_lag_magnitude_in_percent_cycle(cohort):
    vw = VirtualWearer(cohort, 0, "walking", seed=2, variability=False)
    c = conflicts.make_conflict("phase_lag", "medium", seconds=12, onset_s=4.0)
    base = vw.trajectory(12.0)
    tr = vw.trajectory(12.0, conflict=c)
    mid = np.argmin(np.abs(tr.t - 0.5 * (c.onset_s + c.end_s)))
    lag = (base.phase[mid] - tr.phase[mid]) % 1.0
    assert lag == pytest.approx(0.08, abs=1e-3)


def test_amplitude_collapse_in_percent(cohort):
    vw = VirtualWearer(cohort, 0, "walking", seed=2, variability=False)
    c = conflicts.make_conflict("amplitude", "high", seconds=14, onset_s=4.0, duration_s=6.0)
    tr = vw.trajectory(14.0, conflict=c)
    base = vw.trajectory(14.0)
    win = (tr.t > 6.0) & (tr.t < 8.0)  # fully ramped in
    knee = 1
    rom = np.ptp(tr.q_h[win, knee])
    rom0 = np.ptp(base.q_h[win, knee])
    assert rom / rom0 == pytest.approx(0.55, abs=0.03)


# -- wearer -----------------------------------------------------------------------------

def test_wearer_cadence_and_bad_input(cohort):
    vw = VirtualWearer(cohort, 0, "walking", seed=0, variability=False)
    tr = vw.trajectory(10.0)
    n_strides = tr.heel_strike[:, 0].sum()
    assert n_strides == pytest.approx(10.0 / vw.stride_s_, abs=1.0)
    hs = cohort.trials[0].events["heel_strike_l"]
    assert vw.stride_s_ == pytest.approx(np.mean(np.diff(hs)), rel=0.1)
    from exohil.errors import UnknownTaskError, UnknownWearerError
    with pytest.raises(UnknownWearerError):
        VirtualWearer(cohort, 5, "walking")
    with pytest.raises(UnknownTaskError):
        VirtualWearer(cohort, 0, "running")


def test_stance_loads_follow_bovi_scaled_by_mass(cohort):
    from exohil.data.reference import load_bovi
    vw = VirtualWearer(cohort, 0, "walking", seed=0, variability=False)
    tr = vw.trajectory(6.0)
    peak = float(np.max(np.abs(load_bovi().moment_nm_per_kg("walking", "knee")[0])))
    knee = list(vw.joints).index("knee_l")
    assert np.max(np.abs(tr.tau_stance[:, knee])) <= peak * vw.mass_kg + 1e-9
    assert np.max(np.abs(tr.tau_stance[:, knee])) > 0.6 * peak * vw.mass_kg
    # zero in swing
    assert np.all(tr.tau_stance[tr.stance[:, 0] == 0, knee] == 0)
