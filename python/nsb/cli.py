"""The ``nsb`` command line.

Subcommands:

- ``nsb info [--urdf PATH --tcp LINK]``: summary of a robot model (default: the bundled Panda).
- ``nsb experiment [--out DIR ...]``: the paper's experiment in simulation (both controllers),
  writing the summary table, six plots and the raw recordings (``.mcap`` logs and ``.npz``)
  into ``DIR``.
- ``nsb plot RUN.mcap [RUN2.mcap ...] [--out DIR]``: redraws the plots that need only controller
  signals (tank level, β, stored energy, joint error) from MCAP logs.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence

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


class _ProgressBar:
    """A text progress bar on stderr, one line per run (no dependency)."""

    WIDTH = 30

    def __init__(self) -> None:
        self.current: str | None = None

    def __call__(self, variant: str, done: int, total: int) -> None:
        frac = done / total if total else 1.0
        filled = int(round(self.WIDTH * frac))
        bar = "#" * filled + "." * (self.WIDTH - filled)
        end = "\n" if done >= total else ""
        print(f"\r{variant:>9} [{bar}] {100 * frac:5.1f} %", end=end, file=sys.stderr, flush=True)


def _param(text: str) -> tuple[str, object]:
    """``name=value`` with ``value`` a number or a JSON list (of lists) of numbers →
    ``(name, value)``; anything else (``true``, ``null``, a string) is an argument error."""
    import json

    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected name=value, got {text!r}")
    try:
        parsed: object = float(value)
    except ValueError:
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            raise argparse.ArgumentTypeError(
                f"{name}: value {value!r} is neither a number nor JSON"
            ) from None

    def numeric(v: object) -> bool:
        if isinstance(v, list):
            return all(numeric(x) for x in v)
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if not numeric(parsed):
        raise argparse.ArgumentTypeError(
            f"{name}: value {value!r} is not a number or a list of numbers"
        )
    return name.strip(), parsed


def _number(minimum: float, strict: bool) -> Callable[[str], float]:
    """An argparse type: a finite float ``> minimum`` (``strict``) or ``≥ minimum``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or value < minimum or (strict and value == minimum):
            bound = f"> {minimum:g}" if strict else f"≥ {minimum:g}"
            raise argparse.ArgumentTypeError(f"must be finite and {bound}, got {text!r}")
        return value

    return parse


_POSITIVE = _number(0.0, strict=True)
_NON_NEGATIVE = _number(0.0, strict=False)


def _experiment(args: argparse.Namespace) -> int:
    """Runs the paper's experiment (nsb.experiment), writes its outputs, prints the summary."""
    import time
    from pathlib import Path

    from nsb import experiment

    config = experiment.Config(
        duration=args.duration,
        hand_stiffness=args.hand_stiffness,
        hand_damping=args.hand_damping,
        hand_rotational_stiffness=args.hand_rotational_stiffness,
        hand_rotational_damping=args.hand_rotational_damping,
        side_length=args.side_length,
        side_time=args.side_time,
        params=dict(args.param),
        variants=tuple(args.variant) if args.variant else experiment.VARIANTS,
    )
    # Every setting is checked before the runs (which take seconds): a clean message, rc 2.
    try:
        config.validate()
        for variant in config.variants:
            nsb.Controller(variant=variant, **config.params)
    except (nsb.NsbError, ValueError, TypeError) as error:
        print(f"nsb experiment: {error}", file=sys.stderr)
        return 2
    try:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".nsb-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        print(f"nsb experiment: --out {args.out}: cannot write there: {error.strerror or error}", file=sys.stderr)
        return 1
    progress = None if args.quiet else _ProgressBar()
    start = time.perf_counter()
    # The logs go straight into --out (experiment.write then finds them in place).
    result = experiment.run(config, progress=progress, log_dir=args.out)
    elapsed = time.perf_counter() - start
    paths = experiment.write(result, args.out, plots=not args.no_plots)
    print(experiment.format_table(result.summary))
    pngs = sorted(str(p) for name, p in paths.items() if name.endswith(".png"))
    print(f"simulated {len(result.recordings)} × {config.duration:g} s in {elapsed:.1f} s wall time")
    print(f"summary: {paths['summary.txt']} (.md, .json)")
    if pngs:
        print(f"figures: {', '.join(pngs)}")
    raws = sorted(str(p) for name, p in paths.items() if name.endswith((".mcap", ".npz")))
    print(f"raw recordings: {', '.join(raws)}")
    return 0


def _contact_interval(metadata: dict[str, object]) -> tuple[float, float] | None:
    """The contact interval of an experiment run, from its log's ``experiment_config``."""
    import dataclasses
    import json

    from nsb import experiment

    text = metadata.get("experiment_config")
    if not isinstance(text, str):
        return None
    try:
        doc = json.loads(text)
        names = {f.name for f in dataclasses.fields(experiment.Config)}
        config = experiment.Config(**{k: v for k, v in doc.items() if k in names})
        return config.contact_interval
    except (ValueError, TypeError):
        return None


