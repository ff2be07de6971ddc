"""Issue 27, items 1 and 2: ``restore`` takes only a state of the controller's own configuration,
and a measured period (``step(dt=...)``) never makes the discrete updates diverge.

Oracles. For ``restore``: which pairs of controllers share a configuration is known from how the
test built them, and an uninterrupted run of the same inputs gives the continuation bit for bit.
For the period: the robot is held still (``dq = 0``), which makes both updates closed-form. An
explicit update ``x ← x + a (x* − x)`` with the input held moves ``x`` towards ``x*`` without
passing it for ``a ≤ 1`` and stays within ``max(1, a/(2 − a)) · |x*|`` (from ``x = 0``) for
``a < 2``; the controller integrates a period in substeps of at most ``max(dt, 1/λ)``, so ``a``
is at most ``max(1, dt λ)``. The admittance model's ``x*`` is ``σF/μ`` per axis (scalar gains),
the observer's ``g(q) − τ_prev`` per joint (nothing moves, so ``M dq = Cᵀdq = 0``). The tank: with
the paper's books an accepted step lowers ``E_t`` by at most its draw,
``period · (P_e⁺ + B⁺)`` here (``P_a = P_n = P_clip = 0`` at ``dq = 0``, the budget's deficit is at
most ``period · B⁺``), and only from a positive tank when ``σ = 1`` (spec §5: below zero by one
step's draw); with the sampled books nothing is delivered (``e = 0``), so
``0 ≤ H_c(k) ≤ H_c(0)`` (spec §5b's one-step bound and exactness).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import nsb
import strategies as S

Array = npt.NDArray[np.float64]
Q0 = S.HOME


# ---------------------------------------------------------------------------------------------
# Item 1: a state belongs to its configuration
# ---------------------------------------------------------------------------------------------

CHANGES: dict[str, dict[str, Any]] = {
    "defaults": {},
    "nullspace_stiffness": {"nullspace_stiffness": 3.0},
    "task_position_gain": {"task_position_gain": 12.0},
    "virtual_mass": {"virtual_mass": 2.0},
    "tank_max": {"tank_max": 25.0},
    "dt": {"dt": 0.002},
}
CONFIGURATIONS = [
    (variant, {"books": books, "tank_share": share, **change})
    for variant in nsb.VARIANTS
    for books in nsb.BOOKS
    for share in nsb.TANK_SHARES
    for change in CHANGES.values()
]


def moving(k: int) -> tuple[Array, Array]:
    """Input ``k`` of a smooth motion (every storage and the sampled ledger move)."""
    t = 1e-3 * k
    phase = 3.0 * t + np.arange(7)
    return Q0 + 0.05 * np.sin(phase), 0.15 * np.cos(phase)


def ran(variant: str, params: dict[str, Any], steps: range) -> nsb.Controller:
    c = nsb.Controller(variant=variant, **params)
    for k in steps:
        c.step(*moving(k))
    return c


def test_restore_refuses_every_other_configuration_and_continues_its_own_exactly() -> None:
    """Variant × books × tank share × (one parameter changed): every state is refused by every
    other configuration's controller (``InputError`` naming ``state``, controller untouched) and
    accepted by its own, which then continues bit for bit like the uninterrupted run."""
    cut = 30
    states = [ran(variant, params, range(cut)).state() for variant, params in CONFIGURATIONS]
    for i, (variant, params) in enumerate(CONFIGURATIONS):
        target = ran(variant, params, range(100, 103))
        for j, state in enumerate(states):
            before = target.state()
            if i != j:
                with pytest.raises(nsb.InputError, match="`state`.*(another configuration|tank_energy)"):
                    target.restore(state)
                assert target.state() == before, (CONFIGURATIONS[j], CONFIGURATIONS[i])
                continue
            target.restore(state)
            uninterrupted = ran(variant, params, range(cut))
            for k in range(cut, cut + 20):
                expected = uninterrupted.step(*moving(k))
                np.testing.assert_array_equal(target.step(*moving(k)), expected)
                assert target.state() == uninterrupted.state()


@pytest.mark.parametrize(
    ("source", "target", "named"),
    [
        (("bypass", {"books": "paper"}), ("bypass", {"books": "sampled"}), "books"),
        (("constant", {}), ("bypass", {}), "variant"),
    ],
)
def test_regression_a_state_of_another_book_keeping_or_variant_is_refused(
    source: tuple[str, dict[str, Any]], target: tuple[str, dict[str, Any]], named: str
) -> None:
    """The issue's cases: a paper-books state into a sampled controller (its ledger still held the
    run's start: E_t one step later 19.14 J where the paper controller had 13.29 J), and a
    constant-gain state into a bypass controller (its budget was the run's start: β jumped to its
    cap, H_c rose by 8.19 J)."""
    a, b = ran(*source, range(200)), ran(*target, range(200))
    before = b.state()
    with pytest.raises(nsb.InputError, match=f"`state`.*another configuration.*{named}"):
        b.restore(a.state())
    assert b.state() == before


# ---------------------------------------------------------------------------------------------
# Item 2: a measured period never makes the updates diverge
# ---------------------------------------------------------------------------------------------


def overshoot(rate: float, dt: float) -> float:
    """``max(1, a/(2 − a))`` for the largest substep's ``a = max(1, dt·rate)``."""
    a = max(1.0, dt * rate)
    return a / (2.0 - a)


