"""Group-level reference curves: Bovi et al. (2011) gait data and squat / sit-to-stand templates.

Everything here is **group level** (mean and standard deviation across subjects), not recordings
of individuals. The virtual cohort (:mod:`exohil.data.cohort`) draws individual wearers around
these curves and :mod:`exohil.data.stats` compares a dataset against them.

Sources
-------
Walking and stairs: G. Bovi, M. Rabuffetti, P. Mazzoleni, M. Ferrarin, "A multiple-task gait
analysis approach: kinematic, kinetic and EMG reference data for healthy young and adult
subjects", Gait & Posture 33(1):6-13, 2011, doi:10.1016/j.gaitpost.2010.08.009, supplementary
file mmc3.xls, **Adult group** (22-72 y), tasks Natural, Ascending, Descending (plus the imposed
walking speeds XS, S, M, L). Converted once by ``tools/convert_bovi.py`` into the package file
``exohil/resources/bovi2011_adult.json``; the package never reads the xls.

Squat and sit-to-stand: parametric templates (:func:`squat_sts_templates`) whose key numbers
(peak angles, their SD, phase timing) are **approximate values within the ranges reported by**
the studies cited there. They are not digitised curves; see ``docs/guide/cohort.md``.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from types import MappingProxyType

import numpy as np

from exohil.errors import DataError, UnknownTaskError

N_POINTS = 101
BOVI_TASKS: tuple[str, ...] = ("walking", "stair_ascent", "stair_descent")
"""The tasks of the paper that Bovi's data covers (Natural, Ascending, Descending)."""
BOVI_SPEED_TASKS: tuple[str, ...] = ("walking_xs", "walking_s", "walking_m", "walking_l")
"""Walking at Bovi's imposed speeds (extra-slow, slow, medium, large); extra reference only."""
TEMPLATE_TASKS: tuple[str, ...] = ("squat", "sit_to_stand")
REFERENCE_JOINTS: tuple[str, ...] = ("hip", "knee")

_RESOURCE = "bovi2011_adult.json"

# Friendly parameter names -> Bovi's names in the Parameters sheet.
_PARAMETER_NAMES = {
    "cadence_steps_per_min": "Cadence [steps / min]",
    "stride_length_m": "Stride length [m]",
    "step_length_m": "Step length [m]",
    "stride_time_s": "Stride time [s]",
    "speed_pct_height_per_s": "Gait speed / BH [%BH / s]",
    "stride_length_pct_height": "Stride length / BH [%BH]",
    "stance_pct": "Stance time [%GC]",
    "swing_pct": "Swing time [%GC]",
    "hip_rom_deg": "Hip sagittal ROM [deg]",
    "knee_rom_deg": "Knee sagittal ROM [deg]",
    "knee_flexion_peak_swing_deg": "Knee flexion peak (swing) [deg]",
    "hip_flexion_peak_deg": "Hip flexion peak [deg]",
}
_EVENT_NAMES = {
    "contralateral_foot_off_pct": "Controlateral Foot Off [% cycle]",
    "contralateral_foot_strike_pct": "Controlateral Foot Strike [% cycle]",
    "foot_off_pct": "Ipsilateral Foot Off [% cycle]",
    "double_support_pct": "Double support [% cycle]",
}


def _frozen(d):
    return MappingProxyType(d)


