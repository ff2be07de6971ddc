"""Parameter sweeps of the paper's experiment (``nsb sweep``): a grid or a random sample over
controller parameters and experiment settings, one :func:`nsb.experiment.run` per point, in
worker processes (every core by default) or on a Ray cluster, into a tidy CSV table.

- :func:`grid` / :func:`random_points` make the points: dicts ``{axis: value}``. An axis is a
  setting of :class:`nsb.experiment.Config` (:data:`SETTINGS`: ``hand_stiffness``,
  ``side_length``, ``q0``, ...) or else a controller parameter (``nullspace_stiffness``,
  ``tank_max``, ``beta_max``, ...; any keyword of :class:`nsb.Controller`).
- :func:`run_point` runs the experiment at one point and returns its row: the point's values,
  then every figure of the summary, flattened (``bypass.non_passive_energy``,
  ``between.non_passive_ratio``, ...).
- :func:`sweep` first checks every point (:func:`validate_points`: the experiment's settings
  and the controller parameters of each variant, as :class:`nsb.Controller` takes them), so a
  bad point is an error before anything runs; then it runs every point not already in the table
  (resume: a rerun skips the finished rows, matched by the ``point`` column, the point as JSON;
  a last row cut by a killed sweep is dropped and its point rerun), appends each row to
  ``table.csv`` as it finishes, and returns the whole table in point order.
- The tank rule: a point that sets ``tank_max`` while neither it nor the fixed parameters set
  ``tank_initial`` starts the tank at the default fill fraction (the paper's 10 J of 20 J, one
  half): ``tank_initial = tank_max × 10 / 20`` (:func:`derived_params`). Without it a sweep
  over ``tank_max`` would keep 10 J, which no tank below 10 J holds and which is a different
  fill level at every other size. The value used is written in the row's ``tank_initial``
  column. The executor is
  ``concurrent.futures.ProcessPoolExecutor`` or, with ``ray=True``/an address, Ray tasks; both
  go through the same submit → future → row path (no scheduler of our own).
- :func:`plot` draws heatmaps (two swept axes) and line plots (each axis) of the drawdown ratio,
  the stored-energy swing, β min and the joint-limit steps.

Library code prints nothing; progress goes through a callback.
"""

from __future__ import annotations

import concurrent.futures
import csv
import functools
import io
import itertools
import json
import math
import multiprocessing
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

import nsb
from nsb import experiment
from nsb.experiment_config import NAMED_PARAMS, SWEEP_POINTS_MAX

SETTINGS = tuple(f.name for f in fields(experiment.Config) if f.name not in ("params", "variants", "locked"))
"""Axes that are experiment settings (fields of :class:`nsb.experiment.Config`); any other
axis is a controller parameter."""

TABLE = "table.csv"
"""The table's file name inside the output folder."""

METRICS = {
    "between.non_passive_ratio": "drawdown ratio (constant / bypass)",
    "bypass.stored_energy_swing": "bypass: stored-energy swing [J]",
    "bypass.beta_min": "bypass: β min",
    "bypass.joint_limit_steps": "bypass: joint-limit steps",
}
"""The plotted figures (table columns) and their labels."""

Point = dict[str, Any]
Row = dict[str, Any]
Progress = Callable[[int, int], None]
"""``progress(runs_done, runs_total)`` as the points finish (resumed ones count as done)."""


class PointError(ValueError):
    """A point of a sweep that cannot make an experiment (raised before any run)."""


class TableError(ValueError):
    """An existing ``table.csv`` that a sweep cannot resume from (not a sweep table, or damaged
    other than by a cut last row)."""


def _check_count(count: int, what: str) -> None:
    if count > SWEEP_POINTS_MAX:
        raise ValueError(f"{what}: {count} points, more than the limit of {SWEEP_POINTS_MAX} (SWEEP_POINTS_MAX)")


