"""The settings of the paper's experiment (``experiment.md``), in one place.

:class:`Config` holds every default of the experiment; :class:`nsb.sim.Person`,
:class:`nsb.sim.HexagonPath` and the ``nsb experiment`` command line read theirs from it. This
module imports neither MuJoCo nor the simulation, so the command line can build its parser (and
``nsb info`` run) without the ``sim`` extra. :mod:`nsb.experiment` re-exports its names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import nsb

Q0 = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)
"""Start configuration, rad (at rest)."""

VARIANTS: tuple[str, ...] = nsb.VARIANTS
"""The controllers, in the order they run: the core's list (:data:`nsb.VARIANTS`, baseline
first)."""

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

    @property
    def contact_interval(self) -> tuple[float, float]:
        """``[start, end]`` of the contact, clipped to the run."""
        end = self.contact_start + PATH_SIDES * self.side_time
        return self.contact_start, min(end, self.duration)
