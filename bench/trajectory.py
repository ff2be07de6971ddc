"""The smooth joint trajectory around the experiment's start pose (every joint moving) with a
smoothly varying wrench, along which the agreement test (tests/test_reference_controller.py)
steps nsb and the reference controller; bench/replay_compare.py replays it (the "smooth" and
"wrench x…" sequences) and bench/pinocchio_bench.py times the dynamics on it. One copy, here.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
"""The experiment's start pose, rad: the trajectory's centre."""
AMPLITUDE = 0.3 * np.array([1.0, 0.8, 0.6, 0.5, 0.7, 0.4, 0.9])
"""Each joint's amplitude, rad."""
OMEGA = 2 * np.pi * np.array([0.5, 0.7, 0.3, 0.9, 0.6, 0.4, 0.8])
"""Each joint's angular frequency, rad/s."""


def joints(t: float) -> tuple[Array, Array]:
    """``q(t) = Q0 + A sin(ωt)`` and ``dq(t) = A ω cos(ωt)``."""
    return Q0 + AMPLITUDE * np.sin(OMEGA * t), AMPLITUDE * OMEGA * np.cos(OMEGA * t)


def wrench(t: float, scale: float = 1.0) -> Array:
    """The wrench at ``t`` (N, N·m), times ``scale``."""
    return scale * np.array(
        [
            5 * np.sin(3 * t),
            3 * np.cos(2 * t),
            -4 * np.sin(t),
            0.5 * np.sin(4 * t),
            0.3 * np.cos(5 * t),
            0.2 * np.sin(2 * t),
        ]
    )


def smooth(
    n: int, wrench_scale: float = 1.0, dt: float = 1e-3, pace: float = 1.0
) -> Iterator[tuple[Array, Array, Array]]:
    """``(q, dq, wrench)`` at ``t = k dt`` for ``k < n``; with ``pace`` the joints move along the
    same path that much faster (``q(pace·t)``, ``pace·dq(pace·t)``)."""
    for k in range(n):
        t = k * dt
        q, dq = joints(pace * t)
        yield q, pace * dq, wrench(t, wrench_scale)


Q_DESIRED = np.array([0.0, 0.0, 0.0, -0.5 * np.pi, 0.0, 0.8 * np.pi, 0.0])
"""The controller's default ``q_d`` (Table I), rad: where :func:`settling` ends."""


def settling(n: int, dt: float = 1e-3) -> Iterator[tuple[Array, Array]]:
    """``(q, dq)`` of the arm settling onto ``q_d``: each joint ``0.05 e^(−t/τ) sin(ωt + φ)``
    rad about :data:`Q_DESIRED`, ``τ`` = 0.47 s, so that the null-space error energy ``w1``
    falls by ~10¹¹ over 6 s (from ~1e-2 J), through the range where ``β = √(w2/w1)`` is steep."""
    tau = 0.47
    phase = np.linspace(0.3, 2.1, 7)
    for k in range(n):
        t = k * dt
        decay = 0.05 * np.exp(-t / tau)
        sine, cosine = np.sin(OMEGA * t + phase), np.cos(OMEGA * t + phase)
        yield Q_DESIRED + decay * sine, decay * (OMEGA * cosine - sine / tau)
