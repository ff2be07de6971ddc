"""The README's *tank's share at a small budget* table: ``tank_share="paper"`` against
``"implicit"`` (spec §5c), bypass controller, 1 kHz.

    .venv/bin/python bench/tank_share_bench.py        # MUJOCO_GL is not needed (no rendering)

1. The "wrench x6" replay of ``bench/replay_compare.py`` (open loop), both book modes: the steps
   where β switches between 0 and > 0 with the valve open (σ = 1 on both steps).
   And the arm settling onto ``q_d`` (``bench/trajectory.py``'s ``settling``, no measured wrench):
   the same count, how many of those came one step after the previous, and the smallest gap.
2. MuJoCo closed loop (``nsb.experiment``): hand 1000 N/m, 0.2 m square, a 2 J tank (1 J at the
   start), 15 s: the same count.
3. ``nsb experiment`` at its defaults: whether every summary figure agrees between the two rules,
   and the largest torque difference.

(The one-ulp nudge row is ``bench/replay_compare.py`` with ``--old-args``/``--new-args
"--tank-share implicit"``, the cost row ``PY_CG=0 TANK_SHARE=implicit bash bench/callgrind.sh``.)
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from pathlib import Path

import numpy as np

import nsb
from nsb import experiment
from nsb.experiment_config import Config

sys.path.insert(0, str(Path(__file__).resolve().parent))
import trajectory  # noqa: E402
from replay_compare import sequences  # noqa: E402  (the replay's input sequences, one definition)


def switch_steps(beta: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The steps (after the first) where β goes from 0 to > 0 or back while σ = 1 on both steps."""
    switched = (beta[1:] == 0) != (beta[:-1] == 0)
    return np.flatnonzero(switched & (sigma[1:] > 0) & (sigma[:-1] > 0))


def flips(beta: np.ndarray, sigma: np.ndarray) -> int:
    """How many :func:`switch_steps`."""
    return len(switch_steps(beta, sigma))


def open_loop(
    steps: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]], rule: str, books: str
) -> tuple[np.ndarray, np.ndarray]:
    """β and σ of the bypass controller stepped along ``(q, dq, wrench)``."""
    c = nsb.Controller(variant="bypass", books=books, tank_share=rule)
    beta, sigma = [], []
    for q, dq, wrench in steps:
        c.step(q, dq, wrench=wrench)
        beta.append(c.report.beta)
        sigma.append(c.report.sigma)
    return np.array(beta), np.array(sigma)


def replay(rule: str, books: str) -> int:
    rows = sequences()["wrench x6"]
    return flips(*open_loop(((row[:7], row[7:14], row[14:]) for row in rows), rule, books))


def settling(rule: str, books: str) -> tuple[int, int, int]:
    """Switches while the arm settles onto q_d: (count, consecutive, smallest gap in steps)."""
    steps = ((q, dq, np.zeros(6)) for q, dq in trajectory.settling(6000))
    at = switch_steps(*open_loop(steps, rule, books))
    gaps = np.diff(at)
    return len(at), int(np.sum(gaps == 1)), int(gaps.min()) if len(gaps) else 0


def closed_loop(rule: str) -> int:
    config = Config(
        hand_stiffness=1000.0,
        side_length=0.2,
        duration=15.0,
        params={"tank_max": 2.0, "tank_initial": 1.0, "tank_share": rule},
        variants=("bypass",),
        compare_books=False,
    )
    rec = experiment.run(config, log=False).recordings["bypass"]
    return flips(rec["beta"], rec["sigma"])


def main() -> None:
    for books in nsb.BOOKS:
        counts = {rule: replay(rule, books) for rule in nsb.TANK_SHARES}
        print(f"replay wrench x6, books={books}: flips paper {counts['paper']}, implicit {counts['implicit']}")
        settled = {rule: settling(rule, books) for rule in nsb.TANK_SHARES}
        print(f"settling onto q_d, books={books}: " + "; ".join(
            f"{rule} {n} flips, {consecutive} consecutive, smallest gap {gap}"
            for rule, (n, consecutive, gap) in settled.items()))  # fmt: skip
    print(f"MuJoCo, hand 1000 N/m, 0.2 m, 2 J tank, 15 s: flips paper {closed_loop('paper')}, "
          f"implicit {closed_loop('implicit')}")  # fmt: skip
    results = {
        rule: experiment.run(Config(params={"tank_share": rule}, compare_books=False), log=False)
        for rule in nsb.TANK_SHARES
    }
    tables = {rule: experiment.format_table(r.summary) for rule, r in results.items()}
    paper, implicit = (results[rule].recordings["bypass"] for rule in ("paper", "implicit"))
    print(f"nsb experiment: summary tables identical: {tables['paper'] == tables['implicit']}; "
          f"bypass β min {paper['beta'].min():.3f} / {implicit['beta'].min():.3f}; "
          f"largest torque difference {np.max(np.abs(paper.tau - implicit.tau)):.2e} N·m")  # fmt: skip


if __name__ == "__main__":
    main()
