"""Rust core of nsb (null-space bypass admittance control); import ``nsb`` instead."""

import os
import pathlib
from typing import Final, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "InputError",
    "NsbError",
    "NumericalError",
    "PANDA_TCP",
    "PANDA_URDF",
    "ParameterError",
    "Robot",
    "UrdfError",
    "__version__",
]

__version__: Final[str]
"""Version of the Rust core (and the package)."""

PANDA_TCP: Final[str]
"""TCP frame (link) name of the bundled Panda URDF: ``"panda_hand_tcp"``."""

PANDA_URDF: Final[pathlib.Path]
"""Path of the Panda URDF installed with the package (inside ``nsb/assets``)."""

_Vector = npt.ArrayLike
"""A 1-D sequence or array of 7 real numbers (a joint vector)."""

_F64Array = npt.NDArray[np.float64]

class NsbError(Exception):
    """Base class of every error raised by nsb."""

class UrdfError(NsbError):
    """The URDF could not be read or parsed, or describes a robot nsb cannot control.

    The message names the offending link or joint.
    """

class ParameterError(NsbError, ValueError):
    """A controller parameter is invalid; the message names the parameter."""

class InputError(NsbError, ValueError):
    """An input array has the wrong length or shape, or a non-finite element.

    The message names the argument (and the index of the first non-finite element).
    """

class NumericalError(NsbError, ArithmeticError):
    """A computation overflowed from finite but extreme inputs; no state was changed."""

@final
class Robot:
    """A 7-joint serial arm loaded from a URDF, with its rigid-body dynamics.

    ``Robot()`` loads the bundled Franka Panda (:data:`PANDA_URDF`, TCP ``panda_hand_tcp``).
    Joint-vector arguments are 1-D sequences or arrays of 7 real numbers: a wrong type raises
    ``TypeError``, a wrong length or a NaN/inf raises :class:`InputError`, each naming the
    argument. Results are new C-contiguous float64 arrays. Jacobian rows are ``[v; ω]`` (linear
    first) in world axes at the TCP point.
    """

    def __new__(cls) -> Robot:
        """The Franka Emika Panda bundled with the package."""

    @staticmethod
    def from_urdf(path: str | os.PathLike[str], tcp: str) -> Robot:
        """Loads a robot from a URDF file; ``tcp`` names the TCP link. Raises :class:`UrdfError`."""

    @staticmethod
    def from_urdf_string(urdf: str, tcp: str) -> Robot:
        """Loads a robot from URDF text; ``tcp`` names the TCP link. Raises :class:`UrdfError`."""

    @property
    def name(self) -> str:
        """The URDF robot name."""

    @property
    def dof(self) -> int:
        """Number of joints (always 7)."""

    @property
    def joint_names(self) -> list[str]:
        """The URDF joint names, base to tip."""

    @property
    def tcp(self) -> str:
        """The TCP frame's (link's) name."""

    @property
    def lower_limits(self) -> _F64Array:
        """Lower joint position limits, rad, shape (7,)."""

    @property
    def upper_limits(self) -> _F64Array:
        """Upper joint position limits, rad, shape (7,)."""

    @property
    def effort_limits(self) -> _F64Array:
        """Joint effort (torque) limits, N·m, shape (7,)."""

    @property
    def velocity_limits(self) -> _F64Array:
        """Joint velocity limits, rad/s, shape (7,)."""

    @property
    def total_mass(self) -> float:
        """Total mass of the moving bodies, kg."""

    @property
    def gravity_vector(self) -> _F64Array:
        """Gravity acceleration in the world frame, m/s², shape (3,)."""

    def mass_matrix(self, q: _Vector) -> _F64Array:
        """Joint-space inertia ``M(q)``, shape (7, 7), symmetric positive definite."""

    def coriolis(self, q: _Vector, dq: _Vector) -> _F64Array:
        """Coriolis/centrifugal matrix ``C(q, dq)`` (Christoffel): ``dM/dt = C + Cᵀ``."""

    def gravity(self, q: _Vector) -> _F64Array:
        """Gravity torque ``g(q)``, N·m, shape (7,)."""

    def jacobian(self, q: _Vector) -> _F64Array:
        """TCP Jacobian ``J(q)``, shape (6, 7): ``[v; ω] = J dq`` in world axes."""

    def jacobian_dot(self, q: _Vector, dq: _Vector) -> _F64Array:
        """Time derivative of the TCP Jacobian along ``dq``, shape (6, 7)."""

    def tcp_pose(self, q: _Vector) -> tuple[_F64Array, _F64Array]:
        """TCP ``(position, rotation)`` at ``q``, shapes (3,) and (3, 3), world frame."""

    def rnea(self, q: _Vector, dq: _Vector, ddq: _Vector) -> _F64Array:
        """Inverse dynamics ``τ = M ddq + C dq + g`` (recursive Newton–Euler), shape (7,)."""

    def all_terms(
        self, q: _Vector, dq: _Vector
    ) -> tuple[_F64Array, _F64Array, _F64Array, _F64Array, _F64Array]:
        """``(M, C, g, J, dJ)`` at ``(q, dq)`` in one call (one kinematics pass)."""