@dataclass(frozen=True)
class Held:
    """A still robot at ``q`` under ``params`` stepped with ``periods``, with a measured wrench
    (``wrench``, alternating in sign if ``flips``) or the observer's estimate (``None``)."""

    variant: str
    params: dict[str, Any]
    q: Array
    wrench: Array | None
    flips: bool
    periods: Array


def check_held(case: Held) -> None:
    p = case.params
    dt = p["dt"]
    damping = p["virtual_damping"]
    c = nsb.Controller(variant=case.variant, **p)
    gravity = S.ROBOT.gravity(case.q)
    admittance_c = overshoot(damping / p["virtual_mass"], dt)
    observer_c = overshoot(p["observer_gain"], dt)
    pull = np.zeros(7)  # max over the steps so far of |g − τ_prev|, per joint
    previous_torque = gravity
    tank, h0 = p["tank_initial"], math.nan
    for k, period in enumerate(case.periods):
        w = None if case.wrench is None else case.wrench * (-1.0 if case.flips and k % 2 else 1.0)
        torque = c.step(case.q, np.zeros(7), wrench=w, dt=float(period))  # an exception fails
        r = c.report
        assert np.all(np.isfinite(torque)), k
        pull = np.maximum(pull, np.abs(gravity - previous_torque))
        previous_torque = torque.copy()
        # The observer and the admittance model within their bounds.
        residual = r.external_torque
        bound = observer_c * pull * (1 + 1e-9) + 1e-9
        assert np.all(np.abs(residual) <= bound), f"step {k}: r = {residual}, bound {bound}"
        draw = float(period) * max(r.power_bypass, 0.0)
        if case.wrench is not None:
            v_bound = admittance_c * np.abs(case.wrench) / damping
            assert np.all(np.abs(r.desired_twist) <= v_bound * (1 + 1e-9) + 1e-12), f"step {k}: v_d {r.desired_twist}"
            draw += float(period) * float(np.abs(case.wrench) @ v_bound)  # ≥ P_e⁺, a priori
        else:
            draw += float(period) * max(r.power_external, 0.0)
        # The tank: lowered by at most one step's draw, below zero only from a positive tank.
        rounding = 1e-9 * (abs(tank) + draw + 1.0)
        if p["books"] == "paper":
            floor = min(tank, 0.0) - draw
            assert r.tank_energy >= floor - rounding, f"step {k}: E_t {tank} → {r.tank_energy}, draw {draw}"
        else:
            h0 = r.controller_energy if k == 0 else h0
            h = r.controller_energy
            assert -1e-9 * (1 + abs(h0)) <= h <= h0 + 1e-9 * (1 + abs(h0)), f"step {k}: H_c {h} vs H_c(0) {h0}"
        tank = r.tank_energy


