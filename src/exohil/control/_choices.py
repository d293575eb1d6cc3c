"""The closed sets of names the controller accepts, as string enums.

Each member compares equal to its value (``Mode.NORMATIVE == "normative"``), so a plain
string is accepted wherever a member is; :func:`check_choice` turns one into the member at
the public boundary or raises a :class:`~exohil.errors.ParameterError` listing the choices.
"""

from __future__ import annotations

from enum import StrEnum

from exohil.errors import ParameterError

__all__ = ["Mode", "DobGain", "TransparentLaw", "AccelEstimator", "VelocityEstimator",
           "check_choice"]


class Mode(StrEnum):
    """Modes of :class:`~exohil.control.ImpedanceController` (paper section VII)."""

    TRANSPARENT = "transparent"          # zero impedance; the fallback on any fault
    NORMATIVE = "normative"              # the dataset's mean cycle, w from the score
    OPTIMISED = "optimised"              # the wearer's (HIL-optimised) cycle, w from the score
    FIXED_IMPEDANCE = "fixed_impedance"  # a reference at the fixed weight ``fixed_w``


class DobGain(StrEnum):
    """The disturbance observer's gain ``A^{-1}`` (eq. dob_gain)."""

    PAPER = "paper"            # one scalar for every joint, as in the paper
    PER_JOINT = "per_joint"    # a diagonal, one value per joint


class TransparentLaw(StrEnum):
    """The law of the impedance controller's transparent mode (and fault fallback)."""

    FEEDFORWARD = "feedforward"   # u = C qd + g + k_t tau_hat + a_ff (M + B) qdd - K_v ...
    TORQUE_LOOP = "torque_loop"   # the SEA torque loop to the exo links' inverse dynamics


class AccelEstimator(StrEnum):
    """Joint velocity / acceleration estimator of the transparent SEA torque loop."""

    DIFFERENCE = "difference"     # cascaded first-order filtered differences
    KALMAN = "kalman"             # steady-state Kalman filter of a constant-jerk model


class VelocityEstimator(StrEnum):
    """Source of the control law's joint angle and velocity at the SEA joints."""

    KINEMATIC = "kinematic"       # constant-acceleration Kalman filter on the joint encoder
    SEA_MODEL = "sea_model"       # Kalman filter of the two-mass SEA model, both encoders


def check_choice(enum: type[StrEnum], value, name: str) -> StrEnum:
    """``value`` (a member or its string) as a member of ``enum``, else ParameterError
    naming ``name`` and the choices."""
    try:
        return enum(value)
    except (ValueError, TypeError):
        raise ParameterError(f"{name} must be one of {', '.join(m.value for m in enum)}, "
                             f"got {value!r}") from None
