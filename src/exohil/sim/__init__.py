"""The simulator: SEA-driven exoskeleton + virtual wearer, conflicts, sensors, sessions.

- :class:`Plant` (paper eqs. dynRobot, dynSEA; fixed-step velocity Verlet at a sub-step);
- :class:`VirtualWearer` (intent from the cohort, own impedance, feed-forward, stance loads);
- :mod:`~exohil.sim.conflicts` (asynchronisation, imbalance/fatigue, holding; labelled);
- :mod:`~exohil.sim.sensors` (2048-line encoders, spring torque, strain gauges, latency);
- :class:`SimBackend` (the :class:`~exohil.interfaces.Backend` of the simulator);
- :func:`~exohil.sim.session.simulate` (one :class:`SimConfig` and a controller) ->
  :class:`~exohil.sim.session.SimulationLog`.

The simulator is handed a controller (any :class:`~exohil.interfaces.Controller`); it never
builds one. :func:`exohil.studies.session.simulate` runs a session in a named mode.
See docs/guide/simulate.md.
"""

from exohil.sim import conflicts, sensors
from exohil.sim._backend import SimBackend
from exohil.sim._plant import Plant, PlantState
from exohil.sim._wearer import VirtualWearer, WearerImpedance, WearerTrajectory
from exohil.sim.sensors import SensorModel, SensorParams
from exohil.sim.session import (
    HOLD_SPEED_RAD_S,
    PlantSetup,
    SimConfig,
    SimulationLog,
    build_plant,
    exo_gravity_function,
    exo_inverse_dynamics_function,
    exo_links_model,
    make_backend,
    read_mcap,
    simulate,
)

__all__ = [
    "Plant", "PlantState", "VirtualWearer", "WearerImpedance", "WearerTrajectory",
    "SimBackend", "SensorModel", "SensorParams", "simulate", "SimConfig", "PlantSetup",
    "SimulationLog", "conflicts", "sensors", "make_backend", "read_mcap", "build_plant",
    "exo_gravity_function", "exo_inverse_dynamics_function", "exo_links_model",
    "HOLD_SPEED_RAD_S",
]
