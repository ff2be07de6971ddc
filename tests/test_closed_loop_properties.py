"""Closed-loop hypothesis properties: ``nsb.Controller`` driving the MuJoCo Panda (``nsb.sim``).

Each example runs both variants for 1–3 s (``dt`` 0.25–4 ms, the plant at the same timestep)
with a simulated person (:class:`nsb.sim.Person` on a random :class:`nsb.sim.PolylinePath`) or a
random wrench applied at the TCP (smooth, steps, impulses, sign flips, or adversarial along the
TCP twist), through :func:`nsb.sim.simulate`. The controller sees only ``(q, dq)`` (its observer
estimates the push).

Properties:

- closed-loop passivity: ``S = ½dqᵀM dq + H_c`` grows by no more than the human's work
  ``W = Σ dq_kᵀτ_h,k dt`` (rectangle rule, as recorded by ``simulate``), up to ``tol(k)`` below,
  and by exactly that (± tol) until an energy-removing edge rule (tank full, β cap) fires;
- the plant-free invariants of ``test_properties.check_invariants`` (bounds on H_c, E_t, w2, β,
  α, σ = 0 ⇒ no force, finite torques within the effort and rate limits, the controller's own
  passivity) along the closed-loop trajectory.

Where the arm comes near a joint limit (MuJoCo's limit constraint does work nobody books), the
balance is checked up to that step only (:func:`free_steps`); the strategies keep that rare.
"""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt
from hypothesis import event, given, settings

import nsb
import strategies as S
from nsb.sim import (
    TCP_SITE,
    DivergenceError,
    Person,
    Plant,
    PolylinePath,
    Recording,
    compile_urdf,
    simulate,
)
from test_properties import Run, check_invariants, epsilons

Array = npt.NDArray[np.float64]
VARIANTS = nsb.VARIANTS  # the core's list
MODEL = compile_urdf()  # the bundled Panda; the timestep is set per example


def plant(dt: float) -> Plant:
    model = MODEL.__copy__()
    model.opt.timestep = dt
    return Plant.from_model(model, TCP_SITE)


def actor(case: S.ClosedCase, dt: float) -> Person | S.AppliedWrench:
    a = case.actor
    if isinstance(a, S.Hand):
        start, _ = S.ROBOT.tcp_pose(case.start)
        path = PolylinePath(start, a.headings, side_length=a.side_length, side_time=a.side_time,
                            t_start=a.t_start)  # fmt: skip
        return Person(path, stiffness=a.stiffness, damping=0.1 * a.stiffness)
    return S.AppliedWrench(a.push, dt, t_off=a.t_off, moment_scale=0.1)


def potential(model: mujoco.MjModel, qs: Array) -> Array:
    """Gravitational potential ``V_g(q)`` of each row of ``qs`` (MuJoCo's ``mj_energyPos``;
    its gradient is nsb's ``g(q)``)."""
    data = mujoco.MjData(model)
    out = np.empty(len(qs))
    for k, q in enumerate(qs):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_energyPos(model, data)
        out[k] = data.energy[0]
    return out


