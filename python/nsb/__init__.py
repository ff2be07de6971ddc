"""nsb — null-space bypass: a passive admittance controller for 7-DOF redundant arms.

The controller of Yun et al., *Adaptive Passivation of Admittance Controllers by Bypassing Power
to Null Space on Redundant Manipulators*, implemented in Rust (``nsb-core``) and exposed here.

- :class:`Robot`: a 7-joint arm loaded from a URDF (``Robot()`` is the bundled Franka Panda)
  with its rigid-body dynamics ``M``, ``C``, ``g``, ``J``, ``dJ``, RNEA and TCP pose.
- :class:`Controller`: the bypass controller (or its constant-gain baseline); ``step(q, dq)``
  returns the joint torque and keeps a :class:`Report` of every quantity the spec names.
- :data:`PANDA_URDF`: path of the Panda URDF installed with the package.
- Errors: every error is an :class:`NsbError`; :class:`UrdfError` for models,
  :class:`ParameterError` and :class:`InputError` (both also ``ValueError``) for parameters and
  arguments, :class:`NumericalError` (also ``ArithmeticError``) for overflow from extreme inputs.
"""

from nsb._nsb import (
    PANDA_TCP,
    PANDA_URDF,
    Controller,
    ControllerState,
    InputError,
    NsbError,
    NumericalError,
    ParameterError,
    Report,
    Robot,
    UrdfError,
    __version__,
)

__all__ = [
    "PANDA_TCP",
    "PANDA_URDF",
    "Controller",
    "ControllerState",
    "InputError",
    "NsbError",
    "NumericalError",
    "ParameterError",
    "Report",
    "Robot",
    "UrdfError",
    "__version__",
]
