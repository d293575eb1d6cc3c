"""Compiled kernels of the 1 kHz control tick: the one implementation of the estimators, the
DOB update and the control law of :class:`~exohil.control.ImpedanceController`.

The tick works on arrays of 2-12 elements, where numpy's call overhead costs more than the
arithmetic. These functions are written as plain scalar loops and compiled with numba
(``cache=True``: compiled once per machine, then loaded from ``__pycache__``). Without numba
the same functions run as interpreted Python (correct, about 20x slower); nothing else
changes. tests/control/test_control_fast.py checks the commands against a recorded
reference (tests/fixtures/control_step_reference.npz) and the tick for allocations.

Layout of the packed buffers (rows of 2-D arrays, so one argument carries many vectors):

- ``V`` (read-only per-joint vectors), rows ``V_*``;
- ``W`` (per-joint state and scratch), rows ``W_*``; the controller's public attributes
  (``z``, ``qd_r``, ...) are views of these rows;
- ``P`` (float64 scalars: parameters, flags and the few scalar states), indices ``P_*``.

Nothing here allocates, reads a clock or raises; non-finite values are reported by return
codes and handled by the caller.
"""

from __future__ import annotations

import math

try:  # pragma: no cover - exercised by whichever environment runs the tests
    from numba import njit as _njit

    HAVE_NUMBA = True

    def jit(f):
        return _njit(cache=True, nogil=True)(f)
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

    def jit(f):
        return f

# V rows
V_CD, V_LAM, V_KZ, V_KV, V_B, V_ACT, V_PAS, V_UMAX, V_QMIN, V_QMAX, V_KINV, V_QLO, V_QHI = \
    range(13)
N_V = 13
#: Largest sensor value (rad, N*m) a frame may carry; beyond it the frame is invalid
#: (:func:`estimate`).
MAX_READING = 1e6
# W rows
(W_Z, W_QDR, W_QDDR, W_M, W_DMXF, W_DMV, W_DUXF, W_DUV, W_DDLP, W_U, W_ULAST, W_UOFF, W_T1,
 W_T2, W_QL, W_VL,
 # transparent torque loop: previous samples, filtered velocities of q, theta, e = tau_s -
 # tau_d, filtered acceleration of q, the previous tick's tau_d
 W_TPQ, W_TPT, W_TPE, W_TVQ, W_TVT, W_TVE, W_TAQ, W_TAUD,
 # its opt-in constant-jerk Kalman state of q (transparent_accel_estimator="kalman")
 W_TKQ, W_TKV, W_TKA, W_TKJ) = range(28)
N_W = 28
# P entries
(P_L, P_QDLIM, P_DT_DM_A, P_DU_A, P_HP_A, P_W, P_WD, P_ACTIVE_TR, P_ALL_ACT, P_SCALE_KZ,
 P_INV_WNOM, P_KG, P_PHIZ, P_RATE_TERM, P_KT, P_AFF, P_UF_FF, P_HP_ON, P_DAMP, P_WALL_K,
 P_WALL_D, P_PENDING, P_RAMP_T, P_SWITCH_S, P_DU_STARTED, P_SATURATED, P_SCALE_KG,
 P_TR_LOOP, P_TR_STARTED, P_TR_AV, P_TR_AA, P_TR_OMEGA, P_TR_ZETA,
 # the torque loop's options: the edot coefficient (= P_TR_AV unless
 # transparent_torque_rate_cutoff_hz is set), the constant-jerk Kalman flag and gains
 P_TR_AE, P_TR_KAL, P_TR_K0, P_TR_K1, P_TR_K2, P_TR_K3) = range(39)
N_P = 39

# DOB buffer rows (DisturbanceObserver._W)
D_A, D_ETA, D_TAU, D_B, D_R, D_T = range(6)
N_D = 6


