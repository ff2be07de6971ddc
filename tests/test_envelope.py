"""The safety envelope (``docs/spec/controller.md`` §8).

Oracles: MuJoCo (the plant's joint velocities, positions, TCP path, ``M`` and ``J``, gravity),
the spec's closed forms written here from §8 (not from ``envelope.rs``), the sampled books'
identity checked with MuJoCo's potential (``test_sampled_books.check_sampled``), and the plain
controller (``envelope="off"``) where the envelope must not act.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from test_sampled_books import check_sampled

import nsb
from nsb.experiment_config import Q0
from nsb.sim import (
    Plant,
    holdable_scale,
    limit_figures,
    random_wrench,
    run_pull,
    simulate,
    start_poses,
    unholdable_step,
)

ROBOT = nsb.Robot()
PLANT = Plant()
Q_START = Q0  # the experiment's start

POSES = start_poses(ROBOT, 8, seed=0, q_start=Q_START)
TCP_LIMIT = 1.7  # libfranka's Cartesian limit, the default tcp_speed_limit


def potential(q: np.ndarray) -> np.ndarray:
    """MuJoCo's ``mj_energyPos`` at each ``q`` (the sampled books' oracle)."""
    data = mujoco.MjData(PLANT.model)
    out = np.empty(len(q))
    for k, qk in enumerate(q):
        data.qpos[PLANT.qadr] = qk
        mujoco.mj_kinematics(PLANT.model, data)
        mujoco.mj_comPos(PLANT.model, data)
        mujoco.mj_energyPos(PLANT.model, data)
        out[k] = data.energy[0]
    return out


def pull_run(q0: np.ndarray, wrench: np.ndarray, duration: float, **params: Any) -> tuple[Any, str | None]:
    return run_pull(nsb.Controller(**params), PLANT, wrench, duration=duration, q0=q0)


def check_pull(q0: np.ndarray, wrench: np.ndarray, duration: float, **params: Any) -> bool:
    """The envelope's promise for one pull: up to where the arm could no longer hold the pull
    (then no controller can), every joint within its velocity and position limits, the TCP
    within its speed limit, no refused step; and the sampled books exact over the whole run.
    Returns whether the arm could hold the pull throughout."""
    rec, error = pull_run(q0, wrench, duration, **params)
    until = unholdable_step(PLANT, rec, ROBOT.effort_limits)
    what = f"{params}, q0 {np.round(q0, 3).tolist()}, wrench {np.round(wrench, 2).tolist()}"
    assert error is None or until is not None, f"{what}: {error}"
    fig = limit_figures(ROBOT, rec, until)
    assert fig.velocity_ratio <= 1.0, f"{what}: max |q̇|/v̄ {fig.velocity_ratio:.3f}"
    assert fig.position_margin >= 0.0, f"{what}: past a position limit by {-fig.position_margin:.4f} rad"
    assert fig.tcp_speed <= params.get("tcp_speed_limit", TCP_LIMIT), f"{what}: TCP at {fig.tcp_speed:.3f} m/s"
    if params.get("books", "sampled") == "sampled":
        report = rec.report
        col = {c: i for i, c in enumerate(rec.columns)}
        h, sigma = report[:, col["controller_energy"]], report[:, col["sigma"]]
        check_sampled(rec.q, rec.tau, h, sigma, potential(rec.q), what)
    return until is None


pulls = st.tuples(
    st.integers(0, len(POSES) - 1),
    st.floats(5.0, 100.0),
    st.floats(0.0, 5.0),
    st.integers(0, 2**16),
)


@settings(max_examples=6, deadline=None)
@given(pull=pulls)
def test_pulls_never_drive_the_arm_past_its_limits(pull: tuple[int, float, float, int]) -> None:
    """Pulls of 5–100 N and twists to 5 N·m in random directions, scaled to what the arm can hold at
    the start pose (static torque within 80 % of every effort limit), rising over 0.1 s, 3 s each,
    default parameters, both variants, both books."""
    pose, force, moment, seed = pull
    q0 = POSES[pose]
    wrench = random_wrench(seed, force, moment)
    wrench = wrench * holdable_scale(ROBOT, q0, wrench)
    for variant in nsb.VARIANTS:
        for books in nsb.BOOKS:
            held = check_pull(q0, wrench, 3.0, variant=variant, books=books)
            event("held throughout" if held else "past holding")


@pytest.mark.parametrize("pose", range(len(POSES)))
def test_a_firm_pull_from_every_pose(pose: int) -> None:
    """40 N in the pose's own random direction, from each of the 8 poses (bypass, default books)."""
    q0 = POSES[pose]
    wrench = random_wrench(pose, 40.0)
    check_pull(q0, wrench * holdable_scale(ROBOT, q0, wrench), 3.0)


@pytest.mark.parametrize("force", [5.0, 40.0])
def test_reduced_speed(force: float) -> None:
    """``envelope="reduced"``: the TCP at most ISO 10218-1's 0.25 m/s."""
    q0 = POSES[0]
    wrench = random_wrench(3, force)
    rec, error = pull_run(q0, wrench * holdable_scale(ROBOT, q0, wrench), 2.0, envelope="reduced")
    assert error is None
    assert limit_figures(ROBOT, rec).tcp_speed <= 0.25


