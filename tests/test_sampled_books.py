"""The measured control period, the gravitational potential and the sampled energy books
(issue 11; ``docs/spec/controller.md`` §5b), through the installed wheel.

Oracles: Pinocchio's ``computePotentialEnergy`` and MuJoCo's ``data.energy[0]`` for
``Robot.potential_energy``; the plain step's bit patterns for ``dt=None`` vs the nominal
period.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin  # in the test extra
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

import nsb
from nsb.sim import TCP_SITE, DivergenceError, Plant, compile_urdf

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])


def test_potential_energy_matches_pinocchio_and_mujoco() -> None:
    robot = nsb.Robot()
    model = pin.buildModelFromUrdf(nsb.PANDA_URDF)
    data = model.createData()
    mj_model = compile_urdf()
    mj_model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    mj_data = mujoco.MjData(mj_model)
    rng = np.random.default_rng(5)
    ours, theirs, mj = [], [], []
    for _ in range(100):
        q = rng.uniform(robot.lower_limits, robot.upper_limits)
        ours.append(robot.potential_energy(q))
        theirs.append(pin.computePotentialEnergy(model, data, q))
        mj_data.qpos[:] = q
        mujoco.mj_forward(mj_model, mj_data)
        mj.append(mj_data.energy[0])
    ours_a, theirs_a, mj_a = np.array(ours), np.array(theirs), np.array(mj)
    # Up to a constant (the zero of the potential): the same here, but only differences count.
    for name, other in (("Pinocchio", theirs_a), ("MuJoCo", mj_a)):
        offset = np.mean(ours_a - other)
        err = np.max(np.abs(ours_a - other - offset))
        assert err <= 1e-9 * (1 + np.max(np.abs(other))), f"{name}: max |ΔU − c| = {err:e}"
    assert np.max(np.abs(ours_a - theirs_a)) <= 1e-9  # and the constant agrees with Pinocchio's


def test_potential_energy_rejects_bad_q() -> None:
    robot = nsb.Robot()
    with pytest.raises(nsb.InputError, match="`q`"):
        robot.potential_energy([0.0] * 6)
    with pytest.raises(nsb.InputError, match="`q`"):
        robot.potential_energy([0.0, 0.0, np.nan, 0.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("variant", ["bypass", "constant"])
def test_dt_none_and_the_nominal_period_are_the_plain_step(variant: str) -> None:
    a = nsb.Controller(variant=variant)
    b = nsb.Controller(variant=variant)
    c = nsb.Controller(variant=variant)
    rng = np.random.default_rng(2)
    row_a, row_b, row_c = (np.empty(len(nsb.Report.COLUMNS)) for _ in range(3))
    for k in range(300):
        q = Q0 + 0.05 * rng.uniform(-1, 1, 7)
        dq = rng.uniform(-0.5, 0.5, 7)
        w = None if k % 2 else rng.uniform(-10, 10, 6)
        ta = a.step(q, dq, w)
        tb = b.step(q, dq, w, dt=None)
        tc = c.step(q, dq, w, dt=a.dt)
        assert ta.tobytes() == tb.tobytes() == tc.tobytes(), f"step {k}"
        a.report_row(out=row_a)
        b.report_row(out=row_b)
        c.report_row(out=row_c)
        assert row_a.tobytes() == row_b.tobytes() == row_c.tobytes(), f"step {k}"


@pytest.mark.parametrize("dt", [0.0, -1e-3, 0.2, np.nan, np.inf])
def test_a_bad_dt_is_an_input_error_naming_dt(dt: float) -> None:
    c = nsb.Controller()
    c.step(Q0, np.zeros(7))
    c.step(Q0, np.full(7, 0.01))
    before = c.state()
    with pytest.raises(nsb.InputError, match="`dt`"):
        c.step(Q0, np.zeros(7), dt=dt)
    with pytest.raises(nsb.InputError, match="`dt`"):
        c.step(Q0, np.zeros(7), np.zeros(6), dt=dt)
    assert c.state() == before
    with pytest.raises(TypeError):
        c.step(Q0, np.zeros(7), dt="1 ms")  # type: ignore[arg-type]


def test_a_late_cycle_moves_the_report_time() -> None:
    c = nsb.Controller()
    c.step(Q0, np.zeros(7))
    c.step(Q0, np.zeros(7), dt=0.0025)
    c.step(Q0, np.zeros(7), dt=0.01)
    assert c.report.time == pytest.approx(0.0125, abs=1e-15)


# ---------------------------------------------------------------------------------------------
# The property: H_c(k) − H_c(0) + Σ_{j<k} e_j ≤ 1e-9 (|H_c(0)| + Σ|e_j| + 1), e_j from the
# plant's (or the sequence's) q and an independent U (Pinocchio or MuJoCo).
# ---------------------------------------------------------------------------------------------

VARIANTS = ("bypass", "constant")
TABLE_I = {
    "virtual_mass": 1.0, "virtual_damping": 10.0, "observer_gain": 10.0,
    "task_velocity_gain": 10.0, "task_position_gain": 10.0,
    "nullspace_stiffness": 2.0, "nullspace_damping": 2.0,
}  # fmt: skip
PIN_MODEL = pin.buildModelFromUrdf(nsb.PANDA_URDF)
PIN_DATA = PIN_MODEL.createData()


def pin_potential(qs: np.ndarray) -> np.ndarray:
    return np.array([pin.computePotentialEnergy(PIN_MODEL, PIN_DATA, q) for q in qs])


def delivered(q: np.ndarray, tau: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``e_j = τ_jᵀ(q_{j+1} − q_j) − (U_{j+1} − U_j)`` for ``j = 0..n−2``."""
    return np.einsum("ji,ji->j", tau[:-1], np.diff(q, axis=0)) - np.diff(u)


