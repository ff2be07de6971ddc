"""Hypothesis strategies for what the world can throw at an nsb controller, and the profiles.

Used by ``test_properties.py`` (plant-free) and ``test_closed_loop_properties.py`` (MuJoCo). The
shapes mirror the Rust proptest suite (``crates/nsb-core/tests/properties.rs``):

- :func:`params`: controller keyword parameters, gains log-uniform over decades (scalar or
  diagonal), ``E_t,max`` from 10 mJ to 100 J with ``E_t,init`` down to 1e-3 of it, ``β_max``
  from 0.5 to 10, ``dt`` from 0.25 to 4 ms, the libfranka torque rate (1000 N·m/s) or any
  from 100 to 10⁴;
- :func:`starts`: start poses strictly inside ``Robot.lower_limits``/``upper_limits``, exactly at
  ``q_d`` (``w1 = 0``), or the tests' home pose;
- :func:`motions`: consistent joint trajectories ``q_{k+1} = q_k + dt·dq_k`` with still, smooth
  (sines) or jerky (piecewise-constant) ``dq``;
- :func:`pushes`: the measured human wrench: none (the observer estimates it), smooth,
  step-like, impulsive, sign flips, or adversarial (along the sign of ``v_d``, pumping energy
  into the admittance, or of the TCP twist in closed loop).

Hypothesis draws the structure (kinds, amplitudes, periods, step counts, the start pose); the
bulk of each sequence comes from a drawn seed through numpy's PCG64, so a shrunk counterexample
is a small readable :class:`Case` and replays exactly.

Profiles (``NSB_HYPOTHESIS_PROFILE``, default ``default``): see :data:`EXAMPLES`. Every profile
uses ``derandomize=False`` and one persistent example database, ``tests/.hypothesis/examples``
(gitignored by ``.hypothesis/``; the same place whatever the working directory): hypothesis keeps
every shrunk counterexample there and replays it first on the next run, so a failure found by
the long profile is retried by the default one. A bug found also gets a plain test, named
``test_regression_<what>``, in the test file of the property that found it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from hypothesis import HealthCheck, Phase, assume, settings
from hypothesis import strategies as st
from hypothesis.database import DirectoryBasedExampleDatabase

import nsb

Array = npt.NDArray[np.float64]

TESTS = Path(__file__).resolve().parent
DATABASE = TESTS / ".hypothesis" / "examples"

PROFILE = os.environ.get("NSB_HYPOTHESIS_PROFILE", "default")

EXAMPLES: dict[str, dict[str, int]] = {
    # ~20 s for both property modules together on the 2-core dev machine.
    "default": {"plant_free": 150, "replay": 60, "closed_loop": 16},
    # ~3.5 min: for a change to the core or before a release.
    "long": {"plant_free": 2000, "replay": 500, "closed_loop": 150},
}
"""Examples per run of each property, per profile. Each plant-free example runs both variants
on up to 400 steps; each closed-loop one runs both variants for 1–3 s of MuJoCo time."""

if PROFILE not in EXAMPLES:
    raise RuntimeError(f"NSB_HYPOTHESIS_PROFILE={PROFILE!r}: expected one of {sorted(EXAMPLES)}")

for _name in EXAMPLES:
    settings.register_profile(
        f"nsb-{_name}",
        database=DirectoryBasedExampleDatabase(str(DATABASE)),
        derandomize=False,
        deadline=None,  # a closed-loop example takes a second; timing is not the property
        print_blob=True,  # a failure prints @reproduce_failure(...) as well
        # No explain phase: it re-runs a failing closed-loop case hundreds of times (minutes).
        phases=[Phase.explicit, Phase.reuse, Phase.generate, Phase.target, Phase.shrink],
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
settings.load_profile(f"nsb-{PROFILE}")


def examples(kind: str) -> int:
    """Examples per run of a property of ``kind`` in the selected profile."""
    return EXAMPLES[PROFILE][kind]


ROBOT = nsb.Robot()
LOWER = ROBOT.lower_limits
UPPER = ROBOT.upper_limits
HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
Q_DESIRED = np.array([0.0, 0.0, 0.0, -0.5 * math.pi, 0.0, 0.8 * math.pi, 0.0])
WRENCH_SCALE = np.array([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])
"""Human wrench amplitudes are N on the forces and 0.1 × that in N·m on the torques."""


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------


def decades(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Log-uniform over ``[10^lo, 10^hi]``."""
    return st.floats(lo, hi).map(lambda e: float(10.0**e))


def diagonal(n: int, lo: float = -1.0, hi: float = 2.0) -> st.SearchStrategy[Any]:
    """A gain: a scalar or an ``n``-diagonal (a tuple), log-uniform per element."""
    return st.one_of(decades(lo, hi), st.tuples(*[decades(lo, hi)] * n))