@jit
def kalman_update(F, K, X, Xp, meas):  # noqa: N803
    """One steady-state Kalman tick of the constant-acceleration model, in place.

    ``F`` (3, 3), gains ``K`` (3, m), state ``X`` (3, m) (rows angle, velocity,
    acceleration), scratch ``Xp`` (3, m), measurement ``meas`` (m,).
    ``Xp = F X``; ``X = Xp + K (meas - Xp[0])``.
    """
    m = X.shape[1]
    for c in range(m):
        for i in range(3):
            Xp[i, c] = F[i, 0] * X[0, c] + F[i, 1] * X[1, c] + F[i, 2] * X[2, c]
        e = meas[c] - Xp[0, c]
        for i in range(3):
            X[i, c] = Xp[i, c] + K[i, c] * e


@jit
def kalman_predict(F, X, Xp):  # noqa: N803
    """The prediction of :func:`kalman_update` alone, ``X = F X`` in place (a tick without
    a measurement)."""
    m = X.shape[1]
    for c in range(m):
        for i in range(3):
            Xp[i, c] = F[i, 0] * X[0, c] + F[i, 1] * X[1, c] + F[i, 2] * X[2, c]
        for i in range(3):
            X[i, c] = Xp[i, c]


@jit
def filtered_derivative_update(x, xf, value, a, dt):
    """``s / (T s + 1)`` discretised (see :class:`~exohil.control.FilteredDerivative`):
    ``value = a (x - xf)``, ``xf += value``, ``value *= 1/dt``; ``a = 1 - exp(-dt/T)``."""
    inv = 1.0 / dt
    for i in range(x.shape[0]):
        v = (x[i] - xf[i]) * a
        xf[i] = xf[i] + v
        value[i] = v * inv


@jit
def _dot_mv(A, x, out):  # noqa: N803
    n = x.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += A[i, j] * x[j]
        out[i] = s


@jit
def _chol_solve(S, r):  # noqa: N803
    """Solve ``S x = r`` in place (``r`` becomes ``x``) for symmetric positive-definite
    ``S`` (lower Cholesky factor written into ``S``). Returns 0, or k > 0 if the leading
    minor of order k is not positive (``r`` then unchanged: the caller keeps its state)."""
    n = r.shape[0]
    for j in range(n):
        d = S[j, j]
        for k in range(j):
            d -= S[j, k] * S[j, k]
        if not d > 0.0:
            return j + 1
        d = math.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, n):
            s = S[i, j]
            for k in range(j):
                s -= S[i, k] * S[j, k]
            S[i, j] = s / d
    # forward then backward substitution into the upper triangle's scratch: use r in place
    for i in range(n):
        s = r[i]
        for k in range(i):
            s -= S[i, k] * r[k]
        r[i] = s / S[i, i]
    for i in range(n - 1, -1, -1):
        s = r[i]
        for k in range(i + 1, n):
            s -= S[k, i] * r[k]
        r[i] = s / S[i, i]
    return 0


@jit
def dob_update(M, C, g, qd, tau_s, D, S, dt):  # noqa: N803
    """One implicit-Euler tick of the DOB (eqs. dob_realization, dob_gain), in place.

    ``D`` rows: ``a`` (diagonal of ``A^{-1}``), ``eta``, ``tau_hat``, scratch ``b, r, t``;
    ``S`` (n, n) scratch. ``b = tau_s - C qd - g + a qd``; ``(M + dt diag(a)) eta+ = M eta -
    dt b``; ``tau_hat = a eta + a qd``. Returns the Cholesky info (0 = solved)."""
    n = qd.shape[0]
    a, eta, th = D[D_A], D[D_ETA], D[D_TAU]
    b, r, t = D[D_B], D[D_R], D[D_T]
    _dot_mv(C, qd, b)
    for i in range(n):
        t[i] = qd[i] * a[i]
        b[i] = ((tau_s[i] - b[i]) - g[i]) + t[i]
    _dot_mv(M, eta, r)
    for i in range(n):
        r[i] = r[i] - b[i] * dt
        for j in range(n):
            S[i, j] = M[i, j]
        S[i, i] = S[i, i] + a[i] * dt
    info = _chol_solve(S, r)
    if info == 0:
        for i in range(n):
            eta[i] = r[i]
    for i in range(n):
        th[i] = eta[i] * a[i] + t[i]
    return info