@dataclass(frozen=True)
class BoviReference:
    """Bovi et al. (2011) adult reference, as read from the packaged JSON file.

    Attributes
    ----------
    angles_deg : mapping task -> joint -> (mean, sd)
        Sagittal joint angles in **degrees**, **flexion positive**; ``mean`` and ``sd`` are
        arrays of shape (101,) over 0..100 % gait cycle (ipsilateral foot strike to the next).
        Joints: ``"hip"``, ``"knee"``, plus ``"pelvis_tilt"`` (anterior tilt positive) and
        ``"ankle"`` (dorsiflexion positive). Tasks: :data:`BOVI_TASKS` and
        :data:`BOVI_SPEED_TASKS`.
    moments_nm_per_kg : mapping task -> joint -> (mean, sd)
        Internal joint moments in N*m/kg, shape (101,) each. Sign: **extension positive** for
        ``"hip"`` and ``"knee"`` (Bovi's "Ext/Flexion" channels; positive in early stance when
        the extensors act), **plantarflexion positive** for ``"ankle"``. Note this is the
        opposite sign of the angles' flexion-positive convention.
    parameters : mapping task -> name -> (mean, sd)
        Spatio-temporal parameters. Friendly names: ``cadence_steps_per_min``, ``speed_m_per_s``,
        ``stride_length_m``, ``stride_time_s``, ``step_length_m``, ``stance_pct``, ... ;
        Bovi's original names (e.g. ``"Cadence [steps / min]"``) are also present.
        ``speed_m_per_s`` is **derived** (Bovi reports speed only normalised to body height):
        mean = stride length * cadence / 120, sd by first-order error propagation assuming the
        two are independent (an approximation; they are positively correlated in reality).
        For level walking it agrees with Bovi's height-normalised speed for an adult height;
        for the stairs it does not (Bovi's stair "gait speed / BH", about 27 %BH/s, is not
        stride length / stride time, about 16 %BH/s; Bovi's definition on stairs is not in
        the file), so treat the stair ``speed_m_per_s`` as horizontal progression speed.
    n : mapping task -> name -> int
        Bovi's N for each parameter (number of trials analysed).
    events : mapping task -> name -> (mean, sd)
        Cycle events in % cycle: ``foot_off_pct``, ``contralateral_foot_strike_pct``,
        ``contralateral_foot_off_pct``, ``double_support_pct``.
    source : mapping
        Citation, file hash and conventions.
    """

    angles_deg: MappingProxyType
    moments_nm_per_kg: MappingProxyType
    parameters: MappingProxyType
    n: MappingProxyType
    events: MappingProxyType
    source: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))

    @property
    def tasks(self) -> tuple[str, ...]:
        return tuple(self.angles_deg)

    def angle_deg(self, task: str, joint: str) -> tuple[np.ndarray, np.ndarray]:
        """``(mean, sd)`` of one joint angle in degrees, each shape (101,)."""
        return _lookup(self.angles_deg, task, joint, "angles_deg")

    def moment_nm_per_kg(self, task: str, joint: str) -> tuple[np.ndarray, np.ndarray]:
        """``(mean, sd)`` of one internal moment in N*m/kg (extension positive), shape (101,)."""
        return _lookup(self.moments_nm_per_kg, task, joint, "moments_nm_per_kg")


def _lookup(table, task, joint, what):
    if task not in table:
        raise UnknownTaskError(f"no Bovi reference for task {task!r} in {what}",
                               fix=f"use one of {', '.join(table)}")
    if joint not in table[task]:
        raise DataError(f"no Bovi reference for joint {joint!r} in {what}[{task!r}]",
                        fix=f"use one of {', '.join(table[task])}")
    return table[task][joint]


def _ro(values) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    a.setflags(write=False)
    return a


def _curves(raw: dict) -> MappingProxyType:
    return _frozen({task: _frozen({j: (_ro(c["mean"]), _ro(c["sd"])) for j, c in chans.items()})
                    for task, chans in raw.items()})


def parse_reference(raw: dict) -> BoviReference:
    """Build a :class:`BoviReference` from the dict written by ``tools/convert_bovi.py``."""
    if raw.get("format") != "exohil-bovi2011-reference":
        raise DataError("not an exohil Bovi reference file (format field missing)")
    params, ns = {}, {}
    for task, table in raw["parameters"].items():
        p = {name: (float(v["mean"]), float(v["sd"])) for name, v in table.items()}
        n = {name: int(v["n"]) for name, v in table.items()}
        for friendly, bovi in _PARAMETER_NAMES.items():
            if bovi in p:
                p[friendly] = p[bovi]
                n[friendly] = n[bovi]
        if "cadence_steps_per_min" in p and "stride_length_m" in p:
            (c, sc), (sl, ssl) = p["cadence_steps_per_min"], p["stride_length_m"]
            f = c / 120.0  # strides per second
            p["speed_m_per_s"] = (sl * f, math.hypot(ssl * f, sl * sc / 120.0))
        params[task] = _frozen(p)
        ns[task] = _frozen(n)
    events = {}
    for task, table in raw["events"].items():
        e = {name: (float(v["mean"]), float(v["sd"])) for name, v in table.items()}
        for friendly, bovi in _EVENT_NAMES.items():
            if bovi in e:
                e[friendly] = e[bovi]
        events[task] = _frozen(e)
    return BoviReference(
        angles_deg=_curves(raw["angles_deg"]),
        moments_nm_per_kg=_curves(raw["moments_nm_per_kg"]),
        parameters=_frozen(params), n=_frozen(ns), events=_frozen(events),
        source=_frozen({**raw.get("source", {}), "conventions": raw.get("conventions", {})}))


@functools.lru_cache(maxsize=1)
def load_bovi() -> BoviReference:
    """The packaged Bovi et al. (2011) adult reference (read once, then cached; read-only).

    Examples
    --------
    >>> ref = load_bovi()
    >>> mean, sd = ref.angles_deg["walking"]["knee"]   # degrees, flexion positive, (101,)
    >>> ref.parameters["walking"]["cadence_steps_per_min"]   # (mean, sd)  # doctest: +SKIP
    """
    text = resources.files("exohil.resources").joinpath(_RESOURCE).read_text(encoding="utf-8")
    return parse_reference(json.loads(text))


