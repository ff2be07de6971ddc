"""Joint friction for the simulated plant: the Franka Emika Panda's identified sigmoid model.

Source: C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano, A. De Luca, "Dynamic Identification
of the Franka Emika Panda Robot With Retrieval of Feasible Parameters Using Penalty-Based
Optimization", IEEE Robotics and Automation Letters 4(4), 4147–4154, 2019. The φ values are
those of the paper's published model code, GitHub ``marcocognetti/FrankaEmikaPandaDynModel``:
``matlab/dyn_model_panda/get_FrictionTorque.m`` and
``cpp/panda_dyn_model_example/include/franka_model.h`` (the same digits in both).

In the paper's model ``τ = M(q) q̈ + C(q, q̇) q̇ + g(q) + τ_f(q̇)`` (the code's ``main.m``), so
``τ_f`` is the torque the motors must supply against friction, joint by joint:

    τ_f,i(q̇_i) = φ1_i / (1 + exp(−φ2_i (q̇_i + φ3_i))) − φ1_i / (1 + exp(−φ2_i φ3_i))

and the friction acting on the arm is ``−τ_f``. The logistic function is increasing, so
``τ_f,i`` has the sign of ``q̇_i`` and is zero at rest: the friction only dissipates,
``q̇ᵀ(−τ_f) ≤ 0`` at every velocity. The offset φ3 makes the model asymmetric, not odd
(``τ_f(−v) ≠ −τ_f(v)``): it saturates at ``φ1 (1 − σ(φ2 φ3))`` forward and ``−φ1 σ(φ2 φ3)``
backward (``σ`` the logistic function), a Coulomb-like level, with the viscous-like slope
``φ1 φ2 σ'(φ2 φ3)`` at rest.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

GAZ2019_PHI1 = (0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489)
"""φ1 of joints 1–7, N·m: the sigmoid's height (see the module docstring for the source)."""
GAZ2019_PHI2 = (5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336)
"""φ2 of joints 1–7, s/rad: the sigmoid's steepness."""
GAZ2019_PHI3 = (0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526)
"""φ3 of joints 1–7, rad/s: the sigmoid's velocity offset."""

_EXP_MAX = 700.0
"""Largest exponent evaluated: beyond it exp overflows (the torque is at its level anyway)."""


class JointFriction:
    """The sigmoid joint friction model (module docstring) with one ``(φ1, φ2, φ3)`` per joint.

    ``φ1 ≥ 0`` and ``φ2 ≥ 0`` (finite) keep it dissipative; :meth:`torque` allocates nothing
    when given ``out``.
    """

    def __init__(self, phi1: Sequence[float], phi2: Sequence[float], phi3: Sequence[float], name: str = "") -> None:
        arrays: list[Array] = [np.array(p, dtype=np.float64) for p in (phi1, phi2, phi3)]
        if not all(a.ndim == 1 and a.shape == arrays[0].shape for a in arrays):
            raise ValueError("friction: phi1, phi2, phi3 must be 1-D, one value per joint each")
        for label, a in zip(("phi1", "phi2", "phi3"), arrays):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"friction: {label} must be finite, got {a.tolist()}")
        if np.any(arrays[0] < 0) or np.any(arrays[1] < 0):
            raise ValueError("friction: phi1 and phi2 must be ≥ 0 (a friction that only dissipates)")
        self.phi1, self.phi2, self.phi3 = arrays
        self.name = name
        self.dof = int(self.phi1.size)
        self._at_rest = self.phi1 / (1.0 + np.exp(-self.phi2 * self.phi3))

    def torque(self, dq: npt.ArrayLike, out: Array | None = None) -> Array:
        """``τ_f(q̇)``, N·m: the torque the motors supply against friction at the joint
        velocities ``dq`` (the friction on the arm is its negative)."""
        b = np.empty(self.dof) if out is None else out
        np.add(dq, self.phi3, out=b)
        b *= -self.phi2
        np.minimum(b, _EXP_MAX, out=b)
        np.exp(b, out=b)
        b += 1.0
        np.divide(self.phi1, b, out=b)
        b -= self._at_rest
        return b

    def max_slope(self) -> Array:
        """The steepest ``dτ_f,i/dq̇_i`` of each joint, ``φ1 φ2 / 4``, N·m·s/rad (what decides
        whether evaluating it once per step is stable, see :class:`nsb.sim.Plant`)."""
        return self.phi1 * self.phi2 / 4.0

    def __repr__(self) -> str:
        return f"JointFriction({self.name or 'custom'}, {self.dof} joints)"


PANDA_GAZ2019 = JointFriction(GAZ2019_PHI1, GAZ2019_PHI2, GAZ2019_PHI3, name="gaz2019")
"""The Panda's identified friction (Gaz et al. 2019), joints in the bundled URDF's order."""

FRICTION_MODELS: dict[str, JointFriction] = {"gaz2019": PANDA_GAZ2019}
"""The friction models :class:`nsb.sim.Plant` knows by name."""


def friction_model(friction: JointFriction | str | None, dof: int) -> JointFriction | None:
    """``friction`` as a model for ``dof`` joints: a :class:`JointFriction`, a name of
    :data:`FRICTION_MODELS`, or None (no friction)."""
    if friction is None:
        return None
    if isinstance(friction, str):
        try:
            friction = FRICTION_MODELS[friction]
        except KeyError:
            raise ValueError(f"friction: unknown model {friction!r} (have {', '.join(FRICTION_MODELS)})") from None
    if friction.dof != dof:
        raise ValueError(f"friction: the model has {friction.dof} joints, the plant {dof}")
    return friction
