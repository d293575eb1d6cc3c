"""Tests of exohil.dynamics: planar model, Pinocchio model, SEA parameters.

Numbers are checked against independent computations: forward kinematics of the COMs written
here (not in the package), finite differences, closed-form two-mass frequencies, energy
balance under a fine integrator, and (when pinocchio is installed) a second implementation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exohil.dynamics import (
    ExoParams,
    LegParams,
    PlanarLegModel,
    SEAParams,
    SegmentParams,
    anthropometry,
)
from exohil.dynamics.urdf import (
    DEFAULT_URDF_NAME,
    MissingDependencyError,
    PinocchioModel,
    default_urdf_path,
    urdf_from_params,
)
from exohil.errors import ParameterError

try:
    import pinocchio  # noqa: F401
    HAVE_PIN = True
except ImportError:
    HAVE_PIN = False
needs_pin = pytest.mark.skipif(not HAVE_PIN, reason="pinocchio (extra 'urdf', PyPI 'pin') is "
                               "not installed: the Pinocchio contract tests are skipped")

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)
PARAMS = LegParams.from_wearer(1.75, 75.0)
FULL = PlanarLegModel(PARAMS)
SUBSETS = [("hip_l", "knee_l", "hip_r", "knee_r"), ("knee_l", "knee_r"), ("hip_l", "hip_r"),
           ("knee_r", "hip_l"), ("knee_l",), ("hip_r", "knee_r")]
MODELS = [PlanarLegModel(PARAMS, j, fixed_q={k: 0.3 for k in FULL.joints if k not in j})
          for j in SUBSETS]
# another wearer, no exo, custom range: the contract must not depend on the defaults
OTHER = PlanarLegModel(LegParams.from_wearer(1.58, 52.0, exo=ExoParams.none()),
                       ("hip_r", "knee_r"), q_min=[-0.2, 0.1], q_max=[1.0, 1.2], qd_max=4.0)


def pin_twin(model, **kw):
    """The Pinocchio model of the same legs, joints and locks as a planar model."""
    return PinocchioModel(urdf_from_params(model.params), model.joints,
                          fixed_q=model.fixed_q, **kw)


def all_models():
    """Every implementation x joint subset, for the shared contract (pinocchio if present)."""
    out = [pytest.param(m, id="planar-" + "+".join(m.joints)) for m in MODELS]
    for m in MODELS[:3]:
        out.append(pytest.param(pin_twin(m, n_samples=64) if HAVE_PIN else None,
                                id="pinocchio-" + "+".join(m.joints), marks=needs_pin))
    return out


def states(model):
    """Strategy: (q, qd) inside the model's range and speed bound."""
    n = model.n
    u = st.lists(st.floats(0.0, 1.0), min_size=2 * n, max_size=2 * n)

    def build(x):
        x = np.asarray(x)
        q = model.q_min + x[:n] * (model.q_max - model.q_min)
        qd = (2.0 * x[n:] - 1.0) * model.qd_max
        return q, qd
    return u.map(build)


# ---- independent forward kinematics (written here, not imported) -----------------------
def com_kinematics(params, q_full):
    """Per body: (mass, inertia, COM position (2,), d COM/dq (2, 4), d angle/dq (4,))."""
    th, sh = params.thigh, params.shank
    bodies = []
    for ih, ik in ((0, 1), (2, 3)):
        a, b = q_full[ih], q_full[ik]
        phi1, phi2 = a, a - b
        # thigh COM: x forward, z up, hanging from the hip at the origin
        p1 = np.array([th.com_m * math.sin(phi1), -th.com_m * math.cos(phi1)])
        j1 = np.zeros((2, 4))
        j1[:, ih] = [th.com_m * math.cos(phi1), th.com_m * math.sin(phi1)]
        w1 = np.zeros(4)
        w1[ih] = 1.0
        knee = np.array([th.length_m * math.sin(phi1), -th.length_m * math.cos(phi1)])
        p2 = knee + np.array([sh.com_m * math.sin(phi2), -sh.com_m * math.cos(phi2)])
        j2 = np.zeros((2, 4))
        j2[:, ih] = [th.length_m * math.cos(phi1) + sh.com_m * math.cos(phi2),
                     th.length_m * math.sin(phi1) + sh.com_m * math.sin(phi2)]
        j2[:, ik] = [-sh.com_m * math.cos(phi2), -sh.com_m * math.sin(phi2)]
        w2 = np.zeros(4)
        w2[ih], w2[ik] = 1.0, -1.0
        bodies += [(th.mass_kg, th.inertia_kgm2, p1, j1, w1),
                   (sh.mass_kg, sh.inertia_kgm2, p2, j2, w2)]
    return bodies


