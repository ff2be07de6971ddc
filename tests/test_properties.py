"""Plant-free hypothesis properties of ``nsb.Controller`` (spec §4, §5, §7), through the wheel.

The joint trajectory is prescribed (``q_{k+1} = q_k + dt·dq_k``, smooth or jerky), the human
wrench is measured (``Controller.step(q, dq, wrench)``) or, for the ``observed`` push, estimated
by the momentum observer. Both variants run on the same inputs in every example. This mirrors
``crates/nsb-core/tests/properties.rs`` (same strategies, same tolerance derivation) but goes
through the Python binding, i.e. through what users call.

| property | test |
|---|---|
| passivity ``H_c(k) + Σ_{j=1..k} P_out(j) dt ≤ H_c(0) + tol⁺(k)``, and ``≥ H_c(0) − tol⁻(k)`` until an energy-removing rule fires | ``test_invariants_along_any_input_sequence`` |
| ``H_c ≥ −(one step's draw)``, ``σ = 0 ⇒ P_a = P_n = P_e = 0``, ``E_t ≤ E_t,max``, ``w2 ≥ 0``, ``β ∈ [0, β_max]`` (bypass; 1 for constant), ``α ∈ [0, 1]``, torques finite, within effort and rate limits | same |
| determinism: same inputs → bit-identical torques and reports; ``state()``/``restore()`` replays exactly | ``test_replay_is_bit_identical`` |

Examples per run: see ``strategies.EXAMPLES`` (``NSB_HYPOTHESIS_PROFILE``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from hypothesis import given, settings
from hypothesis import strategies as st

import nsb
import strategies as S

Array = npt.NDArray[np.float64]
VARIANTS = nsb.VARIANTS  # the core's list
COLUMNS = nsb.Report.COLUMNS
COL = {name: i for i, name in enumerate(COLUMNS)}


def vec(name: str) -> list[int]:
    """Column indices of a vector report field."""
    return [i for i, c in enumerate(COLUMNS) if c.startswith(name + "[")]


TORQUE, VD, POSE_ERR, TWIST_ERR, JOINT_ERR = (
    vec(n) for n in ("torque", "desired_twist", "pose_error", "twist_error", "joint_error")
)


class Run:
    """The inputs and the report rows of one run (row ``k`` = report of step ``k``)."""

    def __init__(self, steps: int) -> None:
        self.q = np.empty((steps, 7))
        self.dq = np.empty((steps, 7))
        self.wrench: list[Array | None] = []
        self.rows = np.empty((steps, len(COLUMNS)))

    def col(self, name: str) -> Array:
        return self.rows[:, COL[name]]

    @property
    def inputs(self) -> list[tuple[Array, Array, Array | None]]:
        return list(zip(self.q, self.dq, self.wrench))


def controller(case: S.Case, variant: str) -> nsb.Controller:
    """The case's controller with the paper's books, whose invariants these are (the sampled
    books': tests/test_sampled_books.py); the safety envelope on, as by default."""
    return nsb.Controller(**{"variant": variant, "books": "paper", **case.params})


def run(case: S.Case, variant: str) -> Run:
    """Runs ``case`` for ``variant``, generating the (feedback-dependent) inputs as it goes."""
    c = controller(case, variant)
    dt = c.dt
    joints = S.JointInputs(case.motion, case.start, dt)
    source = S.WrenchSource(case.push)
    out = Run(case.steps)
    v_d = np.zeros(6)
    for k in range(case.steps):
        q, dq = joints.next(k)
        w = source.next(k, k * dt, v_d)
        w = None if w is None else w.copy()
        c.step(q, dq, wrench=w)  # moderate finite inputs must step: an exception is a failure
        c.report_row(out=out.rows[k])
        v_d = out.rows[k, VD]
        out.q[k], out.dq[k] = q, dq
        out.wrench.append(w)
    return out


def quad(gain: Array, a: Array, b: Array) -> Array:
    """Row-wise ``aᵀ diag(gain) b``."""
    return np.einsum("i,ki,ki->k", gain, a, b)


def diag(value: Any, n: int) -> Array:
    return np.broadcast_to(np.asarray(value, dtype=float), (n,))


def epsilons(variant: str, p: dict[str, Any], rows: Array, dq: Array) -> tuple[Array, Array]:
    """``(tol⁺(k), tol⁻(k))``, the cumulative book residual bounds of
    :func:`check_invariants` from report rows ``rows`` and joint velocities ``dq``."""
    dt = p["dt"]
    mass, damping = diag(p["virtual_mass"], 6), diag(p["virtual_damping"], 6)
    k_ai, k_np = diag(p["task_position_gain"], 6), diag(p["nullspace_stiffness"], 7)
    vd, pose, twist, jerr = (rows[:, i] for i in (VD, POSE_ERR, TWIST_ERR, JOINT_ERR))
    dv, dx = np.diff(vd, axis=0), np.diff(pose, axis=0)
    indefinite = dt * np.abs(quad(damping, dv, vd[1:]))
    indefinite += np.abs(quad(k_ai, pose[1:], dx - twist[1:] * dt))
    losses = 0.5 * quad(mass, dv, dv) + 0.5 * quad(k_ai, dx, dx)
    if variant == "constant":
        dqbar = np.diff(jerr, axis=0)
        indefinite += np.abs(quad(k_np, jerr[1:], dqbar + dq[1:] * dt))
        losses += 0.5 * quad(k_np, dqbar, dqbar)
    up = np.concatenate([[0.0], np.cumsum(indefinite)])
    return up, up + np.concatenate([[0.0], np.cumsum(losses)])


def check_invariants(case: S.Case, variant: str, r: Run) -> None:
    """Asserts every invariant of spec §4, §5, §7 along one run (see the module docstring)."""
    p = case.params
    dt = p["dt"]
    n = case.steps
    effort = S.ROBOT.effort_limits
    max_step = p["torque_rate_max"] * dt
    tau = r.rows[:, TORQUE]

    def fail(k: int, what: str) -> None:
        raise AssertionError(f"{variant}, step {k} of {n}: {what}")

    def first(mask: Array) -> int:
        return int(np.flatnonzero(mask)[0])

    # Torques: finite, within the effort limits exactly (the effort clip is the last operation),
    # within the rate limit of the previous torque (τ_prev of step 0 is g(q_0), spec §3), with a
    # 1e-9 relative slack for the rounding of τ_prev ± τ_rate_max·dt.
    bad = ~np.isfinite(tau) | (np.abs(tau) > effort)
    if bad.any():
        k = first(bad.any(axis=1))
        fail(k, f"τ = {tau[k]} outside ±{effort}")
    previous = np.vstack([S.ROBOT.gravity(r.q[0]), tau[:-1]])
    change = np.abs(tau - previous)
    bad = change > max_step * (1 + 1e-9) + 1e-9 * np.abs(previous)
    if bad.any():
        k = first(bad.any(axis=1))
        fail(k, f"|Δτ| = {change[k]} > τ_rate_max·dt = {max_step}")

    # Coefficients and books.
    alpha, beta = r.col("alpha"), r.col("beta")
    if not np.all((alpha >= 0) & (alpha <= 1)):
        k = first(~((alpha >= 0) & (alpha <= 1)))
        fail(k, f"α = {alpha[k]}")
    if variant == "bypass":
        ok = (beta >= 0) & (beta <= p["beta_max"])
    else:  # the baseline has β = 1 by definition (spec §4.6); β_max does not apply
        ok = beta == 1.0
    if not ok.all():
        k = first(~ok)
        fail(k, f"β = {beta[k]} (β_max = {p['beta_max']})")
    tank, budget = r.col("tank_energy"), r.col("budget")
    if np.any(tank > p["tank_max"]):  # charges are clipped to the room left: exact
        k = first(tank > p["tank_max"])
        fail(k, f"E_t = {tank[k]!r} > E_t,max = {p['tank_max']!r}")
    if not np.all(budget >= 0):
        fail(first(~(budget >= 0)), "w2 < 0")
    pa, pn, pe = r.col("power_task"), r.col("power_nullspace"), r.col("power_external")
    empty = r.col("tank_empty") != 0
    bad = empty & ((r.col("sigma") != 0) | (pa != 0) | (pn != 0) | (pe != 0))
    if bad.any():
        k = first(bad)
        fail(k, f"tank empty but σ = {r.col('sigma')[k]}, P_a = {pa[k]}, P_n = {pn[k]}, P_e = {pe[k]}")

    # Energy: H_c(k) + Σ_{j=1..k} P_out(j) dt vs H_c(0) (report 0 holds H_c after step 0).
    h = r.col("controller_energy")
    p_out, p_clip = r.col("power_out"), r.col("power_clipping")
    h0 = h[0]
    work = np.concatenate([[0.0], np.cumsum(p_out[1:] * dt)])

    # tol(k) = Σ_{j=1..k} ε_j, the magnitudes of the books' rectangle-rule residuals, O(dt²) per
    # step on smooth motion: derived once, in docs/testing.md ("The tolerance tol(k)", and tol⁺ /
    # tol⁻ in its Python section); crates/nsb-core/tests/properties.rs uses the same derivation.
    # Here the quadratic terms −½ΔᵀKΔ, which can only lower H_c, are left out of the passivity
    # (upper) bound tol⁺ and kept in the lossless (lower) one, tol⁻.
    tol_up, tol_down = epsilons(variant, p, r.rows, r.dq)
    tolerance = tol_down
    # Rounding: 1e-9 of the energies moved so far (a bound on Rust's running scale).
    scale = (1 + abs(h0) + np.cumsum(dt * (np.abs(p_out) + np.linalg.norm(r.dq, axis=1)
                                           * np.linalg.norm(tau, axis=1)))
             + np.maximum.accumulate(np.abs(h)))  # fmt: skip
    rounding = 1e-9 * (scale + tolerance)
    balance = h + work - h0

    # 1. Passivity: the controller never delivers more than it held (edge rules only remove).
    bad = balance > tol_up + rounding
    if bad.any():
        k = first(bad)
        fail(k, f"passivity: H_c(k) + ΣP_out dt − H_c(0) = {balance[k]:e} > tol {tol_up[k]:e}"
                f" (+{rounding[k]:e})")  # fmt: skip
    # ... and the books are lossless until a rule that removes energy fires.
    removed = np.logical_or.accumulate((r.col("tank_full") != 0) | (r.col("beta_capped") != 0))
    bad = ~removed & (balance < -(tolerance + rounding))
    if bad.any():
        k = first(bad)
        fail(k, f"books lost {-balance[k]:e} J with no edge rule removing energy "
                f"(tol {tolerance[k]:e})")  # fmt: skip

    # 3. H_c ≥ −(one step's draw): the largest dt(P_a + P_n + P_e + P_clip)⁺ so far, plus the
    # power the rate limit lets out while σ = 0 as the torque ramps down to g + τ_μ (charged to
    # the tank, but not a "draw"), plus tol.
    draw = np.maximum.accumulate(dt * np.maximum(pa + pn + pe + p_clip, 0.0))
    ramp = np.concatenate([[0.0], np.cumsum(np.where(tank[:-1] <= 0, dt * np.maximum(p_clip[1:], 0), 0))])
    bad = h < -(draw + ramp + tolerance + rounding)
    if bad.any():
        k = first(bad)
        fail(k, f"H_c = {h[k]:e} < −(one step's draw {draw[k]:e} + ramp-down {ramp[k]:e})")


@settings(max_examples=S.examples("plant_free"))
@given(case=S.cases())
def test_invariants_along_any_input_sequence(case: S.Case) -> None:
    for variant in VARIANTS:
        check_invariants(case, variant, run(case, variant))


def bits(a: Array) -> Array:
    """The bit patterns (tells −0 from 0, compares NaNs)."""
    return np.ascontiguousarray(a).view(np.uint64)


def replay(c: nsb.Controller, inputs: list[tuple[Array, Array, Array | None]]) -> tuple[Array, Array]:
    torques = np.empty((len(inputs), 7))
    rows = np.empty((len(inputs), len(COLUMNS)))
    for k, (q, dq, w) in enumerate(inputs):
        c.step(q, dq, wrench=w, out=torques[k])
        c.report_row(out=rows[k])
    return torques, rows


@settings(max_examples=S.examples("replay"))
@given(case=S.cases(max_steps=200), split=st.floats(0.0, 1.0))
def test_replay_is_bit_identical(case: S.Case, split: float) -> None:
    for variant in VARIANTS:
        recorded = run(case, variant)
        inputs = recorded.inputs
        # Same inputs, fresh controller: bit-identical torques and reports.
        torques, rows = replay(controller(case, variant), inputs)
        np.testing.assert_array_equal(bits(rows), bits(recorded.rows), err_msg=f"{variant}: rerun")
        np.testing.assert_array_equal(bits(torques), bits(recorded.rows[:, TORQUE]))

        # A state taken mid-run, restored into a fresh controller, replays the rest exactly;
        # restored into the first controller after it ran on, it rewinds it.
        cut = min(int(len(inputs) * split), len(inputs) - 1)
        first = controller(case, variant)
        replay(first, inputs[:cut])
        saved = first.state()
        second = controller(case, variant)
        second.restore(saved)
        assert second.state() == saved
        _, rest = replay(second, inputs[cut:])
        np.testing.assert_array_equal(bits(rest), bits(recorded.rows[cut:]),
                                      err_msg=f"{variant}: replay from {cut}")  # fmt: skip
        end = second.state()
        replay(first, inputs[cut:])
        assert first.state() == end
        first.restore(saved)
        _, again = replay(first, inputs[cut:])
        np.testing.assert_array_equal(bits(again), bits(rest), err_msg=f"{variant}: rewind to {cut}")
        assert first.state() == end
