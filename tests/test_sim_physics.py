"""The co-simulation's physics (nsb.sim): plant, person, path, and the energy balance.

- With no person and only gravity compensation ``τ = g(q)`` (from ``nsb.Robot``), the MuJoCo
  plant compiled from the same URDF stays at rest: nsb's ``g`` matches MuJoCo's to ~1e-12, and
  RK4 holds the state to that level, so over 2 s the drift must stay below 1e-9 rad and
  1e-9 rad/s (observed: ~1e-13).
- The hexagon path closes, has the spec's timing and a continuous minimum-jerk velocity; the
  person's torque is ``Jᵀ[F; m]`` with the spec's spring-damper.
- Over the contact interval of a run with an nsb controller, the closed-loop storage
  ``S = ½ dqᵀ M dq + H_c`` changes by the human's work (passivity with equality while no edge
  rule fires). See :func:`test_storage_changes_by_human_work` for the tolerance and why.
"""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt
import pytest

import nsb
from nsb.sim import TCP_SITE, HexagonPath, Person, Plant, PolylinePath, compile_urdf, simulate

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
Array = npt.NDArray[np.float64]


class GravityCompensation:
    """The simplest controller: ``τ = g(q)`` from nsb's model."""

    def __init__(self, robot: nsb.Robot) -> None:
        self.robot = robot

    def step(self, q: Array, dq: Array, wrench: object = None, out: Array | None = None) -> Array:
        tau = self.robot.gravity(q)
        if out is None:
            return tau
        out[:] = tau
        return out


@pytest.fixture(scope="module")
def robot() -> nsb.Robot:
    return nsb.Robot()


