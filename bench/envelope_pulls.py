"""The safety envelope against steady pulls (``docs/spec/controller.md`` §8): the table of firm
pulls, with the envelope off (the controller of spec §4 alone) and on (the default).

For each force (default 5, 10, 20, 40, 80 N) and each of 8 start poses (the experiment's start
and seven random poses inside the limits, ``nsb.sim.start_poses``, seed 0), a pull in a random
direction (seed per pose, ``nsb.sim.random_wrench``) at the TCP of the bundled Panda in MuJoCo
(RK4, 1 ms, no joint friction), rising over 0.1 s and held for 3 s, scaled to what the arm can
hold at the start pose (its static torque within 80 % of every effort limit; where that scale is
below 1 the row says so), both variants and
both books. Where the pull can no longer be held at the pose the arm has reached (the static
torque ``|g − Jᵀw|`` above an effort limit, ``nsb.sim.unholdable_step``: then no controller can keep
the arm still), the figures stop and the row says where. Prints, per force and envelope, the worst
over the runs of: ``max |q̇_i| / v̄_i``, the
TCP speed, the margin to the nearest position limit, the arm's kinetic energy, how many runs
emptied the tank and how many ended in a refused step (``dq`` beyond 10 × a velocity limit).

    .venv/bin/python bench/envelope_pulls.py [--forces 5,10,20,40,80] [--duration 3]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import nsb
from nsb.experiment_config import Q0 as Q_START
from nsb.sim import Plant, holdable_scale, limit_figures, random_wrench, run_pull, start_poses, unholdable_step


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--forces", default="5,10,20,40,80")
    parser.add_argument("--duration", type=float, default=3.0)
    parser.add_argument("--envelopes", default="off,robot")
    args = parser.parse_args(argv)
    robot, plant = nsb.Robot(), Plant()
    starts = start_poses(robot, 8, seed=0, q_start=Q_START)
    columns = ["force", "envelope", "runs past a limit", "max q̇/v̄", "TCP m/s", "margin rad", "kinetic J",
               "tank emptied", "refused", "scaled at start", "past holding"]  # fmt: skip
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for force in (float(f) for f in args.forces.split(",")):
        for envelope in args.envelopes.split(","):
            t0 = time.time()
            worst: dict[str, float] = {"v": 0.0, "tcp": 0.0, "margin": np.inf, "ke": 0.0}
            emptied = refused = runs = broken = 0
            scaled, unholdable = [], set()
            for i, q0 in enumerate(starts):
                wrench = random_wrench(i, force)
                scale = holdable_scale(robot, q0, wrench)
                if scale < 1.0:
                    scaled.append(f"pose {i}: {scale * force:.0f} N")
                for variant in nsb.VARIANTS:
                    for books in nsb.BOOKS:
                        controller = nsb.Controller(variant=variant, books=books, envelope=envelope)
                        rec, error = run_pull(controller, plant, scale * wrench, duration=args.duration, q0=q0)
                        # Where the pull can no longer be held no controller keeps the arm within its
                        # limits: the figures stop there.
                        until = unholdable_step(plant, rec, robot.effort_limits)
                        if until is not None:
                            unholdable.add(f"pose {i} at {until * rec.dt:.2f} s")
                        fig = limit_figures(robot, rec, until)
                        broken += (
                            fig.velocity_ratio > 1.0
                            or fig.position_margin < 0.0
                            or fig.tcp_speed > 1.7
                            or (error is not None and until is None)
                        )
                        runs += 1
                        refused += error is not None
                        emptied += fig.tank_emptied
                        worst["v"] = max(worst["v"], fig.velocity_ratio)
                        worst["tcp"] = max(worst["tcp"], fig.tcp_speed)
                        worst["margin"] = min(worst["margin"], fig.position_margin)
                        worst["ke"] = max(worst["ke"], fig.kinetic_energy)
            print(f"| {force:g} N | {envelope} | {broken}/{runs} | {worst['v']:.2f} | {worst['tcp']:.2f} | "
                  f"{worst['margin']:+.3f} | "
                  f"{worst['ke']:.1f} | {emptied}/{runs} | {refused}/{runs} | {'; '.join(scaled) or '–'} | "
                  f"{'; '.join(sorted(unholdable)) or '–'} |",
                  flush=True)  # fmt: skip
            print(f"  ({time.time() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
