"""The simulated plant's joint friction (nsb.sim.friction): the Panda's identified sigmoid model.

The oracle is this file's own copy of the published φ table, evaluated in closed form with
``math.exp`` (no numpy, no nsb). Source: C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano,
A. De Luca, "Dynamic Identification of the Franka Emika Panda Robot With Retrieval of Feasible
Parameters Using Penalty-Based Optimization", IEEE RA-L 4(4), 2019; the values as published in
the paper's code, GitHub marcocognetti/FrankaEmikaPandaDynModel,
matlab/dyn_model_panda/get_FrictionTorque.m (``fp`` rows 1, 3, 4 = φ1, φ3, φ2), where the model
is ``τ = M q̈ + c + g + τ_f`` (its main.m): the friction on the arm is ``−τ_f``.

- The model's torque equals the closed form at chosen velocities, joint by joint, and the
  plant applies exactly that (``qfrc_applied`` = commanded − τ_f).
- Zero at rest; ``τ_f,i`` has the sign of ``q̇_i`` at every velocity, so ``q̇ᵀ(−τ_f) ≤ 0``
  exactly (dissipative: the φ3 offset does not break this, the logistic is increasing), but it
  is not odd (φ3 makes forward and backward levels differ).
- In MuJoCo, a free swing (no commanded torque) with friction loses mechanical energy (MuJoCo's
  own potential + kinetic energy) at the rate ``−q̇ᵀτ_f`` of the oracle; the same swing without
  friction keeps its energy, and the friction slows it.
- Off by default in the plant and the experiment; on by default in ``nsb guide``.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import nsb
from nsb import guide, sim
from nsb.experiment_config import Config

PHI1 = [0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489]
PHI2 = [5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336]
PHI3 = [0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526]


def oracle(dq: list[float]) -> list[float]:
    """τ_f of Gaz et al. 2019 in closed form, joint by joint."""
    return [a / (1 + math.exp(-k * (v + s))) - a / (1 + math.exp(-k * s)) for v, a, k, s in zip(dq, PHI1, PHI2, PHI3)]


VELOCITIES = [-3.0, -0.8, -0.1, -0.01, -1e-4, 1e-4, 0.01, 0.1, 0.8, 3.0]


@pytest.mark.parametrize("speed", VELOCITIES)
def test_torque_is_the_closed_form(speed: float) -> None:
    dq = [speed * (1 + 0.1 * i) for i in range(7)]  # a different velocity on each joint
    np.testing.assert_allclose(sim.PANDA_GAZ2019.torque(dq), oracle(dq), rtol=1e-12, atol=1e-15)


def test_the_plant_applies_minus_the_friction() -> None:
    plant = sim.Plant(friction="gaz2019")
    dq = [0.3, -0.2, 0.1, -0.05, 0.4, -0.6, 0.02]
    plant.reset(Config.q0, dq)
    tau = np.linspace(-1.0, 1.0, 7)
    plant.step(tau)
    np.testing.assert_allclose(plant.friction_torque, oracle(dq), rtol=1e-12)
    np.testing.assert_allclose(plant.data.qfrc_applied, tau - np.array(oracle(dq)), rtol=1e-12, atol=1e-15)


def test_zero_at_rest_dissipative_not_odd() -> None:
    model = sim.PANDA_GAZ2019
    assert np.all(model.torque(np.zeros(7)) == 0.0)
    # Dense velocities through zero and through each −φ3 (where the sigmoid is centred).
    speeds = np.concatenate([np.linspace(-5, 5, 2001), np.geomspace(1e-9, 0.2, 200), -np.geomspace(1e-9, 0.2, 200)])
    for v in speeds:
        tau = model.torque(np.full(7, v))
        assert np.all(np.sign(tau) == np.sign(v)), (v, tau)
        assert v * tau.sum() >= 0.0  # q̇ᵀ(−τ_f) ≤ 0
    forward, backward = model.torque(np.full(7, 2.0)), model.torque(np.full(7, -2.0))
    assert np.all(np.abs(forward + backward) > 0.01), forward + backward  # asymmetric levels
    # Saturation levels: φ1 (1 − σ(φ2 φ3)) forward, −φ1 σ(φ2 φ3) backward.
    high = model.torque(np.full(7, 50.0))
    np.testing.assert_allclose(high, [a - a / (1 + math.exp(-k * s)) for a, k, s in zip(PHI1, PHI2, PHI3)], rtol=1e-9)


PUSH = [0.5, -0.4, 0.6, 0.5, -0.8, 0.7, 1.0]
"""The swing's initial joint velocities, rad/s."""