def grid(axes: Mapping[str, Sequence[Any]]) -> list[Point]:
    """Every combination of the axes' values (the last axis varies fastest); more than
    :data:`~nsb.experiment_config.SWEEP_POINTS_MAX` points is a ``ValueError`` (checked before
    any point is made)."""
    names = list(axes)
    _check_count(math.prod(len(axes[n]) for n in names), "grid")
    return [dict(zip(names, values)) for values in itertools.product(*(axes[n] for n in names))]


def random_points(ranges: Mapping[str, tuple[float, float]], n: int, seed: int = 0) -> list[Point]:
    """``n`` points drawn uniformly from ``ranges`` (``{axis: (low, high)}``), reproducibly."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"random: the number of points must be a positive integer, got {n!r}")
    _check_count(n, "random")
    for name, (low, high) in ranges.items():
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ValueError(f"range {name}: expected finite low ≤ high, got {low!r}:{high!r}")
    rng = np.random.default_rng(seed)
    draws = {name: rng.uniform(low, high, n) for name, (low, high) in ranges.items()}
    return [{name: float(draws[name][i]) for name in ranges} for i in range(n)]


def point_key(point: Mapping[str, Any]) -> str:
    """The point as JSON (sorted keys): its identity in the table's ``point`` column."""
    return json.dumps({k: _plain(v) for k, v in point.items()}, sort_keys=True)


def config_at(point: Mapping[str, Any], base: experiment.Config | None = None) -> experiment.Config:
    """``base`` (default: the experiment's defaults without the books comparison) with the
    point's settings and controller parameters, and :func:`derived_params`."""
    base = base or experiment.Config(compare_books=False)
    settings = {k: _setting(k, v) for k, v in point.items() if k in SETTINGS}
    params = {k: v for k, v in point.items() if k not in SETTINGS}
    return replace(base, **settings, params={**base.params, **params, **derived_params(point, base)})


def derived_params(point: Mapping[str, Any], base: experiment.Config | None = None) -> dict[str, Any]:
    """The controller parameters a point implies without setting them: ``tank_initial`` at the
    default fill fraction of a ``tank_max`` the point sets (the module docstring's tank rule)."""
    fixed = {} if base is None else base.params
    if "tank_max" not in point or "tank_initial" in point or "tank_initial" in fixed:
        return {}
    try:
        tank_max = float(point["tank_max"])
    except (TypeError, ValueError):
        return {}  # not a number: validate_points names it
    return {"tank_initial": tank_max * _tank_fill()}


@functools.cache
def _tank_fill() -> float:
    """The core's default ``tank_initial / tank_max`` (10 J / 20 J, the paper's)."""
    params = nsb.Controller(nsb.Robot()).params
    return float(params["tank_initial"]) / float(params["tank_max"])


def validate_points(points: Sequence[Point], base: experiment.Config | None = None) -> None:
    """Raises :class:`PointError` naming the first point (its index and value) whose experiment
    settings (:meth:`nsb.experiment.Config.validate`) or controller parameters (an
    :class:`nsb.Controller` of each variant on the point's robot) are refused; runs nothing.
    Each distinct parameter set is checked once."""
    robots: dict[tuple[Any, ...], nsb.Robot] = {}
    checked: set[str] = set()
    for i, point in enumerate(points):
        try:
            config = config_at(point, base)
            config.validate()
            params_key = json.dumps([_plain(config.params), config.variants, config.urdf, config.tcp,
                                     config.base, sorted(config.locked.items())], sort_keys=True)  # fmt: skip
            if params_key in checked:
                continue
            where = (config.urdf, config.tcp, config.base, tuple(sorted(config.locked.items())))
            if where not in robots:
                robots[where] = config.robot()
            robot = robots[where]
            for variant in config.variants:
                nsb.Controller(robot, variant=variant, **config.params)
            checked.add(params_key)
        except (nsb.NsbError, ValueError, TypeError) as error:
            raise PointError(f"point {i + 1} of {len(points)} ({point_key(point)}): {error}") from None


