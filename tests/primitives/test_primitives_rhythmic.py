"""Rhythmic DMP: encoding accuracy on reference data, conventions, stepping, batch, errors."""

from __future__ import annotations

import math
import tracemalloc
import warnings

import numpy as np
import pytest

from exohil.errors import DataError, ParameterError
from exohil.primitives import PeriodicityWarning, RhythmicDMP, normalised_kernels
from tests._helpers import SHARED

AUTHORS = SHARED / "reference" / "authors-code"
BOVI = SHARED / "data" / "bovi2011" / "mmc3.xls"
TWO_PI = 2.0 * math.pi


def _loadmat(name):
    path = AUTHORS / name
    if not path.is_file():
        pytest.skip(f"{path.name} not available (../shared/reference/authors-code absent)")
    import scipy.io
    return scipy.io.loadmat(path)


def _bovi_adult_natural():
    if not BOVI.is_file():
        pytest.skip("Bovi 2011 mmc3.xls not available (../shared/data absent)")
    pd = pytest.importorskip("pandas")
    pytest.importorskip("xlrd")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        x = pd.read_excel(BOVI, sheet_name="Joint Rotations", header=None, engine="xlrd")
    name = x.iloc[:, 0].ffill()
    groups = x.iloc[0].ffill()
    tasks = x.iloc[1].ffill()
    # Adult block, Natural task: its three columns are mean - SD, mean, mean + SD
    cols = [c for c in range(x.shape[1]) if groups.iloc[c] == "Adult"
            and tasks.iloc[c] == "Natural"]
    assert len(cols) == 3, cols
    mean_col = cols[1]
    out = []
    for ch in ("Hip Flex/Extension", "Knee Flex/Extension"):
        v = x.loc[name == ch].iloc[:, mean_col].astype(float).to_numpy()
        assert v.shape == (101,)
        out.append(np.radians(v))
    return np.column_stack(out)


def _rmse_deg(a, b):
    return np.degrees(np.sqrt(np.mean((a - b) ** 2, axis=0)))


# ---------------------------------------------------------------- acceptance: encoding RMSE
def test_bovi_adult_walking_rmse_below_half_degree():
    q = _bovi_adult_natural()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PeriodicityWarning)   # group-mean ends differ ~1 deg
        dmp = RhythmicDMP(2, n_kernels=20).fit(q)
    rmse = _rmse_deg(q, dmp.trajectory(101))      # independent of fit_rmse_
    assert np.all(rmse <= 0.5), rmse
    np.testing.assert_allclose(np.degrees(dmp.fit_rmse_), rmse, rtol=1e-9)


def test_bovi_gap_warns_with_its_size():
    q = _bovi_adult_natural()
    with pytest.warns(PeriodicityWarning, match=r"differ by 0\.9\d deg"):
        RhythmicDMP(2).fit(q)


def test_authors_mul_dof_rmse_below_half_degree():
    m = _loadmat("Mul_dof.mat")
    q = np.hstack([m["hip"], m["knee"]])
    dmp = RhythmicDMP(2, n_kernels=20).fit(q)
    rmse = _rmse_deg(q, dmp.trajectory(q.shape[0]))
    assert np.all(rmse <= 0.5), rmse


def test_fit_rollout_after_transient_matches_demonstration():
    """The encoded cycle is what a time-driven rollout converges to (not just a fit)."""
    m = _loadmat("Mul_dof.mat")
    q = np.hstack([m["hip"], m["knee"]])
    dmp = RhythmicDMP(2).fit(q)
    r = dmp.rollout(3001, 1e-3, omega=TWO_PI, method="exact", q0=np.zeros(2))
    assert np.all(_rmse_deg(q, r[2000:]) <= 0.5)


# ---------------------------------------------------------------- acceptance: authors' loop
def _authors_loop(w, dt, n_steps, alpha=30.0, beta=7.5, omega=TWO_PI):
    """Independent straightforward per-sample loop of the authors' Simulink DMP."""
    n_k = len(w)
    h = 2.5 * n_k
    c = [TWO_PI * i / (n_k - 1) for i in range(n_k)]
    y = z = 0.0
    out = []
    for k in range(n_steps):
        phi = omega * k * dt
        psi = [math.exp(h * (math.cos(phi - cj) - 1.0)) for cj in c]
        f = sum(p * wj for p, wj in zip(psi, w, strict=True)) / sum(psi)
        out.append(y)
        dz = omega * (alpha * (beta * (0.0 - y) - z) + f)
        dy = omega * z
        y, z = y + dt * dy, z + dt * dz
    return np.array(out)


