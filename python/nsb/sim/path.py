"""Hand paths for the simulated person: callables ``t -> (p_h, dp_h, in_contact)``.

A path gives, at time ``t``, the target position of the person's hand ``p_h`` (3,), its
velocity ``dp_h`` (3,) and whether the hand holds the robot. Any callable with that signature
can drive :class:`nsb.sim.Person`; :class:`HexagonPath` is the path of the paper's experiment
(``experiment.md``): two connected hexagons in the x–y plane, traced side by side with a
minimum-jerk profile.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from nsb.experiment_config import PATH_SIDES, Config

Array = npt.NDArray[np.float64]

HandPath = Callable[[float], tuple[Array, Array, bool]]
"""``t -> (p_h, dp_h, in_contact)``; the arrays may be reused between calls (copy to keep)."""

HEXAGON_A = (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)
"""Headings of hexagon A, degrees: counter-clockwise, first side along +x."""
HEXAGON_B = (0.0, -60.0, -120.0, -180.0, -240.0, -300.0)
"""Headings of hexagon B, degrees: clockwise, first side along +x."""
assert len(HEXAGON_A + HEXAGON_B) == PATH_SIDES  # the experiment's contact interval counts them


def min_jerk(u: float) -> tuple[float, float]:
    """Minimum-jerk profile ``s(u) = 10u³ − 15u⁴ + 6u⁵`` and ``ds/du``, ``u`` clipped to [0, 1]."""
    if u <= 0.0:
        return 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0
    u2 = u * u
    return u2 * u * (10.0 - 15.0 * u + 6.0 * u2), 30.0 * u2 * (1.0 - u) * (1.0 - u)


class PolylinePath:
    """A hand path along straight sides, each traced in ``side_time`` with minimum jerk.

    The hand rests at ``start`` until ``t_start``, then traces the sides given by their
    ``headings`` (degrees, in the x–y plane, 0° = +x) and ``side_length``, one after the other,
    and rests at the last vertex afterwards. It is in contact from ``t_start`` to the end of the
    last side (inclusive), and not outside that interval.
    """

    def __init__(
        self,
        start: npt.ArrayLike,
        headings: Sequence[float],
        *,
        side_length: float = Config.side_length,
        side_time: float = Config.side_time,
        t_start: float = Config.contact_start,
    ) -> None:
        if side_time <= 0.0:
            raise ValueError("side_time must be positive")
        self.start = np.array(start, dtype=float).reshape(3)
        self.headings = tuple(float(h) for h in headings)
        self.side_length = float(side_length)
        self.side_time = float(side_time)
        self.t_start = float(t_start)
        rad = np.radians(self.headings)
        self._steps = self.side_length * np.column_stack([np.cos(rad), np.sin(rad), np.zeros(len(rad))])
        self.vertices = self.start + np.vstack([np.zeros(3), np.cumsum(self._steps, axis=0)])
        """The ``len(headings) + 1`` vertices, from ``start``."""
        self.t_end = self.t_start + len(self.headings) * self.side_time
        self._p = np.zeros(3)
        self._dp = np.zeros(3)

    @property
    def contact_interval(self) -> tuple[float, float]:
        """``(t_start, t_end)``: the interval in which the hand holds the robot."""
        return self.t_start, self.t_end

    def __call__(self, t: float) -> tuple[Array, Array, bool]:
        p, dp = self._p, self._dp
        n = len(self.headings)
        tau = (t - self.t_start) / self.side_time
        if tau < 0.0 or n == 0:
            p[:] = self.start
            dp[:] = 0.0
        elif tau >= n:
            p[:] = self.vertices[n]
            dp[:] = 0.0
        else:
            i = min(int(math.floor(tau)), n - 1)
            s, ds = min_jerk(tau - i)
            step = self._steps[i]
            p[:] = self.vertices[i] + s * step
            dp[:] = (ds / self.side_time) * step
        return p, dp, self.t_start <= t <= self.t_end


class HexagonPath(PolylinePath):
    """The experiment's path: hexagon A then hexagon B from ``start`` (both close at ``start``).

    Defaults as in ``experiment.md`` (read from :class:`nsb.experiment.Config`): sides of 0.10 m
    in 2 s each, from ``t = 2 s``, so the hand is in contact from 2 s to 26 s.
    """

    def __init__(
        self,
        start: npt.ArrayLike,
        *,
        side_length: float = Config.side_length,
        side_time: float = Config.side_time,
        t_start: float = Config.contact_start,
    ) -> None:
        super().__init__(
            start,
            HEXAGON_A + HEXAGON_B,
            side_length=side_length,
            side_time=side_time,
            t_start=t_start,
        )
