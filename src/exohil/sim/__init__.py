"""The simulator: SEA-driven exoskeleton + virtual wearer, conflicts, sensors, sessions.

- :class:`Plant` (paper eqs. dynRobot, dynSEA; fixed-step velocity Verlet at a sub-step);
- :class:`VirtualWearer` (intent from the cohort, own impedance, feed-forward, stance loads);
- :mod:`~exohil.sim.conflicts` (asynchronisation, imbalance/fatigue, holding; labelled);
- :mod:`~exohil.sim.sensors` (2048-line encoders, spring torque, strain gauges, latency);
- :class:`SimBackend` (the :class:`~exohil.runtime.interfaces.Backend` of the simulator);
- :mod:`~exohil.sim.baseline_control` (transparent-mode torque control, joint PD);
- :func:`~exohil.sim.session.simulate` -> :class:`~exohil.sim.session.SimulationLog`.

See docs/simulator.md.
"""

from exohil.sim import conflicts, sensors
from exohil.sim._backend import SimBackend
from exohil.sim._plant import Plant, PlantState
from exohil.sim._wearer import VirtualWearer, WearerImpedance, WearerTrajectory
from exohil.sim.baseline_control import JointPD, TransparentController, ZeroTorque
from exohil.sim.sensors import SensorModel, SensorParams
from exohil.sim.session import (
                                MODES,
                                SimulationLog,
                                controller_for,
                                make_backend,
                                read_mcap,
                                simulate,
)

__all__ = [
    "Plant", "PlantState", "VirtualWearer", "WearerImpedance", "WearerTrajectory",
    "SimBackend", "SensorModel", "SensorParams", "TransparentController", "JointPD",
    "ZeroTorque", "simulate", "SimulationLog", "MODES", "conflicts", "sensors",
    "make_backend", "read_mcap", "controller_for",
]
