"""nsb against an independent numpy + Pinocchio implementation of the spec (bench/reference_controller.py).

* ``nsb.Robot``'s ``M, C, g, J, dJ`` and TCP pose vs Pinocchio on the same URDF (200 random
  states, 1e-9 norm-relative), and Pinocchio's ``dJ`` vs a central difference of its ``J`` (so
  both sides use the spec's convention: ``[v; ω]`` of the TCP point in world axes).
* ``nsb.Controller.step`` vs ``ReferenceController.step`` along the same smooth joint
  trajectory, both variants, with the momentum-observer estimate and with a varying measured
  wrench (a mild one and a strong one that empties the tank): torques to 1e-8 of the torque
  scale, and the reports (``E_t``, ``β``, ``w2``, ``H_c``, the powers, the edge-rule flags).

Skipped only when Pinocchio (PyPI ``pin``, the ``bench`` extra) is not installed.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterable, Iterator
from types import ModuleType
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin  # noqa: F401  (in the test extra: a missing install must fail, not skip)
import pytest
from conftest import REPO

import nsb

Array = npt.NDArray[np.float64]

TORQUE_RTOL = 1e-8
DYN_RTOL = 1e-9
ENERGY_ATOL = 1e-9  # J, against energies of order 10 J
N_STEPS = 1500
DT = 1e-3


def _load_bench(name: str) -> ModuleType:
    path = REPO / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"nsb_bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


ref = _load_bench("reference_controller")
smooth_trajectory = _load_bench("trajectory")


def spec_controller(**params: Any) -> nsb.Controller:
    """An ``nsb.Controller`` of spec §4–§7, what the reference implements: the paper's books and
    no safety envelope (§8) unless ``params`` says otherwise."""
    return nsb.Controller(**{"books": "paper", "envelope": "off", **params})


def assert_close(actual: Array, expected: Array, rtol: float, what: str) -> None:
    """``‖a − b‖ ≤ rtol · max(1, ‖b‖)``."""
    err = float(np.linalg.norm(actual - expected))
    scale = max(1.0, float(np.linalg.norm(expected)))
    assert err <= rtol * scale, f"{what}: ‖a−b‖ = {err:.3e} > {rtol:.0e}·{scale:.3e}"


@pytest.fixture(scope="module")
def pair() -> tuple[nsb.Robot, object]:
    return nsb.Robot(), ref.PinocchioRobot(nsb.PANDA_URDF, nsb.PANDA_TCP)


def test_dynamics_against_pinocchio(pair: tuple[nsb.Robot, object]) -> None:
    robot, pr = pair
    rng = np.random.default_rng(7)
    lo, hi, v = robot.lower_limits, robot.upper_limits, robot.velocity_limits
    for i in range(200):
        q, dq = rng.uniform(lo, hi), rng.uniform(-v, v)
        theirs = pr.terms(q, dq)  # type: ignore[attr-defined]
        p, R = pr.tcp_pose()  # type: ignore[attr-defined]
        ours = robot.all_terms(q, dq)
        for name, a, b in zip(("M", "C", "g", "J", "dJ"), ours, theirs):
            assert_close(a, b, DYN_RTOL, f"state {i}: {name}")
        p_nsb, R_nsb = robot.tcp_pose(q)
        assert_close(p_nsb, p, DYN_RTOL, f"state {i}: TCP position")
        assert_close(R_nsb, R, DYN_RTOL, f"state {i}: TCP rotation")


def test_pinocchio_dj_is_time_derivative(pair: tuple[nsb.Robot, object]) -> None:
    """LOCAL_WORLD_ALIGNED's time variation is d/dt of that Jacobian (the spec's dJ)."""
    robot, pr = pair
    rng = np.random.default_rng(8)
    h = 1e-6
    for _ in range(20):
        q, dq = rng.uniform(robot.lower_limits, robot.upper_limits), rng.uniform(-1, 1, 7)
        dJ = pr.terms(q, dq)[4]  # type: ignore[attr-defined]
        Jp = pr.terms(q + h * dq, dq)[3]  # type: ignore[attr-defined]
        Jm = pr.terms(q - h * dq, dq)[3]  # type: ignore[attr-defined]
        assert_close(dJ, (Jp - Jm) / (2 * h), 1e-7, "dJ vs central difference")


def trajectory(n: int, wrench_scale: float) -> Iterator[tuple[Array, Array, Array]]:
    """A smooth joint trajectory around the experiment's start pose (every joint moving),
    with a smoothly varying wrench (bench/trajectory.py, which the replays share)."""
    return smooth_trajectory.smooth(n, wrench_scale, DT)


def assert_beta_close(beta: float, beta_ref: float, w1: float, where: str) -> None:
    """β = √(w2/w1) is ill-conditioned where w2 or w1 is small (budget empty, arm near q_d):
    a rounding-level difference of w2 becomes a large one of β. So β is compared through the
    energy it stands for, β² w1 (= w2 after the cap), to ENERGY_ATOL, and to 1e-6 relative."""
    assert abs(beta**2 - beta_ref**2) * w1 <= ENERGY_ATOL, f"{where}: β² w1"
    assert abs(beta - beta_ref) <= 1e-6 * max(1.0, beta_ref), f"{where}: β"


ENERGIES = (
    "tank_energy",
    "budget",
    "controller_energy",
    "admittance_energy",
    "task_potential",
    "nullspace_potential",
    "error_energy",
)
POWERS = (
    "power_task",
    "power_nullspace",
    "power_external",
    "power_bypass",
    "power_dissipation",
    "power_clipping",
    "power_out",
)
FLAGS = ("rate_limited", "effort_limited", "tank_full", "budget_empty", "beta_capped", "w1_zero", "singular")


def assert_energies_and_flags_agree(rep: nsb.Report, rr: dict[str, Any], where: str) -> set[str]:
    """Every stored energy to ENERGY_ATOL and every flag exactly; returns the flags set."""
    for name in ENERGIES:
        assert abs(getattr(rep, name) - rr[name]) <= ENERGY_ATOL, f"{where}: {name}"
    for name in FLAGS:
        assert getattr(rep, name) == rr[name], f"{where}: {name}"
    return {name for name in FLAGS if rr[name]}


CASES = {
    "observer": (False, 1.0),
    "measured": (True, 1.0),
    "measured-strong": (True, 40.0),  # empties the tank: σ = 0 for most of the run
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize(
    ("variant", "tank_share"), [("bypass", "paper"), ("bypass", "implicit"), ("constant", "paper")]
)
def test_controller_agrees_with_reference(variant: str, tank_share: str, case: str) -> None:
    measured, scale = CASES[case]
    ours = spec_controller(variant=variant, tank_share=tank_share)
    theirs = ref.ReferenceController(variant=variant, tank_share=tank_share)
    fired: set[str] = set()
    max_dtau, tau_scale = 0.0, 0.0
    for k, (q, dq, wrench) in enumerate(trajectory(N_STEPS, scale)):
        w = wrench if measured else None
        tau = ours.step(q, dq, w)
        tau_ref = theirs.step(q, dq, w)
        max_dtau = max(max_dtau, float(np.max(np.abs(tau - tau_ref))))
        tau_scale = max(tau_scale, float(np.max(np.abs(tau_ref))))
        rep, rr = ours.report, theirs.report
        where = f"{variant}/{tank_share}/{case} step {k}"
        fired |= assert_energies_and_flags_agree(rep, rr, where)
        for name in POWERS:
            assert abs(getattr(rep, name) - rr[name]) <= 1e-7, f"{where}: {name}"
        assert_beta_close(rep.beta, rr["beta"], rr["error_energy"], where)
        assert abs(rep.alpha - rr["alpha"]) <= 1e-6, f"{where}: α"
        assert rep.sigma == rr["sigma"] and rep.psi == rr["psi"], f"{where}: σ, ψ"
        if rr["sigma"] == 0.0:
            fired.add("tank_empty")
    rel = max_dtau / tau_scale
    print(
        f"{variant}/{tank_share}/{case}: max |Δτ| / max |τ| = {rel:.2e} (torque scale {tau_scale:.1f} N·m); "
        f"fired: {sorted(fired)}"
    )
    assert rel <= TORQUE_RTOL
    # The sequence exercises the limits and the edge rules, so they are compared too.
    assert {"rate_limited", "effort_limited"} <= fired or case == "measured-strong"
    if case == "measured-strong":
        assert "tank_empty" in fired
    else:
        assert "tank_full" in fired


def beta_flips(steps: Iterable[tuple[Array, Array, Array]], tank_share: str, books: str) -> list[int]:
    """The steps where β goes from 0 to > 0 or back while σ = 1 (this step and the last)."""
    ours = spec_controller(variant="bypass", tank_share=tank_share, books=books)
    flips, last = [], None
    for k, (q, dq, wrench) in enumerate(steps):
        ours.step(q, dq, wrench)
        rep = ours.report
        zero = rep.beta == 0.0
        if last is not None and rep.sigma == 1.0 and last[1] == 1.0 and zero != last[0]:
            flips.append(k)
        last = (zero, rep.sigma)
    return flips


@pytest.mark.parametrize("books", ["paper", "sampled"])
def test_implicit_tank_share_ends_the_two_step_cycle(books: str) -> None:
    """Spec §5c: with the paper's α the budget overshoots once β is small (the recursion's
    multiplier 1 − dt D α'(β) β'(w2) passes −1) and β falls into a cycle, 0 every other step,
    with the valve open; the implicit α follows the budget's equilibrium instead (the equilibrium
    and the cycle on fixed powers: crates/nsb-core/tests/properties.rs). Along the reference
    trajectory with its wrench ×6 (bench/replay_compare.py's "wrench x6": the budget runs low
    from step ~600, with β ≈ 0.08 and B ≈ 190 W, D ≈ 245 W)."""
    paper = len(beta_flips(trajectory(4000, 6.0), "paper", books))
    implicit = len(beta_flips(trajectory(4000, 6.0), "implicit", books))
    print(f"{books} books: β 0 ↔ > 0 flips with σ = 1: paper {paper}, implicit {implicit}")
    assert paper >= 150
    assert implicit <= 3


@pytest.mark.parametrize("books", ["paper", "sampled"])
def test_implicit_tank_share_ends_the_cycle_near_q_desired(books: str) -> None:
    """The same cycle as the arm settles onto ``q_d`` (bench/trajectory.py's ``settling``: ``w1``
    from 1.1e-2 to 7e-14 J over 6 s, no measured wrench), where ``β'(w2) = 1/(2βw1)`` is steep:
    with the paper's α, β switches between 0 and > 0 on consecutive steps (42 switches, 32 of
    them one step after the last, measured); with the implicit α it switches only where the budget
    runs out, ≥ 478 steps apart (10 switches)."""
    steps = [(q, dq, np.zeros(6)) for q, dq in smooth_trajectory.settling(6000, DT)]
    paper, implicit = beta_flips(steps, "paper", books), beta_flips(steps, "implicit", books)
    consecutive = sum(1 for a, b in zip(paper, paper[1:]) if b - a == 1)
    gaps = np.diff(implicit)
    print(f"{books} books: paper {len(paper)} switches ({consecutive} consecutive), implicit {len(implicit)}"
          f" (gaps ≥ {gaps.min() if len(gaps) else '-'})")  # fmt: skip
    assert consecutive >= 20
    assert len(implicit) <= 15 and np.all(gaps >= 100)


STRETCHED = np.zeros(7)  # the arm straight up: J loses rank (‖z‖ = 0)
BENT = np.array([0.2, -0.3, 0.1, -0.6, 0.1, 0.8, 0.3])


def singular_pass(variant: str) -> tuple[float, int]:
    """Moves BENT → STRETCHED → BENT (cosine blend, 1 s, observer estimate); returns the largest
    torque difference and the number of singular steps, checking flags and finiteness."""
    ours = spec_controller(variant=variant)
    theirs = ref.ReferenceController(variant=variant)
    n, max_dtau, n_singular = 1000, 0.0, 0
    for k in range(n):
        s = 0.5 * (1 + np.cos(2 * np.pi * k / n))
        ds = -0.5 * (2 * np.pi / (n * DT)) * np.sin(2 * np.pi * k / n)
        q, dq = STRETCHED + s * (BENT - STRETCHED), ds * (BENT - STRETCHED)
        tau, tau_ref = ours.step(q, dq), theirs.step(q, dq)
        assert np.all(np.isfinite(tau))
        assert ours.report.singular == theirs.report["singular"], f"step {k}: singular flag"
        n_singular += ours.report.singular
        max_dtau = max(max_dtau, float(np.max(np.abs(tau - tau_ref))))
    return max_dtau, n_singular


@pytest.mark.parametrize("variant", ["bypass", "constant"])
def test_singular_pass(variant: str) -> None:
    """Through a singularity nsb freezes Z, drops τμ and the null-space torque, and damps Λx
    with δ = 0.01·max(1, tr J M⁻¹ Jᵀ) as nullspace.rs documents: the reference agrees to 1e-8 N·m."""
    max_dtau, n_singular = singular_pass(variant)
    assert n_singular > 50
    assert max_dtau <= 1e-8


@pytest.mark.parametrize("start", ["stretched", "next to it"])
@pytest.mark.parametrize("variant", ["bypass", "constant"])
def test_run_started_singular(variant: str, start: str) -> None:
    """A run that starts singular: at the stretched pose (‖z‖ = 0) or 2.3e-159 rad from it on
    every joint (‖z‖ ~1e-159, below nullspace::MANIPULABILITY_FLOOR, where z/‖z‖ is not of unit
    length). Spec §7: it starts with Z = 0, then leaves the singularity (half a cosine to BENT,
    0.5 s, then held): the reference agrees to 1e-8 N·m and on every report."""
    q0 = STRETCHED if start == "stretched" else np.full(7, 2.2761049764310223e-159)
    ours = spec_controller(variant=variant)
    theirs = ref.ReferenceController(variant=variant)
    n, max_dtau, n_singular = 500, 0.0, 0
    for k in range(800):
        s = 0.5 * (1 - np.cos(np.pi * min(k, n) / n))
        ds = 0.5 * (np.pi / (n * DT)) * np.sin(np.pi * k / n) if k < n else 0.0
        q, dq = q0 + s * (BENT - q0), ds * (BENT - q0)
        tau, tau_ref = ours.step(q, dq), theirs.step(q, dq)
        assert np.all(np.isfinite(tau)) and np.all(np.isfinite(tau_ref)), f"step {k}"
        rep, rr = ours.report, theirs.report
        assert_energies_and_flags_agree(rep, rr, f"step {k}")
        n_singular += rep.singular
        max_dtau = max(max_dtau, float(np.max(np.abs(tau - tau_ref))))
    assert n_singular > 10 and not rep.singular
    assert max_dtau <= 1e-8


@pytest.mark.parametrize("variant", ["bypass", "constant"])
def test_beta_cap_and_w1_zero(variant: str) -> None:
    """Held still at q0, then at 1 % of q0's distance from q_d (w1 drops 10⁴×: β hits β_max
    and w2 is lowered to β_max² w1), then exactly at q_d (w1 = 0: β keeps its value)."""
    q_d = np.array([0.0, 0.0, 0.0, -0.5 * np.pi, 0.0, 0.8 * np.pi, 0.0])
    q0 = np.array([0.3, -0.4, 0.2, -1.9, 0.2, 2.2, 0.4])
    ours = spec_controller(variant=variant)
    theirs = ref.ReferenceController(variant=variant)
    fired: set[str] = set()
    dq = np.zeros(7)
    for k in range(600):
        q = q0 if k < 100 else (q_d + 0.01 * (q0 - q_d) if k < 300 else q_d)
        tau, tau_ref = ours.step(q, dq), theirs.step(q, dq)
        assert float(np.max(np.abs(tau - tau_ref))) <= 1e-10, f"step {k}"
        rep, rr = ours.report, theirs.report
        fired |= assert_energies_and_flags_agree(rep, rr, f"step {k}")
        assert_beta_close(rep.beta, rr["beta"], rr["error_energy"], f"step {k}")
    if variant == "bypass":
        assert {"beta_capped", "w1_zero"} <= fired, fired