def balance(h: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(H_c(k) − H_c(0) + Σ_{j<k} e_j, 1e-9 (|H_c(0)| + Σ_{j<k}|e_j| + 1))`` for k = 0..n−1."""
    sums = np.concatenate([[0.0], np.cumsum(e)])
    mags = np.concatenate([[0.0], np.cumsum(np.abs(e))])
    return h - h[0] + sums, 1e-9 * (abs(h[0]) + mags + 1.0)


def floor_violation(h: np.ndarray, e: np.ndarray, sigma: np.ndarray) -> float:
    """The largest violation of the one-step bound (spec §5b): ``H_c(k) ≥ 0`` while
    ``σ_k = 1``, else ``≥ −Σ_{j=m}^{k−1} e_j⁺`` (``m`` the last step with ``σ_m = 1``)."""
    worst, in_flight = -np.inf, 0.0
    for k in range(1, len(h)):
        if sigma[k - 1] == 1.0:
            in_flight = 0.0
        in_flight += max(e[k - 1], 0.0)
        floor = 0.0 if sigma[k] == 1.0 else -in_flight
        worst = max(worst, floor - h[k] - 1e-9 * (1 + abs(h[0]) + in_flight))
    return float(worst)


@st.composite
def table_i_params(draw: st.DrawFn) -> dict[str, Any]:
    """Table I's gains scaled by 0.3×–30× each, tanks of 0.05–40 J, β_max 0.5–10, either
    ``tank_share``."""
    p: dict[str, Any] = {k: v * 10 ** draw(st.floats(np.log10(0.3), np.log10(30.0)))
                         for k, v in TABLE_I.items()}  # fmt: skip
    p["tank_max"] = 10 ** draw(st.floats(np.log10(0.05), np.log10(40.0)))
    p["tank_initial"] = p["tank_max"] * draw(st.floats(0.01, 1.0))
    p["beta_max"] = draw(st.floats(0.5, 10.0))
    p["tank_share"] = draw(st.sampled_from(nsb.TANK_SHARES))  # either α (§5c): the same exactness
    return p


@dataclass(frozen=True)
class Jerky:
    """A free joint sequence: steps up to ``step`` rad (now and then ten times that), ``dq``
    independent of them up to ``speed``; a wrench (``none``: the observer's estimate, ``sines``:
    8 Hz up to ``force`` N, ``shoves``: one-step impulses of ``force`` N); periods 0.5–3 ms."""

    params: dict[str, Any]
    step: float
    speed: float
    wrench: str
    force: float
    steps: int
    seed: int


jerky = st.builds(
    Jerky, table_i_params(), st.floats(0.0, 0.02), st.floats(0.0, 3.0),
    st.sampled_from(["none", "sines", "shoves"]), st.floats(0.0, 40.0), st.integers(2, 250),
    st.integers(0, 2**32 - 1),
)  # fmt: skip


def run_jerky(case: Jerky, variant: str, books: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(q, τ, H_c, σ)`` per step of ``case``."""
    c = nsb.Controller(variant=variant, books=books, **case.params)
    rng = np.random.default_rng(case.seed)
    n = case.steps
    q, tau, h, sigma = np.empty((n, 7)), np.empty((n, 7)), np.empty(n), np.empty(n)
    qk, t = Q0.copy(), 0.0
    direction = rng.uniform(-1, 1, 6) * np.array([1, 1, 1, 0.01, 0.01, 0.01])
    for k in range(n):
        period = rng.uniform(0.5e-3, 3e-3)
        if k:
            t += period
            qk = qk + case.step * (10.0 if rng.uniform() < 0.05 else 1.0) * rng.uniform(-1, 1, 7)
        dq = case.speed * rng.uniform(-1, 1, 7)
        if case.wrench == "sines":
            w = case.force * np.sin(2 * np.pi * 8.0 * t) * direction
        elif case.wrench == "shoves":
            w = case.force * rng.uniform(-1, 1, 6) * (rng.uniform() < 0.1)
        else:
            w = None
        tau[k] = c.step(qk, dq, w, dt=period)
        r = c.report
        q[k], h[k], sigma[k] = qk, r.controller_energy, r.sigma
    return q, tau, h, sigma


def check_sampled(q: np.ndarray, tau: np.ndarray, h: np.ndarray, sigma: np.ndarray, u: np.ndarray,
                  what: str) -> None:  # fmt: skip
    assert np.all(np.isfinite(tau)) and np.all(np.isfinite(h)), what
    e = delivered(q, tau, u)
    b, tol = balance(h, e)
    k = int(np.argmax(b - tol))
    assert b[k] <= tol[k], f"{what}: H_c(k) − H_c(0) + Σe = {b[k]:e} J > {tol[k]:e} at step {k}"
    v = floor_violation(h, e, sigma)
    assert v <= 0.0, f"{what}: the one-step floor is violated by {v:e} J"


@settings(max_examples=30, deadline=None)
@given(case=jerky)
def test_sampled_books_are_exact_along_free_sequences(case: Jerky) -> None:
    for variant in VARIANTS:
        q, tau, h, sigma = run_jerky(case, variant, "sampled")
        check_sampled(q, tau, h, sigma, pin_potential(q), variant)


FIXED_JERKY = [
    Jerky(dict(TABLE_I, tank_max=20.0, tank_initial=10.0), 0.004, 1.0, "shoves", 40.0, 250, 7),
    Jerky(dict(TABLE_I, tank_max=1.0, tank_initial=0.5), 0.002, 2.0, "sines", 40.0, 250, 8),
]


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="the paper's books leak in discrete time")
@pytest.mark.parametrize("variant", VARIANTS)
def test_the_paper_books_fail_the_property(variant: str) -> None:
    """The same property with ``books="paper"``: an expected failure (the measured leak is in
    :func:`test_the_paper_books_leak_measurably`)."""
    for case in FIXED_JERKY:
        q, tau, h, sigma = run_jerky(case, variant, "paper")
        e = delivered(q, tau, pin_potential(q))
        b, tol = balance(h, e)
        assert np.all(b <= tol), f"leak {np.max(b):.3e} J"


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_paper_books_leak_measurably(variant: str) -> None:
    leaks = []
    for case in FIXED_JERKY:
        q, tau, h, _ = run_jerky(case, variant, "paper")
        b, _ = balance(h, delivered(q, tau, pin_potential(q)))
        leaks.append(float(np.max(b)))
        qs, taus, hs, ss = run_jerky(case, variant, "sampled")
        check_sampled(qs, taus, hs, ss, pin_potential(qs), f"{variant} sampled")
    print(f"{variant}: paper books leak {', '.join(f'{x:.3f}' for x in leaks)} J on the fixed cases")
    assert min(leaks) > 0.01, leaks  # measured: bypass 1.106, 0.025 J; constant see the README