# --------------------------------------------------------------------------------------------
# Squat and sit-to-stand templates
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MovementTemplate:
    """Key numbers of a discrete movement, all angles in degrees, flexion positive.

    The curve over the normalised movement (onset = 0 %, end = 100 %) is built by
    :func:`template_curve` from these numbers. ``*_sd_deg`` are between-subject SDs.
    """

    task: str
    start_deg: tuple[float, float]          # (hip, knee) at onset
    peak_deg: tuple[float, float]           # (hip, knee) at the extreme posture
    end_deg: tuple[float, float]            # (hip, knee) at end
    peak_sd_deg: tuple[float, float]        # between-subject SD at the peak
    posture_sd_deg: tuple[float, float]     # between-subject SD in quiet standing / sitting
    peak_at: tuple[float, float]            # fraction of the movement where (hip, knee) peak
    hold: float                             # fraction of the movement held at the peak
    duration_s: tuple[float, float]         # (mean, sd) movement duration
    sources: tuple[str, ...]


SQUAT_SOURCES = (
    "A. Hemmerich, H. Brown, S. Smith, S.S.K. Marthandam, U.P. Wyss, \"Hip, knee, and ankle "
    "kinematics of high range of motion activities of daily living\", J. Orthop. Res. "
    "24(4):770-781, 2006 (deep squat: knee flexion well above 130 deg; the template uses a "
    "shallower, parallel-depth squat)",
    "R.F. Escamilla, \"Knee biomechanics of the dynamic squat exercise\", Med. Sci. Sports "
    "Exerc. 33(1):127-141, 2001 (review: parallel squat near 100 deg knee flexion, descent and "
    "ascent about 1-2 s each)",
)
STS_SOURCES = (
    "M. Schenkman, R.A. Berger, P.O. Riley, R.W. Mann, W.A. Hodge, \"Whole-body movements "
    "during rising to standing from sitting\", Phys. Ther. 70(10):638-648, 1990 (phases: "
    "flexion momentum, momentum transfer at seat-off, extension; hip flexion peaks near "
    "seat-off)",
    "P.O. Riley, M.L. Schenkman, R.W. Mann, W.A. Hodge, \"Mechanics of a constrained chair-"
    "rise\", J. Biomech. 24(1):77-85, 1991 (knee flexed about 90-100 deg when seated on a "
    "standard chair; hip flexion peak about 90-105 deg)",
)

# The numbers below are approximate, chosen inside the ranges the cited studies report; they
# were not digitised from figures. The paper's squat is "squat and hold briefly", so the squat
# is parallel depth rather than the deep squat of Hemmerich et al.
_TEMPLATES = {
    "squat": MovementTemplate(
        task="squat", start_deg=(5.0, 5.0), peak_deg=(95.0, 105.0), end_deg=(5.0, 5.0),
        peak_sd_deg=(12.0, 12.0), posture_sd_deg=(4.0, 4.0), peak_at=(0.38, 0.38),
        hold=0.2, duration_s=(4.0, 0.6), sources=SQUAT_SOURCES),
    "sit_to_stand": MovementTemplate(
        task="sit_to_stand", start_deg=(80.0, 92.0), peak_deg=(100.0, 92.0),
        end_deg=(5.0, 5.0), peak_sd_deg=(9.0, 8.0), posture_sd_deg=(4.0, 4.0),
        peak_at=(0.35, 0.0), hold=0.0, duration_s=(1.8, 0.35), sources=STS_SOURCES),
}