@jit
def _limit_bits(ql, vl, V, P):  # noqa: N803
    """Fault bits of the law's state: 8 = a speed above the limit, 4 = an angle outside the
    joint range."""
    n = ql.shape[0]
    bits = 0
    lim = P[P_QDLIM]
    for i in range(n):
        if abs(vl[i]) > lim:
            bits |= 8
    lo, hi = V[V_QLO], V[V_QHI]
    for i in range(n):
        if ql[i] < lo[i] or ql[i] > hi[i]:
            bits |= 4
    return bits


@jit
def estimate(q, theta, tau_s, X, Xp, F, K, meas, V, W, P):  # noqa: N803
    """Estimators of one tick (step 2 of the controller) and the speed / range checks.

    Returns -1 if a sensor value is non-finite, or larger in magnitude than
    :data:`MAX_READING` (a glitch no encoder or spring can report; fed to the filters it
    would overflow their states a few ticks later), or their sum overflows; nothing is
    updated then. Else the fault bits found: 8 (speed beyond ``P[P_QDLIM]``), 4 (angle
    beyond ``[V_QLO, V_QHI]``). Kalman channels ``[q for the law | q for the DOB | deflection]``;
    the law's angle/velocity ``W[W_QL], W[W_VL]`` predicted over ``P[P_L]`` when > 0.
    """
    n = q.shape[0]
    s = 0.0
    big = 0.0
    for i in range(n):
        s += q[i] + tau_s[i] + theta[i]
        big = max(big, abs(q[i]), abs(tau_s[i]), abs(theta[i]))
    if not (s - s == 0.0) or big > MAX_READING:
        return -1
    kinv = V[V_KINV]
    for i in range(n):
        meas[i] = q[i]
        meas[n + i] = q[i]
        meas[2 * n + i] = tau_s[i] * kinv[i]
    kalman_update(F, K, X, Xp, meas)
    L = P[P_L]
    ql, vl = W[W_QL], W[W_VL]
    if L > 0.0:
        for i in range(n):
            t1 = X[2, i] * L
            vl[i] = X[1, i] + t1
            ql[i] = X[0, i] + ((t1 * (0.5 * L)) + X[1, i]) * L
    else:
        for i in range(n):
            vl[i] = X[1, i]
            ql[i] = X[0, i]
    return _limit_bits(ql, vl, V, P)


@jit
def fourier_cycle(h, phase, coef, omega, out):
    """``q_d, qd_d, qdd_d`` (rows of ``out`` (3, n)) of a Fourier series at ``phase``.

    ``coef`` (2H+1, n): mean, cosine (H), sine (H) coefficients; ``h`` (H,) = 1..H.
    ``q_d = a0 + sum(cos(h phi) a_h + sin(h phi) b_h)``, derivatives analytic in ``phi``
    times ``omega`` and ``omega**2``.
    """
    H = h.shape[0]
    n = out.shape[1]
    for j in range(n):
        out[0, j] = coef[0, j]
        out[1, j] = 0.0
        out[2, j] = 0.0
    for k in range(H):
        hk = h[k]
        hp = hk * phase
        c = math.cos(hp)
        sn = math.sin(hp)
        d1 = -hk * sn
        d2 = -(hk * hk) * c
        for j in range(n):
            a = coef[1 + k, j]
            out[0, j] += c * a
            out[1, j] += d1 * a
            out[2, j] += d2 * a
    for k in range(H):
        hk = h[k]
        hp = hk * phase
        c = math.cos(hp)
        sn = math.sin(hp)
        d1 = hk * c
        d2 = -(hk * hk) * sn
        for j in range(n):
            b = coef[1 + H + k, j]
            out[0, j] += sn * b
            out[1, j] += d1 * b
            out[2, j] += d2 * b
    w2 = omega * omega
    for j in range(n):
        out[1, j] = out[1, j] * omega
        out[2, j] = out[2, j] * w2