def task_stiffness(lo: float = -1.0, hi: float = 2.0) -> st.SearchStrategy[tuple[float, ...]]:
    """``K_a,i`` with an isotropic rotational block: the books are exact to first order in dt
    only for that shape (``Params::task_position_gain``), and the tolerances are O(dt)."""
    return st.tuples(decades(lo, hi), decades(lo, hi), decades(lo, hi), decades(lo, hi)).map(
        lambda g: (g[0], g[1], g[2], g[3], g[3], g[3])
    )


LOG_DT = (math.log10(2.5e-4), math.log10(4e-3))


@st.composite
def params(
    draw: st.DrawFn, *, gains: tuple[float, float] = (-1.0, 2.0), tank: tuple[float, float] = (-2.0, 2.0)
) -> dict[str, Any]:
    """Keyword parameters of ``nsb.Controller`` (see the module docstring); ``gains`` and
    ``tank`` (``E_t,max``) are ranges of decades."""
    lo, hi = gains
    tank_max = draw(decades(*tank))
    fraction = draw(decades(-3.0, 0.0))
    drawn = {
        "virtual_mass": draw(diagonal(6, lo, hi)),
        "virtual_damping": draw(diagonal(6, lo, hi)),
        "observer_gain": draw(diagonal(7, lo, hi)),
        "task_velocity_gain": draw(diagonal(6, lo, hi)),
        "task_position_gain": draw(task_stiffness(lo, hi)),
        "nullspace_stiffness": draw(diagonal(7, lo, hi)),
        "nullspace_damping": draw(diagonal(7, lo, hi)),
        "tank_max": tank_max,
        "tank_initial": min(tank_max * fraction, tank_max),
        "beta_max": draw(st.floats(0.5, 10.0)),
        "dt": draw(decades(*LOG_DT)),  # 0.25 ms … 4 ms
        "torque_rate_max": draw(st.one_of(st.just(1000.0), decades(2.0, 4.0))),
        "tank_share": draw(st.sampled_from(nsb.TANK_SHARES)),  # spec §5c: paper or implicit
    }
    # Since issue 12 the controller refuses an admittance model unstable at its dt (an
    # eigenvalue of dt Λ̄⁻¹μ̄ ≥ 2; diagonal gains here, so per axis): a few percent of draws.
    rate = np.diag(gain_matrix(drawn["virtual_damping"], 6)) / np.diag(gain_matrix(drawn["virtual_mass"], 6))
    assume(float(np.max(rate)) * drawn["dt"] < 2.0)
    return drawn


def gain_matrix(value: Any, n: int) -> Array:
    """The ``n×n`` matrix of a scalar or diagonal gain drawn by :func:`diagonal`."""
    return np.diag(np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy())


# ---------------------------------------------------------------------------------------------
# Start poses
# ---------------------------------------------------------------------------------------------


def inside_limits(margin: float = 0.05) -> st.SearchStrategy[Array]:
    """A pose strictly inside the joint limits, ``margin`` of each range away from them."""
    fraction = st.floats(margin, 1.0 - margin)
    return st.tuples(*[fraction] * 7).map(lambda f: LOWER + np.asarray(f) * (UPPER - LOWER))