def _smoothstep(u):
    """Quintic smoothstep 0 -> 1 with zero first and second derivatives at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def template_curve(tpl: MovementTemplate, joint_index: int, pct: np.ndarray) -> np.ndarray:
    """Mean curve (deg) of one joint (0 = hip, 1 = knee) of a template at ``pct`` (0..100).

    Squat (``hold > 0``): start -> peak over [0, peak_at], hold, peak -> end symmetric.
    Sit-to-stand (``hold == 0``): start -> peak over [0, peak_at] (hip: forward trunk lean of the
    flexion-momentum phase), then peak -> end (extension phase) over [peak_at, 1]. A knee
    ``peak_at`` of 0 means the knee stays at its seated angle until it starts extending at
    0.25 (just before seat-off at about 0.35).
    """
    u = np.asarray(pct, dtype=np.float64) / 100.0
    s, p, e = tpl.start_deg[joint_index], tpl.peak_deg[joint_index], tpl.end_deg[joint_index]
    a = tpl.peak_at[joint_index]
    if tpl.hold > 0:
        b = a + tpl.hold
        up = _smoothstep(u / a)
        down = _smoothstep((u - b) / (1.0 - b))
        return np.where(u <= a, s + (p - s) * up, np.where(u <= b, p, p + (e - p) * down))
    if a <= 0.0:  # knee of sit-to-stand: seated, then extends
        return s + (e - s) * _smoothstep((u - 0.25) / (1.0 - 0.25))
    up = _smoothstep(u / a)
    down = _smoothstep((u - a) / (1.0 - a))
    return np.where(u <= a, s + (p - s) * up, p + (e - p) * down)


def template_sd(tpl: MovementTemplate, joint_index: int, pct: np.ndarray) -> np.ndarray:
    """Between-subject SD (deg) of a template joint: posture SD plus a share proportional to
    the flexion above the standing posture, reaching ``peak_sd_deg`` at the largest flexion."""
    m = template_curve(tpl, joint_index, pct)
    ref = min(tpl.start_deg[joint_index], tpl.end_deg[joint_index])
    top = max(tpl.peak_deg[joint_index], tpl.start_deg[joint_index]) - ref
    frac = np.clip((m - ref) / max(top, 1e-9), 0.0, 1.0)
    lo, hi = tpl.posture_sd_deg[joint_index], tpl.peak_sd_deg[joint_index]
    return np.sqrt(lo ** 2 + (hi ** 2 - lo ** 2) * frac)


@functools.lru_cache(maxsize=1)
def squat_sts_templates() -> MappingProxyType:
    """Squat and sit-to-stand mean/SD templates over the normalised movement.

    Returns
    -------
    mapping task -> joint -> (mean, sd)
        ``task`` in ``("squat", "sit_to_stand")``, ``joint`` in ``("hip", "knee")``; arrays of
        shape (101,) in **degrees**, flexion positive, over 0..100 % of the movement (onset to
        end). The :class:`MovementTemplate` with the key numbers and the sources is under the
        key ``"template"`` of each task.

    Notes
    -----
    Approximate, published-range values, not digitised curves:

    - squat (parallel depth, held briefly): peak hip 95 +/- 12 deg, knee 105 +/- 12 deg;
      Escamilla (2001) for the parallel-squat knee angle and timing, Hemmerich et al. (2006)
      for the deep-squat upper bound;
    - sit-to-stand from a standard chair: seated hip 80, knee 92 deg; hip flexion peak
      100 +/- 9 deg near seat-off (35 % of the movement), then extension to standing; duration
      1.8 +/- 0.35 s; Schenkman et al. (1990), Riley et al. (1991).
    """
    pct = np.linspace(0.0, 100.0, N_POINTS)
    out = {}
    for task, tpl in _TEMPLATES.items():
        d = {}
        for i, joint in enumerate(REFERENCE_JOINTS):
            d[joint] = (_ro(template_curve(tpl, i, pct)), _ro(template_sd(tpl, i, pct)))
        d["template"] = tpl
        out[task] = _frozen(d)
    return _frozen(out)


def movement_template(task: str) -> MovementTemplate:
    """The key numbers of the squat or sit-to-stand template."""
    if task not in _TEMPLATES:
        raise UnknownTaskError(f"no movement template for task {task!r}",
                               fix=f"use one of {', '.join(_TEMPLATES)}")
    return _TEMPLATES[task]


def reference_curve(task: str, joint: str) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, sd)`` in degrees, shape (101,), from Bovi (rhythmic tasks) or the templates.

    ``joint`` is ``"hip"`` or ``"knee"`` (side-less: the references are one leg).
    """
    if task in TEMPLATE_TASKS:
        t = squat_sts_templates()[task]
        if joint not in REFERENCE_JOINTS:
            raise DataError(f"no template for joint {joint!r}", fix="use 'hip' or 'knee'")
        return t[joint]
    if task in BOVI_TASKS or task in BOVI_SPEED_TASKS:
        return load_bovi().angle_deg(task, joint)
    raise UnknownTaskError(f"no reference curve for task {task!r}",
                           fix=f"use one of {', '.join(BOVI_TASKS + TEMPLATE_TASKS)}")


__all__ = [
    "BOVI_SPEED_TASKS", "BOVI_TASKS", "N_POINTS", "REFERENCE_JOINTS", "TEMPLATE_TASKS",
    "BoviReference", "MovementTemplate", "load_bovi", "movement_template", "parse_reference",
    "reference_curve", "squat_sts_templates", "template_curve", "template_sd",
]