@jit
def ref_is_finite(ref):
    s = 0.0
    for i in range(ref.shape[0]):
        for j in range(ref.shape[1]):
            s += ref[i, j]
    return s - s == 0.0


@jit
def transparent_loop(M, C, g, q, theta, tau_s, V, W, P, dt):  # noqa: N803
    """The transparent mode's SEA torque loop (used when ``P[P_TR_LOOP]`` is set): the
    filters of one tick, then the command into ``W[W_U]``:

    ``u = tau_s - k_p e + D thetadot - k_d edot + B qdd``, ``e = tau_s - tau_d``,
    ``tau_d = M_exo qdd + C_exo qd + g_exo``, ``k_p = B omega^2 / K``,
    ``k_d = 2 zeta omega B / K``.

    The law of :class:`exohil.control._baseline.TransparentController` (derived and
    documented there), with ``tau_d`` from the controller's own exo-link model (``M, C, g``
    of this tick's DOB evaluation) and the same estimators: filtered finite differences
    (coefficients ``P_TR_AV`` velocity, ``P_TR_AA`` acceleration) of the measured ``q``,
    ``theta`` and of ``e`` with the previous tick's ``tau_d``. Called every tick in every
    mode, so the filters are warm when a fault switches to transparent mode (the command
    itself only while transparent mode is active, ``P[P_ACTIVE_TR]``).

    Options (``ControllerParams.transparent_*``, off by default): ``edot`` with its own
    coefficient ``P_TR_AE`` (equal to ``P_TR_AV`` unless set); with ``P[P_TR_KAL]`` the
    velocity and acceleration of ``q`` come from the steady-state constant-jerk Kalman
    filter (state rows ``W_TKQ, W_TKV, W_TKA, W_TKJ``, gains ``P_TR_K0..3``;
    :func:`exohil.control._filters.polynomial_kalman_gains`, 4 states):
    ``x- = F x``, ``x = x- + k (q - x-[0])``.
    """
    n = q.shape[0]
    pq, pt, pe = W[W_TPQ], W[W_TPT], W[W_TPE]
    vq, vt, ve, aq, taud = W[W_TVQ], W[W_TVT], W[W_TVE], W[W_TAQ], W[W_TAUD]
    u, t1 = W[W_U], W[W_T1]
    Bv, kinv = V[V_B], V[V_KINV]
    if P[P_TR_STARTED] == 0.0:
        for i in range(n):
            taud[i] = g[i]
            pq[i] = q[i]
            pt[i] = theta[i]
            pe[i] = tau_s[i] - g[i]
            vq[i] = 0.0
            vt[i] = 0.0
            ve[i] = 0.0
            aq[i] = 0.0
            W[W_TKQ, i] = q[i]
            W[W_TKV, i] = 0.0
            W[W_TKA, i] = 0.0
            W[W_TKJ, i] = 0.0
        P[P_TR_STARTED] = 1.0
    al, be, ale = P[P_TR_AV], P[P_TR_AA], P[P_TR_AE]
    inv = 1.0 / dt
    kal = P[P_TR_KAL] != 0.0
    h2 = 0.5 * dt * dt
    h3 = dt * dt * dt / 6.0
    k0, k1, k2, k3 = P[P_TR_K0], P[P_TR_K1], P[P_TR_K2], P[P_TR_K3]
    for i in range(n):
        if kal:
            xq, xv, xa, xj = W[W_TKQ, i], W[W_TKV, i], W[W_TKA, i], W[W_TKJ, i]
            pq_ = xq + dt * xv + h2 * xa + h3 * xj
            pv_ = xv + dt * xa + h2 * xj
            pa_ = xa + dt * xj
            r = q[i] - pq_
            W[W_TKQ, i] = pq_ + k0 * r
            W[W_TKV, i] = pv_ + k1 * r
            W[W_TKA, i] = pa_ + k2 * r
            W[W_TKJ, i] = xj + k3 * r
            vq[i] = W[W_TKV, i]
            aq[i] = W[W_TKA, i]
        else:
            vn = (1.0 - al) * vq[i] + al * inv * (q[i] - pq[i])
            aq[i] = (1.0 - be) * aq[i] + be * inv * (vn - vq[i])
            vq[i] = vn
        pq[i] = q[i]
        vt[i] = (1.0 - al) * vt[i] + al * inv * (theta[i] - pt[i])
        pt[i] = theta[i]
        e = tau_s[i] - taud[i]
        ve[i] = (1.0 - ale) * ve[i] + ale * inv * (e - pe[i])
        pe[i] = e
    # tau_d = M qdd + C qd + g at the new estimates
    _dot_mv(M, aq, taud)
    _dot_mv(C, vq, t1)
    for i in range(n):
        taud[i] = (taud[i] + t1[i]) + g[i]
    if P[P_ACTIVE_TR] == 0.0:
        return          # filters and tau_d stay current; the command only when it is used
    om, ze, D = P[P_TR_OMEGA], P[P_TR_ZETA], P[P_DAMP]
    for i in range(n):
        kp = Bv[i] * om * om * kinv[i]
        kd = 2.0 * ze * om * Bv[i] * kinv[i]
        e = tau_s[i] - taud[i]
        u[i] = (((tau_s[i] - kp * e) + D * vt[i]) - kd * ve[i]) + Bv[i] * aq[i]


