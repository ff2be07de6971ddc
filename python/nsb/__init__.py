"""nsb — null-space bypass: a passive admittance controller for 7-DOF redundant arms.

The controller of Yun et al., *Adaptive Passivation of Admittance Controllers by Bypassing Power
to Null Space on Redundant Manipulators*, implemented in Rust (``nsb-core``) and exposed here.

- :class:`Robot`: a 7-joint arm loaded from a URDF (``Robot()`` is the bundled Franka Panda)
  with its rigid-body dynamics ``M``, ``C``, ``g``, ``J``, ``dJ``, RNEA and TCP pose.
- :class:`Controller`: the bypass controller (or its constant-gain baseline); ``step(q, dq)``
  returns the joint torque and keeps a :class:`Report` of every quantity the spec names.
- :data:`PANDA_URDF`: path of the Panda URDF installed with the package.
- :data:`VARIANTS`: the controller variants' names, from the core (and :data:`VARIANT_LABELS`).
- Errors: every error is an :class:`NsbError`; :class:`UrdfError` for models,
  :class:`ParameterError` and :class:`InputError` (both also ``ValueError``) for parameters and
  arguments, :class:`NumericalError` (also ``ArithmeticError``) for overflow from extreme inputs,
  :class:`LogError` (also ``OSError``) for log files.
- :class:`Logger`: logs every step (state, command, report) to an MCAP file off the calling
  thread (Foxglove-ready); :func:`read_log` reads such a file back into numpy arrays
  (:class:`nsb.log.Log`), also after a crash.
"""

# The extension's public names, listed once: in the extension's `__all__` (and its stubs,
# python/nsb/_nsb.pyi, checked by stubtest); a star import re-exports exactly those.
from nsb._nsb import *  # noqa: F403
from nsb._nsb import __all__ as __all__

# Pure Python (nsb.log, which needs the `mcap` package only when called). Not in __all__, which
# lists exactly the extension's names (tests/test_stubs.py checks the two against each other).
from nsb.log import read_log as read_log