def check_balance(case: S.ClosedCase, variant: str, rec: Recording) -> None:
    """``S(k) − S(0) ≤ W(k) − W(0) + tol(k)`` (and ≥ − tol until an edge rule removes energy).

    Row ``k`` of the report holds ``H_c`` after step ``k``, i.e. at ``t_{k+1}``; it is paired
    with the plant's state at ``t_{k+1}`` and the human's work through step ``k``.

    tol: the loop holds ``u = τ + τ_h`` constant over each step while MuJoCo integrates it
    (RK4, energy error ~1e-13 J here), so the mechanical energy changes by exactly
    ``uᵀΔq − ΔV_g`` with ``Δq = q_{j+1} − q_j``, whereas the books count ``(τ − g_j)ᵀdq_j dt``
    (controller) and ``τ_hᵀdq_j dt`` (human). Hence per step
    ``ΔS_j − ΔW_j = (τ + τ_h − g_j)ᵀ(Δq − dt dq_j) + (g_jᵀΔq − ΔV_g) + [ΔH_c + P_out dt]``;
    the first two terms are the zero-order hold's, each O(dt²) (``Δq − dt dq = ½ddq dt² + …``,
    ``g_jᵀΔq − ΔV_g = −½Δqᵀ(∂g/∂q)Δq + …``), the bracket is the controller's own books, bounded
    above by the plant-free ``tol⁺`` and below by ``tol⁻`` (``test_properties``). So
    ``tol⁺(k) = Σ_{j=1..k} (|hold terms| + ε⁺_j)`` (``tol⁻`` with ``ε⁻_j``): O(dt) over a run of
    fixed duration. Plus 1e-9 of the energies moved, for rounding, and 1e-10 J per step for the
    plant's integration.
    (For scale: the 24 s hexagon experiment at 1 ms has a residual of ~9 mJ, test_sim_physics.)
    """
    n = free_steps(rec)
    tolerance, tol_down, residual, work = (a[:n] for a in balance(case, variant, rec))
    storage_change = residual + work
    if np.any(residual > tolerance):
        k = int(np.flatnonzero(residual > tolerance)[0])
        raise AssertionError(
            f"{variant}, step {k} of {len(rec)}: ΔS − W = {residual[k]:e} J > tol {tolerance[k]:e}"
            f" (ΔS = {storage_change[k]:e}, W = {work[k]:e})"
        )
    removed = np.logical_or.accumulate((rec["tank_full"][:n] != 0) | (rec["beta_capped"][:n] != 0))
    bad = ~removed & (residual < -tol_down)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise AssertionError(
            f"{variant}, step {k}: the loop lost {-residual[k]:e} J with no edge rule removing "
            f"energy (tol {tol_down[k]:e})"
        )


def free_steps(rec: Recording) -> int:
    """The number of steps before the arm may touch a joint limit.

    MuJoCo's limit constraint (margin 0) acts on any RK4 stage of a step whose state is past a
    limit, and does work the books cannot see. The stages of step ``k`` lie within about
    ``|q_{k+1} − q_k|`` of ``q_k``, so step ``k`` counts as free while every joint is more than
    twice that inside its range; the balance is checked over the steps before the first one
    that is not (the controller's own invariants, which hold for any ``(q, dq)``, over all).
    """
    q_next = np.vstack([rec.q[1:], rec.q_end])
    reach = 2.0 * np.abs(q_next - rec.q)
    near = np.any((rec.q - reach <= S.LOWER) | (rec.q + reach >= S.UPPER), axis=1)
    n = int(np.argmax(near)) if near.any() else len(rec)
    if n == len(rec):
        assert rec.meta["limit_steps"] == 0, "MuJoCo saw a joint limit that free_steps missed"
    return n


def balance(case: S.ClosedCase, variant: str, rec: Recording) -> tuple[Array, Array, Array, Array]:
    """``(tol⁺(k), tol⁻(k), [S(k) − S(0)] − [W(k) − W(0)], W(k) − W(0))``, see
    :func:`check_balance`."""
    p = case.params
    dt = rec.dt
    robot = S.ROBOT
    q_next = np.vstack([rec.q[1:], rec.q_end])
    dq_next = np.vstack([rec.dq[1:], rec.dq_end])
    kinetic = np.array([0.5 * v @ robot.mass_matrix(q) @ v for q, v in zip(q_next, dq_next)])
    h = rec["controller_energy"]
    storage = kinetic + h
    work = rec.work_h
    residual = (storage - storage[0]) - (work - work[0])

    # Zero-order-hold terms of steps j = 1..n−1 (the step from t_j to t_{j+1}).
    g = np.array([robot.gravity(q) for q in rec.q])
    v = potential(MODEL, np.vstack([rec.q, rec.q_end]))
    dq_step = q_next - rec.q
    hold = np.abs(np.einsum("ki,ki->k", rec.tau + rec.tau_h - g, dq_step - dt * rec.dq))
    hold += np.abs(np.einsum("ki,ki->k", g, dq_step) - np.diff(v))
    # The controller's books: tol⁺ / tol⁻ of test_properties.check_invariants.
    tol_up, tol_down = epsilons(variant, p, rec.report, rec.dq)
    held = np.concatenate([[0.0], np.cumsum(hold[1:])])
    tolerance = held + tol_down
    moved = np.cumsum(dt * (np.abs(rec["power_out"]) + np.abs(rec.power_h)))
    rounding = 1e-9 * (1 + np.abs(storage[0]) + np.maximum.accumulate(np.abs(storage)) + moved
                       + tolerance)  # fmt: skip
    # MuJoCo's RK4 and the ~1e-12 mismatch of its M, g with nsb's: ΔT + ΔV_g − uᵀΔq was
    # observed ≤ 7e-12 J per step (4 ms); allowed 1e-10 J per step.
    plant = 1e-10 * np.arange(len(rec))
    return held + tol_up + rounding + plant, held + tol_down + rounding + plant, residual, work - work[0]