@jit
def law_step(M, C, g, th, X, ref, MB, V, W, P, dt, out):  # noqa: N803
    """Steps 5-7 of the tick (after the DOB): eq. vectorz, the active mode's law (eq.
    slow_controller or the transparent law), eq. uf with its options, motor damping, the
    joint-limit wall, the actuated mask, bumpless transfer and the output guard.

    ``th`` is ``tau_hat`` (n,), ``X`` the Kalman state (its acceleration row 2 and the
    deflection rate row 1, columns ``2n:``), ``ref`` (3, n) ``q_d, qd_d, qdd_d``.
    Returns 1 if the command is non-finite (``out`` untouched: the caller faults and holds),
    else 0 with the clipped command in ``out`` and ``W[W_ULAST]``;
    ``P[P_SATURATED]`` = 1 if the torque limit clipped it.
    """
    n = th.shape[0]
    Cd, lam, Kz, Kv, Bv = V[V_CD], V[V_LAM], V[V_KZ], V[V_KV], V[V_B]
    act, pas, umax = V[V_ACT], V[V_PAS], V[V_UMAX]
    qmin, qmax, kinv = V[V_QMIN], V[V_QMAX], V[V_KINV]
    z, qd_r, qdd_r, m = W[W_Z], W[W_QDR], W[W_QDDR], W[W_M]
    u, t1, t2 = W[W_U], W[W_T1], W[W_T2]
    qh, vh = W[W_QL], W[W_VL]
    q_d, qd_d, qdd_d = ref[0], ref[1], ref[2]
    w = P[P_W]
    wd = P[P_WD]
    # ---- eq. vectorz: m = tau_hat / (w C_d); its filtered derivative at max(w, w_dm)
    inv_wd = 1.0 / wd
    for i in range(n):
        m[i] = (th[i] / Cd[i]) * inv_wd
    filtered_derivative_update(m, W[W_DMXF], W[W_DMV], P[P_DT_DM_A], dt)
    dm = W[W_DMV]
    f = wd / w
    for i in range(n):
        m[i] = m[i] * f
    for i in range(n):
        qd_r[i] = (qd_d[i] - (qh[i] - q_d[i]) * lam[i]) + m[i]
        qdd_r[i] = qdd_d[i] - (vh[i] - qd_d[i]) * lam[i]
    if P[P_RATE_TERM] != 0.0:
        for i in range(n):
            qdd_r[i] = qdd_r[i] + dm[i]
    if P[P_ALL_ACT] == 0.0:
        for i in range(n):
            qd_r[i] = qd_r[i] * act[i] + vh[i] * pas[i]
            qdd_r[i] = qdd_r[i] * act[i] + X[2, i] * pas[i]
    for i in range(n):
        z[i] = vh[i] - qd_r[i]
    # ---- the mode's law (the transparent torque loop's u is already in W[W_U])
    loop = P[P_ACTIVE_TR] != 0.0 and P[P_TR_LOOP] != 0.0
    if loop:
        pass
    elif P[P_ACTIVE_TR] == 0.0:
        kzs = w * P[P_INV_WNOM]
        for i in range(n):
            v = Kz[i] * z[i]
            if P[P_SCALE_KZ] != 0.0:
                v = v * kzs
            u[i] = -(v + th[i])
        kg = P[P_KG]
        if P[P_SCALE_KG] != 0.0:
            kg = kg * kzs
        if kg > 0.0:
            phi = P[P_PHIZ]
            for i in range(n):
                if phi > 0.0:
                    s = z[i] * (1.0 / phi)
                    s = min(s, 1.0)
                    s = max(s, -1.0)
                else:
                    s = 1.0 if z[i] > 0.0 else (-1.0 if z[i] < 0.0 else (
                        z[i] if z[i] != z[i] else 0.0))
                u[i] = u[i] - s * kg
        for i in range(n):
            for j in range(n):
                MB[i, j] = M[i, j]
            MB[i, i] = MB[i, i] + Bv[i]
        _dot_mv(MB, qdd_r, t1)
        for i in range(n):
            u[i] = u[i] + t1[i]
        _dot_mv(C, qd_r, t1)
        for i in range(n):
            u[i] = (u[i] + t1[i]) + g[i]
    else:
        _dot_mv(C, vh, u)
        kt = P[P_KT]
        for i in range(n):
            u[i] = (u[i] + g[i]) + th[i] * kt
        aff = P[P_AFF]
        if aff > 0.0:
            for i in range(n):
                for j in range(n):
                    MB[i, j] = M[i, j]
                MB[i, i] = MB[i, i] + Bv[i]
            for i in range(n):
                s = 0.0
                for j in range(n):
                    s += MB[i, j] * X[2, j]
                t1[i] = s
            for i in range(n):
                u[i] = u[i] + t1[i] * aff
    # ---- eq. uf: -K_v (theta_dot - q_dot) (or its options); motor damping
    dd = X[1, 2 * n:]
    if loop:
        pass            # the torque loop has its own damping (k_d) and D thetadot
    elif P[P_UF_FF] != 0.0:
        for i in range(n):
            t2[i] = u[i] * kinv[i]
        if P[P_DU_STARTED] == 0.0:
            for i in range(n):
                W[W_DUXF, i] = t2[i]
                W[W_DUV, i] = 0.0
            P[P_DU_STARTED] = 1.0
        filtered_derivative_update(t2, W[W_DUXF], W[W_DUV], P[P_DU_A], dt)
        c = P[P_UF_FF]
        for i in range(n):
            t1[i] = (dd[i] - W[W_DUV, i] * c) * Kv[i]
    elif P[P_HP_ON] != 0.0:
        a = P[P_HP_A]
        lp = W[W_DDLP]
        for i in range(n):
            lp[i] = lp[i] + (dd[i] - lp[i]) * a
            t1[i] = (dd[i] - lp[i]) * Kv[i]
    else:
        for i in range(n):
            t1[i] = Kv[i] * dd[i]
    if not loop:
        for i in range(n):
            u[i] = u[i] - t1[i]
        D = P[P_DAMP]
        if D > 0.0:
            for i in range(n):
                u[i] = u[i] + (vh[i] + dd[i]) * D
    # ---- joint-limit wall
    wk, wdmp = P[P_WALL_K], P[P_WALL_D]
    if wk > 0.0 or wdmp > 0.0:
        beyond = False
        for i in range(n):
            if qh[i] > qmax[i] or qh[i] < qmin[i]:
                beyond = True
        if beyond:
            for i in range(n):
                e = max(qh[i] - qmax[i], 0.0) + min(qh[i] - qmin[i], 0.0)
                v = vh[i] if e != 0.0 else 0.0
                u[i] = u[i] - (e * wk + v * wdmp)
    if P[P_ALL_ACT] == 0.0:
        for i in range(n):
            u[i] = u[i] * act[i]
    # ---- bumpless transfer
    uoff, ulast = W[W_UOFF], W[W_ULAST]
    if P[P_PENDING] != 0.0:
        for i in range(n):
            uoff[i] = ulast[i] - u[i]
        P[P_RAMP_T] = 0.0
        P[P_PENDING] = 0.0
    sw = P[P_SWITCH_S]
    if P[P_RAMP_T] < sw:
        x = P[P_RAMP_T] / sw
        P[P_RAMP_T] = P[P_RAMP_T] + dt
        f = 1.0 - x * x * (3.0 - 2.0 * x)
        for i in range(n):
            u[i] = u[i] + uoff[i] * f
    # ---- output guard
    s = 0.0
    for i in range(n):
        s += u[i]
    if not (s - s == 0.0):
        return 1
    sat = 0.0
    for i in range(n):
        if abs(u[i]) > umax[i]:
            sat = 1.0
    if sat != 0.0:
        for i in range(n):
            u[i] = max(min(u[i], umax[i]), -umax[i])
    P[P_SATURATED] = sat
    for i in range(n):
        ulast[i] = u[i]
        out[i] = u[i]
    return 0


