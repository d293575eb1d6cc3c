"""Series elastic actuator parameters (paper eq. dynSEA, actuator side).

.. math:: B\\ddot\\theta + D\\dot\\theta + K(\\theta - q) = u

``theta`` is the rotor angle reflected to the joint side (motor shaft angle / gear ratio), so B
is the rotor + gear input inertia reflected to the joint, ``B = (J_rotor + J_gear) N^2``, and
``u`` is the motor torque at the joint side (motor torque x N x efficiency). K is the spring.

Departure from the paper: the paper's dynSEA has no motor-side damping term; exohil keeps a
viscous ``D`` (``damping_nms_per_rad``) because harmonic drives have a sizeable speed-dependent
loss. Set it to 0 for the paper's model (the energy tests do).

Default actuator class (an estimate: the paper publishes only K = 635 N*m/rad):
a Maxon EC-4pole 30 class brushless motor (200 W, 36 V; rotor inertia about 33 g*cm^2,
peak torque about 0.4 N*m for short periods) driving a Harmonic Drive CSD-20 class
component set with ratio 100 (wave-generator inertia about 0.019 kg*cm^2, maximum input speed
about 8500 rpm). These are approximate catalogue figures of the class, not a checked
datasheet; put your own actuator's numbers into :meth:`SEAParams.from_actuator`. They give

- B = (3.33e-6 + 1.93e-6) kg*m^2 x 100^2 = 0.0526 kg*m^2 (the same order as the
  B = 0.1 kg*m^2 of a 1-DoF check of the paper's controller);
- u limit 0.4 N*m x 100 x 0.75 efficiency = 30 N*m at the joint;
- speed limit 8500 rpm / 100 = 8.9 rad/s at the joint side;
- D = 0.1 N*m*s/rad at the joint side (order of magnitude of harmonic-drive viscous loss).

Named actuator classes (:data:`ACTUATOR_CLASSES`, :func:`actuator_class`), for studies of the
SEA's bandwidth (how the closed-loop results depend on B). They are built with
:meth:`SEAParams.from_actuator` from the same motor and component-set figures as the default,
only the gear ratio changing, so B, the torque limit and the speed limit change together
(B ~ N^2, u_max ~ N, speed ~ 1/N):

======================  ========  ===========  =========  ===========  ==================
name                    ratio N   B (kg m^2)   u_max      speed        sqrt(K/B) (rad/s)
======================  ========  ===========  =========  ===========  ==================
``gear100`` (default)   100       0.0526       30 N*m     8.9 rad/s    110
``gear70``              70        0.0258       21 N*m     12.7 rad/s   157
``gear50``              50        0.0131       15 N*m     17.8 rad/s   220
``gear70-30nm``         70        0.0258       30 N*m     12.7 rad/s   157
======================  ========  ===========  =========  ===========  ==================

``gear100`` is exactly ``SEAParams()`` (``from_actuator`` with the same figures gives
B = 0.05260000000000001, one rounding step away, so the class returns the default object).
``gear70-30nm`` is a *hypothetical* class: the gear-70 class with the motor's short-term peak
torque raised from 0.4 to 0.4 x 100 / 70 = 0.57 N*m (a stronger winding or a higher current
limit of the same frame, rotor inertia unchanged), so that it keeps the default's 30 N*m at
the joint; it separates the effect of B and the speed limit from that of the torque limit
and is not a checked catalogue combination. Changing the default class would move every
module's measured numbers; these classes are for studies only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exohil.errors import ParameterError

__all__ = ["SEAParams", "PAPER_STIFFNESS_NM_PER_RAD", "REVIEWER_INERTIA_KGM2",
           "DEFAULT_ACTUATOR", "ACTUATOR_CLASSES", "actuator_class"]

#: The paper's spring stiffness, Sec. VIII ("The spring stiffness of each SEA was 635 Nm").
PAPER_STIFFNESS_NM_PER_RAD = 635.0
#: The motor-side inertia a reviewer's 1-DoF check of the paper's controller used.
REVIEWER_INERTIA_KGM2 = 0.1

#: The default actuator class (see the module docstring): motor-shaft quantities.
DEFAULT_ACTUATOR = {
    "motor": "Maxon EC-4pole 30 class, 200 W, 36 V (approximate catalogue values)",
    "gear": "Harmonic Drive CSD-20 class, ratio 100 (approximate catalogue values)",
    "rotor_inertia_kgm2": 3.33e-6,
    "gear_inertia_kgm2": 1.93e-6,
    "gear_ratio": 100.0,
    "motor_peak_torque_nm": 0.4,
    "max_input_speed_rpm": 8500.0,
    "efficiency": 0.75,
    "damping_nms_per_rad": 0.1,
}


def _from_class(key: str) -> float:
    a = DEFAULT_ACTUATOR
    n = a["gear_ratio"]
    if key == "inertia":
        return (a["rotor_inertia_kgm2"] + a["gear_inertia_kgm2"]) * n * n
    if key == "torque":
        return a["motor_peak_torque_nm"] * n * a["efficiency"]
    if key == "speed":
        return a["max_input_speed_rpm"] * 2.0 * math.pi / 60.0 / n
    raise KeyError(key)


@dataclass(frozen=True)
class SEAParams:
    """One SEA, all quantities at the joint side (SI).

    Attributes
    ----------
    stiffness_nm_per_rad : float
        Spring stiffness K (N*m/rad), > 0. Default: the paper's 635.
    inertia_kgm2 : float
        Rotor (+ gear input) inertia reflected to the joint, B (kg*m^2), > 0.
    damping_nms_per_rad : float
        Motor-side viscous damping D (N*m*s/rad), >= 0 (0 = the paper's dynSEA).
    torque_limit_nm : float
        Limit of ``|u|`` (N*m at the joint side), > 0.
    speed_limit_rad_s : float
        Limit of ``|theta_dot|`` (rad/s at the joint side), > 0.
    gear_ratio : float
        Motor turns per joint turn, > 0 (for converting to motor-shaft units).
    """

    stiffness_nm_per_rad: float = PAPER_STIFFNESS_NM_PER_RAD
    inertia_kgm2: float = _from_class("inertia")
    damping_nms_per_rad: float = DEFAULT_ACTUATOR["damping_nms_per_rad"]
    torque_limit_nm: float = _from_class("torque")
    speed_limit_rad_s: float = _from_class("speed")
    gear_ratio: float = DEFAULT_ACTUATOR["gear_ratio"]

    def __post_init__(self):
        for name in ("stiffness_nm_per_rad", "inertia_kgm2", "damping_nms_per_rad",
                     "torque_limit_nm", "speed_limit_rad_s", "gear_ratio"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ParameterError(f"SEAParams.{name} must be a finite number, got {v!r}")
        if self.stiffness_nm_per_rad <= 0.0:
            raise ParameterError(
                f"SEAParams.stiffness_nm_per_rad = {self.stiffness_nm_per_rad} is not > 0: "
                "a spring needs positive stiffness. Fix: pass K in N*m/rad, e.g. the paper's "
                f"{PAPER_STIFFNESS_NM_PER_RAD}.")
        if self.inertia_kgm2 <= 0.0:
            raise ParameterError(
                f"SEAParams.inertia_kgm2 = {self.inertia_kgm2} is not > 0: the reflected rotor "
                "inertia B must be positive. Fix: B = (J_rotor + J_gear) * gear_ratio**2 in "
                "kg*m^2 (about 0.05-0.1 for a knee exo actuator).")
        if self.damping_nms_per_rad < 0.0:
            raise ParameterError(
                f"SEAParams.damping_nms_per_rad = {self.damping_nms_per_rad} is negative "
                "(it would inject energy). Fix: pass a value >= 0 (0 = no damping).")
        for name in ("torque_limit_nm", "speed_limit_rad_s", "gear_ratio"):
            if getattr(self, name) <= 0.0:
                raise ParameterError(f"SEAParams.{name} = {getattr(self, name)} must be > 0.")

    @property
    def K(self) -> float:
        """Spring stiffness (N*m/rad), the paper's symbol."""
        return self.stiffness_nm_per_rad

    @property
    def B(self) -> float:
        """Reflected rotor inertia (kg*m^2), the paper's symbol."""
        return self.inertia_kgm2

    @property
    def motor_speed_limit_rpm(self) -> float:
        """The speed limit at the motor shaft (rpm)."""
        return self.speed_limit_rad_s * self.gear_ratio * 60.0 / (2.0 * math.pi)

    @classmethod
    def from_actuator(cls, *, rotor_inertia_kgm2: float, gear_ratio: float,
                      motor_torque_limit_nm: float, motor_speed_limit_rad_s: float,
                      gear_inertia_kgm2: float = 0.0, efficiency: float = 1.0,
                      damping_nms_per_rad: float = 0.0,
                      stiffness_nm_per_rad: float = PAPER_STIFFNESS_NM_PER_RAD) -> SEAParams:
        """SEA parameters from motor-shaft datasheet values.

        .. math:: B = (J_r + J_g) N^2,\\quad u_{max} = \\eta N \\tau_{m,max},\\quad
            \\dot\\theta_{max} = \\omega_{m,max} / N
        """
        if not (0.0 < efficiency <= 1.0):
            raise ParameterError(f"efficiency must be in (0, 1], got {efficiency}")
        if gear_ratio <= 0.0:
            raise ParameterError(f"gear_ratio must be > 0, got {gear_ratio}")
        if rotor_inertia_kgm2 < 0.0 or gear_inertia_kgm2 < 0.0:
            raise ParameterError("rotor and gear inertias must be >= 0 (kg*m^2)")
        return cls(stiffness_nm_per_rad=stiffness_nm_per_rad,
                   inertia_kgm2=(rotor_inertia_kgm2 + gear_inertia_kgm2) * gear_ratio ** 2,
                   damping_nms_per_rad=damping_nms_per_rad,
                   torque_limit_nm=efficiency * gear_ratio * motor_torque_limit_nm,
                   speed_limit_rad_s=motor_speed_limit_rad_s / gear_ratio,
                   gear_ratio=gear_ratio)

    def natural_frequency_rad_s(self, link_inertia=math.inf):
        """Undamped natural frequency (rad/s) of rotor B - spring K - link inertia J.

        .. math:: \\omega_n = \\sqrt{K \\left(\\frac1B + \\frac1J\\right)}

        ``link_inertia`` (kg*m^2, scalar or array, > 0; ``inf`` = link clamped, giving
        :math:`\\sqrt{K/B}`). Use it to choose the integrator step: an explicit scheme needs
        ``dt * omega_n`` well below 1.
        """
        j = np.asarray(link_inertia, dtype=float)
        if np.any(~(j > 0.0)):
            raise ParameterError(f"link_inertia must be > 0 (kg*m^2), got {link_inertia!r}")
        w = np.sqrt(self.stiffness_nm_per_rad * (1.0 / self.inertia_kgm2 + 1.0 / j))
        return float(w) if w.ndim == 0 else w


#: Named actuator classes (module docstring): name -> (gear ratio, motor peak torque N*m,
#: description). Every other figure is the default class's (:data:`DEFAULT_ACTUATOR`).
ACTUATOR_CLASSES: dict[str, tuple[float, float, str]] = {
    "gear100": (100.0, DEFAULT_ACTUATOR["motor_peak_torque_nm"],
                "the default class (SEAParams()): EC-4pole 30 class motor, ratio 100"),
    "gear70": (70.0, DEFAULT_ACTUATOR["motor_peak_torque_nm"],
               "the default motor and component set with ratio 70"),
    "gear50": (50.0, DEFAULT_ACTUATOR["motor_peak_torque_nm"],
               "the default motor and component set with ratio 50"),
    "gear70-30nm": (70.0, DEFAULT_ACTUATOR["motor_peak_torque_nm"] * 100.0 / 70.0,
                    "hypothetical: ratio 70 with the motor's peak torque raised so that the "
                    "joint keeps 30 N*m (same rotor inertia)"),
}


def actuator_class(name: str) -> SEAParams:
    """The :class:`SEAParams` of a named actuator class (see :data:`ACTUATOR_CLASSES`).

    ``"gear100"`` returns ``SEAParams()`` itself; the others are
    :meth:`SEAParams.from_actuator` with the default class's motor and component-set figures
    and the class's gear ratio and motor peak torque.
    """
    if not isinstance(name, str) or name not in ACTUATOR_CLASSES:
        raise ParameterError(f"unknown actuator class {name!r}; use one of "
                             f"{', '.join(ACTUATOR_CLASSES)}")
    if name == "gear100":
        return SEAParams()
    ratio, peak, _ = ACTUATOR_CLASSES[name]
    a = DEFAULT_ACTUATOR
    return SEAParams.from_actuator(
        rotor_inertia_kgm2=a["rotor_inertia_kgm2"], gear_inertia_kgm2=a["gear_inertia_kgm2"],
        gear_ratio=ratio, motor_torque_limit_nm=peak,
        motor_speed_limit_rad_s=a["max_input_speed_rpm"] * 2.0 * math.pi / 60.0,
        efficiency=a["efficiency"], damping_nms_per_rad=a["damping_nms_per_rad"])