def _setting(name: str, value: Any) -> Any:
    return tuple(float(x) for x in value) if name == "q0" else value


def run_point(point: Mapping[str, Any], base: experiment.Config | None = None) -> Row:
    """Runs the experiment at ``point`` and returns its table row (module-level, so worker
    processes and Ray tasks can run it)."""
    config = config_at(point, base)
    result = experiment.run(config, log=False)
    row: Row = {"point": point_key(point)}
    row.update({k: _cell(v) for k, v in point.items()})
    row.update({k: _cell(v) for k, v in derived_params(point, base).items()})
    row.update(flatten_summary(result.summary))
    return row


def flatten_summary(summary: Mapping[str, Any]) -> dict[str, Any]:
    """Every figure of an experiment summary as one flat dict: ``<variant>.<figure>`` and
    ``between.<figure>`` (the paper's values and the contact interval are left out)."""
    flat: dict[str, Any] = {}
    for variant, figures in summary["runs"].items():
        flat.update({f"{variant}.{k}": v for k, v in figures.items()})
    flat.update({f"between.{k}": v for k, v in summary.get("between", {}).items()})
    return flat


def read_table(path: str | Path) -> list[Row]:
    """The rows of a sweep table (numbers as float, other cells as text); a last row cut by a
    killed sweep is left out. A file that is not a sweep table, or damaged otherwise, is a
    :class:`TableError`."""
    _, rows, _ = _read_records(Path(path))
    return [{k: _parse(v) for k, v in row.items()} for row in rows]


def _read_records(path: Path) -> tuple[list[str], list[dict[str, str]], bool]:
    """The header and the complete rows (cells as text) of the table at ``path``, and whether a
    cut last line was left out. Rows are appended whole, each ending in a newline: only the last
    line of a table whose sweep was killed mid-write can lack it."""
    if not path.exists():
        return [], [], False
    move = "move it away or choose another --out"
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise TableError(f"{path}: not a sweep table (not UTF-8 text); {move}") from None
    cut = bool(text) and not text.endswith("\n")
    if cut:
        text = text[: text.rfind("\n") + 1]
    try:
        records = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as error:
        raise TableError(f"{path}: not a sweep table ({error}); {move}") from None
    if not records:
        return [], [], cut
    header, body = records[0], records[1:]
    if "point" not in header:
        raise TableError(f"{path}: not a sweep table (no 'point' column in its header); {move}")
    for line, record in enumerate(body, 2):
        if len(record) != len(header):
            raise TableError(
                f"{path}: line {line} has {len(record)} cells, the header {len(header)}: damaged "
                f"(only a cut last row is recovered); {move}"
            )
    return header, [dict(zip(header, record)) for record in body], cut


def _resume(table: Path, points: Sequence[Point], base: experiment.Config | None) -> dict[str, Row]:
    """The finished rows of ``table`` by point key, for :func:`sweep`: a cut last row is removed
    from the file (its point runs again); a table of another sweep (an axis or a derived
    parameter the header lacks) is a :class:`TableError`."""
    header, rows, cut = _read_records(table)
    if cut:
        kept = io.StringIO(newline="")
        writer = csv.writer(kept)
        if header:
            writer.writerow(header)
            writer.writerows([[row[k] for k in header] for row in rows])
        experiment._atomic_write(table, lambda f: f.write(kept.getvalue().encode()))
    columns = {name for p in points for name in (*p, *derived_params(p, base))}
    missing = sorted(columns - set(header)) if header else []
    if missing:
        raise TableError(
            f"{table}: holds another sweep (its header has no column for {', '.join(missing)}); move it away or "
            "choose another --out"
        )
    return {row["point"]: {k: _parse(v) for k, v in row.items()} for row in rows}