def reference_M_g_V(params, q_full):
    m_full = np.zeros((4, 4))
    g_full = np.zeros(4)
    v = 0.0
    for m, inertia, p, j, w in com_kinematics(params, q_full):
        m_full += m * j.T @ j + inertia * np.outer(w, w)
        g_full += m * params.gravity_m_per_s2 * j[1]  # dV/dq with V = m g z
        v += m * params.gravity_m_per_s2 * p[1]
    return m_full, g_full, v


def full_state(model, q):
    """Embed a sub-model state into the 4-joint vector (locked joints at fixed_q)."""
    qf = np.array([model.fixed_q.get(j, 0.0) for j in FULL.joints])
    for i, j in enumerate(model.joints):
        qf[FULL.joints.index(j)] = q[i]
    return qf


def index_in_full(model):
    return [FULL.joints.index(j) for j in model.joints]


# ---- anthropometry ------------------------------------------------------------------------
def test_winter_table_is_self_consistent():
    for name, (_, _, com, rho_com, rho_prox) in anthropometry.WINTER_2009.items():
        assert rho_prox ** 2 == pytest.approx(rho_com ** 2 + com ** 2, abs=2e-3), name


def test_from_wearer_adds_exo_masses_and_scales_with_height():
    alone = LegParams.from_wearer(1.80, 80.0, exo=ExoParams.none())
    assert alone.thigh.mass_kg == pytest.approx(8.0)
    assert alone.shank.mass_kg == pytest.approx(0.061 * 80.0)
    assert alone.thigh.length_m == pytest.approx(0.245 * 1.80)
    exo = ExoParams()
    both = LegParams.from_wearer(1.80, 80.0, exo=exo)
    assert both.thigh.mass_kg == pytest.approx(8.0 + exo.thigh_mass_kg)
    # inertia about the hip is additive (parallel axes about a common point)
    def about_hip(mass, com, inertia):
        return inertia + mass * com ** 2
    t, ta = both.thigh, alone.thigh
    assert about_hip(t.mass_kg, t.com_m, t.inertia_kgm2) == pytest.approx(
        about_hip(ta.mass_kg, ta.com_m, ta.inertia_kgm2)
        + about_hip(exo.thigh_mass_kg, exo.thigh_com_m, exo.thigh_inertia_kgm2))


# ---- planar model vs independent kinematics ----------------------------------------------
@SETTINGS
@given(states(FULL))
def test_M_g_energy_match_independent_kinematics(state):
    q, qd = state
    m_ref, g_ref, v_ref = reference_M_g_V(PARAMS, q)
    np.testing.assert_allclose(FULL.M(q), m_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(FULL.g(q), g_ref, rtol=0, atol=1e-10)
    assert FULL.energy(q, qd) == pytest.approx(0.5 * qd @ m_ref @ qd + v_ref, abs=1e-9)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: "+".join(m.joints))
def test_submodel_is_the_locked_block_of_the_full_model(model):
    rng = np.random.default_rng(1)
    idx = index_in_full(model)
    for _ in range(20):
        q = rng.uniform(model.q_min, model.q_max)
        qd = rng.uniform(-model.qd_max, model.qd_max, model.n)
        qf = full_state(model, q)
        qdf = np.zeros(4)
        qdf[idx] = qd
        np.testing.assert_allclose(model.M(q), FULL.M(qf)[np.ix_(idx, idx)], atol=1e-12)
        np.testing.assert_allclose(model.C(q, qd) @ qd, (FULL.C(qf, qdf) @ qdf)[idx],
                                   atol=1e-10)
        np.testing.assert_allclose(model.g(q), FULL.g(qf)[idx], atol=1e-10)
        assert model.energy(q, qd) == pytest.approx(FULL.energy(qf, qdf), abs=1e-10)


# ---- properties -------------------------------------------------------------------------
def mdot_fd(model, q, qd, eps=1e-6):
    return (model.M(q + eps * qd) - model.M(q - eps * qd)) / (2.0 * eps)


@pytest.mark.parametrize("model", all_models())
def test_properties_on_random_states(model):
    @SETTINGS
    @given(states(model))
    def check(state):
        q, qd = state
        m = model.M(q)
        np.testing.assert_array_equal(m, m.T)
        eig = np.linalg.eigvalsh(m)
        assert eig[0] > 0.0
        assert eig[-1] <= model.sigma_2 * (1 + 1e-12)
        mdot = mdot_fd(model, q, qd)
        skew = mdot - 2.0 * model.C(q, qd)
        np.testing.assert_allclose(skew, -skew.T, atol=1e-6)
        assert np.linalg.norm(mdot, 2) <= model.sigma_1 * (1 + 1e-6) + 1e-9
    check()


