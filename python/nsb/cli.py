"""The ``nsb`` command line.

Subcommands:

- ``nsb info [--urdf PATH --tcp LINK]``: summary of a robot model (default: the bundled Panda).
- ``nsb experiment``: the paper's experiment (not yet implemented; exits with status 2).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

import nsb


def _info(args: argparse.Namespace) -> int:
    """Prints the summary of the robot model chosen by ``args``; returns the exit status."""
    if args.urdf is None:
        robot = nsb.Robot()
        source = str(nsb.PANDA_URDF)
    else:
        if args.tcp is None:
            print("nsb info: --tcp is required with --urdf", file=sys.stderr)
            return 2
        robot = nsb.Robot.from_urdf(args.urdf, args.tcp)
        source = args.urdf
    q0 = 0.5 * (robot.lower_limits + robot.upper_limits)
    position, _ = robot.tcp_pose(q0)
    lines = [
        f"nsb {nsb.__version__}",
        f"robot: {robot.name}  (URDF: {source})",
        f"joints: {robot.dof}, TCP frame: {robot.tcp}",
        f"moving mass: {robot.total_mass:.4f} kg",
        "",
        f"{'joint':<20} {'lower':>9} {'upper':>9} {'vel':>8} {'effort':>8}",
    ]
    for i, name in enumerate(robot.joint_names):
        lines.append(
            f"{name:<20} {robot.lower_limits[i]:>9.4f} {robot.upper_limits[i]:>9.4f} "
            f"{robot.velocity_limits[i]:>8.3f} {robot.effort_limits[i]:>8.1f}"
        )
    with np.printoptions(precision=4, suppress=True):
        lines.append("")
        lines.append(f"TCP position at mid-range q: {position}")
        lines.append(f"gravity torque there: {robot.gravity(q0)}")
    print("\n".join(lines))
    return 0


def _experiment(args: argparse.Namespace) -> int:
    """Placeholder for the paper's experiment."""
    print("nsb experiment: not yet implemented", file=sys.stderr)
    return 2


def _parser() -> argparse.ArgumentParser:
    """The argument parser of :func:`main`."""
    parser = argparse.ArgumentParser(
        prog="nsb", description="Null-space bypass admittance control (Rust core)."
    )
    parser.add_argument("--version", action="version", version=f"nsb {nsb.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="print a summary of the robot model")
    info.add_argument("--urdf", help="URDF file (default: the bundled Panda)")
    info.add_argument("--tcp", help="TCP link name (required with --urdf)")
    info.set_defaults(func=_info)
    experiment = sub.add_parser("experiment", help="run the paper's experiment")
    experiment.set_defaults(func=_experiment)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nsb`` command; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        status: int = args.func(args)
    except nsb.NsbError as error:
        print(f"nsb {args.command}: {error}", file=sys.stderr)
        return 1
    return status


if __name__ == "__main__":
    sys.exit(main())