# ---------------------------------------------------------------- SEA-model estimator
# (exohil.control._sea_estimator.SEAKalman; EstimatorParams(velocity_estimator="sea_model"))
# Per SEA joint c: state X[c] = [q, qd, theta, theta_dot, d] (5,), transition Phi[c] (5, 5)
# and input column Gam[c] (5,) of one tick, the same for the fraction of a tick at the end
# of the latency prediction (PhiF, GamF), steady-state gain Kg[c] (5, 2) for the
# measurements [q, theta]. ``ring`` (m + 1, ns): the commands of the last m + 1 ticks,
# newest first. ``env`` (3, ns): torque limit, speed limit (no-load speed), flag (1 = model
# the torque-speed envelope).

SEA_NX = 5


@jit
def _sea_envelope(u, thd, umax, wmax, on):
    """The command the actuator can deliver: ``|u| <= umax`` and, in the direction of
    motion, ``|u| <= umax (1 - |theta_dot| / wmax)`` (the plant's linear envelope)."""
    if on == 0.0:
        return u
    if u > umax:
        u = umax
    elif u < -umax:
        u = -umax
    if u * thd > 0.0:
        lim = umax * max(0.0, 1.0 - abs(thd) / wmax)
        if abs(u) > lim:
            u = math.copysign(lim, u)
    return u


