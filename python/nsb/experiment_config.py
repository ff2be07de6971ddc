"""The settings of the paper's experiment (``experiment.md``), in one place.

:class:`Config` holds every default of the experiment; :class:`nsb.sim.Person`,
:class:`nsb.sim.HexagonPath` and the ``nsb experiment`` command line read theirs from it. This
module imports neither MuJoCo nor the simulation, so the command line can build its parser (and
``nsb info`` run) without the ``sim`` extra. :mod:`nsb.experiment` re-exports its names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import nsb

if TYPE_CHECKING:
    from nsb.sim import Plant

Q0 = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)
"""Start configuration, rad (at rest)."""

VARIANTS: tuple[str, ...] = nsb.VARIANTS
"""The controllers, in the order they run: the core's list (:data:`nsb.VARIANTS`, baseline
first)."""

BOOKS: tuple[str, ...] = nsb.BOOKS
"""The ways to keep the energy books (the controller parameter ``books``, spec §5b): the core's
list (:data:`nsb.BOOKS`)."""

NAMED_PARAMS: dict[str, tuple[str, ...]] = {
    "books": nsb.BOOKS,
    "tank_share": nsb.TANK_SHARES,
    "envelope": nsb.ENVELOPES,
}
"""The controller parameters whose values are names, with the names the core accepts (its
lists, :data:`nsb.BOOKS`, :data:`nsb.TANK_SHARES` and :data:`nsb.ENVELOPES`): ``nsb experiment
--param``, ``nsb sweep --grid`` and :func:`nsb.sweep.plot` read them from here."""

UNBOUNDED_PARAMS = ("tcp_speed_limit", "tcp_angular_speed_limit")
"""The controller parameters that take ``inf`` (no limit, ``docs/spec/controller.md`` §8.2): the
command line lets ``inf`` through for these only (NaN and ``-inf`` never)."""

DURATION_MAX = 600.0
"""Longest run, s (20 × the paper's 30 s): a run records every 1 kHz step in memory, about
0.8 kB a step and variant, so 600 s is about 1 GB for the two variants."""

SWEEP_POINTS_MAX = 100_000
"""Most points of one sweep (``nsb sweep``, :func:`nsb.sweep.grid`): each runs the experiment
(seconds), so more is a mistake, and a grid of 10⁸ points would not fit in memory."""

PATH_SIDES = 12
"""Sides of the path: two hexagons (:data:`nsb.sim.HEXAGON_A` + :data:`nsb.sim.HEXAGON_B`)."""


@dataclass
class Config:
    """The experiment's settings; the defaults are those of ``experiment.md``."""

    duration: float = 30.0
    """Length of each run, s."""
    hand_stiffness: float = 300.0
    """Translational stiffness of the person's hand, N/m."""
    hand_damping: float = 30.0
    """Translational damping of the person's hand, N·s/m."""
    hand_rotational_stiffness: float = 5.0
    """Orientation-hold stiffness, N·m/rad."""
    hand_rotational_damping: float = 0.5
    """Orientation-hold damping, N·m·s/rad."""
    side_length: float = 0.10
    """Hexagon side, m."""
    side_time: float = 2.0
    """Time per side, s."""
    contact_start: float = 2.0
    """Time the hand takes hold and starts the path, s."""
    q0: tuple[float, ...] = Q0
    """Start configuration, rad."""
    params: dict[str, Any] = field(default_factory=dict)
    """Controller parameters (``nsb.Controller`` keyword arguments) for both runs."""
    variants: tuple[str, ...] = VARIANTS
    """Which controllers to run."""
    urdf: str | None = None
    """Another arm's URDF file (default: the bundled Panda); needs :attr:`tcp`."""
    tcp: str | None = None
    """The TCP link of :attr:`urdf`."""
    base: str | None = None
    """The base link of :attr:`urdf` (default: its root)."""
    locked: dict[str, float] = field(default_factory=dict)
    """Joints of :attr:`urdf` locked at a value (``nsb.Robot.from_urdf``'s ``locked``)."""
    compare_books: bool = True
    """Also run every variant with the other energy books (``books`` = ``"paper"`` /
    ``"sampled"``, spec §5b) and put both side by side in the summary (``summary["books"]``)."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first setting that cannot make an experiment: a
        non-finite or non-positive length or time (or a bool), a negative or non-finite hand
        gain, a run longer than :data:`DURATION_MAX`, a run that ends before the contact starts
        (its figures are taken over the contact), an unknown variant."""

        def finite(name: str, minimum: float, strict: bool) -> float:
            value = getattr(self, name)
            if isinstance(value, bool):
                raise ValueError(f"{name}: expected a number, got {value!r}")
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{name}: expected a number, got {value!r}") from None
            if not math.isfinite(v) or v < minimum or (strict and v == minimum):
                bound = f"> {minimum:g}" if strict else f"≥ {minimum:g}"
                raise ValueError(f"{name}: must be finite and {bound}, got {value!r}")
            return v

        duration = finite("duration", 0.0, True)
        if duration > DURATION_MAX:
            raise ValueError(f"duration: at most {DURATION_MAX:g} s (DURATION_MAX), got {self.duration!r}")
        for name in ("side_length", "side_time"):
            finite(name, 0.0, True)
        for name in ("hand_stiffness", "hand_damping", "hand_rotational_stiffness", "hand_rotational_damping"):
            finite(name, 0.0, False)
        start = finite("contact_start", 0.0, False)
        if duration <= start:
            raise ValueError(
                f"duration: {duration:g} s ends before the contact starts ({start:g} s); the "
                "experiment's figures are taken over the contact interval"
            )
        if len(self.q0) != 7 or not all(_finite_number(v) for v in self.q0):
            raise ValueError(f"q0: expected 7 finite joint positions, got {self.q0!r}")
        for v in self.variants:
            if v not in VARIANTS:
                raise ValueError(f"variant: {v!r} is not one of {VARIANTS}")

    def robot(self) -> nsb.Robot:
        """The controller's robot: the bundled Panda, or :attr:`urdf` with its options."""
        if self.urdf is None:
            return nsb.Robot()
        if self.tcp is None:
            raise ValueError("tcp: name the TCP link of the URDF")
        return nsb.Robot.from_urdf(self.urdf, self.tcp, base=self.base, locked=self.locked)

    def plant(self, timestep: float) -> Plant:
        """The MuJoCo plant of the same model (the same joints locked); needs the ``sim`` extra."""
        from nsb.sim import Plant

        if self.urdf is None:
            return Plant(timestep=timestep)
        return Plant(self.urdf, self.tcp, timestep=timestep, base=self.base, locked=self.locked)

    @property
    def books(self) -> str:
        """The book-keeping mode of the main runs (the parameter ``books``): the paper's unless
        :attr:`params` says otherwise, since the paper's figures are stated in its books (the
        library's default is ``"sampled"``)."""
        return str(self.params.get("books", "paper"))

    @property
    def contact_interval(self) -> tuple[float, float]:
        """``[start, end]`` of the contact, clipped to the run."""
        end = self.contact_start + PATH_SIDES * self.side_time
        return self.contact_start, min(end, self.duration)


def _finite_number(value: Any) -> bool:
    """A finite int or float, not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