PERIOD_KINDS = ("steady", "jitter", "late", "alternating", "longest")


@st.composite
def held(draw: st.DrawFn) -> Held:
    """Gains from :func:`strategies.params`, with the admittance model's and the observer's
    rates drawn so that ``dt·λ`` lies anywhere in (0, 2) (the nominal update itself overshooting
    above 1); periods steady, jittering (0.5–3 dt), late now and then (10–100 dt), alternating
    100 dt and dt, or 100 dt throughout."""
    p = draw(S.params())
    dt = p["dt"]
    mass = draw(S.decades(-1.0, 1.0))
    p["virtual_mass"] = mass
    p["virtual_damping"] = mass * draw(st.floats(0.01, 1.98)) / dt
    p["observer_gain"] = draw(st.floats(0.01, 1.98)) / dt
    p["books"] = draw(st.sampled_from(nsb.BOOKS))
    steps = draw(st.integers(30, 150))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(PERIOD_KINDS))
    periods = {
        "steady": np.full(steps, dt),
        "jitter": rng.uniform(0.5, 3.0, steps) * dt,
        "late": np.where(rng.uniform(size=steps) < 0.1, rng.uniform(10.0, 100.0, steps), 1.0) * dt,
        "alternating": np.where(np.arange(steps) % 2 == 0, 100.0, 1.0) * dt,
        "longest": np.full(steps, 100.0 * dt),
    }[kind]
    measured = draw(st.booleans())
    wrench = np.array(draw(st.tuples(*[st.floats(-20.0, 20.0)] * 6))) * S.WRENCH_SCALE if measured else None
    q = draw(S.starts())
    return Held(draw(st.sampled_from(nsb.VARIANTS)), p, q, wrench, draw(st.booleans()), periods)


@settings(max_examples=S.examples("plant_free"))
@given(case=held())
def test_no_period_makes_the_updates_diverge(case: Held) -> None:
    check_held(case)


def regression(variant: str, periods: Array, wrench: Array | None, **change: Any) -> Held:
    params = {
        "virtual_mass": 1.0, "virtual_damping": 10.0, "observer_gain": 10.0, "dt": 1e-3,
        "tank_initial": 10.0, "books": "paper", **change,
    }  # fmt: skip
    return Held(variant, params, Q0, wrench, False, periods)


W = np.array([5.0, -3.0, 2.0, 0.2, -0.1, 0.3])


@pytest.mark.parametrize("variant", nsb.VARIANTS)
@pytest.mark.parametrize("books", nsb.BOOKS)
@pytest.mark.parametrize("wrench", [W, None], ids=["measured", "observer"])
@pytest.mark.parametrize(
    ("what", "periods", "change"),
    [
        # |v_d| reached 1.4e153, the tank −9.4e306 J, then every step raised NumericalError.
        ("damping-30-at-100ms", np.full(400, 0.1), {"virtual_damping": 30.0}),
        # The tank reached −7.1e5 J.
        ("observer-100-at-50ms", np.full(400, 0.05), {"observer_gain": 100.0}),
        # Inside the §6 bounds at dt: NumericalError from step 268.
        ("observer-1999-alternating", np.where(np.arange(600) % 2 == 0, 0.1, 0.001), {"observer_gain": 1999.0}),
    ],
)
def test_regression_long_periods(
    variant: str, books: str, wrench: Array | None, what: str, periods: Array, change: dict[str, Any]
) -> None:
    check_held(regression(variant, periods, wrench, books=books, **change))