def test_plant_matches_robot(robot: nsb.Robot) -> None:
    plant = Plant()
    assert plant.joint_names == robot.joint_names
    assert plant.dt == 0.001
    assert plant.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert np.all(plant.model.dof_damping == 0) and np.all(plant.model.dof_frictionloss == 0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(robot.lower_limits, robot.upper_limits)
        plant.reset(q)
        p, R = robot.tcp_pose(q)
        np.testing.assert_allclose(plant.tcp_position, p, atol=1e-12)
        np.testing.assert_allclose(plant.tcp_rotation, R, atol=1e-12)
        np.testing.assert_allclose(plant.jacobian, robot.jacobian(q), atol=1e-12)
        np.testing.assert_allclose(plant.mass_matrix(), robot.mass_matrix(q), atol=1e-10)
        np.testing.assert_allclose(plant.data.qfrc_bias, robot.gravity(q), atol=1e-10)


def test_gravity_compensation_holds_rest(robot: nsb.Robot) -> None:
    plant = Plant()
    rec = simulate(GravityCompensation(robot), plant, None, duration=2.0, q0=Q0)
    drift_q = float(np.max(np.abs(np.vstack([rec.q, rec.q_end]) - Q0)))
    drift_dq = float(np.max(np.abs(np.vstack([rec.dq, rec.dq_end]))))
    assert len(rec) == 2000
    assert drift_q < 1e-9, drift_q
    assert drift_dq < 1e-9, drift_dq
    assert plant.limit_steps == 0


def test_step_after_refresh_is_consistent(robot: nsb.Robot) -> None:
    # After a step the plant's pose and Jacobian belong to the new state, not the old one.
    plant = Plant()
    plant.reset(Q0)
    plant.step(robot.gravity(Q0) + 1.0)
    q = plant.q.copy()
    assert np.max(np.abs(q - Q0)) > 1e-8
    np.testing.assert_allclose(plant.tcp_position, robot.tcp_pose(q)[0], atol=1e-12)
    np.testing.assert_allclose(plant.jacobian, robot.jacobian(q), atol=1e-12)


def test_brake_undoes_a_diverged_step(robot: nsb.Robot) -> None:
    """A step MuJoCo flags (here a torque of 1e30 N·m) resets the plant and raises; ``brake(q,
    t)`` puts it back at rest where that step started, with the warnings cleared, so that the
    plant steps on (gravity compensation then holds it there)."""
    from nsb.sim import DivergenceError

    plant = Plant()
    plant.reset(Q0)
    for _ in range(10):
        plant.step(robot.gravity(plant.q) + 0.5)
    q, t = plant.q.copy(), plant.time
    assert np.any(plant.dq)
    with pytest.raises(DivergenceError):
        plant.step(np.full(7, 1e30))
    assert plant.time != t  # MuJoCo's reset
    plant.brake(q, t)
    np.testing.assert_array_equal(plant.q, q)
    assert plant.time == t and not np.any(plant.dq)
    np.testing.assert_allclose(plant.tcp_position, robot.tcp_pose(q)[0], atol=1e-12)
    for _ in range(100):
        plant.step(robot.gravity(plant.q))
    assert np.max(np.abs(plant.q - q)) < 1e-9 and plant.time == pytest.approx(t + 0.1)


def test_hexagon_path() -> None:
    p0 = np.array([0.5, 0.0, 0.4])
    path = HexagonPath(p0)
    assert path.contact_interval == (2.0, 26.0)
    np.testing.assert_allclose(path.vertices[6], p0, atol=1e-12)  # hexagon A closes
    np.testing.assert_allclose(path.vertices[12], p0, atol=1e-12)  # hexagon B closes
    sides = np.linalg.norm(np.diff(path.vertices, axis=0), axis=1)
    np.testing.assert_allclose(sides, 0.10, atol=1e-12)
    assert path.vertices[3, 1] > 0 and path.vertices[9, 1] < 0  # A turns left, B right
    for t, contact in [(0.0, False), (1.999, False), (2.0, True), (25.999, True), (26.0, True),
                       (26.001, False), (30.0, False)]:  # fmt: skip
        assert path(t)[2] == contact, t
    # Vertices at the side boundaries, at rest there; velocity = derivative of position.
    for k in range(13):
        p, dp, _ = path(2.0 + 2.0 * k)
        np.testing.assert_allclose(p, path.vertices[k], atol=1e-12)
        np.testing.assert_allclose(dp, 0.0, atol=1e-12)
    h = 1e-6
    for t in np.linspace(2.01, 25.99, 97):
        dp = path(t)[1].copy()
        fd = (path(t + h)[0].copy() - path(t - h)[0].copy()) / (2 * h)
        np.testing.assert_allclose(dp, fd, atol=1e-7)
    # Peak speed of a minimum-jerk side: 1.875 · L / T.
    speeds = [np.linalg.norm(path(t)[1]) for t in np.arange(2.0, 26.0, 0.001)]
    assert max(speeds) == pytest.approx(1.875 * 0.10 / 2.0, rel=1e-6)


def test_person_wrench(robot: nsb.Robot) -> None:
    q = Q0 + 0.1
    dq = np.linspace(-0.3, 0.3, 7)
    p, R = robot.tcp_pose(q)
    J = robot.jacobian(q)
    p_h, dp_h = p + np.array([0.01, -0.02, 0.005]), np.array([0.05, 0.0, -0.01])
    person = Person(lambda t: (p_h, dp_h, True))
    angle = 0.2
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    E = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K  # Exp(angle·axis)
    person.start(E @ R)  # so that Log(R0 Rᵀ) = angle·axis
    tau = np.zeros(7)
    assert person.act(0.0, p, R, J, dq, tau)
    v = J @ dq
    F = 300 * (p_h - p) + 30 * (dp_h - v[:3])
    m = 5 * angle * axis - 0.5 * v[3:]
    np.testing.assert_allclose(person.wrench, np.concatenate([F, m]), atol=1e-12)
    np.testing.assert_allclose(tau, J.T @ np.concatenate([F, m]), atol=1e-12)
    off = Person(PolylinePath(p, [], t_start=1.0))
    assert not off.act(0.0, p, R, J, dq, tau)
    assert np.all(tau == 0) and np.all(off.wrench == 0)


def test_plant_from_user_model() -> None:
    xml = """<mujoco><option timestep="0.002" integrator="RK4"/><worldbody>
      <body name="a"><joint name="j1" type="hinge" axis="0 0 1"/>
        <inertial pos="0.2 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
        <site name="tip" pos="0.4 0 0"/></body></worldbody></mujoco>"""
    plant = Plant.from_model(mujoco.MjModel.from_xml_string(xml), "tip")
    assert plant.joint_names == ["j1"] and plant.dof == 1 and plant.dt == 0.002
    plant.reset([0.0])
    np.testing.assert_allclose(plant.tcp_position, [0.4, 0, 0], atol=1e-12)
    np.testing.assert_allclose(plant.jacobian[:, 0], [0, 0.4, 0, 0, 0, 1], atol=1e-12)
    plant.step(np.array([1.0]))
    assert plant.dq[0] > 0


def _balance_residual(robot: nsb.Robot, variant: str, dt: float) -> tuple[float, float, float]:
    """Runs the experiment's person against ``variant`` at timestep ``dt`` up to the end of the
    contact (26 s) and returns ``(max |D|, ΔS, W)`` over the contact interval [2, 26] s, with
    ``D(k) = [S(k) − S(a)] − [W(k) − W(a)]``, ``S = ½ dqᵀ M dq + H_c`` and ``W`` the human's
    work (``Σ dqᵀ τ_h dt``, the spec's rectangle rule)."""
    controller = nsb.Controller(robot, variant=variant, dt=dt)
    plant = Plant(timestep=dt)
    p0, _ = robot.tcp_pose(Q0)
    rec = simulate(controller, plant, Person(HexagonPath(p0)), duration=26.0, q0=Q0)
    assert not np.any(rec["tank_full"] + rec["budget_empty"] + rec["beta_capped"] > 0)
    # Report row k holds H_c after step k's books, i.e. at t_{k+1}; pair it with the state at
    # t_{k+1} and with the human's work through step k (work_h[k]).
    q_next = np.vstack([rec.q[1:], rec.q_end])
    dq_next = np.vstack([rec.dq[1:], rec.dq_end])
    a = int(round(2.0 / dt)) - 1  # storage at t = 2 s, when the hand takes hold
    kinetic = np.array([0.5 * v @ robot.mass_matrix(q) @ v for q, v in zip(q_next[a:], dq_next[a:])])
    storage = kinetic + rec["controller_energy"][a:]
    work = rec.work_h[a:]
    residual = (storage - storage[0]) - (work - work[0])
    return float(np.max(np.abs(residual))), float(storage[-1] - storage[0]), float(work[-1] - work[0])


@pytest.mark.parametrize("variant", nsb.VARIANTS)
def test_storage_changes_by_human_work(robot: nsb.Robot, variant: str) -> None:
    """``½ dqᵀ M dq + H_c`` changes by the human's work over the contact interval.

    Both sides are exact in continuous time; the discrete loop makes them differ by a residual
    that is first-order in ``dt``: the torques are held over each step (zero-order hold) while
    RK4 integrates the plant, so the work actually done differs from the rectangle-rule books.
    Decomposed (bypass, 1 ms, over [2, 26] s; ΔS ≈ W ≈ 0.42 J): the held gravity compensation
    ``Σ g(q_k)ᵀΔq_k − ΔV_g`` ≈ +8.4 mJ (most of it), the controller's ``P_out`` rectangle
    ≈ +0.7 mJ, the human's rectangle ≈ +0.8 mJ and the controller's own books ≈ −0.6 mJ:
    9.3 mJ in all, 4.7 mJ at 0.5 ms, 2.3 mJ at 0.25 ms. So the test allows 20 mJ (≈ 5 % of the
    human's work, 2× the observed residual) at 1 ms and checks the first order: halving ``dt``
    halves the residual (ratio 2 ± 0.1), and the Richardson extrapolation ``2 D(dt/2) − D(dt)``
    (the residual as dt → 0) stays below 0.1 mJ (observed ~2e-6 J).
    """
    d1, storage1, work1 = _balance_residual(robot, variant, 0.001)
    assert work1 > 0.1, work1  # the person did work
    assert d1 < 0.02, (d1, storage1, work1)
    if variant != "bypass":
        return  # the convergence check once is enough (it costs a 2× finer run)
    d2, _, _ = _balance_residual(robot, variant, 0.0005)
    assert 1.9 < d1 / d2 < 2.1, (d1, d2)
    assert abs(2 * d2 - d1) < 1e-4, (d1, d2)


def test_meshes_do_not_change_the_simulation(robot: nsb.Robot, tmp_path: Path) -> None:
    # The plant's visual meshes (assets/panda/meshes) are decoration: the same URDF with its
    # <visual> elements cut out, compiled the same way, gives the same run, bit for bit.
    text = Path(nsb.PANDA_URDF).read_text()
    bare_urdf = tmp_path / "panda_bare.urdf"
    bare_urdf.write_text(re.sub(r"<visual>\s*<.*?</visual>", "", text, flags=re.S))
    # Compiled the way Plant() compiles the bundled file (Plant(path, tcp) goes through the
    # joint-locking path, which drops geometry and compiles the base differently).
    bare = Plant.from_model(compile_urdf(bare_urdf, nsb.PANDA_TCP), TCP_SITE)
    visual = Plant()
    assert bare.model.ngeom == 0 and visual.model.ngeom == 20
    p0, _ = robot.tcp_pose(Q0)
    runs = [
        simulate(nsb.Controller(robot), plant, Person(HexagonPath(p0, t_start=0.2)), duration=1.0, q0=Q0)
        for plant in (visual, bare)
    ]
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].report, runs[1].report)
    np.testing.assert_array_equal(runs[0].q_end, runs[1].q_end)