SWINGS = {
    # Falling from the experiment's q0 (the plant's fast path), before a joint reaches its limit.
    "gravity": (lambda friction: sim.Plant(friction=friction), Config.q0, 0.3),
    # Coasting without gravity from mid-range (the plant's general path: a URDF and options).
    "weightless": (
        lambda friction: sim.Plant(nsb.PANDA_URDF, nsb.PANDA_TCP, gravity=(0.0, 0.0, 0.0), friction=friction),
        None,
        1.0,
    ),
}


def _swing(kind: str, friction: str | None) -> tuple[np.ndarray, np.ndarray, int]:
    """A free swing (no commanded torque): the energy (MuJoCo's potential + kinetic) after each
    step, the oracle's energy loss of each step, and the limit steps."""
    make, q0, seconds = SWINGS[kind]
    plant = make(friction)
    model, data = plant.model, plant.data
    model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    robot = nsb.Robot()
    plant.reset(0.5 * (robot.lower_limits + robot.upper_limits) if q0 is None else q0, PUSH)
    energy = [float(data.energy.sum())]
    loss = []
    zero = np.zeros(7)
    for _ in range(int(round(seconds / plant.dt))):
        dq0 = plant.dq.copy()
        plant.step(zero)
        mujoco.mj_forward(model, data)  # energy at the new state
        energy.append(float(data.energy.sum()))
        # The friction is held over the step (evaluated at its start): work = ∫ q̇ᵀ(−τ_f) dt,
        # q̇ by the trapezoid rule.
        tau_f = np.array(oracle(list(dq0))) if friction else zero
        loss.append(-plant.dt * float(0.5 * (dq0 + plant.dq) @ tau_f))
    return np.array(energy), np.array(loss), plant.limit_steps


@pytest.mark.parametrize("kind", SWINGS)
def test_free_swing_loses_energy_at_the_friction_rate(kind: str) -> None:
    energy, loss, limits = _swing(kind, "gaz2019")
    assert limits == 0  # no joint-limit constraint takes energy too
    lost = energy[-1] - energy[0]
    predicted = loss.sum()
    assert predicted < -0.3, predicted  # friction took a sizeable share (measured -1.07 J, -0.68 J)
    assert abs(lost - predicted) < 1e-4 * abs(predicted), (lost, predicted)  # measured 1e-6, 2e-7
    # Step by step as well: each step's change is its friction work.
    per_step = np.diff(energy)
    assert np.max(np.abs(per_step - loss)) < 1e-4 * np.max(np.abs(loss)), np.max(np.abs(per_step - loss))
    # Without friction the same swing keeps its energy (RK4 drift only).
    still, no_loss, _ = _swing(kind, None)
    assert np.all(no_loss == 0.0)
    assert abs(still[-1] - still[0]) < 1e-3 * abs(predicted), still[-1] - still[0]


def test_one_evaluation_per_step_is_stable() -> None:
    """The explicit hold is stable if dt × (steepest slope) / (joint inertia) stays below 2; the
    margin is checked over the configurations of a swing (the plant's own mass matrix)."""
    plant = sim.Plant()
    slopes = np.array([a * k / 4 for a, k in zip(PHI1, PHI2)])
    np.testing.assert_allclose(sim.PANDA_GAZ2019.max_slope(), slopes, rtol=1e-12)
    worst = 0.0
    for q in (Config.q0, np.zeros(7), [0.5, -1.0, 0.5, -2.0, 1.0, 1.0, 0.0]):
        plant.reset(q)
        worst = max(worst, float(np.max(plant.dt * slopes / np.diag(plant.mass_matrix()))))
    assert worst < 0.5, worst  # measured 0.22: joint 7 (the hand, 0.0067 kg·m²)


def test_friction_off_by_default_on_in_the_guide() -> None:
    assert sim.Plant().friction is None
    assert Config().plant(0.001).friction is None  # the paper's experiment is unchanged
    session = guide.Session("bypass")
    assert session.plant.friction is sim.PANDA_GAZ2019
    assert guide.Session("bypass", friction=None).plant.friction is None
    with pytest.raises(ValueError, match="friction: unknown model 'bogus'"):
        sim.Plant(friction="bogus")
    with pytest.raises(ValueError, match="friction: the model has 3 joints, the plant 7"):
        sim.Plant(friction=sim.JointFriction([1.0] * 3, [1.0] * 3, [0.0] * 3))
    with pytest.raises(ValueError, match="phi1 and phi2 must be ≥ 0"):
        sim.JointFriction([-1.0], [1.0], [0.0])
    with pytest.raises(ValueError, match="phi3 must be finite"):
        sim.JointFriction([1.0], [1.0], [math.nan])
    assert nsb.Robot().joint_names == sim.Plant().joint_names  # φ_i belongs to panda_joint{i+1}