def simulate_case(case: S.ClosedCase, variant: str) -> tuple[Recording, Plant]:
    """The run of ``case``; if it diverged, the run up to the divergence (``meta["diverged"]``).

    Some drawn loops are unstable as sampled systems: e.g. a torque rate limit of 100 N·m/s
    with a null-space damping of 10 N·m·s/rad at 1 ms sets the wrist into a growing oscillation
    until the plant passes 10× its velocity limit. Passivity does not promise stability, and
    the zero-order-hold work that drives it is what the tolerance charges; so the books are
    checked over the steps before the divergence."""
    dt = case.params["dt"]
    # The paper's books, whose balance this is (the sampled books': tests/test_sampled_books.py).
    c = nsb.Controller(**{"variant": variant, "books": "paper", **case.params})
    p = plant(dt)
    try:
        rec = simulate(c, p, actor(case, dt), duration=case.duration, q0=case.start)
        rec.meta["diverged"] = False
    except DivergenceError as e:
        assert e.recording is not None
        rec = e.recording
        rec.meta["diverged"] = True
    return rec, p


@settings(max_examples=S.examples("closed_loop"))
@given(case=S.closed_cases())
def test_closed_loop_storage_grows_by_at_most_the_human_work(case: S.ClosedCase) -> None:
    for variant in VARIANTS:
        rec, _ = simulate_case(case, variant)
        event(f"{variant}: {'off the limits' if free_steps(rec) == len(rec) else 'touched a limit'}")
        event(f"{variant}: {'diverged' if rec.meta['diverged'] else 'stable'}")
        check_balance(case, variant, rec)
        # The plant-free invariants hold along the closed-loop trajectory too (the tolerance
        # there is built from the report's own deltas, so it does not need q_{k+1} = q_k + dt dq_k).
        run = Run(len(rec))
        run.q[:], run.dq[:], run.rows[:] = rec.q, rec.dq, rec.report
        check_invariants(S.Case(case.params, case.start, S.Motion("still"), S.Push("observed"),
                                len(rec)), variant, run)  # fmt: skip


def test_regression_rate_limited_wrist_diverges() -> None:
    """Found by the property in CI: a 100 N·m/s torque rate limit against a null-space damping
    of 10 N·m·s/rad at 1 ms is an unstable sampled loop (the wrist, M₇₇ ≈ 0.007 kg·m², winds
    up to 10× its velocity limit at t ≈ 0.93 s; at 1000 N·m/s it stays under 0.3 rad/s). The
    DivergenceError carries the run, and the books hold over it. That is the controller of spec
    §4 alone (``envelope="off"``, the paper's books); with the safety envelope (spec §8) the same
    loop does not diverge, though at a tenth of the Panda's torque rate the damping floor cannot
    rise fast enough to hold the wrist within its limit (2.02× it, measured)."""
    params = {
        "virtual_mass": 1.0, "virtual_damping": 1.0, "observer_gain": 1.0,
        "task_velocity_gain": 1.0, "task_position_gain": (1.0,) * 6, "nullspace_stiffness": 1.0,
        "nullspace_damping": 10.0, "tank_max": 1.0, "tank_initial": 1.0, "beta_max": 1.0,
        "dt": 0.001, "torque_rate_max": 100.0, "envelope": "off", "books": "paper",
    }  # fmt: skip
    start = S.LOWER + np.asarray((0.5, 0.625, 0.5, 0.5, 0.25, 0.5, 0.5)) * (S.UPPER - S.LOWER)
    case = S.ClosedCase(params, start, S.Shove(S.Push("smooth", 1.0, seed=0), 1.0), 1.0)
    rec, _ = simulate_case(case, "constant")
    assert rec.meta["diverged"]
    assert 900 < len(rec) < 1000
    assert np.abs(rec.dq_end).max() > 26.0  # what the controller refused
    check_balance(case, "constant", rec)
    enveloped = S.ClosedCase({**params, "envelope": "robot"}, start, case.actor, 1.0)
    rec, _ = simulate_case(enveloped, "constant")
    assert not rec.meta["diverged"]
    assert np.max(np.abs(rec.dq) / S.ROBOT.velocity_limits) < 2.5