# ---------------------------------------------------------------------------------------------
# Closed loop: the MuJoCo Panda (RK4), adversarial persons, the period jittering per step
# ---------------------------------------------------------------------------------------------

MJ_MODEL = compile_urdf()


class ClosedLoop:
    """The controller against the MuJoCo Panda (:class:`nsb.sim.Plant`, RK4) with a wrench at the
    TCP; each step lasts its own period (the plant's timestep is set to it), which the controller
    is told. Records ``q`` (MuJoCo's), the applied ``τ``, ``H_c``, ``σ``, the observer's ``τ̂_h``,
    the true ``τ_h = Jᵀw`` and ``U`` (MuJoCo's ``mj_energyPos``)."""

    def __init__(self, controller: nsb.Controller, q0: np.ndarray) -> None:
        self.c = controller
        self.plant = Plant.from_model(MJ_MODEL.__copy__(), TCP_SITE)
        self.plant.reset(q0)
        self.rows: dict[str, list[Any]] = {k: [] for k in ("q", "tau", "h", "sigma", "r", "tau_h", "u")}
        controller.reset(self.plant.q.copy())

    def twist(self) -> np.ndarray:
        twist: np.ndarray = self.plant.jacobian @ self.plant.dq
        return twist

    def step(self, wrench: np.ndarray, period: float, first: bool) -> None:
        p = self.plant
        mujoco.mj_energyPos(p.model, p.data)
        tau_h = p.jacobian.T @ wrench
        tau = self.c.step(p.q, p.dq, dt=None if first else period)
        r = self.c.report
        for key, value in (("q", p.q.copy()), ("tau", tau), ("h", r.controller_energy),
                           ("sigma", r.sigma), ("r", r.external_torque), ("tau_h", tau_h),
                           ("u", p.data.energy[0])):  # fmt: skip
            self.rows[key].append(value)
        p.model.opt.timestep = period
        p.step(tau + tau_h)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.array(v) for k, v in self.rows.items()}