def test_bounds_are_attained():
    # sigma_2 at the straight knee (cos q_k = 1), sigma_1 at q_k = pi/2, |qd| = qd_max corners
    q = np.array([0.0, 0.0, 0.0, 0.0])
    assert np.linalg.norm(FULL.M(q), 2) == pytest.approx(FULL.sigma_2, rel=1e-12)
    q = np.array([0.0, math.pi / 2, 0.0, math.pi / 2])
    best = max(np.linalg.norm(mdot_fd(FULL, q, FULL.qd_max * np.array(s)), 2)
               for s in [(1, 1, 1, 1), (1, -1, 1, -1), (-1, 1, -1, 1)])
    assert best == pytest.approx(FULL.sigma_1, rel=1e-6)
    # dense sampling over the range never exceeds them, and comes within 2 %
    rng = np.random.default_rng(2)
    qs = rng.uniform(FULL.q_min, FULL.q_max, (2000, 4))
    norms = [np.linalg.norm(FULL.M(x), 2) for x in qs]
    assert max(norms) <= FULL.sigma_2 and max(norms) > 0.98 * FULL.sigma_2


def test_inverse_and_forward_dynamics_agree_with_matrices():
    rng = np.random.default_rng(3)
    for model in MODELS:
        q = rng.uniform(model.q_min, model.q_max)
        qd = rng.uniform(-5, 5, model.n)
        qdd = rng.uniform(-50, 50, model.n)
        tau = model.M(q) @ qdd + model.C(q, qd) @ qd + model.g(q)
        np.testing.assert_allclose(model.inverse_dynamics(q, qd, qdd), tau, atol=1e-9)
        np.testing.assert_allclose(model.forward_dynamics(q, qd, tau), qdd, atol=1e-8)


@pytest.mark.parametrize("model", MODELS[:3], ids=lambda m: "+".join(m.joints))
def test_power_balance_dE_dt_equals_qd_dot_tau(model):
    """dE/dt along the forward dynamics equals the power of tau (finite differences)."""
    @SETTINGS
    @given(states(model), st.lists(st.floats(-30, 30), min_size=model.n, max_size=model.n))
    def check(state, tau):
        q, qd = state
        tau = np.asarray(tau)
        qdd = model.forward_dynamics(q, qd, tau)
        eps = 1e-6
        de = (model.energy(q + eps * qd, qd + eps * qdd)
              - model.energy(q - eps * qd, qd - eps * qdd)) / (2 * eps)
        assert de == pytest.approx(qd @ tau, abs=1e-5 * (1 + np.abs(qd) @ np.abs(tau)))
    check()


def rk4(model, q, qd, tau_fun, dt, n_steps):
    """Fixed-step RK4 of the rigid model; returns final q, qd and the work of tau."""
    work = 0.0

    def f(t, x):
        qq, vv = x[:model.n], x[model.n:]
        tau = tau_fun(t)
        return np.concatenate([vv, model.forward_dynamics(qq, vv, tau)]), vv @ tau
    x = np.concatenate([q, qd])
    for i in range(n_steps):
        t = i * dt
        k1, p1 = f(t, x)
        k2, p2 = f(t + dt / 2, x + dt / 2 * k1)
        k3, p3 = f(t + dt / 2, x + dt / 2 * k2)
        k4, p4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        work += dt / 6 * (p1 + 2 * p2 + 2 * p3 + p4)
    return x[:model.n], x[model.n:], work


def test_energy_is_conserved_unforced_and_balances_work_forced():
    model = PlanarLegModel(PARAMS, ("hip_l", "knee_l"))
    q0, qd0 = np.array([0.6, 1.0]), np.array([1.0, -2.0])
    e0 = model.energy(q0, qd0)
    q1, qd1, _ = rk4(model, q0, qd0, lambda t: np.zeros(2), 1e-3, 2000)
    scale = abs(e0) + 0.5 * qd0 @ model.M(q0) @ qd0
    assert abs(model.energy(q1, qd1) - e0) < 1e-7 * scale
    assert np.linalg.norm(q1 - q0) > 0.1  # it did move
    # forced: E(T) - E(0) equals the work of tau (dE/dt = qd . tau)
    tau_fun = lambda t: np.array([5.0 * math.sin(3 * t), -3.0 * math.cos(5 * t)])  # noqa: E731
    q1, qd1, work = rk4(model, q0, qd0, tau_fun, 1e-3, 2000)
    assert model.energy(q1, qd1) - e0 == pytest.approx(work, abs=1e-6 * scale)
    assert abs(work) > 0.1