def test_without_the_envelope_a_pull_breaks_the_limits() -> None:
    """The same check fails with ``envelope="off"`` (what the envelope is for: the test can fail)."""
    q0 = POSES[0]
    wrench = random_wrench(0, 40.0)
    with pytest.raises(AssertionError):
        check_pull(q0, wrench * holdable_scale(ROBOT, q0, wrench), 3.0, envelope="off", books="paper")


# ---------------------------------------------------------------------------------------------
# The envelope's torque against the spec's closed form (§8.2–8.4), MuJoCo's M and J
# ---------------------------------------------------------------------------------------------


def spec_envelope_torque(q: np.ndarray, dq: np.ndarray, sigma: float, params: dict[str, float]) -> np.ndarray:
    """``τ_env`` of spec §8.2–8.4, from MuJoCo's ``M`` and TCP Jacobian at ``q``."""
    m, d = PLANT.model, mujoco.MjData(PLANT.model)
    d.qpos[PLANT.qadr] = q
    mujoco.mj_forward(m, d)
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, mass)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, PLANT.site_id)
    jac_v, jac_w = jacp[:, PLANT.vadr], jacr[:, PLANT.vadr]
    rho, band_width, empty = params["envelope_onset"], params["position_band"], params["tank_empty_damping"]
    vbar, effort = ROBOT.velocity_limits, ROBOT.effort_limits
    lower, upper = ROBOT.lower_limits, ROBOT.upper_limits

    def phi(u: float) -> float:
        return float(np.clip((u - rho) / (1 - rho), 0.0, 1.0) ** 2)

    spring, allowed = np.zeros(7), vbar.copy()
    for i in range(7):
        b = min(band_width, (upper[i] - lower[i]) / 4)
        to_upper, to_lower = upper[i] - q[i], q[i] - lower[i]
        dist, away = (to_upper, -1.0) if to_upper < to_lower else (to_lower, 1.0)
        if dist < b:
            depth = b - dist
            spring[i] = away * (2 * effort[i] / b * depth if depth <= b else 2 * effort[i])
            if dq[i] * away < 0:
                allowed[i] = vbar[i] * math.sqrt(max(dist, 0.0) / b)
    rise = [0.0 if dq[i] == 0 else (1.0 if allowed[i] == 0 else phi(abs(dq[i]) / allowed[i])) for i in range(7)]
    joint = effort / vbar * np.maximum(rise, empty if sigma == 0 else 0.0)
    v, w = jac_v @ dq, jac_w @ dq
    d_v = 170.0 / params["tcp_speed_limit"] * phi(np.linalg.norm(v) / params["tcp_speed_limit"])
    d_w = 25.0 / params["tcp_angular_speed_limit"] * phi(np.linalg.norm(w) / params["tcp_angular_speed_limit"])
    minv = np.linalg.inv(mass[np.ix_(PLANT.vadr, PLANT.vadr)])
    mob, mob_v, mob_w = np.diag(minv), np.trace(jac_v @ minv @ jac_v.T), np.trace(jac_w @ minv @ jac_w.T)
    per_time = 0.5 / params["dt"]
    joint = np.minimum(joint, per_time / mob)
    d_v, d_w = min(d_v, per_time / mob_v), min(d_w, per_time / mob_w)
    trace = joint @ mob + d_v * mob_v + d_w * mob_w
    scale = min(1.0, per_time / trace) if trace > 0 else 1.0
    damping = -scale * (joint * dq + jac_v.T @ (d_v * v) + jac_w.T @ (d_w * w))
    out: np.ndarray = damping + spring
    return out