def sweep(
    points: Sequence[Point],
    out: str | Path,
    base: experiment.Config | None = None,
    *,
    workers: int | None = None,
    ray: bool | str = False,
    progress: Progress | None = None,
) -> list[Row]:
    """Runs :func:`run_point` for every point whose row is not yet in ``out/table.csv``,
    appending each row as it finishes; returns every point's row, in the order of ``points``.

    ``workers``: processes (default: one per core). ``ray``: ``True`` runs the points as Ray
    tasks on the cluster ``ray.init()`` finds (or a new local one; an already initialized Ray
    is used as it is), a string is the cluster's address.
    """
    keys = [point_key(p) for p in points]
    if len(set(keys)) != len(keys):
        raise ValueError("points: the same point appears twice")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")
    folder = Path(out)
    table = folder / TABLE
    done = _resume(table, points, base)
    validate_points(points, base)
    todo = [p for p, k in zip(points, keys) if k not in done]
    folder.mkdir(parents=True, exist_ok=True)
    total = len(points)
    if progress is not None:
        progress(total - len(todo), total)
    if todo:
        with _executor(workers, ray) as submit:
            futures = [submit(p, base) for p in todo]
            for finished, future in enumerate(concurrent.futures.as_completed(futures), 1):
                row = future.result()
                _append(table, row)
                done[str(row["point"])] = read_table_row(row)
                if progress is not None:
                    progress(total - len(todo) + finished, total)
    return [done[k] for k in keys]


def read_table_row(row: Row) -> Row:
    """``row`` as :func:`read_table` gives it back (cells through their CSV text)."""
    return {k: _parse(_text(v)) for k, v in row.items()}


class _executor:
    """``submit(point, base) -> Future`` on worker processes or Ray tasks, as a context."""

    def __init__(self, workers: int | None, ray: bool | str) -> None:
        self.workers = workers or os.cpu_count() or 1
        self.ray = ray
        self.pool: concurrent.futures.ProcessPoolExecutor | None = None

    def __enter__(self) -> Callable[[Point, experiment.Config | None], concurrent.futures.Future[Row]]:
        if self.ray is False:
            # spawn: a fresh interpreter per worker (no forked MuJoCo/GL or thread state).
            context = multiprocessing.get_context("spawn")
            self.pool = concurrent.futures.ProcessPoolExecutor(self.workers, mp_context=context)
            pool = self.pool
            return lambda point, base: pool.submit(run_point, point, base)
        try:
            import ray
        except ImportError as error:
            hint = "pip install 'nullspace-bypass[ray]'"
            raise ImportError(f"sweeps on Ray need the ray extra: {hint} ({error})") from error
        if not ray.is_initialized():
            ray.init(address=None if self.ray is True else str(self.ray))
        task = ray.remote(run_point)
        return lambda point, base: task.remote(point, base).future()

    def __exit__(self, *exc: object) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)


def _append(table: Path, row: Row) -> None:
    """Appends ``row`` to the CSV (with the header if the file is new); a row with columns the
    header lacks is an error (the table would no longer be tidy)."""
    new = not table.exists() or table.stat().st_size == 0
    if new:
        header = list(row)
    else:
        with table.open(newline="") as f:
            header = next(csv.reader(f))
        extra = set(row) - set(header)
        if extra:
            raise ValueError(f"{table}: row has columns {sorted(extra)} that the table lacks")
    with table.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=header)
        if new:
            writer.writeheader()
        writer.writerow({k: _text(row.get(k, "")) for k in header})
        f.flush()


def _plain(v: Any) -> Any:
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _cell(v: Any) -> Any:
    v = _plain(v)
    return json.dumps(v) if isinstance(v, list) else v