def test_out_buffers_are_used_without_allocation(monkeypatch):
    q = np.array([0.3, 0.8, -0.2, 0.4])
    qd = np.array([1.0, -2.0, 3.0, 0.5])
    m_ref, c_ref, g_ref = FULL.M(q), FULL.C(q, qd), FULL.g(q)
    m_out, c_out, g_out, a_out = (np.full((4, 4), 7.0), np.full((4, 4), 7.0), np.full(4, 7.0),
                                  np.empty(4))

    def no_alloc(*args, **kwargs):
        raise AssertionError("allocated an array although out= was given")
    for name in ("zeros", "empty", "array", "asarray", "zeros_like", "empty_like"):
        monkeypatch.setattr(np, name, no_alloc)
    assert FULL.M(q, out=m_out) is m_out
    assert FULL.C(q, qd, out=c_out) is c_out
    assert FULL.g(q, out=g_out) is g_out
    assert FULL.forward_dynamics(q, qd, g_out, out=a_out) is a_out
    assert FULL.inverse_dynamics(q, qd, a_out, out=a_out) is a_out
    monkeypatch.undo()
    np.testing.assert_array_equal(m_out, m_ref)  # stale contents overwritten
    np.testing.assert_array_equal(c_out, c_ref)
    np.testing.assert_array_equal(g_out, g_ref)


# ---- Pinocchio contract ----------------------------------------------------------------
@needs_pin
@pytest.mark.parametrize("model", MODELS + [OTHER], ids=lambda m: "+".join(m.joints))
def test_pinocchio_agrees_with_planar_model(model):
    twin = pin_twin(model, q_min=model.q_min, q_max=model.q_max, qd_max=model.qd_max)
    rng = np.random.default_rng(4)
    m_out, c_out, g_out = np.empty((model.n, model.n)), np.empty((model.n, model.n)), \
        np.empty(model.n)
    e_planar, e_pin = [], []
    for _ in range(50):
        q = rng.uniform(model.q_min, model.q_max)
        qd = rng.uniform(-model.qd_max, model.qd_max, model.n)
        np.testing.assert_allclose(twin.M(q, out=m_out), model.M(q), rtol=0, atol=1e-8)
        np.testing.assert_allclose(twin.C(q, qd, out=c_out) @ qd, model.C(q, qd) @ qd,
                                   rtol=0, atol=1e-8)
        np.testing.assert_allclose(twin.g(q, out=g_out), model.g(q), rtol=0, atol=1e-8)
        e_planar.append(model.energy(q, qd))
        e_pin.append(twin.energy(q, qd))
    # energies agree up to the constant of legs welded to the root
    np.testing.assert_allclose(np.diff(e_pin), np.diff(e_planar), atol=1e-8)
    # sampled bounds cover the exact ones with at most the 5 % margin on top
    assert model.sigma_2 <= twin.sigma_2 <= 1.05 * model.sigma_2 + 1e-12
    assert model.sigma_1 <= twin.sigma_1 + 1e-9
    assert twin.sigma_1 <= 1.05 * model.sigma_1 + 1e-9


@needs_pin
def test_pinocchio_joint_order_follows_the_joints_argument():
    order = ("knee_r", "hip_l", "knee_l", "hip_r")
    planar = PlanarLegModel(PARAMS, order)
    twin = pin_twin(planar)
    q = np.array([1.0, 0.4, 0.2, -0.3])
    qd = np.array([2.0, -1.0, 0.5, 3.0])
    np.testing.assert_allclose(twin.M(q), planar.M(q), atol=1e-10)
    np.testing.assert_allclose(twin.C(q, qd), planar.C(q, qd), atol=1e-10)
    np.testing.assert_allclose(twin.g(q), planar.g(q), atol=1e-10)


def test_models_pickle_and_compute_the_same_after():
    import pickle
    q, qd = np.array([0.2, 0.5, -0.1, 1.0]), np.array([1.0, -1.0, 2.0, 0.0])
    models = [FULL] + ([PinocchioModel()] if HAVE_PIN else [])
    for model in models:
        clone = pickle.loads(pickle.dumps(model))
        np.testing.assert_array_equal(clone.M(q), model.M(q))
        np.testing.assert_array_equal(clone.C(q, qd), model.C(q, qd))
        np.testing.assert_array_equal(clone.g(q), model.g(q))
        assert clone.joints == model.joints