def _plot(args: argparse.Namespace) -> int:
    """Draws the controller plots of MCAP logs (nsb.read_log) into ``args.out``."""
    from pathlib import Path

    from nsb import plots

    logs: dict[str, nsb.log.Log] = {}
    for name in args.logs:
        if not Path(name).is_file():
            print(f"nsb plot: {name}: no such file", file=sys.stderr)
            return 1
        log = nsb.read_log(name)
        if len(log) == 0:
            print(f"nsb plot: {name}: no steps", file=sys.stderr)
            return 1
        key = log.variant or Path(name).stem
        if key in logs:
            key = f"{key} ({Path(name).name})"
        logs[key] = log
        state = "" if log.complete else " (no footer: read up to the last complete chunk)"
        print(f"{name}: {len(log)} steps, {log.t[-1]:.3f} s, variant {log.variant or '?'}{state}")
    first = next(iter(logs.values()))
    interval = _contact_interval(first.metadata)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for plot in plots.CONTROLLER_PLOTS:
        fig = getattr(plots, plot)(logs, interval)
        path = out / f"{plot}.png"
        fig.savefig(path)
        written.append(str(path))
    print(f"figures: {', '.join(written)}")
    return 0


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
    experiment = sub.add_parser(
        "experiment",
        help="run the paper's experiment in simulation",
        description="The paper's experiment (Yun et al. §III) in MuJoCo: a simulated person "
        "pulls the Panda's TCP along two hexagons, once with the constant-gain controller and "
        "once with the bypass controller; writes summary.{txt,md,json}, six PNG plots and the "
        "raw recordings (.mcap logs and .npz) into --out, and prints the summary table.",
    )
    experiment.add_argument("--duration", type=_POSITIVE, default=30.0, help="length of each run, s (default: %(default)s)")
    experiment.add_argument("--out", default="./out/experiment", help="output folder (default: %(default)s)")
    experiment.add_argument(
        "--hand-stiffness", type=_NON_NEGATIVE, default=300.0, help="hand spring stiffness, N/m (default: %(default)s)"
    )
    experiment.add_argument(
        "--hand-damping", type=_NON_NEGATIVE, default=30.0, help="hand damping, N·s/m (default: %(default)s)"
    )
    experiment.add_argument(
        "--hand-rotational-stiffness", type=_NON_NEGATIVE, default=5.0,
        help="orientation-hold stiffness, N·m/rad (default: %(default)s)",
    )  # fmt: skip
    experiment.add_argument(
        "--hand-rotational-damping", type=_NON_NEGATIVE, default=0.5,
        help="orientation-hold damping, N·m·s/rad (default: %(default)s)",
    )  # fmt: skip
    experiment.add_argument("--side-length", type=_POSITIVE, default=0.10, help="hexagon side, m (default: %(default)s)")
    experiment.add_argument("--side-time", type=_POSITIVE, default=2.0, help="time per side, s (default: %(default)s)")
    experiment.add_argument(
        "--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
        help="controller parameter for both runs (repeatable), named as nsb.Controller's "
        "keyword arguments; VALUE is a number or JSON, e.g. --param observer_gain=20 "
        "--param 'q_desired=[0,0,0,-1.57,0,2.5,0]'",
    )  # fmt: skip
    experiment.add_argument(
        "--variant", choices=["constant", "bypass"], action="append",
        help="run only this controller (repeatable; default: both)",
    )  # fmt: skip
    experiment.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    experiment.add_argument("--quiet", action="store_true", help="no progress bar")
    experiment.set_defaults(func=_experiment)
    plot = sub.add_parser(
        "plot",
        help="redraw the controller plots from MCAP logs",
        description="Reads MCAP logs written by nsb.Logger (e.g. the constant.mcap and "
        "bypass.mcap of `nsb experiment`; a crashed log is read up to its last complete chunk) "
        "and draws the plots that need only controller signals: tank.png, beta.png, "
        "stored_energy.png, joint_error.png.",
    )
    plot.add_argument("logs", nargs="+", metavar="RUN.mcap", help="MCAP log(s) to plot together")
    plot.add_argument("--out", default=".", help="output folder (default: the current one)")
    plot.set_defaults(func=_plot)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nsb`` command; returns the exit status: 0 on success, 1 when the
    work failed (an nsb error, a file that cannot be read or written, a diverged simulation),
    2 for bad arguments, 130 when interrupted (Ctrl-C). Failures print one line, no traceback."""
    args = _parser().parse_args(argv)
    try:
        status: int = args.func(args)
    except nsb.NsbError as error:
        print(f"nsb {args.command}: {error}", file=sys.stderr)
        return 1
    except OSError as error:
        where = f"{error.filename}: " if error.filename else ""
        print(f"nsb {args.command}: {where}{error.strerror or error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # Files written so far are whole (written atomically); a log left by the interrupted
        # run is finished with the end status "interrupted: KeyboardInterrupt".
        print(f"nsb {args.command}: interrupted", file=sys.stderr)
        return 130
    return status


if __name__ == "__main__":
    sys.exit(main())
