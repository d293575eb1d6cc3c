"""Parameters of the controller in named groups, the SEA as the controller sees it, and the
boundary layer.

:class:`ControllerParams` is the composition of frozen, validated groups:

======================  ===============================================================
``impedance``           :class:`ImpedanceParams`: the desired impedance, eq. vectorz and
                        eq. slow_controller (``C_d, K_d, K_z``, the robust term), the
                        weighting ``w(s)`` and its score scaling
``observer``            :class:`ObserverParams`: the disturbance observer (eq. dob_gain)
``estimators``          :class:`EstimatorParams`: the encoders, the joint and deflection
                        Kalman filters, the latency prediction, the SEA-model filter
``sea_loop``            :class:`SEALoopParams`: the fast term of the singular-perturbation
                        SEA law (eq. uf) and the motor-damping compensation
``transparent``         :class:`TransparentParams`: the transparent mode's law (also the
                        fallback on any fault)
``safety``              :class:`SafetyParams`: limits, virtual wall, watchdog
``switch_s``            the bumpless ramp after a mode or reference change
======================  ===============================================================

Every field name is unique across the groups, so :meth:`ControllerParams.replace` takes
either a group or one field by its name::

    p = ControllerParams.simulator()
    p.replace(beta=200.0)                               # one field, routed to its group
    p.replace(observer=ObserverParams(beta=200.0))      # a whole group
    p.replace(observer={"beta": 200.0})                 # some fields of a group

Departures from the paper's values, with the reasons (also in docs/decisions/index.md):

- ``K_v``: the paper uses ``K_v = 1e-3 I``. With ``K = 635 N*m/rad`` and a rotor inertia
  ``B = 0.1 kg*m^2`` the boundary-layer system ``B eta'' + K_v eta' + K eta = 0`` (eq.
  boundary_Layer in original time) then has damping ratio ``K_v / (2 sqrt(K B)) = 6e-5``:
  the SEA mode (about 80 rad/s) is undamped and, with the controller's delays, the loop
  diverges. The default here is ``K_v = 2 zeta_bl sqrt(K B)`` with ``zeta_bl = 0.7``
  (about 11 N*m*s/rad for B = 0.1), computed per joint from the SEA's ``B``; pass ``K_v`` to
  override (``K_v=1e-3`` gives the paper's value).
- ``k_g``: not given in the paper. Default 0.5 N*m with a boundary layer (saturation
  ``sat(z / phi_z)``, ``phi_z = 0.2 rad/s``) instead of ``sgn(z)``, against chattering of a
  discontinuous term at 1 kHz; ``phi_z = 0`` gives the paper's ``sgn``.
- ``K_z(t) = K_z w(s) / w_nominal`` (``scale_K_z_with_w``, optional, default off since the
  floor ``w >= 0.6`` keeps the loop stable without it): substituting eq.
  vectorz into eq. slow_controller leaves ``(K_z / (w C_d) - 1) tau_hat`` in ``u_s``, a
  positive feedback of the estimated interaction torque once ``w C_d < K_z``; with the
  observer's lag it destabilises the loop for ``w <= 1`` on the testbed (the robot then
  "amplifies" the wearer). Scaling ``K_z`` with ``w`` keeps that gain at its nominal value
  ``K_z / (w_nominal C_d) - 1 = -0.17``. Theorem 1 still holds: its proof only needs
  ``K_z(t) >= K_z w_floor / w_nominal > 0``.
- ``qdd_r`` uses ``d/dt [tau_hat / (max(w, w_min_derivative) C_d)]``
  (``w_min_derivative`` = the nominal weight by default, i.e. the term is exact in normal
  walking and kept at its nominal gain while ``w`` is lowered): the
  ``(M + B) d/dt (tau_hat / (w C_d))`` term of
  eq. slow_controller differentiates the observer's output with a gain growing as ``1/w``; on
  the testbed it destabilises the loop for ``w <= 1`` (observer error 50 %) while without it
  the impedance model is not realised at nominal ``w`` (residual 60 % instead of about 24 %);
  with the nominal-gain form the loop is stable for every ``w`` in [0.1, 2] (error 21 %).
- ``w`` smoothing: the weight is low-passed with ``w_tau_s`` (the detector's score
  arrives per window; the paper reports a smooth ``w`` without saying how).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from exohil.control._choices import (
    AccelEstimator,
    DobGain,
    Mode,
    TransparentLaw,
    VelocityEstimator,
    check_choice,
)
from exohil.control._weighting import ScoreScaling, WeightParams
from exohil.errors import ParameterError

#: the controller's modes, as plain strings (the values of :class:`Mode`)
MODES: tuple[str, ...] = tuple(m.value for m in Mode)


def boundary_layer_eigenvalues(K, B, K_v) -> np.ndarray:
    """Eigenvalues (rad/s, complex) of the boundary-layer system per joint.

    .. math:: B\\ddot\\eta + K_v\\dot\\eta + K\\eta = 0
              \\;\\Rightarrow\\; \\lambda = \\frac{-K_v \\pm \\sqrt{K_v^2 - 4 B K}}{2B}

    (eq. boundary_Layer written in original time, ``K = K_1/eps^2``, ``K_v = K_2/eps``.)

    Parameters
    ----------
    K, B, K_v : float or array (n,)
        Spring stiffness (N*m/rad), rotor inertia (kg*m^2), motor damping gain (N*m*s/rad).

    Returns
    -------
    array (n, 2) complex
        Both roots per joint; exponentially stable iff all real parts < 0.
    """
    K, B, K_v = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=float))
                                      for x in (K, B, K_v)))
    if np.any(K <= 0) or np.any(B <= 0) or np.any(K_v < 0):
        raise ParameterError("boundary_layer_eigenvalues needs K > 0, B > 0, K_v >= 0")
    disc = np.sqrt((K_v ** 2 - 4.0 * B * K).astype(complex))
    return np.stack([(-K_v + disc) / (2 * B), (-K_v - disc) / (2 * B)], axis=-1)


def damping_ratio(K, B, K_v):
    """Damping ratio ``K_v / (2 sqrt(K B))`` of the boundary-layer system."""
    return np.asarray(K_v, dtype=float) / (2.0 * np.sqrt(np.asarray(K, float)
                                                         * np.asarray(B, float)))


@dataclass(frozen=True)
class SEASpec:
    """The series elastic actuators as the controller needs them, per joint (n,) arrays.

    Built by :func:`sea_spec` from any SEA parameter object (``exohil.dynamics.SEAParams``
    or a mapping with the same fields).
    """

    K: np.ndarray            # spring stiffness, N*m/rad
    B: np.ndarray            # rotor inertia reflected to the joint, kg*m^2
    torque_limit: np.ndarray  # |u| limit, N*m
    speed_limit: np.ndarray   # |qd| limit, rad/s

    def __post_init__(self):
        for name in ("K", "B", "torque_limit", "speed_limit"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.ndim != 1 or np.any(~np.isfinite(v)) or np.any(v <= 0):
                raise ParameterError(f"SEASpec.{name} must be finite and > 0 per joint, "
                                     f"got {v}")
            v = v.copy()
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @property
    def n(self) -> int:
        return self.K.size


_ALIASES = {
    "K": ("K", "stiffness", "stiffness_nm_per_rad", "k", "K_nm_per_rad"),
    "B": ("B", "rotor_inertia", "rotor_inertia_kgm2", "inertia_kgm2", "B_kgm2"),
    "torque_limit": ("torque_limit", "torque_limit_nm", "u_max", "tau_max", "max_torque_nm",
                     "u_max_nm", "torque_max_nm"),
    "speed_limit": ("speed_limit", "speed_limit_rad_s", "qd_max", "omega_max",
                    "max_speed_rad_s", "speed_max_rad_s"),
}
_DEFAULTS = {"K": 635.0, "B": 0.1, "torque_limit": 60.0, "speed_limit": 12.0}


def sea_spec(sea, n: int) -> SEASpec:
    """Per-joint :class:`SEASpec` from an SEA parameter object, a mapping, or ``None``.

    Field names are matched loosely (``K``/``stiffness_nm_per_rad``,
    ``B``/``rotor_inertia_kgm2``, ``torque_limit_nm``/``u_max``, ``speed_limit_rad_s``);
    missing fields take the defaults K = 635 N*m/rad (paper), B = 0.1 kg*m^2,
    60 N*m, 12 rad/s. Scalars are broadcast to ``n`` joints; a sequence of per-joint SEA
    objects is accepted too.
    """
    if isinstance(sea, SEASpec):
        if sea.n != n:
            raise ParameterError(f"SEASpec has {sea.n} joints, the dynamics {n}")
        return sea
    if isinstance(sea, (list, tuple)) and len(sea) == n and not all(
            isinstance(x, (int, float)) for x in sea):
        specs = [sea_spec(s, 1) for s in sea]
        return SEASpec(*(np.concatenate([getattr(s, f) for s in specs])
                         for f in ("K", "B", "torque_limit", "speed_limit")))
    vals = {}
    for key, names in _ALIASES.items():
        v = None
        for nm in names:
            if isinstance(sea, dict) and nm in sea:
                v = sea[nm]
                break
            if sea is not None and not isinstance(sea, dict) and hasattr(sea, nm):
                v = getattr(sea, nm)
                break
        if v is None:
            v = _DEFAULTS[key]
        a = np.broadcast_to(np.asarray(v, dtype=float).ravel()
                            if np.ndim(v) else np.asarray(float(v)), (n,)).copy()
        vals[key] = a
    return SEASpec(**vals)


def _diag(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 2:
        if not np.allclose(a, np.diag(np.diag(a))):
            raise ParameterError(f"{name} must be diagonal (given as a matrix it was not)")
        a = np.diag(a)
    try:
        a = np.broadcast_to(a.ravel() if a.ndim else a, (n,)).astype(float).copy()
    except ValueError:
        raise ParameterError(f"{name} must be a scalar or have one value per joint ({n}), "
                             f"got {a.size} values") from None
    return a


def _number(v) -> float | None:
    """``v`` as a float, or None if it is not a real number."""
    if isinstance(v, bool):
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def _check_positive(obj, names, *, strict: bool = True, optional: bool = False) -> None:
    """Each field of ``obj`` in ``names`` is a finite number > 0 (``strict``) or >= 0;
    ``optional``: None is accepted too."""
    cls = type(obj).__name__
    for name in names:
        v = getattr(obj, name)
        if optional and v is None:
            continue
        x = _number(v)
        if x is None or not math.isfinite(x) or (x <= 0 if strict else x < 0):
            rng = "> 0" if strict else ">= 0"
            none = " or None" if optional else ""
            raise ParameterError(f"{cls}.{name} must be a finite number {rng}{none}, got "
                                 f"{v!r}")


def _check_per_joint(obj, names, *, strict: bool = True, optional: bool = False) -> None:
    """Like :func:`_check_positive` for a scalar or one value per joint."""
    cls = type(obj).__name__
    for name in names:
        v = getattr(obj, name)
        if optional and v is None:
            continue
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            a = np.array([np.nan])
        if np.any(~np.isfinite(a)) or np.any(a <= 0 if strict else a < 0):
            rng = "> 0" if strict else ">= 0"
            none = " or None" if optional else ""
            raise ParameterError(f"{cls}.{name} must be finite and {rng} (a scalar or one "
                                 f"value per joint){none}, got {v!r}")


def _check_type(obj, name: str, kind: type) -> None:
    v = getattr(obj, name)
    if not isinstance(v, kind):
        raise ParameterError(f"{type(obj).__name__}.{name} must be an instance of "
                             f"{kind.__name__}, got "
                             f"{type(v).__name__}. Fix: {name}={kind.__name__}(...)")


def _set_choice(obj, name: str, enum) -> None:
    object.__setattr__(obj, name, check_choice(enum, getattr(obj, name),
                                               f"{type(obj).__name__}.{name}"))


@dataclass(frozen=True)
class SafetyParams:
    """Limits and watchdog of the safety layer.

    Attributes
    ----------
    torque_limit : float or None
        |u| limit (N*m); None = the SEA's ``torque_limit``.
    speed_limit : float or None
        |qd| above which the controller faults to transparent; None = the SEA's
        ``speed_limit`` times ``speed_limit_factor``.
    speed_limit_factor : float
        Margin on the SEA's speed limit (its motor's no-load speed at the joint) when
        ``speed_limit`` is None; 1 = fault at the no-load speed. The simulator's wearers
        reach 8.6-8.85 rad/s at the knee in normal walking against 8.9 rad/s.
    joint_margin_rad : float
        Beyond ``[q_min - margin, q_max + margin]`` of the dynamics: fault.
    wall_stiffness, wall_damping : float
        Virtual wall pushing back beyond ``[q_min, q_max]`` (all modes).
    stale_timeout_s : float
        A frame whose ``t_s`` has not advanced for this long is stale: fault.
    off_tau_s : float
        While frames are invalid the command decays to 0 with this time constant.
    predict_through_gaps : bool
        On a tick without a usable frame (stale or invalid), step the joint and deflection
        estimators' prediction only (constant acceleration), for at most
        ``stale_timeout_s``, so the first fresh frame after a short gap is not one tick's
        innovation carrying the whole gap; after a longer gap they restart at the next
        usable frame. False: the estimators skip such ticks.
    """

    torque_limit: float | None = None
    speed_limit: float | None = None
    speed_limit_factor: float = 1.0
    joint_margin_rad: float = 0.15
    wall_stiffness: float = 200.0
    wall_damping: float = 5.0
    stale_timeout_s: float = 0.01
    off_tau_s: float = 0.02
    predict_through_gaps: bool = True

    def __post_init__(self):
        _check_positive(self, ("speed_limit_factor",))
        _check_positive(self, ("joint_margin_rad", "wall_stiffness", "wall_damping",
                               "stale_timeout_s", "off_tau_s"), strict=False)
        _check_positive(self, ("torque_limit", "speed_limit"), optional=True)


@dataclass(frozen=True)
class ImpedanceParams:
    """The desired impedance and the slow controller (eqs. vectorz, slow_controller,
    weight_fun; paper values where the paper gives them).

    Scalars apply to every joint; per-joint values can be given as sequences (diagonal).

    Attributes
    ----------
    C_d, K_d : float or tuple
        Desired damping (N*m*s/rad) and stiffness (N*m/rad): paper 15 and 13.
    K_z : float or tuple
        Impedance-vector gain (N*m*s/rad): paper 25.
    scale_K_z_with_w : bool
        Use ``K_z(t) = K_z w(s) / w_nominal`` (departure, see the module docstring).
    k_g, phi_z : float
        Robust term ``k_g sat(z / phi_z)`` (N*m, rad/s; ``phi_z = 0``: the paper's
        ``k_g sgn(z)``).
    scale_k_g_with_w : bool
        Scale the robust term likewise, ``k_g(t) = k_g w / w_nominal`` (departure; with
        ``scale_K_z_with_w`` alone the unscaled ``k_g / phi_z = 2.5 N*m*s/rad`` is 46 % of
        ``K_z(t)`` at ``w = 0.6``).
    weight, score_scaling : WeightParams, ScoreScaling
        eq. weight_fun and the calibration of the raw score.
    w_tau_s : float
        Low-pass time constant of ``w`` (s; 0 = none).
    fixed_w : float
        ``w`` of fixed_impedance mode (default 1; the nominal weight of normative mode with
        the paper's lambdas is ``tanh(12) + 1 = 2``).
    qdd_r_rate_term : bool
        Keep the ``d/dt [tau_hat / (w C_d)]`` term of ``qdd_r`` (True, the paper's
        eq. vectorz differentiated). False drops it (departure used by
        :meth:`ControllerParams.simulator`): it differentiates the observer's output, whose
        noise then reaches the torque through ``(M + B)``.
    deriv_T_s : float
        Time constant (s) of the filtered derivative of ``tau_hat / (w C_d)`` in ``qdd_r``.
    w_min_derivative : float or None
        The ``d/dt (tau_hat / (w C_d))`` term of ``qdd_r`` uses ``max(w, w_min_derivative)``;
        None = the nominal weight (departure, see the module docstring).
    """

    C_d: float | tuple = 15.0
    K_d: float | tuple = 13.0
    K_z: float | tuple = 25.0
    scale_K_z_with_w: bool = False
    k_g: float = 0.5
    phi_z: float = 0.2
    scale_k_g_with_w: bool = False
    weight: WeightParams = field(default_factory=WeightParams)
    score_scaling: ScoreScaling = field(default_factory=ScoreScaling)
    w_tau_s: float = 0.2
    fixed_w: float = 1.0
    qdd_r_rate_term: bool = True
    deriv_T_s: float = 0.01
    w_min_derivative: float | None = None

    def __post_init__(self):
        _check_per_joint(self, ("C_d", "K_d", "K_z"))
        _check_positive(self, ("fixed_w", "deriv_T_s"))
        _check_positive(self, ("k_g", "phi_z", "w_tau_s"), strict=False)
        _check_positive(self, ("w_min_derivative",), strict=False, optional=True)
        _check_type(self, "weight", WeightParams)
        _check_type(self, "score_scaling", ScoreScaling)

    def diag(self, name: str, n: int) -> np.ndarray:
        """``C_d``, ``K_d`` or ``K_z`` as a per-joint (n,) vector (the diagonal of the
        paper's matrix)."""
        return _diag(getattr(self, name), n, f"ImpedanceParams.{name}")


@dataclass(frozen=True)
class ObserverParams:
    """The interaction-torque observer (eqs. dob_realization, dob_gain;
    :class:`~exohil.control.DisturbanceObserver`).

    Attributes
    ----------
    beta : float
        Convergence constant of eq. dob_gain.
    dob_gain : DobGain or {"paper", "per_joint"}
        ``A^{-1}`` one scalar as in the paper, or diagonal per joint.
    dob_jerk_psd : float or None
        If given, the DOB gets its own, smoother joint-velocity estimate (white-jerk
        density ``dob_jerk_psd``, (rad/s^3)^2/Hz): above its bandwidth the DOB passes
        velocity noise with gain ``a = (sigma_1 + 2 beta sigma_2) / 2``, while the control
        law needs a low-lag velocity. None = the law's estimate (``EstimatorParams.jerk_psd``).
    """

    beta: float = 50.0
    dob_gain: DobGain = DobGain.PAPER
    dob_jerk_psd: float | None = 30.0

    def __post_init__(self):
        _check_positive(self, ("beta",))
        _check_positive(self, ("dob_jerk_psd",), optional=True)
        _set_choice(self, "dob_gain", DobGain)


@dataclass(frozen=True)
class EstimatorParams:
    """The sensors as the controller knows them and the estimators of ``q``, ``qd`` and the
    spring deflection.

    Attributes
    ----------
    encoder_lines : int
        Joint-encoder lines (quadrature), sets the joint estimator's measurement noise.
    deflection_resolution_rad : float
        Resolution of the spring deflection ``theta - q`` (from two encoders).
    jerk_psd, deflection_jerk_psd : float
        White-jerk spectral densities of the joint and deflection estimators.
    latency_s : float
        Known sensor latency (s, in [0, 0.05)): the law's angle and velocity are predicted
        forward by it with the estimated velocity and acceleration (0 = none).
    velocity_estimator : VelocityEstimator or {"kinematic", "sea_model"}
        Source of the law's joint angle and velocity at the SEA joints. ``"kinematic"``
        (the default, every preset): the joint encoder's constant-acceleration Kalman filter
        (``jerk_psd``), predicted over ``latency_s``. ``"sea_model"``: the Kalman
        filter of the two-mass SEA model with the motor command as known input and both
        encoders as measurements (:class:`exohil.control.SEAKalman`),
        predicted over ``latency_s`` with the commands applied since the reading. Joints
        without an SEA, the DOB's velocity and eq. uf's deflection rate keep the kinematic
        filters. Measured in docs/results/control.md.
    sea_joint_inertia_kgm2 : float, tuple or None
        ``M_j`` of the SEA model (kg*m^2): a constant per joint. None = the diagonal of the
        controller's own ``M(q)`` at ``q = 0`` (clipped to the joint range): for the exo's
        links alone (0.026 at the knee) the filter attributes the wearer's limb inertia to
        ``d`` and its velocity error is 2.5x the kinematic filter's. Default 0.8, tuned
        in closed loop on wearer 1 / seed 1 of the README cohort (the legs + exo model's
        knee inertia is 0.34-0.53 kg*m^2 for wearers 0-1; a smaller ``M_j`` excites a 35-60
        Hz oscillation, a larger one tends to the kinematic filter, docs/results/control.md).
    sea_d_psd, sea_motor_psd, sea_joint_psd : float
        Process-noise spectral densities of the SEA model: rate of the joint-side
        disturbance ``d`` ((N*m/s)^2 s, > 0), motor-side and joint-side torque noise
        ((N*m)^2 s, >= 0). With ``joint_psd = 0`` and ``d_psd = jerk_psd M_j^2`` the filter
        is the kinematic filter's white-jerk model with the spring torque ``K(theta -
        q) / M_j`` as a known acceleration input (the default: ``1e4 * 0.8^2 = 6400``).
    sea_noise_counts : float
        Encoder noise before quantisation assumed by the SEA model (counts RMS; the
        simulator's sensor model has 0.3).
    sea_delay_ticks : int
        Age of a sensor reading in ticks (the bus latency; the simulator's is 1).
    sea_envelope : bool
        The SEA model limits the command it propagates like the actuator's torque-speed
        envelope (the SEA's torque limit and no-load speed) at its estimated rotor speed.
    sea_deflection_rate : bool
        With ``"sea_model"``: eq. uf's deflection rate ``theta_dot - q_dot`` from the SEA
        model too (at the latency horizon) instead of the deflection's kinematic filter.
    sea_theta_resolution_rad : float or None
        Resolution of the rotor angle ``theta`` for the SEA model (rad); None =
        ``deflection_resolution_rad`` (the simulator's default motor encoder sits on the
        spring's input and has the joint encoder's resolution; on the motor shaft it is
        finer by the gear ratio).
    """

    encoder_lines: int = 2048
    deflection_resolution_rad: float = 2.0 * math.pi / (4 * 2048)
    jerk_psd: float = 1e4
    deflection_jerk_psd: float = 1e4
    latency_s: float = 0.0
    velocity_estimator: VelocityEstimator = VelocityEstimator.KINEMATIC
    sea_joint_inertia_kgm2: float | tuple | None = 0.8
    sea_d_psd: float = 6400.0
    sea_motor_psd: float = 1e-4
    sea_joint_psd: float = 0.0
    sea_noise_counts: float = 0.3
    sea_delay_ticks: int = 1
    sea_envelope: bool = True
    sea_deflection_rate: bool = False
    sea_theta_resolution_rad: float | None = None

    def __post_init__(self):
        if not (isinstance(self.encoder_lines, (int, np.integer))
                and not isinstance(self.encoder_lines, bool) and self.encoder_lines >= 1):
            raise ParameterError(f"EstimatorParams.encoder_lines must be an integer >= 1 "
                                 f"(lines per revolution), got {self.encoder_lines!r}")
        _check_positive(self, ("deflection_resolution_rad", "jerk_psd", "deflection_jerk_psd",
                               "sea_d_psd"))
        _check_positive(self, ("sea_motor_psd", "sea_joint_psd", "sea_noise_counts"),
                        strict=False)
        x = _number(self.latency_s)
        if x is None or not (math.isfinite(x) and 0 <= x < 0.05):
            raise ParameterError(f"EstimatorParams.latency_s must be in [0, 0.05) s, got "
                                 f"{self.latency_s!r}")
        _set_choice(self, "velocity_estimator", VelocityEstimator)
        _check_per_joint(self, ("sea_joint_inertia_kgm2",), optional=True)
        _check_positive(self, ("sea_theta_resolution_rad",), optional=True)
        if not (isinstance(self.sea_delay_ticks, (int, np.integer))
                and not isinstance(self.sea_delay_ticks, bool)
                and 0 <= self.sea_delay_ticks <= 50):
            raise ParameterError(f"EstimatorParams.sea_delay_ticks must be an integer in "
                                 f"[0, 50], got {self.sea_delay_ticks!r}")

    def diag(self, name: str, n: int) -> np.ndarray:
        """A per-joint field (``sea_joint_inertia_kgm2``) as an (n,) vector."""
        return _diag(getattr(self, name), n, f"EstimatorParams.{name}")


@dataclass(frozen=True)
class SEALoopParams:
    """The fast term of the singular-perturbation SEA law (eq. uf) and the actuator's
    motor-side compensation.

    Attributes
    ----------
    K_v : float, tuple or None
        Fast-term gain of eq. uf (N*m*s/rad); None = ``2 zeta_bl sqrt(K B)`` per joint
        (departure, see the module docstring).
    zeta_bl : float
        Boundary-layer damping ratio used when ``K_v`` is None.
    uf_rate_ff, uf_rate_T_s : float
        eq. uf as ``-K_v (theta_dot - q_dot - c d/dt(u_s)/K)`` with ``c = uf_rate_ff``
        (0 = the paper's form, the default; the derivative is filtered with time constant
        ``uf_rate_T_s``, s). What it addresses: the
        paper's ``-K_v (theta_dot - q_dot)`` damps the deflection rate towards 0, which on
        the slow manifold is ``d/dt(tau_spring)/K``, not 0: with K_v = 11 and the spring
        torque changing at 100-300 N*m/s in walking it subtracts 2-5 N*m from the torque the
        slow controller asks for. Measured on the simulator: no gain (docs/results/control.md).
    uf_highpass_rad_s : float
        eq. uf on the high-passed deflection rate, ``-K_v (theta_dot - q_dot - LP(theta_dot -
        q_dot))`` with a first-order low-pass of corner ``uf_highpass_rad_s`` (0 = the
        paper's form, the default). Same aim as ``uf_rate_ff`` (the paper's term damps
        the slow manifold's deflection rate too) without differentiating ``u_s``; the SEA
        mode (~110 rad/s) keeps most of its damping for corners <= 25 rad/s (40 rad/s
        oscillates). Measured on the simulator in docs/results/control.md.
    motor_damping : float
        Motor-side viscous damping D (N*m*s/rad) compensated by ``+ D theta_dot_hat``
        (0 = none, the paper's dynSEA has no D).
    """

    K_v: float | tuple | None = None
    zeta_bl: float = 0.7
    uf_rate_ff: float = 0.0
    uf_rate_T_s: float = 0.01
    uf_highpass_rad_s: float = 0.0
    motor_damping: float = 0.0

    def __post_init__(self):
        _check_per_joint(self, ("K_v",), strict=False, optional=True)
        _check_positive(self, ("zeta_bl", "uf_rate_T_s"))
        _check_positive(self, ("uf_rate_ff", "uf_highpass_rad_s", "motor_damping"),
                        strict=False)

    def kv_vector(self, sea: SEASpec) -> np.ndarray:
        """``K_v`` per joint: given, or ``2 zeta_bl sqrt(K B)``."""
        if self.K_v is None:
            return 2.0 * self.zeta_bl * np.sqrt(sea.K * sea.B)
        return _diag(self.K_v, sea.n, "SEALoopParams.K_v")


@dataclass(frozen=True)
class TransparentParams:
    """The law of transparent mode, which is also the fallback on any fault.

    Attributes
    ----------
    transparent_law : TransparentLaw or {"torque_loop", "feedforward"}
        ``"torque_loop"`` (:meth:`ControllerParams.simulator`'s): the SEA torque loop of
        :class:`~exohil.control.TransparentController` to the exo links' own
        inverse dynamics, ``u = tau_s - k_p e + D thetadot - k_d edot + B qdd`` with its
        filtered-difference estimators (eq. uf's ``K_v`` term is not added: the loop has its
        own ``k_d``). ``"feedforward"`` (the default): ``u = C qd + g + k_t
        tau_hat + a_ff (M + B) qdd - K_v (thetadot - qdot)``. Which one suits a plant must be
        checked on it (docs/results/control.md): on the simulator (light exo link, 1 ms
        latency, 2048-line encoders) the feedforward law oscillates at ~39 Hz against the
        torque limit (cuff torque 6.7 N*m, above the 2.9 N*m of the motors off), the torque
        loop gives 0.55 N*m; on the 2-DoF testbed (heavy link, stiff wearer) the feedforward
        law halves the interaction torque and the torque loop does not.
    transparent_omega_rad_s, transparent_zeta : float
        Natural frequency and damping ratio of the torque loop (``k_p = B omega^2 / K``,
        ``k_d = 2 zeta omega B / K``); TransparentController's defaults.
    transparent_velocity_cutoff_hz, transparent_accel_cutoff_hz : float
        Corners of the torque loop's filtered-difference velocity and acceleration
        estimates (TransparentController's defaults 40 / 15 Hz; :meth:`ControllerParams.
        simulator` uses 50 Hz for the acceleration, as the simulator's sessions do with
        knees only).
    transparent_accel_estimator : AccelEstimator or {"difference", "kalman"}
        Velocity / acceleration of ``q`` in the torque loop: ``"difference"`` (default,
        the filtered differences above) or ``"kalman"``: a steady-state Kalman
        filter of a constant-jerk model with white snap ``transparent_snap_psd``
        ((rad/s^4)^2/Hz) and the joint encoder's measurement noise (``encoder_lines``,
        0.3 counts), as ``TransparentController(accel_estimator="kalman")``. Less lag for
        the same noise (docs/results/control.md).
    transparent_snap_psd, transparent_noise_counts : float
        White-snap spectral density of the ``"kalman"`` estimator and the joint encoder's
        noise (counts RMS) in its measurement variance ``res^2 (1/12 + noise^2)``.
    transparent_torque_rate_cutoff_hz : float or None
        Corner of the torque error's filtered difference ``edot``; None (default) = the
        velocity corner ``transparent_velocity_cutoff_hz``.
    transparent_gain : float
        Force-feedback gain ``k_t`` of the ``"feedforward"`` transparent law.
    transparent_accel_ff : float
        Fraction of the estimated ``(M + B) qdd`` fed forward by the ``"feedforward"`` law.
    """

    transparent_law: TransparentLaw = TransparentLaw.FEEDFORWARD
    transparent_omega_rad_s: float = 120.0
    transparent_zeta: float = 0.7
    transparent_velocity_cutoff_hz: float = 40.0
    transparent_accel_cutoff_hz: float = 15.0
    transparent_accel_estimator: AccelEstimator = AccelEstimator.DIFFERENCE
    transparent_snap_psd: float = 2e6
    transparent_noise_counts: float = 0.3
    transparent_torque_rate_cutoff_hz: float | None = None
    transparent_gain: float = 2.0
    transparent_accel_ff: float = 0.0

    def __post_init__(self):
        _set_choice(self, "transparent_law", TransparentLaw)
        _set_choice(self, "transparent_accel_estimator", AccelEstimator)
        _check_positive(self, ("transparent_omega_rad_s", "transparent_zeta",
                               "transparent_velocity_cutoff_hz", "transparent_accel_cutoff_hz",
                               "transparent_snap_psd"))
        _check_positive(self, ("transparent_noise_counts", "transparent_gain",
                               "transparent_accel_ff"), strict=False)
        _check_positive(self, ("transparent_torque_rate_cutoff_hz",), optional=True)


#: the groups of :class:`ControllerParams`: attribute name -> group class
GROUPS: dict[str, type] = {"impedance": ImpedanceParams, "observer": ObserverParams,
                           "estimators": EstimatorParams, "sea_loop": SEALoopParams,
                           "transparent": TransparentParams, "safety": SafetyParams}
#: every group's field name -> the group it belongs to (the names are unique)
FIELD_GROUPS: dict[str, str] = {f.name: g for g, cls in GROUPS.items()
                                for f in dataclasses.fields(cls)}
_TOP_FIELDS = ("switch_s",)


def _unknown_fields_error(bad) -> ParameterError:
    known = "; ".join(f"{g}: {', '.join(f.name for f in dataclasses.fields(cls))}"
                      for g, cls in GROUPS.items())
    return ParameterError(f"unknown controller parameter(s) {sorted(bad)}. Fix: name a group "
                          f"({', '.join(GROUPS)}), switch_s, or a field of a group ({known})")


@dataclass(frozen=True)
class ControllerParams:
    """Parameters of the variable impedance controller: the composition of the groups.

    Each group is a frozen, validated dataclass; the defaults are the paper's values where
    the paper gives them (:meth:`paper` for all of them, :meth:`simulator` for the gains
    tuned on the exohil simulator). A group may be given as a mapping of its fields
    (``ControllerParams(observer={"beta": 100.0})``, as a config file would).

    Attributes
    ----------
    impedance : ImpedanceParams
    observer : ObserverParams
    estimators : EstimatorParams
    sea_loop : SEALoopParams
    transparent : TransparentParams
    safety : SafetyParams
    switch_s : float
        Duration (s) of the bumpless ramp after a mode or reference change or a fault.

    Examples
    --------
    >>> p = ControllerParams.simulator()
    >>> p.observer.beta
    100.0
    >>> p.replace(beta=200.0).observer.beta
    200.0
    """

    impedance: ImpedanceParams = field(default_factory=ImpedanceParams)
    observer: ObserverParams = field(default_factory=ObserverParams)
    estimators: EstimatorParams = field(default_factory=EstimatorParams)
    sea_loop: SEALoopParams = field(default_factory=SEALoopParams)
    transparent: TransparentParams = field(default_factory=TransparentParams)
    safety: SafetyParams = field(default_factory=SafetyParams)
    switch_s: float = 0.2

    def __post_init__(self):
        for name, cls in GROUPS.items():
            v = getattr(self, name)
            if isinstance(v, Mapping):
                bad = [k for k in v if FIELD_GROUPS.get(k) != name]
                if bad:
                    raise ParameterError(
                        f"ControllerParams.{name}: {bad} are not fields of {cls.__name__}. "
                        f"Fix: use {', '.join(f.name for f in dataclasses.fields(cls))}")
                object.__setattr__(self, name, cls(**v))
            elif not isinstance(v, cls):
                raise ParameterError(f"ControllerParams.{name} must be an instance of "
                                     f"{cls.__name__} (or a mapping of its fields), got "
                                     f"{type(v).__name__}. Fix: {name}={cls.__name__}(...)")
        _check_positive(self, ("switch_s",), strict=False)

    @staticmethod
    def field_names() -> dict[str, str]:
        """Every field name one can pass to :meth:`replace` -> its group (``""``: a field
        of ControllerParams itself)."""
        return {**FIELD_GROUPS, **{f: "" for f in _TOP_FIELDS}}

    def replace(self, **changes) -> ControllerParams:
        """A copy with some groups or fields replaced.

        Each keyword is a group name (value: the group, or a mapping of some of its fields),
        ``switch_s``, or the name of one field of a group (routed to it; the names are
        unique across the groups). A field named on its own is applied after a group given
        whole: ``replace(safety=SafetyParams(), stale_timeout_s=0.02)`` keeps both.
        """
        if not changes:
            return self
        bad = [k for k in changes if k not in GROUPS and k not in FIELD_GROUPS
               and k not in _TOP_FIELDS]
        if bad:
            raise _unknown_fields_error(bad)
        new = {k: changes[k] for k in _TOP_FIELDS if k in changes}
        for g, cls in GROUPS.items():
            base = changes.get(g, getattr(self, g))
            upd = {}
            if isinstance(base, Mapping):
                upd.update(base)
                base = getattr(self, g)
            upd.update({k: v for k, v in changes.items() if FIELD_GROUPS.get(k) == g})
            if upd:
                wrong = [k for k in upd if FIELD_GROUPS.get(k) != g]
                if wrong:
                    raise ParameterError(
                        f"ControllerParams.replace({g}=...): {wrong} are not fields of "
                        f"{cls.__name__}. Fix: use "
                        f"{', '.join(f.name for f in dataclasses.fields(cls))}")
                if not isinstance(base, cls):
                    raise ParameterError(f"ControllerParams.{g} must be an instance of "
                                         f"{cls.__name__}, got {type(base).__name__}")
                base = dataclasses.replace(base, **upd)
            if g in changes or upd:
                new[g] = base
        return dataclasses.replace(self, **new)

    @classmethod
    def paper(cls, **changes) -> ControllerParams:
        """The paper's published values, including ``K_v = 1e-3`` and the pure ``sgn(z)``;
        ``**changes`` as in :meth:`replace`."""
        base = cls(impedance=ImpedanceParams(C_d=15.0, K_d=13.0, K_z=25.0, phi_z=0.0,
                                             weight=WeightParams(1.0, 10.0, 12.0, 1.0)),
                   sea_loop=SEALoopParams(K_v=1e-3, uf_rate_ff=0.0))
        return base.replace(**changes)

    @classmethod
    def simulator(cls, **changes) -> ControllerParams:
        """Gains tuned for the exohil simulator (wearer 0 walking, knees actuated, the
        default sensor model; docs/results/control.md); ``**changes`` as in :meth:`replace`.

        - ``K_z = 18``, ``beta = 100``;
        - the known 1 ms sensor latency plus half a tick of zero-order hold predicted
          (``latency_s = 1.5e-3``), ``qdd_r_rate_term=False``;
        - the transparent SEA torque loop (``transparent_law="torque_loop"``: the
          feedforward law oscillates at 39 Hz on the simulator, so a fault would make the
          robot heavier than switched off; ``exohil control fallback``) with the
          constant-jerk Kalman acceleration and a 100 Hz torque-rate corner
          (``transparent_accel_estimator="kalman"``,
          ``transparent_torque_rate_cutoff_hz=100``: after a fault the cuff torque is 1/7.35
          of motors off for W000 of the README cohort against 1/5.25 with the 50 Hz
          filtered differences, ``transparent_accel_estimator="difference"``,
          ``transparent_torque_rate_cutoff_hz=None``);
        - a speed-limit margin (the fault at 1.25x the SEA's no-load speed, since the
          wearers' knees reach 97 % of it in normal walking);
        - ``K_z(t) = K_z w / w_nominal`` and ``k_g`` likewise (``scale_K_z_with_w``,
          ``scale_k_g_with_w``: through a holding conflict with ``w`` held at 0.6 the knees'
          ``z`` is 0.38 rad/s RMS with it against 0.72 without, 165 against 1563 saturated
          ticks, ``exohil control diagnose --hold-w 0.6 [--set scale_K_z_with_w=false]``;
          at the nominal weight it changes nothing).
        """
        base = cls(impedance=ImpedanceParams(K_z=18.0, scale_K_z_with_w=True,
                                             scale_k_g_with_w=True, qdd_r_rate_term=False),
                   observer=ObserverParams(beta=100.0),
                   estimators=EstimatorParams(latency_s=1.5e-3),
                   transparent=TransparentParams(
                       transparent_law=TransparentLaw.TORQUE_LOOP,
                       transparent_accel_cutoff_hz=50.0,
                       transparent_accel_estimator=AccelEstimator.KALMAN,
                       transparent_torque_rate_cutoff_hz=100.0),
                   safety=SafetyParams(speed_limit_factor=1.25))
        return base.replace(**changes)

    @classmethod
    def for_actuator(cls, sea, base: ControllerParams | None = None, *,
                     reference_inertia_kgm2: float | None = None) -> ControllerParams:
        """Gains re-derived for an actuator of rotor inertia ``B`` from ``base`` (default
        :meth:`simulator` with the SEA's motor damping), which is tuned for the default
        class ``B_0`` (``reference_inertia_kgm2``, default ``SEAParams().inertia_kgm2``).

        The rule (docs/guide/control.md), with ``r = sqrt(B_0 / B)`` the ratio
        of the SEA modes ``sqrt(K/B)``:

        .. math::
            K_z = K_{z,0}\\,\\frac{B}{B_0},\\qquad
            q_{\\delta} = q_{\\delta,0}\\, r^6,\\qquad K_v = 2\\zeta_{bl}\\sqrt{K B}

        - ``deflection_jerk_psd`` (``q_delta``): the bandwidth of the steady-state Kalman
          filter of a constant-acceleration model scales as ``psd^(1/6)``, so ``r^6`` moves
          the deflection-rate estimator of eq. uf with the SEA mode. With the fixed density
          its lag at the faster SEA mode undamps it (gear 70 with the preset's gains: a
          35-60 Hz oscillation, 17858 of 30000 ticks saturated).
        - ``K_z`` (empirical, measured on two wearers): proportional to ``B``. The
          bandwidth-keeping form ``K_z (m + B) / (m + B_0)`` (m = 0.026 kg*m^2, the exo knee
          link; 11.9 for the gear-70 class) leaves a 14-35 Hz oscillation on wearer 0 of the
          10-wearer cohort (residual 135 %); ``K_z = 9`` gives 51 % there and 62 % on the
          1-wearer cohort. With the preset's fixed ``K_z = 18`` the z loop of a lighter
          rotor is faster still (``K_z / (m + B)`` = 350 rad/s at gear 70, 228 at gear 100),
          against unchanged 1-2 ms of sensor latency.
        - ``K_v`` already follows ``B`` (``K_v=None``); ``beta``, ``latency_s``, the joint
          estimators and ``dob_jerk_psd`` are kept: they depend on the sensors and the exo's
          links, not on the actuator (measured: beta, the latency prediction and the DOB's
          velocity filter do not remove the gear-50 class's oscillation).

        For ``B == B_0`` the result is ``base`` itself (both factors are 1).
        """
        from exohil.dynamics import SEAParams
        if sea is None:
            raise ParameterError("for_actuator needs the SEA's parameters (SEAParams)")
        spec = sea_spec(sea, len(sea) if isinstance(sea, (list, tuple)) else 1)
        B = float(spec.B[0])
        if np.any(spec.B != B):
            raise ParameterError("for_actuator needs one rotor inertia for all joints")
        B0 = (SEAParams().inertia_kgm2 if reference_inertia_kgm2 is None
              else float(reference_inertia_kgm2))
        if not (math.isfinite(B0) and B0 > 0):
            raise ParameterError(f"for_actuator needs reference_inertia_kgm2 > 0, got {B0}")
        if base is None:
            base = cls.simulator(motor_damping=float(getattr(sea, "damping_nms_per_rad", 0.0)))
        if B == B0:
            return base
        kz = np.asarray(base.impedance.K_z, dtype=float) * (B / B0)
        kz = float(kz) if kz.ndim == 0 else tuple(float(x) for x in kz)
        return base.replace(
            K_z=kz, deflection_jerk_psd=base.estimators.deflection_jerk_psd * (B0 / B) ** 3)
