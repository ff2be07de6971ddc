"""The ``nsb`` command line.

Subcommands:

- ``nsb info [--urdf PATH --tcp LINK]``: summary of a robot model (default: the bundled Panda).
- ``nsb experiment [--out DIR ...]``: the paper's experiment in simulation (both controllers),
  writing the summary table, six plots and the raw recordings (``.mcap`` logs and ``.npz``)
  into ``DIR``.
- ``nsb plot RUN.mcap [RUN2.mcap ...] [--out DIR]``: redraws the plots that need only controller
  signals (tank level, β, stored energy, joint error) from MCAP logs.
- ``nsb sweep [--grid NAME=V1,V2,...] [--random N --range NAME=LOW:HIGH] [--ray [ADDRESS]]``:
  the experiment over a grid or a random sample of controller parameters and settings
  (nsb.sweep), in worker processes or on Ray; a tidy CSV table (resumable) and plots.
- ``nsb guide [--headless --script FILE]``: guide the simulated arm by hand in MuJoCo's viewer
  (nsb.guide), or replay scripted pulls without a window.

``experiment``, ``plot`` and ``guide`` need the ``sim`` extra; without it they say so in one line
(which ``pip install`` to run) and exit with status 2. Progress bars are drawn on a terminal only.

Every argument is checked as it is parsed (numbers finite and in range, counts positive whole
numbers, no ``true`` where a number is expected). An error is one line on stderr and a non-zero
status: 2 for bad arguments (as argparse), 1 for a run that failed; ``--debug`` (before or after
the subcommand) shows the traceback instead. The JSON the commands print or write is strict (no
``NaN``/``Infinity``: a figure that is not finite is written as ``null``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

import nsb
from nsb.experiment_config import DURATION_MAX, NAMED_PARAMS, SWEEP_POINTS_MAX, UNBOUNDED_PARAMS, Config

GUIDE_DURATION_MAX = 86_400.0
"""Longest headless guide run and window timeout, s (a day: the guide streams its log)."""
WORKERS_MAX = 1024
"""Most worker processes of ``nsb sweep``."""


class _Parser(argparse.ArgumentParser):
    """argparse with its errors in one line (no usage block): ``nsb sweep: error: ...``."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _info(args: argparse.Namespace) -> int:
    """Prints the summary of the robot model chosen by ``args``; returns the exit status."""
    if args.urdf is None:
        robot = nsb.Robot()
        source = str(nsb.PANDA_URDF)
    else:
        if args.tcp is None:
            print("nsb info: --tcp is required with --urdf", file=sys.stderr)
            return 2
        robot = nsb.Robot.from_urdf(args.urdf, args.tcp, base=args.base, locked=dict(args.lock))
        source = args.urdf
    q0 = _mid_range(robot)
    position, _ = robot.tcp_pose(q0)
    lines = [
        f"nsb {nsb.__version__}",
        f"robot: {robot.name}  (URDF: {source})",
        f"joints: {robot.dof}, base: {robot.base}, TCP frame: {robot.tcp}",
        f"locked: {', '.join(f'{k}={v:g}' for k, v in robot.locked_joints.items()) or 'none'}",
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


def _mid_range(robot: nsb.Robot) -> np.ndarray:
    """The middle of each joint's range; 0 for a continuous joint (limits ±inf)."""
    lower, upper = robot.lower_limits, robot.upper_limits
    finite = np.isfinite(lower) & np.isfinite(upper)
    middle = 0.5 * (np.where(finite, lower, 0.0) + np.where(finite, upper, 0.0))
    return np.where(finite, middle, 0.0)


def _lock(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` of ``--lock`` → ``(name, value)``."""
    name, sep, value = text.partition("=")
    try:
        if not sep or not name.strip() or not math.isfinite(float(value)):
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected JOINT=VALUE (a finite number), got {text!r}") from None


def _vector7(text: str) -> tuple[float, ...]:
    """Seven numbers, comma- or space-separated (``--q0``, ``--q-desired``)."""
    try:
        values = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        values = ()
    if len(values) != 7 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected 7 finite numbers separated by commas, got {text!r}")
    return values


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
    """``name=value`` with ``value`` a finite number or a JSON list (of lists) of them →
    ``(name, value)``; anything else (``true``, ``null``, ``NaN``, a string) is an argument error,
    except for the parameters whose values are names (``books=sampled``, ``tank_share=implicit``)
    and ``inf`` for those that take it (:data:`~nsb.experiment_config.UNBOUNDED_PARAMS`)."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected name=value, got {text!r}")
    if name in NAMED_PARAMS:
        return name, _name_of(name, value)
    try:
        parsed: object = float(value)
    except ValueError:
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            raise argparse.ArgumentTypeError(f"{name}: value {value!r} is neither a number nor JSON") from None
    if not _numeric(parsed, name):
        raise argparse.ArgumentTypeError(f"{name}: value {value!r} is not a finite number or a list of them")
    return name, parsed


def _numeric(v: object, name: str) -> bool:
    """A finite number (not a bool) or a list (of lists) of them; ``inf`` too for a parameter of
    :data:`~nsb.experiment_config.UNBOUNDED_PARAMS`."""
    if isinstance(v, list):
        return all(_numeric(x, name) for x in v)
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return False
    return math.isfinite(v) or (v == math.inf and name in UNBOUNDED_PARAMS)


def _number(minimum: float, strict: bool, maximum: float = math.inf) -> Callable[[str], float]:
    """An argparse type: a finite float ``> minimum`` (``strict``) or ``≥ minimum``, ``≤ maximum``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or value < minimum or (strict and value == minimum) or value > maximum:
            bound = f"> {minimum:g}" if strict else f"≥ {minimum:g}"
            top = "" if math.isinf(maximum) else f" and ≤ {maximum:g}"
            raise argparse.ArgumentTypeError(f"must be finite, {bound}{top}, got {text!r}")
        return value

    return parse


def _integer(minimum: int, maximum: int) -> Callable[[str], int]:
    """An argparse type: a whole number in ``[minimum, maximum]``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"must be within [{minimum}, {maximum}], got {text!r}")
        return value

    return parse


_POSITIVE = _number(0.0, strict=True)
_NON_NEGATIVE = _number(0.0, strict=False)
_DURATION = _number(0.0, strict=True, maximum=DURATION_MAX)
_GUIDE_SECONDS = _number(0.0, strict=True, maximum=GUIDE_DURATION_MAX)


def _strict_json(doc: Any, **dumps: Any) -> str:
    """``doc`` as strict JSON: a float that is not finite becomes ``null`` (``NaN`` and
    ``Infinity`` are not JSON; a reader such as ``jq`` refuses them)."""

    def clean(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    return json.dumps(clean(doc), allow_nan=False, **dumps)


def _unwritable(folder: Path) -> str | None:
    """Why files cannot be created in the existing folder ``folder``, or None: a probe file is
    created and removed (permissions alone miss read-only mounts and /proc)."""
    probe = folder / ".nsb-write-test"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        return f"cannot write there: {error.strerror or error}"
    return None


def _experiment(args: argparse.Namespace) -> int:
    """Runs the paper's experiment (nsb.experiment), writes its outputs, prints the summary."""
    import time

    if args.video is not None:
        from nsb import video

        video.headless_gl()  # before nsb.experiment imports mujoco
        try:
            video.require_ffmpeg()
        except ImportError as error:
            print(f"nsb experiment: {error}", file=sys.stderr)
            return 1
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
        urdf=args.urdf,
        tcp=args.tcp,
        base=args.base,
        locked=dict(args.lock),
    )
    if args.urdf is not None and args.tcp is None:
        print("nsb experiment: --tcp is required with --urdf", file=sys.stderr)
        return 2
    if args.q_desired is not None:
        config.params["q_desired"] = list(args.q_desired)
    if args.q0 is not None:
        config.q0 = args.q0
    elif args.urdf is not None:
        # Another arm: start mid-range (0 for continuous joints) unless --q0 says otherwise.
        config.q0 = tuple(float(v) for v in _mid_range(config.robot()))
    # Every setting is checked before the runs (which take seconds): a clean message, rc 2.
    try:
        config.validate()
        robot = config.robot()
        for variant in config.variants:
            nsb.Controller(robot, variant=variant, **config.params)
    except (nsb.NsbError, ValueError, TypeError) as error:
        print(f"nsb experiment: {error}", file=sys.stderr)
        return 2
    target = None if args.video is None else Path(args.video) if args.video else Path(args.out) / "experiment.mp4"
    problem = _output_problem(Path(args.out), target)
    if problem is not None:
        print(f"nsb experiment: {problem}", file=sys.stderr)
        return 1
    # Progress frames (\r-redrawn) only on a terminal: in a pipe or a CI log they would pile up.
    progress = None if args.quiet or not sys.stderr.isatty() else _ProgressBar()
    start = time.perf_counter()
    # The logs go straight into --out (experiment.write then finds them in place).
    result = experiment.run(config, progress=progress, log_dir=args.out)
    elapsed = time.perf_counter() - start
    paths = experiment.write(result, args.out, plots=not args.no_plots)
    print(experiment.format_table(result.summary))
    if "books" in result.summary:
        print("Energy books, paper vs sampled (spec §5b):")
        print(experiment.format_books(result.summary["books"]))
    pngs = sorted(str(p) for name, p in paths.items() if name.endswith(".png"))
    runs = len(result.recordings) + sum(len(r) for r in result.other_books.values())
    print(f"simulated {runs} × {config.duration:g} s in {elapsed:.1f} s wall time")
    print(f"summary: {paths['summary.txt']} (.md, .json)")
    if pngs:
        print(f"figures: {', '.join(pngs)}")
    raws = sorted(str(p) for name, p in paths.items() if name.endswith((".mcap", ".npz")))
    print(f"raw recordings: {', '.join(raws)}")
    if target is not None:
        bar = _ProgressBar() if not args.quiet and sys.stderr.isatty() else None
        start = time.perf_counter()
        written = experiment.render(result, target, progress=None if bar is None else (lambda d, n: bar("video", d, n)))
        print(f"video: {written} ({time.perf_counter() - start:.1f} s to render)")
    return 0


def _output_problem(out: Path, video: Path | None) -> str | None:
    """Why the outputs cannot be written (the folder ``out``, created if need be, and the
    ``video`` file, if any), or None; checked before the runs, as the video is written after
    them (minutes later)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        problem = _unwritable(out)
    except OSError as error:
        problem = f"cannot write there: {error.strerror or error}"
    if problem is not None:
        return f"--out {out}: {problem}"
    if video is None:
        return None
    if video.is_dir():
        problem = "is a folder (name the .mp4 file)"
    elif not video.parent.is_dir():
        problem = f"its folder {video.parent} does not exist"
    else:
        problem = _unwritable(video.parent)
    return None if problem is None else f"--video {video}: {problem}"


def _contact_interval(metadata: dict[str, object]) -> tuple[float, float] | None:
    """The contact interval of an experiment run, from its log's ``experiment_config``."""
    import dataclasses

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
        print(f"{name}: {len(log)} steps, {log.t[-1]:.3f} s, variant {log.variant or '?'}, {plots.describe_end(log)}")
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


def _guide(args: argparse.Namespace) -> int:
    """Hand-guiding session (nsb.guide): MuJoCo's viewer, or a scripted pull with --headless."""
    if args.headless and args.timeout is not None:
        print("nsb guide: --timeout is for the window; --headless runs for --duration", file=sys.stderr)
        return 2
    if not args.headless and _no_display():
        print(
            "nsb guide: no display for the viewer's window (neither DISPLAY nor WAYLAND_DISPLAY is set): "
            "run without a window with --headless --script FILE, or in a virtual display: xvfb-run nsb guide ...",
            file=sys.stderr,
        )
        return 1
    from nsb import guide

    if not args.headless:
        try:
            guide.require_display()
        except guide.DisplayError as error:
            print(f"nsb guide: {error}", file=sys.stderr)
            return 1

    pulls: list[guide.Pull] = []
    duration = args.duration
    if args.script is not None:
        try:
            pulls, script_duration = guide.read_script(args.script)
        except ValueError as error:
            print(f"nsb guide: {error}", file=sys.stderr)
            return 2
        if duration is None:
            duration = script_duration or (pulls[-1].time + 1.0 if pulls else None)
        if duration is not None and duration > GUIDE_DURATION_MAX:
            print(
                f"nsb guide: {args.script}: duration over {GUIDE_DURATION_MAX:g} s, got {duration:g}", file=sys.stderr
            )
            return 2
    if args.headless and duration is None:
        print("nsb guide: --headless needs --duration or a --script", file=sys.stderr)
        return 2
    try:
        session = guide.Session(args.variant, log=args.log, params=dict(args.param), friction=args.friction)
    except ValueError as error:
        print(f"nsb guide: {error}", file=sys.stderr)
        return 2
    try:
        if args.headless:
            bar = _ProgressBar() if sys.stderr.isatty() else None
            progress = None if bar is None else (lambda d, n: bar("guide", d, n))
            summary = guide.run_script(session, pulls, duration, progress=progress)
        else:
            summary = guide.run_viewer(session, timeout=args.timeout, pulls=pulls)
    except ValueError as error:
        print(f"nsb guide: {error}", file=sys.stderr)
        return 2
    finally:
        logs = session.close()
    if not args.headless:
        script = session.write_pulls(Path(args.log).with_suffix(".script.json"))
        summary["script"] = str(script)
    summary["logs"] = [str(p) for p in logs]
    summary["session_time"] = session.time
    summary["friction"] = args.friction
    print(_strict_json(summary, indent=1))
    # A scripted run that a fault stopped did not do what the script asked (the summary says why).
    return 1 if args.headless and session.stopped is not None else 0


def _no_display() -> bool:
    """On Linux (X11 or Wayland), no display to open a window on."""
    return sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _name_of(name: str, value: str) -> str:
    """``value`` of a parameter whose values are names (:data:`NAMED_PARAMS`), checked."""
    names, value = NAMED_PARAMS[name], value.strip()
    if value not in names:
        raise argparse.ArgumentTypeError(f"{name} is one of {', '.join(names)}, got {value!r}")
    return value


def _axis(text: str) -> tuple[str, list[object]]:
    """``name=v1,v2,...`` (numbers; JSON lists allowed with ``;`` between them, e.g. for q0;
    names for the parameters whose values are names, e.g. ``tank_share=paper,implicit``); every
    number finite."""
    name, sep, values = text.partition("=")
    if not sep or not name.strip() or not values.strip():
        raise argparse.ArgumentTypeError(f"expected name=v1,v2,..., got {text!r}")
    if name.strip() in NAMED_PARAMS:
        return name.strip(), [_name_of(name.strip(), part) for part in values.split(",")]
    parts = values.split(";") if "[" in values else values.split(",")
    parsed: list[object] = []
    for part in parts:
        try:
            value = json.loads(part) if "[" in part else float(part)
        except ValueError:
            value = None
        if not _numeric(value, name.strip()):
            raise argparse.ArgumentTypeError(f"{name}: value {part!r} is not a finite number (or a list of them)")
        parsed.append(value)
    if len(parsed) > SWEEP_POINTS_MAX:
        raise argparse.ArgumentTypeError(f"{name}: {len(parsed)} values, more than the limit of {SWEEP_POINTS_MAX}")
    return name.strip(), parsed


def _range(text: str) -> tuple[str, tuple[float, float]]:
    """``name=low:high`` → ``(name, (low, high))``, finite, ``low ≤ high``."""
    name, sep, values = text.partition("=")
    low, colon, high = values.partition(":")
    try:
        if not sep or not colon or not name.strip():
            raise ValueError
        bounds = float(low), float(high)
        if not all(math.isfinite(b) for b in bounds) or bounds[0] > bounds[1]:
            raise ValueError
        return name.strip(), bounds
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected name=low:high (finite, low ≤ high), got {text!r}") from None


DEFAULT_SWEEP = {
    "nullspace_stiffness": [0.5, 1.0, 2.0, 4.0, 8.0],
    "hand_stiffness": [100.0, 200.0, 300.0, 400.0, 500.0],
}
"""``nsb sweep`` without --grid or --random: K_np × hand stiffness, 5 × 5."""


def _sweep(args: argparse.Namespace) -> int:
    """Runs a sweep of the experiment (nsb.sweep), writes its table and plots."""
    import time

    from nsb import experiment, sweep

    if args.random is not None:
        if not args.range:
            print("nsb sweep: --random needs at least one --range NAME=LOW:HIGH", file=sys.stderr)
            return 2
        points = sweep.random_points(dict(args.range), args.random, seed=args.seed)
        axes = [name for name, _ in args.range]
    else:
        axes_values = dict(args.grid) if args.grid else DEFAULT_SWEEP
        try:
            points = sweep.grid(axes_values)
        except ValueError as error:  # too many points: checked before they are made
            print(f"nsb sweep: --{error}", file=sys.stderr)
            return 2
        axes = list(axes_values)
    base = experiment.Config(
        duration=args.duration,
        params=dict(args.param),
        variants=tuple(args.variant) if args.variant else experiment.VARIANTS,
        compare_books=False,
    )
    ray: bool | str = False if args.ray is None else (args.ray or True)
    bar = None if args.quiet or not sys.stderr.isatty() else _ProgressBar()
    start = time.perf_counter()
    try:
        rows = sweep.sweep(
            points, args.out, base, workers=args.workers, ray=ray,
            progress=None if bar is None else (lambda done, total: bar("runs", done, total)),
        )  # fmt: skip
    except sweep.PointError as error:  # before any run
        print(f"nsb sweep: {error}", file=sys.stderr)
        return 2
    except ImportError as error:
        print(f"nsb sweep: {error}", file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - start
    print(f"{sweep.describe(points)}: {len(rows)} rows in {args.out}/{sweep.TABLE} ({elapsed:.1f} s)")
    if not args.no_plots:
        written = sweep.plot(rows, axes, args.out)
        if written:
            print(f"figures: {', '.join(str(p) for p in sorted(written.values()))}")
    return 0


def _parser() -> argparse.ArgumentParser:
    """The argument parser of :func:`main`."""
    parser = _Parser(prog="nsb", description="Null-space bypass admittance control (Rust core).")
    parser.add_argument("--version", action="version", version=f"nsb {nsb.__version__}")
    parser.add_argument("--debug", action="store_true", help="on an error, show the traceback")
    # --debug after the subcommand too; SUPPRESS keeps a subcommand from resetting the top's.
    common = _Parser(add_help=False)
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="on an error, show the traceback"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", parents=[common], help="print a summary of the robot model")
    info.add_argument("--urdf", help="URDF file (default: the bundled Panda)")
    info.add_argument("--tcp", help="TCP link name (required with --urdf)")
    info.add_argument("--base", help="base link of --urdf (default: its root)")
    info.add_argument(
        "--lock", type=_lock, action="append", default=[], metavar="JOINT=VALUE",
        help="lock a joint of --urdf at VALUE (repeatable; joints off the chain: 0 unless named)",
    )  # fmt: skip
    info.set_defaults(func=_info)
    experiment = sub.add_parser(
        "experiment",
        parents=[common],
        help="run the paper's experiment in simulation",
        description="The paper's experiment (Yun et al. §III) in MuJoCo: a simulated person "
        "pulls the Panda's TCP along two hexagons, once with the constant-gain controller and "
        "once with the bypass controller; writes summary.{txt,md,json}, six PNG plots and the "
        "raw recordings (.mcap logs and .npz) into --out, and prints the summary table.",
    )
    experiment.add_argument(
        "--duration", type=_DURATION, default=Config.duration, help="length of each run, s (default: %(default)s)"
    )
    experiment.add_argument("--out", default="./out/experiment", help="output folder (default: %(default)s)")
    experiment.add_argument(
        "--hand-stiffness",
        type=_NON_NEGATIVE,
        default=Config.hand_stiffness,
        help="hand spring stiffness, N/m (default: %(default)s)",
    )
    experiment.add_argument(
        "--hand-damping",
        type=_NON_NEGATIVE,
        default=Config.hand_damping,
        help="hand damping, N·s/m (default: %(default)s)",
    )
    experiment.add_argument(
        "--hand-rotational-stiffness", type=_NON_NEGATIVE, default=Config.hand_rotational_stiffness,
        help="orientation-hold stiffness, N·m/rad (default: %(default)s)",
    )  # fmt: skip
    experiment.add_argument(
        "--hand-rotational-damping", type=_NON_NEGATIVE, default=Config.hand_rotational_damping,
        help="orientation-hold damping, N·m·s/rad (default: %(default)s)",
    )  # fmt: skip
    experiment.add_argument(
        "--side-length", type=_POSITIVE, default=Config.side_length, help="hexagon side, m (default: %(default)s)"
    )
    experiment.add_argument(
        "--side-time", type=_POSITIVE, default=Config.side_time, help="time per side, s (default: %(default)s)"
    )
    experiment.add_argument(
        "--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
        help="controller parameter for both runs (repeatable), named as nsb.Controller's "
        "keyword arguments; VALUE is a number or JSON, e.g. --param observer_gain=20 "
        "--param 'q_desired=[0,0,0,-1.57,0,2.5,0]', or a name: --param tank_share=implicit",
    )  # fmt: skip
    experiment.add_argument(
        "--variant", choices=nsb.VARIANTS, action="append",
        help="run only this controller (repeatable; default: both)",
    )  # fmt: skip
    experiment.add_argument("--urdf", help="run on another arm: its URDF file (default: the bundled Panda)")
    experiment.add_argument("--tcp", help="TCP link of --urdf (required with it)")
    experiment.add_argument("--base", help="base link of --urdf (default: its root)")
    experiment.add_argument(
        "--lock", type=_lock, action="append", default=[], metavar="JOINT=VALUE",
        help="lock a joint of --urdf at VALUE (rad or m; repeatable); movable joints off the "
        "chain are locked at 0 unless named, e.g. --lock panda_finger_joint1=0.04",
    )  # fmt: skip
    experiment.add_argument(
        "--q0", type=_vector7, metavar="Q1,...,Q7",
        help="start configuration, rad (default: the Panda's q0; mid-range with --urdf)",
    )  # fmt: skip
    experiment.add_argument(
        "--q-desired", type=_vector7, metavar="Q1,...,Q7",
        help="null-space goal q_d, rad (the parameter q_desired; its default is the Panda's)",
    )  # fmt: skip
    experiment.add_argument(
        "--video", nargs="?", const="", default=None, metavar="PATH",
        help="also render an MP4 of both runs side by side (30 fps, 960×540; default PATH: "
        "OUT/experiment.mp4); needs the video extra (imageio-ffmpeg) and, headless, EGL",
    )  # fmt: skip
    experiment.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    experiment.add_argument("--quiet", action="store_true", help="no progress bar")
    experiment.set_defaults(func=_experiment)
    plot = sub.add_parser(
        "plot",
        parents=[common],
        help="redraw the controller plots from MCAP logs",
        description="Reads MCAP logs written by nsb.Logger (e.g. the constant.mcap and "
        "bypass.mcap of `nsb experiment`; a crashed log is read up to its last complete chunk) "
        "and draws the plots that need only controller signals: tank.png, beta.png, "
        "stored_energy.png, joint_error.png.",
    )
    plot.add_argument("logs", nargs="+", metavar="RUN.mcap", help="MCAP log(s) to plot together")
    plot.add_argument("--out", default=".", help="output folder (default: the current one)")
    plot.set_defaults(func=_plot)
    sweep = sub.add_parser(
        "sweep",
        parents=[common],
        help="run the experiment over a grid or random sample of parameters",
        description="Runs the paper's experiment (both controllers) at every point of a grid "
        "(--grid, repeatable) or of a random sample (--random N with --range, repeatable) over "
        "controller parameters (nsb.Controller keywords) and experiment settings "
        "(hand_stiffness, hand_damping, side_length, side_time, contact_start, q0, duration, "
        "...), in worker processes (every core by default) or on Ray (--ray). Writes "
        "OUT/table.csv (one row per run, every summary figure; a rerun skips finished rows) and "
        "heatmaps / line plots of the drawdown ratio, stored-energy swing, β min and joint-limit "
        "steps. Without --grid or --random: nullspace_stiffness × hand_stiffness, 5 × 5. Every "
        "point is checked before the first run. A point that sets tank_max without tank_initial "
        "(neither swept nor a --param) starts the tank half full, as the paper's 10 J of 20 J: "
        "tank_initial = tank_max / 2, written in the table's tank_initial column. A rerun over a "
        f"killed sweep reruns the row it cut. At most {SWEEP_POINTS_MAX} points.",
    )
    sweep.add_argument(
        "--grid", type=_axis, action="append", default=[], metavar="NAME=V1,V2,...",
        help="a swept axis and its values (repeatable; q0 values as JSON lists separated by ;; "
        f"names for {', '.join(NAMED_PARAMS)}, e.g. tank_share={','.join(nsb.TANK_SHARES)})",
    )  # fmt: skip
    sweep.add_argument(
        "--random", type=_integer(1, SWEEP_POINTS_MAX), metavar="N", help="N random points instead of a grid"
    )
    sweep.add_argument(
        "--range", type=_range, action="append", default=[], metavar="NAME=LOW:HIGH",
        help="a uniformly sampled axis of --random (repeatable)",
    )  # fmt: skip
    sweep.add_argument("--seed", type=_integer(0, 2**63 - 1), default=0, help="seed of --random (default: %(default)s)")
    sweep.add_argument(
        "--duration", type=_DURATION, default=Config.duration, help="length of each run, s (default: %(default)s)"
    )
    sweep.add_argument(
        "--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
        help="a fixed controller parameter for every point (repeatable), as for nsb experiment",
    )  # fmt: skip
    sweep.add_argument("--variant", choices=nsb.VARIANTS, action="append",
                       help="run only this controller (repeatable; default: both)")  # fmt: skip
    sweep.add_argument("--out", default="./out/sweep", help="output folder (default: %(default)s)")
    sweep.add_argument("--workers", type=_integer(1, WORKERS_MAX), help="worker processes (default: one per core)")
    sweep.add_argument(
        "--ray", nargs="?", const="", default=None, metavar="ADDRESS",
        help="run the points as Ray tasks: on the cluster at ADDRESS, or without one where "
        "ray.init() finds or starts it (needs the ray extra)",
    )  # fmt: skip
    sweep.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(func=_sweep)
    guide = sub.add_parser(
        "guide",
        parents=[common],
        help="guide the simulated arm by hand in MuJoCo's viewer",
        description="The bundled Panda in MuJoCo's viewer, held by an nsb controller at 1 kHz "
        "(simulated time paced to the wall clock), with the Panda's identified joint friction "
        "(--no-friction: none). Pull the arm with Ctrl + right-drag on a "
        "link (the viewer's perturbation: the force reaches the plant through xfrc_applied, the "
        "controller only estimates it). F9 switches bypass/constant, F10 resets. "
        "On exit the session's MCAP log and its pulls (LOG.script.json) are written. "
        "--headless --script FILE replays pulls without a window. The window needs a display "
        "(on a machine without one: xvfb-run nsb guide ..., or --headless).",
    )
    guide.add_argument("--variant", choices=nsb.VARIANTS, default="bypass",
                       help="controller to start with (default: %(default)s)")  # fmt: skip
    guide.add_argument("--log", default="./out/guide/session.mcap",
                       help="MCAP log of the session (default: %(default)s)")  # fmt: skip
    guide.add_argument("--headless", action="store_true", help="no window: run --script for --duration")
    guide.add_argument(
        "--script", metavar="FILE",
        help='JSON pulls: [{"time": s, "body": name, "wrench": [fx, fy, fz, mx, my, mz]}, ...] '
        '(or {"duration": s, "pulls": [...]}); each holds until its body\'s next pull',
    )  # fmt: skip
    guide.add_argument("--duration", type=_GUIDE_SECONDS, help="simulated seconds (headless; default: the script's)")
    guide.add_argument("--timeout", type=_GUIDE_SECONDS, help="close the window after this many wall-clock seconds")
    guide.add_argument(
        "--no-friction", dest="friction", action="store_const", const=None, default="gaz2019",
        help="a frictionless arm (default: the Panda's identified joint friction, Gaz et al. 2019, "
        "nsb.sim.friction, which the controller does not model)",
    )  # fmt: skip
    guide.add_argument(
        "--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
        help="controller parameter (repeatable), as for nsb experiment",
    )  # fmt: skip
    guide.set_defaults(func=_guide)
    return parser


EXTRAS = {"mujoco": "sim", "matplotlib": "sim", "mcap": "sim", "imageio_ffmpeg": "video"}
"""The optional modules the commands import, and the extra of ``pyproject.toml`` that installs each."""

NEEDS = {"experiment": ("mujoco", "matplotlib", "mcap"), "plot": ("matplotlib", "mcap"), "guide": ("mujoco",)}
"""The optional modules each command needs (checked before it starts, so a long run does not fail at
its end)."""


def _missing_extra(command: str, modules: Sequence[str]) -> int:
    """Says in one line which extra installs ``modules``; returns the exit status 2."""
    extras = sorted({EXTRAS.get(m, "sim") for m in modules})
    install = " ".join(f"'nullspace-bypass[{extra}]'" for extra in extras)
    print(
        f"nsb {command}: needs {', '.join(modules)} (not installed): pip install {install}",
        file=sys.stderr,
    )
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nsb`` command; returns the exit status: 0 on success, 1 when the
    work failed (an nsb error, a file that cannot be read or written, a diverged simulation,
    any other error), 2 for bad arguments, 130 when interrupted (Ctrl-C). Failures print one
    line, no traceback (``--debug``: the traceback)."""
    import importlib.util

    args = _parser().parse_args(argv)
    missing = [m for m in NEEDS.get(args.command, ()) if importlib.util.find_spec(m) is None]
    if missing:
        return _missing_extra(args.command, missing)
    try:
        status: int = args.func(args)
    except KeyboardInterrupt:
        # Files written so far are whole (written atomically); a log left by the interrupted
        # run is finished with the end status "interrupted: KeyboardInterrupt".
        print(f"nsb {args.command}: interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as error:
        # An optional module imported by a command that NEEDS does not list yet.
        module = (error.name or "").partition(".")[0]
        if module not in EXTRAS or args.debug:
            raise
        return _missing_extra(args.command, [module])
    except Exception as error:
        if args.debug:
            raise
        print(f"nsb {args.command}: {_one_line(error)}", file=sys.stderr)
        return 1
    return status


def _one_line(error: Exception) -> str:
    """The message of a failed run in one line: the error's own for the expected kinds (nsb's,
    a bad value, a file), with its type for anything else (a bug: ``--debug`` shows where)."""
    if isinstance(error, OSError):
        where = f"{error.filename}: " if error.filename else ""
        text = f"{where}{error.strerror or error}"
    elif isinstance(error, (nsb.NsbError, ValueError)):
        text = str(error)
    else:
        text = f"{type(error).__name__}: {error} (an internal error; --debug shows the traceback)"
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
