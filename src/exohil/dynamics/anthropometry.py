"""Segment parameters of the thigh and shank(+foot) from body height and mass.

Source (one table, used everywhere in exohil): D. A. Winter, *Biomechanics and Motor Control of
Human Movement*, 4th ed., Wiley, 2009, Table 4.1 (Dempster's cadaver data as adapted by Winter)
and Fig. 4.1 (segment lengths as fractions of height, after Drillis and Contini).

==================  ==============  ===============  ==================  ======================
segment             mass / body     length / height  COM from proximal   radius of gyration
                    mass                             / segment length    about COM / length
==================  ==============  ===============  ==================  ======================
thigh               0.100           0.245            0.433               0.323
leg and foot        0.061           0.246            0.606               0.416
==================  ==============  ===============  ==================  ======================

The thigh runs from the greater trochanter (hip joint centre) to the femoral condyles (knee);
"leg and foot" is Winter's combined shank + foot segment, measured from the femoral condyles to
the medial malleolus, with the foot held at a right angle to the shank. exohil uses it because
the planar model has no ankle joint: the foot is rigidly attached to the shank (departure from
a full gait model, written down in docs/decisions/index.md). The table is self-consistent: the
radius of gyration about the proximal joint, 0.540 (thigh) and 0.735 (leg and foot), satisfies
``rho_prox**2 = rho_com**2 + com**2`` to three digits, which the tests check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exohil.errors import ParameterError

__all__ = ["SegmentParams", "WINTER_2009", "segment_from_table", "thigh_and_shank"]


@dataclass(frozen=True)
class SegmentParams:
    """Planar rigid segment hanging from its proximal joint.

    Attributes
    ----------
    mass_kg : float
        Segment mass (kg), > 0.
    length_m : float
        Proximal-to-distal joint distance (m), > 0.
    com_m : float
        Distance of the centre of mass from the proximal joint along the segment (m).
    inertia_kgm2 : float
        Moment of inertia about the COM, about the sagittal-plane normal (kg*m^2), > 0.
    """

    mass_kg: float
    length_m: float
    com_m: float
    inertia_kgm2: float

    def __post_init__(self):
        for name in ("mass_kg", "length_m", "com_m", "inertia_kgm2"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"segment {name} must be a finite number, got {v!r}")
        if self.mass_kg <= 0.0:
            raise ParameterError(f"segment mass_kg must be > 0, got {self.mass_kg}. "
                                 "Fix: pass a positive mass in kilograms.")
        if self.length_m <= 0.0:
            raise ParameterError(f"segment length_m must be > 0, got {self.length_m}. "
                                 "Fix: pass a positive length in metres.")
        if self.inertia_kgm2 <= 0.0:
            raise ParameterError(f"segment inertia_kgm2 must be > 0, got {self.inertia_kgm2}. "
                                 "Fix: pass the moment of inertia about the COM in kg*m^2.")

    @property
    def radius_of_gyration_m(self) -> float:
        """Radius of gyration about the COM (m)."""
        return math.sqrt(self.inertia_kgm2 / self.mass_kg)


#: Winter (2009) Table 4.1 / Fig. 4.1 rows used by exohil:
#: (mass fraction, length / height, COM from proximal / length, radius of gyration about COM /
#: length, radius of gyration about the proximal joint / length).
WINTER_2009: dict[str, tuple[float, float, float, float, float]] = {
    "thigh": (0.100, 0.245, 0.433, 0.323, 0.540),
    "leg_and_foot": (0.061, 0.246, 0.606, 0.416, 0.735),
}


def _check_body(height_m: float, mass_kg: float) -> None:
    for name, v in (("height_m", height_m), ("mass_kg", mass_kg)):
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParameterError(f"{name} must be a finite number, got {v!r}")
    if not 0.5 <= height_m <= 2.5:
        raise ParameterError(
            f"height_m = {height_m} is outside 0.5..2.5 m. "
            "Fix: pass the wearer's height in metres (not centimetres).")
    if not 10.0 <= mass_kg <= 300.0:
        raise ParameterError(
            f"mass_kg = {mass_kg} is outside 10..300 kg. Fix: pass the body mass in kilograms.")


def segment_from_table(segment: str, height_m: float, mass_kg: float) -> SegmentParams:
    """Parameters of one segment (``"thigh"`` or ``"leg_and_foot"``) from Winter (2009).

    .. math::
        m = f_m M,\\quad l = f_l H,\\quad c = f_c l,\\quad I = m (\\rho\\, l)^2
    """
    _check_body(height_m, mass_kg)
    if segment not in WINTER_2009:
        raise ParameterError(f"unknown segment {segment!r}. Fix: use one of "
                             f"{', '.join(WINTER_2009)}")
    f_m, f_l, f_c, rho, _ = WINTER_2009[segment]
    m = f_m * mass_kg
    length = f_l * height_m
    return SegmentParams(mass_kg=m, length_m=length, com_m=f_c * length,
                         inertia_kgm2=m * (rho * length) ** 2)


def thigh_and_shank(height_m: float, mass_kg: float) -> tuple[SegmentParams, SegmentParams]:
    """Thigh and shank(+foot) of one leg of a wearer of ``height_m`` (m) and ``mass_kg`` (kg)."""
    return (segment_from_table("thigh", height_m, mass_kg),
            segment_from_table("leg_and_foot", height_m, mass_kg))
