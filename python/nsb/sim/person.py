"""The simulated person: a hand that pulls the TCP along a path with a spring-damper.

While the path says the hand is in contact, the person applies at the TCP the wrench
(``experiment.md``)

- ``F = K_h (p_h − p) + D_h (dp_h − dp)`` N (defaults 300 N/m, 30 N·s/m), and
- ``m = K_r Log(R0 Rᵀ) − D_r ω`` N·m (defaults 5 N·m/rad, 0.5 N·m·s/rad; ``R0`` the TCP
  orientation when the person was started),

which reaches the joints as ``τ_h = Jᵀ [F; m]`` (``J`` the plant's own TCP Jacobian). Out of
contact the wrench is zero. The defaults are read from :class:`nsb.experiment.Config`. The
controller never sees ``τ_h``.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import numpy.typing as npt

from nsb.experiment_config import Config
from nsb.sim.path import HandPath

Array = npt.NDArray[np.float64]


class Person:
    """A spring-damper hand on a path; see the module docstring.

    ``path`` is any callable ``t -> (p_h, dp_h, in_contact)`` (e.g. :class:`HexagonPath`).
    Call :meth:`start` with the TCP orientation to hold, then :meth:`act` every step.
    """

    def __init__(
        self,
        path: HandPath,
        *,
        stiffness: float = Config.hand_stiffness,
        damping: float = Config.hand_damping,
        rotational_stiffness: float = Config.hand_rotational_stiffness,
        rotational_damping: float = Config.hand_rotational_damping,
    ) -> None:
        self.path = path
        gains = {
            "stiffness": stiffness,
            "damping": damping,
            "rotational_stiffness": rotational_stiffness,
            "rotational_damping": rotational_damping,
        }
        for name, value in gains.items():
            v = float(value)
            # A NaN hand makes MuJoCo reset the plant silently; a negative one pumps energy in.
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: must be finite and ≥ 0, got {value!r}")
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.rotational_stiffness = float(rotational_stiffness)
        self.rotational_damping = float(rotational_damping)
        self.hold_rotation = np.eye(3)
        self.wrench = np.zeros(6)
        """The last wrench ``[F; m]`` at the TCP, world axes."""
        self.hand_position = np.zeros(3)
        """The last hand target ``p_h``."""
        self.in_contact = False
        self._twist = np.zeros(6)
        self._err = np.zeros(9)
        self._quat = np.zeros(4)
        self._rotvec = np.zeros(3)

    def start(self, rotation: npt.ArrayLike) -> None:
        """Sets ``R0``, the TCP orientation the hand holds."""
        self.hold_rotation = np.array(rotation, dtype=float).reshape(3, 3)

    def act(self, t: float, position: Array, rotation: Array, jacobian: Array, dq: Array, tau_out: Array) -> bool:
        """The person's joint torque at time ``t``, written into ``tau_out``.

        ``position``/``rotation``: the TCP pose; ``jacobian``: the 6×n TCP Jacobian (rows
        ``[v; ω]``, world axes); ``dq``: the joint velocity. Updates :attr:`wrench`,
        :attr:`hand_position`, :attr:`in_contact`; returns ``in_contact``.
        """
        p_h, dp_h, contact = self.path(t)
        self.hand_position[:] = p_h
        self.in_contact = bool(contact)
        w = self.wrench
        if not contact:
            w[:] = 0.0
            tau_out[:] = 0.0
            return False
        twist = np.dot(jacobian, dq, out=self._twist)
        # Log(R0 Rᵀ) through MuJoCo's quaternion routines (robust up to angle π).
        np.dot(self.hold_rotation, rotation.T, out=self._err.reshape(3, 3))
        mujoco.mju_mat2Quat(self._quat, self._err)
        mujoco.mju_quat2Vel(self._rotvec, self._quat, 1.0)
        w[:3] = self.stiffness * (p_h - position) + self.damping * (dp_h - twist[:3])
        w[3:] = self.rotational_stiffness * self._rotvec - self.rotational_damping * twist[3:]
        np.dot(jacobian.T, w, out=tau_out)
        return True