@jit
def _sea_propagate(Phi, Gam, x, xp, u):  # noqa: N803
    """``xp = Phi x + Gam u`` for one joint (5,)."""
    for i in range(SEA_NX):
        s = Gam[i] * u
        for j in range(SEA_NX):
            s += Phi[i, j] * x[j]
        xp[i] = s


@jit
def _sea_advance(Phi, Gam, x, xp, u, env, c):  # noqa: N803
    """``xp = Phi x + Gam env(u)`` for joint ``c``: the command cut to the envelope at the
    rotor speed ``x[3]`` of the state it starts from."""
    _sea_propagate(Phi, Gam, x, xp,
                   _sea_envelope(u, x[3], env[0, c], env[1, c], env[2, c]))


@jit
def _sea_step(Phi, Gam, x, xp, u, env, c):  # noqa: N803
    """:func:`_sea_advance`, then ``x = xp``: one tick without a measurement, in place."""
    _sea_advance(Phi, Gam, x, xp, u, env, c)
    for i in range(SEA_NX):
        x[i] = xp[i]


@jit
def sea_push_command(ring, u_last, idx):
    """Shift the command ring one tick and put the last emitted command ``u_last[idx]``
    (the torque applied since the previous tick) in front."""
    m1 = ring.shape[0]
    ns = ring.shape[1]
    for c in range(ns):
        for k in range(m1 - 1, 0, -1):
            ring[k, c] = ring[k - 1, c]
        ring[0, c] = u_last[idx[c]]