def test_shipped_urdf_is_the_default_wearer():
    path = default_urdf_path()
    assert path.name == DEFAULT_URDF_NAME
    assert path.read_text() == urdf_from_params(LegParams.from_wearer()), (
        "src/exohil/resources/urdf is stale: regenerate it with urdf_from_params()")


def test_missing_pinocchio_says_how_to_install(monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "pinocchio", None)  # makes `import pinocchio` fail
    with pytest.raises(MissingDependencyError, match=r"exohil\[urdf\]"):
        PinocchioModel()


def test_public_names_are_documented():
    import exohil.dynamics as dyn
    for name in dyn.__all__:
        obj = getattr(dyn, name)
        if callable(obj) or isinstance(obj, type(dyn)):
            assert (obj.__doc__ or "").strip(), name


@needs_pin
@pytest.mark.parametrize("make", [
    lambda: PinocchioModel().check_state(np.zeros(4), np.zeros(2)),
    lambda: PinocchioModel("no/such/file.urdf"),
    lambda: PinocchioModel("<robot name='x'><link name='a'/></robot>"),
    lambda: PinocchioModel(joints=("hip_l",), fixed_q={"hip_l": 0.0}),
    lambda: PinocchioModel(qd_max=-1.0),
])
def test_pinocchio_bad_input_raises(make):
    with pytest.raises(ParameterError):
        make()


# ---- SEA ----------------------------------------------------------------------------------
def test_sea_defaults_and_natural_frequency_against_two_mass_eigenproblem():
    sea = SEAParams()
    assert sea.K == 635.0
    assert 0.02 < sea.B < 0.2
    j = 0.48
    # generalized eigenproblem of rotor B - spring K - link J
    mass = np.diag([sea.B, j])
    stiff = sea.K * np.array([[1.0, -1.0], [-1.0, 1.0]])
    w2 = np.linalg.eigvals(np.linalg.solve(mass, stiff)).real.max()
    assert sea.natural_frequency_rad_s(j) == pytest.approx(math.sqrt(w2), rel=1e-12)
    assert sea.natural_frequency_rad_s() == pytest.approx(math.sqrt(sea.K / sea.B))
    custom = SEAParams.from_actuator(rotor_inertia_kgm2=1e-5, gear_ratio=100,
                                     motor_torque_limit_nm=0.2,
                                     motor_speed_limit_rad_s=1000.0, efficiency=0.5)
    assert custom.B == pytest.approx(0.1)
    assert custom.torque_limit_nm == pytest.approx(10.0)
    assert custom.speed_limit_rad_s == pytest.approx(10.0)


# ---- bad input ----------------------------------------------------------------------------
@pytest.mark.parametrize("make", [
    lambda: SEAParams(stiffness_nm_per_rad=0.0),
    lambda: SEAParams(stiffness_nm_per_rad=-635.0),
    lambda: SEAParams(inertia_kgm2=-0.1),
    lambda: SEAParams(inertia_kgm2=0.0),
    lambda: SEAParams(damping_nms_per_rad=-1.0),
    lambda: SEAParams(torque_limit_nm=float("nan")),
    lambda: SEAParams().natural_frequency_rad_s(-1.0),
    lambda: SegmentParams(-1.0, 0.4, 0.2, 0.1),
    lambda: SegmentParams(5.0, 0.4, 0.2, -0.1),
    lambda: ExoParams(thigh_mass_kg=-2.0),
    lambda: LegParams.from_wearer(175.0, 75.0),  # height in cm
    lambda: LegParams.from_wearer(1.75, float("nan")),
    lambda: PlanarLegModel(PARAMS, ("knee_x",)),
    lambda: PlanarLegModel(PARAMS, ("knee_l", "knee_l")),
    lambda: PlanarLegModel(PARAMS, ()),
    lambda: PlanarLegModel(PARAMS, ("knee_l",), q_min=[1.0], q_max=[0.5]),
    lambda: PlanarLegModel(PARAMS, qd_max=0.0),
    lambda: PlanarLegModel(PARAMS, ("knee_l",), fixed_q={"knee_l": 0.1}),
    lambda: FULL.check_state(np.zeros(3)),
    lambda: FULL.check_state(np.zeros(4), np.array([0, 0, np.nan, 0])),
])
def test_bad_parameters_raise(make):
    with pytest.raises(ParameterError):
        make()


def test_parameter_error_says_the_fix():
    with pytest.raises(ParameterError, match="Fix"):
        SEAParams(stiffness_nm_per_rad=0.0)
    with pytest.raises(ParameterError, match="Fix"):
        SEAParams(inertia_kgm2=-0.1)
