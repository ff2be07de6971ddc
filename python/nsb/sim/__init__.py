"""MuJoCo co-simulation of an nsb controller with a simulated person (``experiment.md``).

Three reusable pieces and a loop:

- :class:`Plant`: the robot in MuJoCo, compiled from the controller's URDF (default the
  bundled Panda; RK4, 1 ms, fusestatic off, a TCP site), or any MuJoCo model with a TCP site;
  torque input through ``qfrc_applied``; optionally the Panda's identified joint friction
  (``Plant(friction="gaz2019")``, :mod:`nsb.sim.friction`: :class:`JointFriction`).
- :class:`Person`: a spring-damper hand on a path, acting at the TCP as ``τ_h = Jᵀ[F; m]``.
- a path: any callable ``t -> (p_h, dp_h, in_contact)``; :class:`HexagonPath` is the paper's.
- :class:`SteadyPull`: a wrench at the TCP that rises and holds (:func:`holdable_scale`,
  :func:`limit_figures`: the safety envelope's test bench).
- :func:`simulate`: runs a controller against them and returns a :class:`Recording` of every
  step (the controller's full report, the person's wrench, torque, power and work, q, dq, the
  TCP and hand paths).

Needs the ``sim`` extra (``mujoco``).
"""

from nsb.sim.friction import FRICTION_MODELS, PANDA_GAZ2019, JointFriction
from nsb.sim.loop import Recording, simulate
from nsb.sim.path import HEXAGON_A, HEXAGON_B, HandPath, HexagonPath, PolylinePath, min_jerk
from nsb.sim.person import Person
from nsb.sim.plant import TCP_SITE, DivergenceError, Plant, compile_urdf
from nsb.sim.pull import (
    LimitFigures,
    SteadyPull,
    holdable_scale,
    limit_figures,
    random_wrench,
    run_pull,
    start_poses,
    unholdable_step,
)

__all__ = [
    "DivergenceError",
    "FRICTION_MODELS",
    "HEXAGON_A",
    "HEXAGON_B",
    "TCP_SITE",
    "HandPath",
    "JointFriction",
    "PANDA_GAZ2019",
    "HexagonPath",
    "LimitFigures",
    "Person",
    "Plant",
    "PolylinePath",
    "Recording",
    "SteadyPull",
    "compile_urdf",
    "holdable_scale",
    "limit_figures",
    "min_jerk",
    "random_wrench",
    "run_pull",
    "simulate",
    "start_poses",
    "unholdable_step",
]
