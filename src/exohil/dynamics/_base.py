"""The rigid-body dynamics interface (paper eq. dynRobot, robot side).

.. math:: M(q)\\ddot q + C(q, \\dot q)\\dot q + g(q) = K(\\theta - q) + \\tau_e

Every implementation (analytic planar model, Pinocchio/URDF model) provides the same methods
and is checked by one contract test. Shapes: ``q, qd`` are ``(n,)``; ``M, C`` are ``(n, n)``;
``g`` is ``(n,)``. ``out=`` buffers are filled in place and returned (no allocation per call in
the hot path when given).

Conventions (see docs/reference/units.md): sagittal plane, flexion positive, hip flexion swings the
thigh forward, knee flexion swings the shank backwards relative to the thigh, ``q = 0`` is
upright standing. Both exohil implementations (:class:`~exohil.dynamics.PlanarLegModel`,
:class:`~exohil.dynamics.PinocchioModel`) also provide ``energy(q, qd) -> float`` (J, kinetic +
potential), which is not part of this abstract interface.
"""

from __future__ import annotations

import abc

import numpy as np


class Dynamics(abc.ABC):
    """Joint-space rigid-body model of the legs with the exoskeleton's links.

    Attributes
    ----------
    joints : tuple of str
        Joint names in state order (a subset of :data:`exohil.data.JOINTS`).
    n : int
        Number of joints (degrees of freedom).
    q_min, q_max : array, shape (n,)
        Joint range (rad) over which the bounds ``sigma_1``, ``sigma_2`` hold.
    qd_max : float
        Joint speed (rad/s) up to which ``sigma_1`` holds.
    """

    joints: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: float

    @property
    def n(self) -> int:
        return len(self.joints)

    @abc.abstractmethod
    def M(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Inertia matrix M(q), shape (n, n), symmetric positive definite."""

    @abc.abstractmethod
    def C(self, q: np.ndarray, qd: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Coriolis/centripetal matrix C(q, qd), shape (n, n), with Mdot - 2C skew-symmetric."""

    @abc.abstractmethod
    def g(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Gravity torque g(q), shape (n,)."""

    @property
    @abc.abstractmethod
    def sigma_1(self) -> float:
        """Bound sigma_1 >= ||Mdot(q)|| (spectral norm) over the joint range and ``qd_max``."""

    @property
    @abc.abstractmethod
    def sigma_2(self) -> float:
        """Bound sigma_2 >= ||M(q)|| (spectral norm) over the joint range."""
