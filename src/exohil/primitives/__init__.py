"""Movement primitives: rhythmic and discrete DMPs, weight fitting, adaptive oscillator.

The paper's trajectory encoding (Chen et al., section VI): the *output system* (rhythmic DMP,
:class:`RhythmicDMP`), the discrete DMP f_d (:class:`DiscreteDMP`), batch and recursive least
squares (:func:`least_squares`, :class:`RecursiveLeastSquares`, :func:`fit_rls`) and the
*canonical system* (:class:`AdaptiveOscillator`). See docs/reference/equations.md and
docs/decisions/index.md.
"""

from exohil.primitives._checks import (
                                       GAP_MAX_DEG,
                                       GAP_WARN_DEG,
                                       MIN_SAMPLES_PER_KERNEL,
                                       PeriodicityWarning,
)
from exohil.primitives._discrete import DiscreteDMP
from exohil.primitives._encode import encode_columns
from exohil.primitives._fitting import RecursiveLeastSquares, fit_rls, least_squares
from exohil.primitives._oscillator import AdaptiveOscillator
from exohil.primitives._rhythmic import (
                                       CONVENTIONS,
                                       DEFAULT_ALPHA_Z,
                                       RhythmicDMP,
                                       kernel_centres,
                                       normalised_kernels,
)

__all__ = [
    "AdaptiveOscillator",
    "CONVENTIONS",
    "DEFAULT_ALPHA_Z",
    "DiscreteDMP",
    "GAP_MAX_DEG",
    "GAP_WARN_DEG",
    "MIN_SAMPLES_PER_KERNEL",
    "PeriodicityWarning",
    "RecursiveLeastSquares",
    "RhythmicDMP",
    "encode_columns",
    "fit_rls",
    "kernel_centres",
    "least_squares",
    "normalised_kernels",
]
