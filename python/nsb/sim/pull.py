"""A steady pull at the TCP, and what it does to the arm: the safety envelope's test bench.

:class:`SteadyPull` applies a wrench ``[F; m]`` at the TCP (``τ_h = Jᵀ[F; m]``, world axes) that
rises linearly over ``rise`` seconds and then holds: a person who takes the hand and pulls.
:func:`holdable_scale` scales a wrench to what the arm can hold at a pose (its static torque within
a fraction of every effort limit), and :func:`limit_figures` reads a run's
:class:`~nsb.sim.Recording` against the robot's limits (``docs/spec/controller.md`` §8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import mujoco
import numpy as np
import numpy.typing as npt

import nsb
from nsb.sim.loop import Recording, SupportsStep, simulate
from nsb.sim.plant import DivergenceError, Plant

if TYPE_CHECKING:
    from nsb.sim.person import Person

Array = npt.NDArray[np.float64]


class SteadyPull:
    """A wrench at the TCP that rises linearly from 0 over ``rise`` s (from ``t_on``) and then
    holds; duck-types :class:`nsb.sim.Person` for :func:`nsb.sim.simulate`."""

    def __init__(self, wrench: npt.ArrayLike, *, rise: float = 0.1, t_on: float = 0.0) -> None:
        self.target = np.asarray(wrench, dtype=float).reshape(6)
        if not np.all(np.isfinite(self.target)):
            raise ValueError(f"wrench: must be 6 finite numbers, got {wrench!r}")
        if not (math.isfinite(rise) and rise >= 0.0):
            raise ValueError(f"rise: must be finite and ≥ 0, got {rise!r}")
        self.rise, self.t_on = float(rise), float(t_on)
        self.wrench = np.zeros(6)
        self.hand_position = np.full(3, np.nan)

    def start(self, rotation: Array) -> None:
        del rotation

    def act(self, t: float, position: Array, rotation: Array, jacobian: Array, dq: Array, tau_out: Array) -> bool:
        del rotation, dq
        self.hand_position[:] = position
        elapsed = t - self.t_on
        share = 0.0 if elapsed < 0.0 else (1.0 if elapsed >= self.rise else elapsed / self.rise)
        np.multiply(self.target, share, out=self.wrench)
        np.dot(jacobian.T, self.wrench, out=tau_out)
        return share > 0.0


def run_pull(
    controller: SupportsStep, plant: Plant, wrench: npt.ArrayLike, *, duration: float, q0: npt.ArrayLike
) -> tuple[Recording, str | None]:
    """``controller`` against ``plant`` under a :class:`SteadyPull` of ``wrench`` for ``duration``
    s from rest at ``q0``: the recording and ``None``, or, if the run diverged (a refused step),
    the recording up to there and the reason."""
    person = cast("Person", SteadyPull(wrench))  # duck-types it: start, act, wrench, hand_position
    try:
        return simulate(controller, plant, person, duration=duration, q0=q0), None
    except DivergenceError as error:
        assert error.recording is not None
        return error.recording, str(error)


def holdable_scale(robot: nsb.Robot, q: npt.ArrayLike, wrench: npt.ArrayLike, fraction: float = 0.8) -> float:
    """The largest ``c ≤ 1`` for which the arm at ``q`` holds ``c × wrench`` at the TCP still: the
    torque that does, ``g(q) − c Jᵀw``, within ``fraction ×`` every effort limit. 0 where gravity
    alone already needs more."""
    q = np.asarray(q, dtype=float)
    gravity = robot.gravity(q)
    applied = robot.jacobian(q).T @ np.asarray(wrench, dtype=float)
    bound = fraction * robot.effort_limits
    if np.any(np.abs(gravity) > bound):
        return 0.0
    scale = 1.0
    for g, a, b in zip(gravity, applied, bound):
        # |g − c a| ≤ b, with c ≥ 0.
        if a > 0.0:
            scale = min(scale, (g + b) / a)
        elif a < 0.0:
            scale = min(scale, (b - g) / -a)
    return max(scale, 0.0)


def start_poses(robot: nsb.Robot, count: int = 8, seed: int = 0, q_start: npt.ArrayLike | None = None) -> list[Array]:
    """``count`` start poses: ``q_start`` (if given) first, then random poses at least 0.3 rad
    inside every limit with a manipulability ``√det(J Jᵀ)`` of at least 0.05 (seeded)."""
    rng = np.random.default_rng(seed)
    out = [] if q_start is None else [np.asarray(q_start, dtype=float)]
    lower, upper = robot.lower_limits + 0.3, robot.upper_limits - 0.3
    while len(out) < count:
        q = rng.uniform(lower, upper)
        jacobian = robot.jacobian(q)
        if np.sqrt(np.linalg.det(jacobian @ jacobian.T)) >= 0.05:
            out.append(q)
    return out


def random_wrench(seed: int, force: float, moment: float = 0.0) -> Array:
    """A wrench of ``force`` N and ``moment`` N·m, each in a random direction (seeded)."""
    rng = np.random.default_rng(seed)
    f, m = rng.normal(size=3), rng.normal(size=3)
    wrench: Array = np.concatenate([force * f / np.linalg.norm(f), moment * m / np.linalg.norm(m)])
    return wrench


def unholdable_step(plant: Plant, rec: Recording, effort: npt.ArrayLike, every: int = 5) -> int | None:
    """The first recorded step (checked every ``every`` steps) at which the arm could not hold the
    applied wrench still: ``|g(q_k) − J(q_k)ᵀw_k|`` above ``effort`` on some joint, with ``g`` and
    ``J`` from MuJoCo (the plant's model), ``w_k`` the recording's ``wrench_h``. ``None`` if never.
    From there on no controller can keep the arm where it is."""
    model, data = plant.model, mujoco.MjData(plant.model)
    effort = np.asarray(effort, dtype=float)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for k in range(0, len(rec.q), every):
        data.qpos[plant.qadr] = rec.q[k]
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        mujoco.mj_jacSite(model, data, jacp, jacr, plant.site_id)
        jacobian = np.vstack([jacp[:, plant.vadr], jacr[:, plant.vadr]])
        holding = data.qfrc_bias[plant.vadr] - jacobian.T @ rec.wrench_h[k]
        if np.any(np.abs(holding) > effort):
            return k
    return None


@dataclass(frozen=True)
class LimitFigures:
    """What a run did against the limits (spec §8)."""

    velocity_ratio: float
    """``max_k,i |q̇_i| / v̄_i`` (1: at a velocity limit)."""
    tcp_speed: float
    """The TCP's largest linear speed, m/s: the recorded TCP path (MuJoCo's site) differenced."""
    position_margin: float
    """The smallest distance of a joint to a position limit, rad (negative: past it)."""
    kinetic_energy: float
    """The arm's largest kinetic energy ``½q̇ᵀMq̇``, J."""
    tank_emptied: bool
    """The tank was empty (``σ = 0``) at some step."""
    steps: int
    """Steps run."""


def limit_figures(robot: nsb.Robot, rec: Recording, until: int | None = None) -> LimitFigures:
    """Reads ``rec`` (whose report has ``sigma``) against the limits of ``robot``, over its first
    ``until`` steps (default all)."""
    dq, q = rec.dq[:until], rec.q[:until]
    if len(q) == 0:
        return LimitFigures(math.nan, math.nan, math.nan, math.nan, False, 0)
    velocity_ratio = float(np.max(np.abs(dq) / robot.velocity_limits))
    lower, upper = robot.lower_limits, robot.upper_limits
    margin = float(np.min(np.minimum(q - lower, upper - q)))
    speeds = np.linalg.norm(np.diff(rec.tcp[: len(q)], axis=0), axis=1) / rec.dt if len(q) > 1 else np.zeros(1)
    energy = max(0.5 * float(dq[k] @ robot.mass_matrix(q[k]) @ dq[k]) for k in range(0, len(q), 10))
    return LimitFigures(
        velocity_ratio=velocity_ratio,
        tcp_speed=float(np.max(speeds)),
        position_margin=margin,
        kinetic_energy=energy,
        tank_emptied=bool(np.any(rec["sigma"][: len(q)] == 0.0)),
        steps=len(q),
    )