@dataclass(frozen=True)
class Adversary:
    """``sines``: 8 Hz up to ``force`` N along a random direction; ``shoves``: one-step impulses
    of up to ``force`` N (probability 0.05 per step); ``damper``: ``F = −force·v`` N·s/m at the
    TCP, extracting energy from the arm."""

    kind: str
    force: float
    seed: int


@dataclass(frozen=True)
class AdversaryCase:
    """One closed-loop run: parameters, who pushes, duration (s), jittering periods or 1 ms."""

    params: dict[str, Any]
    adversary: Adversary
    duration: float
    jitter: bool


closed = st.builds(
    AdversaryCase, table_i_params(),
    st.builds(Adversary, st.sampled_from(["sines", "shoves", "damper"]), st.floats(1.0, 40.0),
              st.integers(0, 2**32 - 1)),
    st.floats(0.3, 0.8), st.booleans(),
)  # fmt: skip


def run_closed(case: AdversaryCase, variant: str, books: str = "sampled") -> dict[str, np.ndarray]:
    loop = ClosedLoop(nsb.Controller(**{"variant": variant, "books": books, **case.params}), Q0)
    rng = np.random.default_rng(case.adversary.seed)
    a = case.adversary
    direction = rng.uniform(-1, 1, 6) * np.array([1, 1, 1, 0.01, 0.01, 0.01])
    t, k = 0.0, 0
    while t < case.duration:
        period = rng.uniform(0.5e-3, 3e-3) if case.jitter else 1e-3
        twist = loop.twist()
        if a.kind == "sines":
            w = a.force * np.sin(2 * np.pi * 8.0 * t) * direction
        elif a.kind == "shoves":
            w = a.force * rng.uniform(-1, 1, 6) * np.array([1, 1, 1, 0.01, 0.01, 0.01]) * (rng.uniform() < 0.05)
        else:
            w = -a.force * twist * np.array([1, 1, 1, 0.01, 0.01, 0.01])
        try:
            loop.step(w, period, k == 0)
        except (nsb.InputError, DivergenceError):
            # The loop is unstable as a sampled system (passive is not stable, spec §5): the
            # controller refused the plant's velocity, or MuJoCo reset the plant. The books are
            # checked over the steps before (the last row's q is the state that step started from).
            diverged = True
            break
        t += period
        k += 1
    else:
        diverged = False
    arrays = loop.arrays()
    arrays["diverged"] = np.array(diverged)
    return arrays


@settings(max_examples=8, deadline=None)
@given(case=closed)
def test_closed_loop_sampled_books_are_exact(case: AdversaryCase) -> None:
    for variant in VARIANTS:
        rec = run_closed(case, variant)
        event(f"{variant}: {'diverged' if rec['diverged'] else 'stable'}")
        check_sampled(rec["q"], rec["tau"], rec["h"], rec["sigma"], rec["u"], variant)