def test_authors_convention_equals_straightforward_loop():
    m = _loadmat("twojoint.mat")
    W = np.vstack([m["weight_q2"].ravel(), m["weight_q4"].ravel()])
    dmp = RhythmicDMP(2, convention="authors").set_weights(W)
    n = 2500
    got = dmp.rollout(n, 1e-3, omega=TWO_PI, method="euler")
    ref = np.column_stack([_authors_loop(W[0], 1e-3, n), _authors_loop(W[1], 1e-3, n)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    # the authors' outputs are dimensionless, roughly 0..0.7
    assert 0.5 < got[1500:, 0].max() < 0.8


def test_euler_converges_to_analytic_cycle_first_order():
    m = _loadmat("twojoint.mat")
    W = np.vstack([m["weight_q2"].ravel(), m["weight_q4"].ravel()])
    dmp = RhythmicDMP(2, convention="authors").set_weights(W)
    ref = dmp.trajectory(11)
    errs = []
    for dt in (1e-3, 5e-4):
        n_per = round(1.0 / dt)
        r = dmp.rollout(3 * n_per + 1, dt, method="euler")
        errs.append(np.abs(r[2 * n_per::n_per // 10] - ref).max())
    assert errs[1] < 0.6 * errs[0]            # first order: halves with dt
    assert errs[1] < 2e-3


# ---------------------------------------------------------------- model invariants
@pytest.mark.parametrize("convention", ["paper", "authors"])
def test_steady_cycle_satisfies_output_system(convention):
    """The analytic cycle solves q'' + a q' + a b q = sigma f + a b g (checked pointwise)."""
    rng = np.random.default_rng(1)
    dmp = RhythmicDMP(3, n_kernels=12, convention=convention,
                      goal=0.0 if convention == "paper" else [0.1, -0.2, 0.3])
    dmp.set_weights(rng.normal(size=(3, 12)))
    phi = np.linspace(0.0, TWO_PI, 37)
    q, dq, ddq = dmp.evaluate(phi, derivatives=True)
    f = normalised_kernels(phi, dmp.centres, dmp.width) @ dmp.weights_.T
    sigma = -1.0 if convention == "paper" else 1.0
    lhs = ddq + dmp.alpha_z * dq + dmp.alpha_z * dmp.beta_z * (q - dmp.goal)
    np.testing.assert_allclose(lhs, sigma * f, atol=1e-9)
    # periodic: value and slope meet at 0 and 2 pi
    np.testing.assert_allclose(q[0], q[-1], atol=1e-12)


def test_kernel_conventions():
    p = RhythmicDMP(1, n_kernels=20)
    a = RhythmicDMP(1, n_kernels=20, convention="authors")
    np.testing.assert_allclose(p.centres, TWO_PI * np.arange(20) / 20)
    np.testing.assert_allclose(a.centres, np.linspace(0, TWO_PI, 20))
    assert p.width == a.width == 50.0
    assert a.alpha_z == 30.0 and a.beta_z == 7.5
    assert p.alpha_z == 10.0 and p.beta_z == 2.5


def test_authors_duplicate_kernel_gets_equal_weights():
    m = _loadmat("Mul_dof.mat")
    q = np.hstack([m["hip"], m["knee"]])
    dmp = RhythmicDMP(2, convention="authors").fit(q)
    np.testing.assert_allclose(dmp.weights_[:, 0], dmp.weights_[:, -1], rtol=1e-8)


def test_forcing_fit_close_to_trajectory_fit():
    m = _loadmat("Mul_dof.mat")
    q = np.hstack([m["hip"], m["knee"]])
    d1 = RhythmicDMP(2).fit(q)
    d2 = RhythmicDMP(2).fit(q, method="forcing")
    assert np.all(d2.fit_rmse_ >= d1.fit_rmse_ - 1e-12)     # trajectory LS is optimal
    assert np.all(np.degrees(d2.fit_rmse_) < 1.0)


def test_several_cycles_fit_the_mean_cycle():
    rng = np.random.default_rng(3)
    phi = np.linspace(0, TWO_PI, 101)
    base = np.column_stack([0.4 * np.sin(phi) + 0.1, 0.6 * np.cos(2 * phi) - 0.3])
    cycles = base[None] + 0.01 * rng.normal(size=(8, 101, 2))
    cycles[:, -1] = cycles[:, 0]
    d_many = RhythmicDMP(2).fit(cycles)
    d_mean = RhythmicDMP(2).fit(cycles.mean(axis=0))
    np.testing.assert_allclose(d_many.weights_, d_mean.weights_, rtol=1e-8, atol=1e-8)


# ---------------------------------------------------------------- weights API
def test_weight_vector_view_and_mask():
    dmp = RhythmicDMP(2, n_kernels=20)
    W = np.arange(40.0).reshape(2, 20)
    dmp.set_weights(W)
    v = dmp.weights_vector()
    assert v.shape == (40,) and v[0] == 0.0 and v[20] == 20.0      # row-major
    v[0] = 99.0
    assert dmp.get_weights()[0, 0] == 0.0                           # a copy
    dmp.set_weights_vector(v)
    assert dmp.get_weights()[0, 0] == 99.0
    m = dmp.mask()
    assert m.dtype == bool and m.shape == (40,)
    assert not m[:10].any() and m[10:].all()
    mj = dmp.mask(10, per_joint=True)
    assert not mj[:10].any() and mj[10:20].all() and not mj[20:30].any() and mj[30:].all()


def test_trajectory_batch_matches_loop():
    rng = np.random.default_rng(4)
    dmp = RhythmicDMP(2, convention="authors", goal=[0.1, 0.2])
    Wb = rng.normal(size=(7, 2, 20))
    got = dmp.trajectory_batch(Wb, 51)
    assert got.shape == (7, 51, 2)
    for b in range(7):
        np.testing.assert_allclose(got[b], dmp.trajectory(51, W=Wb[b]), atol=1e-12)


# ---------------------------------------------------------------- online stepping
def test_step_matches_analytic_cycle_and_time_derivatives():
    rng = np.random.default_rng(5)
    dmp = RhythmicDMP(2).set_weights(rng.normal(size=(2, 20)))
    omega = 5.0
    dt = 1e-3
    out = np.empty((3, 2))
    t = np.arange(2000) * dt
    rows = []
    dmp.reset()
    for ti in t:
        rows.append(dmp.step((omega * ti) % TWO_PI, omega, dt, out).copy())
    rows = np.array(rows)
    q = rows[:, 0]
    np.testing.assert_allclose(q, dmp.evaluate(omega * t % TWO_PI), atol=1e-12)
    # time derivatives against central finite differences of q_d(t)
    fd1 = (q[2:] - q[:-2]) / (2 * dt)
    fd2 = (q[2:] - 2 * q[1:-1] + q[:-2]) / dt ** 2
    np.testing.assert_allclose(rows[1:-1, 1], fd1, atol=1e-3 * np.abs(fd1).max())
    np.testing.assert_allclose(rows[1:-1, 2], fd2, atol=1e-2 * np.abs(fd2).max())


def test_step_transient_from_q0_matches_fine_euler():
    """Exact transient vs an independent fine-step integration of the output system."""
    from scipy.integrate import solve_ivp
    rng = np.random.default_rng(6)
    dmp = RhythmicDMP(1, n_kernels=10).set_weights(rng.normal(size=(1, 10)))
    om, q0 = TWO_PI, 0.5
    a, b = dmp.alpha_z, dmp.beta_z

    def rhs(t, s):
        phi = om * t
        f = float(normalised_kernels([phi], dmp.centres, dmp.width)[0] @ dmp.weights_[0])
        return [om * s[1], -om * (a * (b * s[0] + s[1]) + f)]

    t_eval = np.linspace(0, 1.5, 301)
    sol = solve_ivp(rhs, (0, 1.5), [q0, 0.0], t_eval=t_eval, rtol=1e-10, atol=1e-12)
    dt = t_eval[1]
    got = dmp.rollout(301, dt, omega=om, method="exact", q0=[q0])
    np.testing.assert_allclose(got[:, 0], sol.y[0], atol=1e-7)


def _traced(fn, args_list):
    """(net, peak) bytes traced while calling fn(*args) over args_list (after a warm-up
    pass that fills the interpreter's free lists)."""
    for args in args_list:
        fn(*args)
    tracemalloc.start()
    try:
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for args in args_list:
            fn(*args)
        now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return now - base, peak - base


def test_step_is_allocation_free():
    rng = np.random.default_rng(7)
    dmp = RhythmicDMP(4).set_weights(rng.normal(size=(4, 20)))
    out = np.empty((3, 4))
    dmp.reset(q0=np.zeros(4))
    for i in range(5):
        dmp.step(0.01 * i, TWO_PI, 1e-3, out)
    args = [((0.00628 * i) % TWO_PI, TWO_PI, 1e-3, out) for i in range(5000)]

    def noop(phase, omega, dt, out):
        return out

    net0, peak0 = _traced(noop, args)
    net, peak = _traced(dmp.step, args)
    # no growth over 5000 steps, and no temporary array: the smallest one the step could
    # make, (n_harmonics + 1,) complex, is > 1.5 kB; Python scalars account for < 300 B
    assert net - net0 <= 64
    assert peak - peak0 < 512, (peak, peak0)
    assert 2 * 16 * (dmp.n_harmonics + 1) > 1500


# ---------------------------------------------------------------- bad input
def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ParameterError, match="n_kernels must be >= 2"):
        RhythmicDMP(2, n_kernels=1)
    with pytest.raises(ParameterError, match="convention"):
        RhythmicDMP(2, convention="matlab")
    with pytest.raises(ParameterError, match="no goal"):
        RhythmicDMP(2, goal=0.1)
    dmp = RhythmicDMP(2)
    q = np.zeros((101, 2))
    q[5, 1] = np.nan
    with pytest.raises(DataError, match="NaN or inf"):
        dmp.fit(q)
    with pytest.raises(DataError, match="too few for 20 kernels"):
        dmp.fit(np.zeros((30, 2)))
    with pytest.raises(DataError, match="joints"):
        dmp.fit(np.zeros((101, 3)))
    ramp = np.column_stack([np.linspace(0, 0.5, 101)] * 2)       # 28.6 deg apart
    with pytest.raises(DataError, match=r"does not close: its ends differ by 28\.65 deg"):
        dmp.fit(ramp)
    out = np.empty((3, 2))
    for ph, om in ((math.nan, 1.0), (-0.1, 1.0), (0.1, math.nan), (0.1, -1.0),
                   (math.inf, 1.0)):
        with pytest.raises(ParameterError, match="step needs"):
            dmp.step(ph, om, 1e-3, out)
    with pytest.raises(ParameterError):
        dmp.set_weights(np.full((2, 20), np.nan))
    with pytest.raises(ParameterError):
        dmp.trajectory_batch(np.zeros((3, 2, 19)))
    with pytest.raises(ParameterError):
        dmp.rollout(10, 1e-3, omega=-1.0)


def test_rollout_leaves_online_state_alone():
    rng = np.random.default_rng(8)
    dmp = RhythmicDMP(2).set_weights(rng.normal(size=(2, 20)))
    out_a, out_b = np.empty((3, 2)), np.empty((3, 2))
    dmp.reset(q0=np.array([0.5, -0.5]))
    dmp.step(0.0, TWO_PI, 1e-3, out_a)
    dmp.step(TWO_PI * 1e-3, TWO_PI, 1e-3, out_a)
    ref = RhythmicDMP(2).set_weights(dmp.get_weights()).reset(q0=np.array([0.5, -0.5]))
    ref.step(0.0, TWO_PI, 1e-3, out_b)
    ref.step(TWO_PI * 1e-3, TWO_PI, 1e-3, out_b)
    dmp.rollout(50, 1e-3, method="exact")                 # must not disturb the transient
    dmp.step(TWO_PI * 2e-3, TWO_PI, 1e-3, out_a)
    ref.step(TWO_PI * 2e-3, TWO_PI, 1e-3, out_b)
    np.testing.assert_array_equal(out_a, out_b)