@settings(max_examples=60, deadline=None)
@given(
    u=st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7),
    speed=st.lists(st.floats(-1.6, 1.6), min_size=7, max_size=7),
    empty=st.booleans(),
)
def test_envelope_torque_is_the_spec_closed_form(u: list[float], speed: list[float], empty: bool) -> None:
    """One step from a pose anywhere in the range (bands included) and speeds up to 1.6 × the
    limits: ``report.envelope_torque`` equals §8's closed form (MuJoCo's ``M``, ``J``)."""
    q = ROBOT.lower_limits + np.array(u) * (ROBOT.upper_limits - ROBOT.lower_limits)
    dq = np.array(speed) * ROBOT.velocity_limits
    params = {k: float(v) for k, v in nsb.Controller().params.items()
              if k in ("envelope_onset", "position_band", "tank_empty_damping", "tcp_speed_limit",
                       "tcp_angular_speed_limit", "dt")}  # fmt: skip
    controller = nsb.Controller(velocity_limit_factor=2.0, books="paper", tank_initial=1e-9 if empty else 10.0)
    if empty:
        # 1 nJ, drained by a first step at rest pushed with 100 N (P_e = dt|F|²/Λ̄ = 10 W): σ = 0
        # next (at rest, so that no damping credits the tank first).
        controller.step(q, np.zeros(7), wrench=[100.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    controller.step(q, dq)
    report = controller.report
    assert report.sigma == (0.0 if empty else 1.0)
    expected = spec_envelope_torque(q, dq, report.sigma, params)
    scale = max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(report.envelope_torque, expected, rtol=0, atol=1e-9 * scale)
    assert report.power_envelope == pytest.approx(float(dq @ report.envelope_torque), rel=1e-12, abs=1e-12)


def test_held_damping_does_negative_work_over_every_sample() -> None:
    """Spec §8.4: the damping floor alone, held over each 1 ms sample (MuJoCo RK4, no gravity, the
    arm spun up to 1.2–1.5 × its velocity limits): its work ``τ_d,kᵀ(q_{k+1} − q_k)`` is ≤ 0 at
    every step, with the budget binding on the wrist."""
    model = PLANT.model.__copy__()
    model.opt.gravity[:] = 0.0
    plant = Plant.from_model(model, "nsb_tcp")
    rng = np.random.default_rng(5)
    for trial in range(4):
        dq0 = rng.choice([-1, 1], 7) * rng.uniform(1.2, 1.5, 7) * ROBOT.velocity_limits
        plant.reset(POSES[trial], dq0)
        controller = nsb.Controller(velocity_limit_factor=2.0, position_band=0.0)
        works = []
        for _ in range(300):
            q = plant.q.copy()
            controller.step(q, plant.dq)
            damping = controller.report.envelope_torque  # no band: τ_env = τ_d
            plant.step(damping)
            works.append(float(damping @ (plant.q - q)))
        assert max(works) <= 0.0, f"trial {trial}: held work {max(works):e} J"
        assert np.all(np.abs(plant.dq) < ROBOT.velocity_limits), "the floor brakes the arm below its limits"


# ---------------------------------------------------------------------------------------------
# Where the envelope must not act, and its parameters
# ---------------------------------------------------------------------------------------------


def test_the_envelope_is_inert_below_its_onset() -> None:
    """The reference trajectory (bench/trajectory.py's, inside the range, its wrench halved, which
    drives the admittance model below 0.51 m/s): at 0.4 × its pace every joint stays below 30 % of
    its velocity limit, and no part of the envelope acts: every torque
    equals the envelope-off controller's bit for bit. At its own pace the envelope acts from the
    first step (joint 2 at 0.49 × its limit), and the torques differ from there."""
    from test_reference_controller import smooth_trajectory as trajectory  # bench/trajectory.py

    flags = ("admittance_saturated", "joint_velocity_damped", "tcp_speed_damped", "in_position_band",
             "empty_tank_damped")  # fmt: skip
    for variant in nsb.VARIANTS:
        for pace, inert in ((0.4, True), (1.0, False)):
            on, off = nsb.Controller(variant=variant), nsb.Controller(variant=variant, envelope="off")
            for q, dq, wrench in trajectory.smooth(1500, 0.5, pace=pace):
                a, b = on.step(q, dq, wrench), off.step(q, dq, wrench)
                acted = any(getattr(on.report, f) for f in flags)
                assert acted != inert and np.array_equal(a, b) == inert, (variant, pace)
                if not inert:
                    break


def test_envelope_parameters_are_listed_and_checked() -> None:
    params = nsb.Controller().params
    assert params["envelope"] == "robot" and params["books"] == "sampled"
    for name in ("tcp_speed_limit", "tcp_angular_speed_limit", "envelope_onset", "position_band",
                 "tank_empty_damping"):  # fmt: skip
        assert name in params
    assert nsb.ENVELOPES[0] == "robot" and set(nsb.ENVELOPES) == {"robot", "off", "reduced"}
    nsb.Controller(tcp_speed_limit=math.inf, tcp_angular_speed_limit=math.inf)  # no TCP limit
    for name, value in [("tcp_speed_limit", 0.0), ("tcp_speed_limit", -1.0), ("tcp_angular_speed_limit", math.nan),
                        ("envelope_onset", 1.0), ("envelope_onset", 0.0), ("position_band", -0.1),
                        ("position_band", 2.0), ("tank_empty_damping", 1.5), ("envelope", "strict")]:  # fmt: skip
        with pytest.raises(nsb.ParameterError, match=name):
            nsb.Controller(**{name: value})


def test_a_joint_past_its_limit_at_the_start_is_pushed_back() -> None:
    """Joint 4 started 0.05 rad past its upper limit: the band holds ``V_band`` for it in ``H_c(0)``
    (the spec's closed form), and the spring pushes it back inside at the rate limit's pace."""
    q0 = np.array(Q_START)
    q0[3] = ROBOT.upper_limits[3] + 0.05
    controller = nsb.Controller()
    controller.step(q0, np.zeros(7))
    b, effort = 0.2, ROBOT.effort_limits[3]
    assert controller.report.band_potential == pytest.approx(2 * effort * (b + 0.05 - b / 2), rel=1e-12)
    rec = simulate(controller, PLANT, None, duration=1.5, q0=q0, reset_controller=True)
    assert rec.q[-1, 3] < ROBOT.upper_limits[3]