def _text(v: Any) -> str:
    # repr() of a float round-trips exactly, so a reread table equals the computed one.
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _parse(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


# ---- plots ---------------------------------------------------------------------------------


def plot(rows: Sequence[Row], axes: Sequence[str], out: str | Path) -> dict[str, Path]:
    """Figures of :data:`METRICS` over the plotted axes: the numeric ones and those of the
    parameters whose values are names (:data:`nsb.experiment_config.NAMED_PARAMS`, e.g.
    ``tank_share``; an axis of lists such as ``q0`` is in the table only). With two of them,
    heatmaps (``heatmap_<metric>.png``); for each numeric axis a line plot, one line per value of
    the other axis when there are two (``<metric>_vs_<axis>.png``); a named axis swept alone, a
    bar chart of each name's mean with each row as a dot (``<metric>_by_<axis>.png``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    numeric = [a for a in axes if all(isinstance(r.get(a), float) for r in rows)]
    named = [a for a in axes if a in NAMED_PARAMS and all(r.get(a) in NAMED_PARAMS[a] for r in rows)]
    plotted = [a for a in axes if a in numeric or a in named]
    written: dict[str, Path] = {}

    def levels(axis: str) -> list[Any]:
        # Numbers in order; names in the core's order.
        present = {r[axis] for r in rows}
        return sorted(present) if axis in numeric else [v for v in NAMED_PARAMS[axis] if v in present]

    def figure(height: float) -> Any:
        fig = Figure(figsize=(5.6, height), dpi=120, layout="constrained")
        FigureCanvasAgg(fig)
        return fig

    def save(fig: Any, filename: str) -> None:
        path = folder / filename
        fig.savefig(path)
        written[path.name] = path

    for metric, label in METRICS.items():
        if not rows or metric not in rows[0]:
            continue
        name = metric.split(".", 1)[1]
        if len(plotted) == 2:
            x_axis, y_axis = plotted
            xs, ys = levels(x_axis), levels(y_axis)
            grid_values = np.full((len(ys), len(xs)), np.nan)
            for r in rows:
                grid_values[ys.index(r[y_axis]), xs.index(r[x_axis])] = float(r[metric])
            fig = figure(4.4)
            ax = fig.add_subplot()
            image = ax.imshow(grid_values, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(xs)), [_tick(x) for x in xs])
            ax.set_yticks(range(len(ys)), [_tick(y) for y in ys])
            for (j, i), value in np.ndenumerate(grid_values):
                if math.isfinite(value):
                    ax.text(i, j, f"{value:.3g}", ha="center", va="center", color="w", fontsize=7)
            ax.set_xlabel(x_axis)
            ax.set_ylabel(y_axis)
            ax.set_title(label)
            fig.colorbar(image, ax=ax)
            save(fig, f"heatmap_{name}.png")
        for axis in numeric:
            others = [a for a in plotted if a != axis]
            fig = figure(3.6)
            ax = fig.add_subplot()
            groups: dict[Any, list[Row]] = {}
            for r in rows:
                groups.setdefault(r[others[0]] if len(others) == 1 else None, []).append(r)
            order = levels(others[0]) if len(others) == 1 else [None]
            for group in order:
                members = sorted(groups[group], key=lambda r: float(r[axis]))
                ax.plot(
                    [float(r[axis]) for r in members], [float(r[metric]) for r in members],
                    marker="o", lw=1.2, label=None if group is None else f"{others[0]} = {_tick(group)}",
                )  # fmt: skip
            ax.set_xlabel(axis)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if len(others) == 1:
                ax.legend(fontsize=7)
            save(fig, f"{name}_vs_{axis}.png")
        if plotted == named and len(named) == 1:
            (axis,) = named
            fig = figure(3.6)
            ax = fig.add_subplot()
            names = levels(axis)
            for i, value in enumerate(names):
                ys_of = [float(r[metric]) for r in rows if r[axis] == value]
                ax.bar(i, float(np.mean(ys_of)), color="tab:blue", alpha=0.6)
                ax.plot([i] * len(ys_of), ys_of, "o", color="k", ms=3)
            ax.set_xticks(range(len(names)), names)
            ax.set_xlabel(axis)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3, axis="y")
            save(fig, f"{name}_by_{axis}.png")
    return written


def _tick(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def describe(points: Iterable[Point]) -> str:
    """One line: how many points over which axes."""
    points = list(points)
    axes = sorted({k for p in points for k in p})
    return f"{len(points)} points over {', '.join(axes) or 'no axis'}"