@jit
def sea_kalman_update(Phi, Gam, Kg, X, Xp, ring, env, q, theta, idx):  # noqa: N803
    """One tick of the steady-state Kalman filter of the SEA model, in place.

    The reading ``q[idx], theta[idx]`` is the state ``m = ring.shape[0] - 1`` ticks ago;
    the command applied over the tick before it is ``ring[m]``:
    ``Xp = Phi X + Gam env(ring[m])``, ``X = Xp + Kg ([q, theta] - [Xp_q, Xp_theta])``.
    """
    m = ring.shape[0] - 1
    ns = X.shape[0]
    for c in range(ns):
        x, xp = X[c], Xp[c]
        _sea_advance(Phi[c], Gam[c], x, xp, ring[m, c], env, c)
        e0 = q[idx[c]] - xp[0]
        e1 = theta[idx[c]] - xp[2]
        for i in range(SEA_NX):
            x[i] = xp[i] + Kg[c, i, 0] * e0 + Kg[c, i, 1] * e1


@jit
def sea_kalman_predict(Phi, Gam, X, Xp, ring, env):  # noqa: N803
    """A tick without a measurement: ``X = Phi X + Gam env(ring[m])`` in place."""
    m = ring.shape[0] - 1
    for c in range(X.shape[0]):
        _sea_step(Phi[c], Gam[c], X[c], Xp[c], ring[m, c], env, c)


@jit
def sea_latency_predict(Phi, Gam, PhiF, GamF, X, Xl, Xp, ring, env, n_full):  # noqa: N803
    """The state at the end of the latency horizon into ``Xl``: ``n_full`` whole ticks with
    the commands applied since the reading (``ring[n_full - 1]`` ... ``ring[0]``), then the
    fraction of a tick (``PhiF, GamF``) with the newest command ``ring[0]``."""
    for c in range(X.shape[0]):
        xl, xp = Xl[c], Xp[c]
        for i in range(SEA_NX):
            xl[i] = X[c, i]
        for k in range(n_full - 1, -1, -1):
            _sea_step(Phi[c], Gam[c], xl, xp, ring[k, c], env, c)
        _sea_step(PhiF[c], GamF[c], xl, xp, ring[0, c], env, c)


@jit
def sea_estimate(Phi, Gam, Kg, PhiF, GamF, X, Xl, Xp, ring, env, q, theta, idx, n_full,
                 V, W, P):  # noqa: N803
    """The controller's tick with ``velocity_estimator="sea_model"`` (after
    :func:`estimate`): the SEA-model filter, its latency prediction into the law's angle and
    velocity ``W[W_QL], W[W_VL]`` at the SEA joints ``idx`` (the other joints keep the
    kinematic filter's), then the speed / range checks of :func:`estimate` again on the
    result. Returns the fault bits (8 speed, 4 angle)."""
    sea_kalman_update(Phi, Gam, Kg, X, Xp, ring, env, q, theta, idx)
    sea_latency_predict(Phi, Gam, PhiF, GamF, X, Xl, Xp, ring, env, n_full)
    ql, vl = W[W_QL], W[W_VL]
    for c in range(X.shape[0]):
        ql[idx[c]] = Xl[c, 0]
        vl[idx[c]] = Xl[c, 1]
    return _limit_bits(ql, vl, V, P)


@jit
def sea_law_state(X, Xlaw, Xl, idx, n):  # noqa: N803
    """The kinematic filters' state ``X`` (3, 3n) copied into ``Xlaw`` with eq. uf's
    deflection rate (row 1, columns ``2n + idx``) replaced by the SEA model's
    ``theta_dot - qd`` at the latency horizon (``EstimatorParams.sea_deflection_rate``)."""
    for i in range(X.shape[0]):
        for j in range(X.shape[1]):
            Xlaw[i, j] = X[i, j]
    for c in range(Xl.shape[0]):
        Xlaw[1, 2 * n + idx[c]] = Xl[c, 3] - Xl[c, 1]