def test_regression_sampled_books_hold_up_to_a_divergence() -> None:
    """Found by the property in CI: K_a,p = 63 with periods jittering up to 3 ms is an unstable
    sampled loop (joint 1 passes 10× its velocity limit within 0.5 s). The run stops where the
    controller refuses the state, and the sampled books are exact over the steps before.

    The step at which it diverges depends on rounding, so on the CPU: on an AMD EPYC with the
    pinned MuJoCo the constant-gain run is refused at step 277 (0.51 s), six steps after a 0.5 s
    run ends, where the machines before refused it within 0.5 s. Hence 2 s (the
    bypass run stays stable throughout, 1,125 steps). That is the controller of spec §4 alone: with
    the safety envelope (spec §8, the default) neither run diverges, and the books are exact too."""
    params = {
        "virtual_mass": 1.0, "virtual_damping": 10.0, "observer_gain": 10.0,
        "task_velocity_gain": 63.095734448019336, "task_position_gain": 10.0,
        "nullspace_stiffness": 5.762354670738739, "nullspace_damping": 2.0, "tank_max": 10.0,
        "tank_initial": 10.0, "beta_max": 1.0,
    }  # fmt: skip
    for envelope, diverges in (("off", True), ("robot", False)):
        case = AdversaryCase({**params, "envelope": envelope}, Adversary("sines", 1.0, 0), 2.0, True)
        diverged = []
        for variant in VARIANTS:
            rec = run_closed(case, variant)
            diverged.append(bool(rec["diverged"]))
            assert len(rec["q"]) > 10
            check_sampled(rec["q"], rec["tau"], rec["h"], rec["sigma"], rec["u"], variant)
        assert any(diverged) == diverges, envelope


SHOVES = AdversaryCase(dict(TABLE_I, tank_max=20.0, tank_initial=10.0), Adversary("shoves", 40.0, 3), 1.0, False)


@pytest.mark.parametrize("variant", VARIANTS)
def test_closed_loop_paper_books_leak(variant: str) -> None:
    """40 N one-step shoves at default gains: the sampled books are exact; the paper's leak (the
    measured size is printed and recorded in the README)."""
    sampled = run_closed(SHOVES, variant, "sampled")
    check_sampled(sampled["q"], sampled["tau"], sampled["h"], sampled["sigma"], sampled["u"], variant)
    paper = run_closed(SHOVES, variant, "paper")
    e = delivered(paper["q"], paper["tau"], paper["u"])
    b, tol = balance(paper["h"], e)
    exchanged = float(np.sum(np.abs(e)))
    print(f"{variant}: paper books leak {np.max(b):.3e} J of {exchanged:.3f} J exchanged")
    assert np.max(b) > 1e-3


def observer_run(periods: np.ndarray, books: str) -> dict[str, np.ndarray]:
    """A constant 10 N push along x (and 0.2 N·m about z) for the whole run, which a heavy, stiffly
    damped admittance and a stiff pose loop hold (the TCP moves a few mm): the observer must
    settle on ``τ_h = Jᵀw``."""
    params = dict(TABLE_I, virtual_mass=1e4, virtual_damping=1e5,
                  task_position_gain=[3000.0] * 3 + [30.0] * 3,
                  task_velocity_gain=[100.0] * 3 + [1.0] * 3)  # fmt: skip
    loop = ClosedLoop(nsb.Controller(variant="bypass", books=books, **params), Q0)
    w = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.2])
    for k, period in enumerate(periods):
        loop.step(w, float(period), k == 0)
    return loop.arrays()


@pytest.mark.parametrize("books", ["sampled", "paper"])
@pytest.mark.parametrize("timing", ["jitter", "late"])
def test_jitter_and_a_late_cycle(timing: str, books: str) -> None:
    """Periods jittering in 0.5–3 ms, or 1 ms with one cycle 10 ms late: nothing non-finite, the
    sampled books stay exact, and the observer ends at the same estimate as with a steady 1 ms
    (and at the true τ_h, to the filter's lag)."""
    rng = np.random.default_rng(1)
    n = 1500
    steady = np.full(n, 1e-3)
    if timing == "jitter":
        periods = rng.uniform(0.5e-3, 3e-3, n)
    else:
        periods = steady.copy()
        periods[700] = 10e-3
    ref = observer_run(steady, books)
    rec = observer_run(periods, books)
    for r in (ref, rec):
        assert all(np.all(np.isfinite(v)) for v in r.values())
    if books == "sampled":
        check_sampled(rec["q"], rec["tau"], rec["h"], rec["sigma"], rec["u"], timing)
    # The estimate converged (K_O = 10/s: settled after ~1 s) to τ_h, as in the steady run.
    for r, what in ((rec, timing), (ref, "steady")):
        est, true = r["r"][-1], r["tau_h"][-1]
        assert np.linalg.norm(est - true) <= 0.005 * np.linalg.norm(true), (what, est, true)


def test_the_books_parameter() -> None:
    assert nsb.Controller().params["books"] == "sampled"
    assert nsb.Controller(books="paper").params["books"] == "paper"
    with pytest.raises(nsb.ParameterError, match="`books`"):
        nsb.Controller(books="exact")
    with pytest.raises(nsb.ParameterError, match="`books`"):
        nsb.Controller(books=1.0)
    with pytest.raises(TypeError, match="`beta_max`"):
        nsb.Controller(beta_max="sampled")
