"""Variable impedance control, disturbance observer, singular-perturbation SEA controller,
safety layer (paper section VII), and the transparent-mode and baseline controllers.

The controllers see :class:`~exohil.interfaces.SensorFrame` objects and an anomaly score,
nothing else: this package never imports the simulator, the learned modules or the runtime.

Their parameters are :class:`ControllerParams`, a composition of frozen groups
(:class:`ImpedanceParams`, :class:`ObserverParams`, :class:`EstimatorParams`,
:class:`SEALoopParams`, :class:`TransparentParams`, :class:`SafetyParams`); the closed sets
of names are string enums (:class:`Mode`, :class:`DobGain`, :class:`TransparentLaw`,
:class:`AccelEstimator`, :class:`VelocityEstimator`) that also accept their plain values.
"""

from exohil.control._baseline import JointPD, TransparentController, ZeroTorque
from exohil.control._choices import (
                                        AccelEstimator,
                                        DobGain,
                                        Mode,
                                        TransparentLaw,
                                        VelocityEstimator,
                                        check_choice,
)
from exohil.control._controller import (
                                        FAULT_INVALID,
                                        FAULT_JOINT,
                                        FAULT_NAMES,
                                        FAULT_OUTPUT,
                                        FAULT_REFERENCE,
                                        FAULT_SPEED,
                                        FAULT_STALE,
                                        ImpedanceController,
                                        build_controller,
                                        check_mode,
                                        fault_names,
)
from exohil.control._filters import (
                                        FilteredDerivative,
                                        KinematicKalman,
                                        kalman_gains,
                                        polynomial_kalman_gains,
                                        polynomial_model,
)
from exohil.control._observer import DisturbanceObserver, observer_gain_scalar, proposition1_radius
from exohil.control._params import (
                                        MODES,
                                        ControllerParams,
                                        EstimatorParams,
                                        ImpedanceParams,
                                        ObserverParams,
                                        SafetyParams,
                                        SEALoopParams,
                                        SEASpec,
                                        TransparentParams,
                                        boundary_layer_eigenvalues,
                                        damping_ratio,
                                        sea_spec,
)
from exohil.control._references import ConstantReference, CycleReference, PhaseReference, Reference
from exohil.control._sea_estimator import SEAKalman
from exohil.control._weighting import ScoreScaling, WeightParams, calibrate_score_scaling, weight
from exohil.control.metrics import closed_loop_metrics

__all__ = [
    "MODES", "Mode", "DobGain", "TransparentLaw", "AccelEstimator", "VelocityEstimator",
    "check_choice",
    "ControllerParams", "ImpedanceParams", "ObserverParams", "EstimatorParams",
    "SEALoopParams", "TransparentParams", "SafetyParams", "SEASpec", "sea_spec",
    "ImpedanceController", "build_controller", "check_mode", "fault_names",
    "FAULT_INVALID", "FAULT_STALE", "FAULT_JOINT", "FAULT_SPEED", "FAULT_OUTPUT",
    "FAULT_REFERENCE", "FAULT_NAMES",
    "KinematicKalman", "FilteredDerivative", "kalman_gains", "SEAKalman",
    "DisturbanceObserver", "observer_gain_scalar", "proposition1_radius",
    "boundary_layer_eigenvalues", "damping_ratio",
    "Reference", "ConstantReference", "CycleReference", "PhaseReference",
    "WeightParams", "ScoreScaling", "weight", "calibrate_score_scaling",
    "closed_loop_metrics",
    "TransparentController", "JointPD", "ZeroTorque",
    "polynomial_kalman_gains", "polynomial_model",
]