def starts(margin: float = 0.05) -> st.SearchStrategy[Array]:
    """Mostly :func:`inside_limits`; sometimes exactly ``q_d`` (``w1 = 0``) or the home pose."""
    return st.one_of(
        inside_limits(margin), inside_limits(margin), inside_limits(margin),
        st.just(Q_DESIRED), st.just(HOME),
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Joint motion (plant-free) and the human wrench
# ---------------------------------------------------------------------------------------------

SEEDS = st.integers(0, 2**32 - 1)


@dataclass(frozen=True)
class Motion:
    """How the joints move: ``kind`` is ``still``, ``smooth`` (``dq_i = A a_i cos(ω_i t + φ_i)``,
    ``a_i ∈ [0.2, 1]``, ``ω_i ∈ [0.5, 30]`` rad/s) or ``jerky`` (a new uniform ``dq ∈ [−A, A]⁷``
    every ``hold`` steps)."""

    kind: str
    amplitude: float = 0.0
    hold: int = 1
    seed: int = 0


def motions() -> st.SearchStrategy[Motion]:
    amplitude = st.floats(0.0, 1.5)
    return st.one_of(
        st.just(Motion("still")),
        st.builds(Motion, st.just("smooth"), amplitude, st.just(1), SEEDS),
        st.builds(Motion, st.just("jerky"), amplitude, st.integers(1, 20), SEEDS),
    )


@dataclass(frozen=True)
class Push:
    """The human wrench ``[f; m]`` (N, N·m; torques scaled by :data:`WRENCH_SCALE`):

    - ``observed``: none measured, the momentum observer estimates it (plant-free only);
    - ``smooth``: sines, ``ω ∈ [0.1, 20]`` rad/s;
    - ``steps``: piecewise constant, a new uniform level every ``hold`` steps;
    - ``impulses``: zero but for single-step impulses with probability ``rate``;
    - ``flips``: one random direction whose sign flips every ``hold`` steps;
    - ``pump``: adversarial, along the sign of the admittance twist ``v_d`` (plant-free) or of
      the TCP twist (closed loop), pumping energy in.
    """

    kind: str
    amplitude: float = 0.0
    hold: int = 1
    rate: float = 0.0
    seed: int = 0


def pushes(*, observed: bool = True, max_log_amplitude: float = 2.5) -> st.SearchStrategy[Push]:
    amplitude = decades(-2.0, max_log_amplitude)
    kinds = [
        st.builds(Push, st.just("smooth"), amplitude, seed=SEEDS),
        st.builds(Push, st.just("steps"), amplitude, st.integers(1, 200), seed=SEEDS),
        st.builds(Push, st.just("impulses"), decades(0.0, max_log_amplitude + 0.5),
                  rate=st.floats(0.0, 0.2), seed=SEEDS),
        st.builds(Push, st.just("flips"), amplitude, st.integers(1, 5), seed=SEEDS),
        st.builds(Push, st.just("pump"), amplitude, seed=SEEDS),
    ]  # fmt: skip
    if observed:
        kinds.insert(0, st.just(Push("observed")))
    return st.one_of(*kinds)


class WrenchSource:
    """The wrench sequence of a :class:`Push`, step by step (deterministic given the push).

    ``next(k, t, direction)``: the wrench at step ``k`` (time ``t``), or ``None`` for
    ``observed``; ``direction`` is the 6-vector whose signs an adversarial ``pump`` follows.
    """

    def __init__(self, push: Push) -> None:
        self.push = push
        rng = np.random.default_rng(push.seed)
        self.omega = rng.uniform(0.1, 20.0, 6)
        self.phase = rng.uniform(0.0, 6.3, 6)
        self.rng = np.random.default_rng([push.seed, 1])
        self.level = np.zeros(6)
        self.out = np.zeros(6)

    def _random(self) -> Array:
        return self.rng.uniform(-1.0, 1.0, 6) * WRENCH_SCALE * self.push.amplitude

    def next(self, k: int, t: float, direction: Array) -> Array | None:
        p = self.push
        w = self.out
        if p.kind == "observed":
            return None
        if p.kind == "smooth":
            w[:] = p.amplitude * WRENCH_SCALE * np.sin(self.omega * t + self.phase)
        elif p.kind == "steps":
            if k % p.hold == 0:
                self.level = self._random()
            w[:] = self.level
        elif p.kind == "impulses":
            w[:] = self._random() if self.rng.uniform() < p.rate else 0.0
        elif p.kind == "flips":
            if k == 0:
                self.level = self._random()
            w[:] = self.level if (k // p.hold) % 2 == 0 else -self.level
        elif p.kind == "pump":
            s = np.sign(direction)
            ties = s == 0
            if ties.any():
                s[ties] = np.sign(self.rng.uniform(-1.0, 1.0, int(ties.sum())))
            w[:] = s * p.amplitude * WRENCH_SCALE
        else:
            raise ValueError(p.kind)
        return w


@dataclass(frozen=True)
class Case:
    """One plant-free run: parameters, start pose, joint motion, human wrench, step count."""

    params: dict[str, Any]
    start: Array
    motion: Motion
    push: Push
    steps: int


def cases(max_steps: int = 400) -> st.SearchStrategy[Case]:
    return st.builds(Case, params(), starts(), motions(), pushes(), st.integers(2, max_steps))


class JointInputs:
    """The prescribed joint trajectory of a :class:`Motion`: ``(q_k, dq_k)`` for step ``k``, with
    ``q_{k+1} = q_k + dt·dq_k`` exactly (in floating point, as the controller sees it)."""

    def __init__(self, motion: Motion, q0: Array, dt: float) -> None:
        self.motion = motion
        self.dt = dt
        self.q = np.array(q0, dtype=float)
        rng = np.random.default_rng(motion.seed)
        self.a = rng.uniform(0.2, 1.0, 7)
        self.omega = rng.uniform(0.5, 30.0, 7)
        self.phase = rng.uniform(0.0, 6.3, 7)
        self.rng = np.random.default_rng([motion.seed, 2])
        self.level = np.zeros(7)

    def next(self, k: int) -> tuple[Array, Array]:
        m = self.motion
        if m.kind == "still":
            dq = np.zeros(7)
        elif m.kind == "smooth":
            dq = m.amplitude * self.a * np.cos(self.omega * (k * self.dt) + self.phase)
        elif m.kind == "jerky":
            if k % m.hold == 0:
                self.level = self.rng.uniform(-m.amplitude, m.amplitude, 7)
            dq = self.level.copy()
        else:
            raise ValueError(m.kind)
        q = self.q
        self.q = q + dq * self.dt
        return q, dq


# ---------------------------------------------------------------------------------------------
# Closed loop (MuJoCo): who acts on the robot
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hand:
    """A :class:`nsb.sim.Person` (spring-damper hand) tracing a :class:`nsb.sim.PolylinePath`
    from the start TCP position: ``headings`` (deg) of sides of ``side_length`` m in
    ``side_time`` s each, from ``t_start``; ``stiffness`` N/m (damping 0.1 s × that)."""

    headings: tuple[float, ...]
    side_length: float
    side_time: float
    t_start: float
    stiffness: float


def hands() -> st.SearchStrategy[Hand]:
    return st.builds(
        Hand,
        st.lists(st.floats(-180.0, 180.0), min_size=1, max_size=4).map(tuple),
        st.floats(0.01, 0.15),
        st.floats(0.2, 1.5),
        st.floats(0.0, 0.5),
        decades(1.0, 2.5),
    )


class AppliedWrench:
    """A random wrench applied at the TCP (``τ_h = Jᵀ w``), shaped by a :class:`Push`; for the
    ``pump`` kind its signs follow the TCP twist ``J dq`` (adversarial: it always does positive
    work); the moments are further scaled by ``moment_scale``. Duck-types :class:`nsb.sim.Person`
    for :func:`nsb.sim.simulate`: ``start``, ``act``, ``wrench``, ``hand_position``; in contact
    from ``t_on`` to ``t_off``."""

    def __init__(self, push: Push, dt: float, t_on: float = 0.0, t_off: float = math.inf,
                 moment_scale: float = 1.0) -> None:  # fmt: skip
        self.source = WrenchSource(push)
        self.scale = np.array([1.0, 1.0, 1.0, moment_scale, moment_scale, moment_scale])
        self.dt = dt
        self.t_on, self.t_off = t_on, t_off
        self.wrench = np.zeros(6)
        self.hand_position = np.full(3, np.nan)
        self._twist = np.zeros(6)

    def start(self, rotation: Array) -> None:
        del rotation

    def act(self, t: float, position: Array, rotation: Array, jacobian: Array, dq: Array,
            tau_out: Array) -> bool:  # fmt: skip
        del rotation
        self.hand_position[:] = position
        if not (self.t_on <= t <= self.t_off):
            self.wrench[:] = 0.0
            tau_out[:] = 0.0
            return False
        np.dot(jacobian, dq, out=self._twist)
        w = self.source.next(int(round(t / self.dt)), t, self._twist)
        assert w is not None
        np.multiply(w, self.scale, out=self.wrench)
        np.dot(jacobian.T, self.wrench, out=tau_out)
        return True


@dataclass(frozen=True)
class Shove:
    """A :class:`Push` applied as a wrench at the TCP from ``t = 0`` to ``t_off`` (s), its moments
    scaled by a further 0.1 (so 0.01 N·m per N): the wrist's small inertia would otherwise spin
    up into its limits once the tank is empty."""

    push: Push
    t_off: float


@dataclass(frozen=True)
class ClosedCase:
    """One closed-loop run: parameters, start pose, who acts (a :class:`Hand` or a
    :class:`Shove`), duration (s)."""

    params: dict[str, Any]
    start: Array
    actor: Hand | Shove
    duration: float


def closed_cases() -> st.SearchStrategy[ClosedCase]:
    # Gains over two decades around the paper's (0.3 … 30), tanks from 0.1 J; start poses 20 %
    # inside the limits; wrenches of 0.1–10 N for at most 1 s: so that a 1–3 s run mostly stays
    # off the joint limits even once the tank is empty and the arm moves freely (MuJoCo's limit
    # constraints do work the books cannot see; such runs are rejected, see the test).
    shoves = st.builds(Shove, pushes(observed=False, max_log_amplitude=1.0), st.floats(0.05, 1.0))
    return st.builds(
        ClosedCase,
        params(gains=(-0.5, 1.5), tank=(-1.0, 2.0)),
        inside_limits(0.2),
        st.one_of(hands(), shoves),
        st.floats(1.0, 3.0),
    )
