"""The one interface between a controller and a robot, simulated or real.

A :class:`Backend` reads a :class:`SensorFrame` and writes motor torques, with timestamps.
The simulator (:mod:`exohil.sim`) and hardware backends implement it; a controller only ever
sees ``SensorFrame`` objects, never the true state of the plant.

All arrays are joint-ordered like ``Backend.joints`` and in SI units (rad, rad/s, N*m).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class SensorFrame:
    """What the robot's own sensors report at one control tick.

    The arrays are preallocated by the backend and overwritten in place every tick; copy what
    you keep.

    Attributes
    ----------
    t_s : float
        Timestamp of the reading (s, backend clock).
    q : array (n,)
        Joint (link-side) encoder angles, rad, flexion positive.
    theta : array (n,)
        Motor-side encoder angles reflected through the gearbox to the joint, rad.
    tau_spring : array (n,)
        Spring torque K (theta - q) from the two encoders, N*m.
    stance : array (2,)
        Strain-gauge stance signal of the left and right legs in [0, 1] (1 = loaded).
    heel_strike : array (2,) of bool
        True on the tick a heel strike of the left / right leg was detected.
    valid : bool
        False if the backend knows the frame is stale or corrupt.
    """

    t_s: float
    q: np.ndarray
    theta: np.ndarray
    tau_spring: np.ndarray
    stance: np.ndarray = field(default_factory=lambda: np.zeros(2))
    heel_strike: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=bool))
    valid: bool = True

    @classmethod
    def zeros(cls, n: int) -> SensorFrame:
        return cls(0.0, np.zeros(n), np.zeros(n), np.zeros(n))


class Backend(abc.ABC):
    """A robot: simulated (:class:`exohil.sim.SimBackend`) or hardware."""

    joints: tuple[str, ...]

    @abc.abstractmethod
    def read(self) -> SensorFrame:
        """The latest sensor frame (the same object every call, updated in place)."""

    @abc.abstractmethod
    def write(self, u: np.ndarray) -> None:
        """Command motor torques u (N*m at the joint), shape (n,). Must be finite."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the hardware (motors off)."""


class Controller(abc.ABC):
    """A control law run at a fixed rate. No clock inside: ``dt`` is passed in."""

    @abc.abstractmethod
    def reset(self, frame: SensorFrame) -> None:
        """Initialise internal state from a first sensor frame."""

    @abc.abstractmethod
    def step(self, frame: SensorFrame, dt: float, out: np.ndarray) -> np.ndarray:
        """Compute motor torques into ``out`` (shape (n,)) and return it."""
