"""The paper's experiment in simulation (``experiment.md``): both controllers, one person.

A simulated person pulls the Panda's TCP along two connected hexagons (:class:`nsb.sim.HexagonPath`)
with a spring-damper, once against the constant-gain controller and once against the bypass
controller, from ``q0`` at rest with the default parameters. :func:`run` does the runs,
:func:`summarize` computes the figures of the spec's table, :func:`write` saves the table
(``summary.txt``, ``summary.md``, ``summary.json``), the six plots (PNG) and each run's raw
recordings (the writers are pluggable, see :data:`WRITERS`; by default both):

- ``<variant>.mcap``: the controller's log, written during the run by :class:`nsb.Logger` (one
  push per step): ``/nsb/state``, ``/nsb/command``, ``/nsb/controller`` (every report field),
  metadata with the parameters and this experiment's :class:`Config` (``experiment_config``).
  It is what a real robot's control daemon logs, opens in Foxglove, and is read back with
  :func:`nsb.read_log`; ``nsb plot`` redraws the controller plots from it.
- ``<variant>.npz``: the whole co-simulation :class:`nsb.sim.Recording`, including what the
  controller never sees: the person's wrench, ``τ_h``, power and work, the hand's target and the
  contact flag (and the plant's TCP). The MCAP logger has only the controller's three topics, so
  these stay in the ``.npz`` (:func:`read_npz`) rather than in a second, Python-written MCAP.

Library code prints nothing; progress goes through a callback.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

import nsb
from nsb.experiment_config import BOOKS as BOOKS

# The settings live in nsb.experiment_config (no MuJoCo import); they are part of this module's API.
from nsb.experiment_config import Q0 as Q0
from nsb.experiment_config import VARIANTS as VARIANTS
from nsb.experiment_config import Config as Config
from nsb.sim import HexagonPath, Person, Recording, simulate

Array = npt.NDArray[np.float64]

# The paper's values on the real robot (§III-B), as the spec's table prints them: the one table
# that PAPER, PAPER_TEXT and the table's ratios are read from. Each row: the figure, whose values
# they are ("runs": constant → bypass; "bypass": the bypass run alone; "between": between the
# runs), the values.
_PAPER_TABLE: tuple[tuple[str, str, dict[str, str]], ...] = (
    ("tank_end", "runs", {"constant": "11.18", "bypass": "11.02"}),
    ("non_passive_energy", "runs", {"constant": "1.61", "bypass": "0.12"}),
    ("beta", "bypass", {"min": "0.678", "max": "1.469", "end": "1.043"}),
    ("stored_energy_swing", "runs", {"constant": "1.757", "bypass": "0.059"}),
    ("human_work_end", "runs", {"constant": "1.10", "bypass": "1.07"}),
    ("human_work_between", "between", {"rmse": "0.03", "max_abs": "0.08"}),
    ("joint_error_between", "between", {"rmse": "0.026", "max_abs": "0.057"}),
    ("regulated_error", "bypass", {"min": "1.017", "max": "1.050", "mean": "1.034"}),
)


def _paper_text(whose: str, values: dict[str, str]) -> str:
    if whose == "runs":
        return " → ".join(values.values())
    return ("(bypass) " if whose == "bypass" else "") + ", ".join(values.values())


PAPER: dict[str, dict[str, float]] = {
    key: {name: float(text) for name, text in values.items()} for key, _, values in _PAPER_TABLE
}
"""The paper's values on the real robot (§III-B), as in the spec's table."""

PAPER_TEXT: dict[str, str] = {key: _paper_text(whose, values) for key, whose, values in _PAPER_TABLE}
"""The paper's values as the spec's table prints them (const → bypass)."""

Progress = Callable[[str, int, int], None]
"""``progress(variant, steps_done, steps_total)`` during each run."""


@dataclass
class Result:
    """The recordings of an experiment, by variant, and its :class:`Config`."""

    config: Config
    recordings: dict[str, Recording]
    summary: dict[str, Any] = field(default_factory=dict)
    other_books: dict[str, dict[str, Recording]] = field(default_factory=dict)
    """With ``Config.compare_books``: the runs with the other book-keeping mode, by mode and
    variant (not logged or written; their figures are in ``summary["books"]``)."""
    logs: dict[str, Path] = field(default_factory=dict)
    """The MCAP log of each run (``<variant>.mcap``), if the runs were logged."""
    _tmp: Any = field(default=None, repr=False, compare=False)
    # The temporary directory holding ``logs`` when run() was given no log_dir (removed with
    # the Result).


def run_variant(
    variant: str,
    config: Config | None = None,
    progress: Progress | None = None,
    log_path: str | Path | None = None,
) -> Recording:
    """One run of the experiment with the controller ``variant``.

    With ``log_path``, every step is logged there (MCAP, :class:`nsb.Logger`; no step dropped)
    and the recording's ``meta["mcap"]`` names the file, ``meta["log"]`` has the counters.
    """
    config = config or Config()
    robot = config.robot()
    # The paper's books unless asked: the paper's figures are stated in them (Config.books).
    controller = nsb.Controller(robot, variant=variant, **{"books": config.books, **config.params})
    books = str(controller.params["books"])
    plant = config.plant(float(controller.dt))
    q0 = np.array(config.q0, dtype=float)
    p0, _ = robot.tcp_pose(q0)
    path = HexagonPath(
        p0,
        side_length=config.side_length,
        side_time=config.side_time,
        t_start=config.contact_start,
    )
    person = Person(
        path,
        stiffness=config.hand_stiffness,
        damping=config.hand_damping,
        rotational_stiffness=config.hand_rotational_stiffness,
        rotational_damping=config.hand_rotational_damping,
    )
    label = variant if books == config.books else f"{variant}/{books}"
    report = None if progress is None else (lambda done, total: progress(label, done, total))
    meta: dict[str, Any] = {
        "variant": variant,
        "books": books,
        "envelope": str(controller.params["envelope"]),
        "params": _jsonable(controller.params),
    }
    if log_path is None:
        return simulate(controller, plant, person, duration=config.duration, q0=q0, progress=report, meta=meta)
    extra = {
        "generator": "nsb.experiment",
        "experiment_config": json.dumps(_jsonable(asdict(config))),
    }
    with nsb.Logger(log_path, controller, extra) as logger:
        rec = simulate(
            controller, plant, person, duration=config.duration, q0=q0, progress=report,
            meta=meta, logger=logger,
        )  # fmt: skip
    stats = logger.stats
    if stats["dropped"] or stats["flushed"] != len(rec):
        raise nsb.LogError(f"{log_path}: {stats['flushed']} of {len(rec)} steps logged ({stats})")
    rec.meta["mcap"] = str(log_path)
    rec.meta["log"] = stats
    return rec


def run(
    config: Config | None = None,
    progress: Progress | None = None,
    *,
    log: bool = True,
    log_dir: str | Path | None = None,
) -> Result:
    """Runs every variant of ``config`` and summarizes them.

    With ``log`` (the default) each run is logged as ``<variant>.mcap`` into ``log_dir``
    (created if needed), or, without one, into a temporary directory that lives as long as the
    :class:`Result` (:func:`write` copies the logs into its output folder).
    """
    config = config or Config()
    config.validate()
    tmp = None
    folder: Path | None = None
    if log:
        if log_dir is None:
            tmp = tempfile.TemporaryDirectory(prefix="nsb-experiment-")
            folder = Path(tmp.name)
        else:
            folder = Path(log_dir)
            folder.mkdir(parents=True, exist_ok=True)
    recordings = {
        v: run_variant(v, config, progress, None if folder is None else folder / f"{v}.mcap") for v in config.variants
    }
    logs = {v: Path(r.meta["mcap"]) for v, r in recordings.items() if "mcap" in r.meta}
    other: dict[str, dict[str, Recording]] = {}
    if config.compare_books:
        for mode in BOOKS:
            if mode != config.books:
                alt = replace(config, params={**config.params, "books": mode})
                other[mode] = {v: run_variant(v, alt, progress) for v in config.variants}
    result = Result(config, recordings, logs=logs, _tmp=tmp, other_books=other)
    result.summary = summarize(recordings, config.contact_interval)
    if other:
        result.summary["books"] = compare_books({config.books: recordings, **other}, config.contact_interval)
    return result


# ---- figures -------------------------------------------------------------------------------


def stored_energy(rec: Recording) -> Array:
    """``T_adm + V_pi + V_n`` per step, J."""
    return rec["admittance_energy"] + rec["task_potential"] + rec["nullspace_potential"]


def joint_error_norm(rec: Recording) -> Array:
    """``‖q_d − q‖₂`` per step, rad."""
    norm: Array = np.linalg.norm(rec.vector("joint_error"), axis=1)
    return norm


def largest_drop(x: Array, t: Array | None = None) -> tuple[float, float, float]:
    """Largest drop of ``x`` below its running maximum: ``(drop, t_peak, t_trough)``."""
    if len(x) == 0:
        return 0.0, math.nan, math.nan
    run_max = np.maximum.accumulate(x)
    drops = run_max - x
    k = int(np.argmax(drops))
    j = int(np.argmax(x[: k + 1]))
    times = np.arange(len(x)) if t is None else t
    return float(drops[k]), float(times[j]), float(times[k])


def _window(rec: Recording, interval: tuple[float, float]) -> npt.NDArray[np.bool_]:
    eps = 1e-9
    return (rec.t >= interval[0] - eps) & (rec.t <= interval[1] + eps)


def summarize_run(rec: Recording, interval: tuple[float, float]) -> dict[str, Any]:
    """The per-run figures of the spec's table (and a few more), over ``interval``."""
    w = _window(rec, interval)
    tank = rec["tank_energy"]
    drop, t_peak, t_trough = largest_drop(tank[w], rec.t[w])
    stored = stored_energy(rec)[w]
    qerr = joint_error_norm(rec)
    out: dict[str, Any] = {
        "tank_end": float(tank[-1]),
        "tank_min": float(tank.min()),
        "tank_max": float(tank.max()),
        "tank_empty_steps": int(np.sum(rec["tank_empty"] > 0.5)),
        "envelope_steps": envelope_steps(rec),
        "non_passive_energy": drop,
        "non_passive_from": t_peak,
        "non_passive_to": t_trough,
        "stored_energy_swing": float(np.ptp(stored)) if stored.size else 0.0,
        "human_work_end": float(rec.work_h[-1]),
        "joint_error_min": float(qerr[w].min()),
        "joint_error_max": float(qerr[w].max()),
        "beta_min": float(rec["beta"][w].min()),
        "beta_max": float(rec["beta"][w].max()),
        "beta_end": float(rec["beta"][-1]),
        "rate_limited_steps": int(np.sum(rec["rate_limited"] > 0.5)),
        "effort_limited_steps": int(np.sum(rec["effort_limited"] > 0.5)),
        "singular_steps": int(np.sum(rec["singular"] > 0.5)),
        "joint_limit_steps": int(rec.meta.get("limit_steps", 0)),
        "tcp_path_error_max": float(np.max(np.linalg.norm(rec.tcp[w] - rec.hand[w], axis=1), initial=0.0)),
    }
    reg = rec["beta"][w] * qerr[w]
    out["regulated_error_min"] = float(reg.min())
    out["regulated_error_max"] = float(reg.max())
    out["regulated_error_mean"] = float(reg.mean())
    return out


def energy_excess(rec: Recording) -> Array:
    """``S(k) − S(0) − W_h(k)`` per step, J: the robot's kinetic energy plus the controller's
    ``H_c`` against the human's work, which must never grow for a passive controller.

    ``W_h`` is the work the person's held wrench did, ``Σ_j τ_h,jᵀ(q_{j+1} − q_j)`` (exact for
    a force held over the step, as the plant holds it), ``T = ½dqᵀM(q)dq`` at the plant's state.
    The pairing follows what each book mode has booked by report ``k``: the sampled books, the
    energy delivered up to ``t_k`` (so ``H_c[k]`` goes with the state at ``t_k``); the paper's,
    the power of step ``k`` times ``dt``, up to ``t_{k+1}`` (with the state at ``t_{k+1}``).
    """
    robot = nsb.Robot()
    q_all = np.vstack([rec.q, rec.q_end])
    dq_all = np.vstack([rec.dq, rec.dq_end])
    kinetic = np.array([0.5 * v @ robot.mass_matrix(q) @ v for q, v in zip(q_all, dq_all)])
    held = np.einsum("ki,ki->k", rec.tau_h, np.diff(q_all, axis=0))
    work = np.concatenate([[0.0], np.cumsum(held)])  # W_h(t_k), k = 0..n
    h = rec["controller_energy"]
    if rec.meta.get("books", "paper") == "sampled":
        storage = kinetic[:-1] + h
        excess = storage - storage[0] - (work[:-1] - work[0])
    else:
        storage = kinetic[1:] + h
        excess = storage - storage[0] - (work[1:] - work[1])
    out: Array = excess
    return out


FIGURES = (
    ("non_passive_energy", "non-passive energy (tank drawdown) [J]"),
    ("stored_energy_swing", "stored-energy swing [J]"),
    ("beta_min", "β min"),
    ("beta_max", "β max"),
    ("beta_end", "β end"),
    ("human_work_end", "human work at the end [J]"),
    ("tank_end", "tank at the end [J]"),
    ("energy_excess_max", "max_k [S(k) − S(0) − W_h(k)] [J]"),
)
"""The figures compared between the book-keeping modes (:func:`compare_books`)."""


def compare_books(runs: Mapping[str, Mapping[str, Recording]], interval: tuple[float, float]) -> dict[str, Any]:
    """The figures of :data:`FIGURES` per book mode and variant, and their relative change from
    the paper's books to the sampled ones (the rule for the default mode: below 1 %)."""
    out: dict[str, Any] = {}
    for mode, recs in runs.items():
        out[mode] = {}
        for variant, rec in recs.items():
            figures = summarize_run(rec, interval)
            row = {key: figures[key] for key, _ in FIGURES if key in figures}
            row["energy_excess_max"] = float(np.max(energy_excess(rec)))
            out[mode][variant] = row
    if "paper" in out and "sampled" in out:
        change: dict[str, Any] = {}
        for variant in out["paper"]:
            p, s_ = out["paper"][variant], out["sampled"].get(variant)
            if s_ is None:
                continue
            change[variant] = {
                key: abs(s_[key] - p[key]) / max(abs(p[key]), 1e-12)
                for key, _ in FIGURES if key != "energy_excess_max"
            }  # fmt: skip
        out["relative_change"] = change
        out["max_relative_change"] = max((v for c in change.values() for v in c.values()), default=0.0)
    return out


def format_books(books: Mapping[str, Any]) -> str:
    """The book-keeping comparison (``summary["books"]``) as aligned text."""
    modes = [m for m in BOOKS if m in books]
    variants = [v for v in VARIANTS if any(v in books[m] for m in modes)]
    header = ["figure (contact interval unless 'end')"] + [f"{v} / {m}" for v in variants for m in modes]
    rows = [header]
    for key, name in FIGURES:
        cells = [name]
        for v in variants:
            for m in modes:
                x = books[m].get(v, {}).get(key)
                cells.append("–" if x is None else (f"{x:.3e}" if key == "energy_excess_max" else f"{x:.4f}"))
        rows.append(cells)
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(len(header))).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    if "max_relative_change" in books:
        lines.append(f"largest relative change of a figure, paper → sampled: "
                     f"{100 * books['max_relative_change']:.2f} %")  # fmt: skip
    return "\n".join(lines) + "\n"


def _diff(a: Array, b: Array) -> tuple[float, float]:
    d = a - b
    return float(np.sqrt(np.mean(d * d))), float(np.max(np.abs(d)))


ENVELOPE_FLAGS = ("admittance_saturated", "joint_velocity_damped", "tcp_speed_damped", "in_position_band",
                  "empty_tank_damped")  # fmt: skip
"""The report's flags of the safety envelope (``docs/spec/controller.md`` §8)."""


def envelope_steps(rec: Recording) -> int:
    """The steps in which a part of the safety envelope acted (any of :data:`ENVELOPE_FLAGS`)."""
    acted = np.zeros(len(rec), dtype=bool)
    for flag in ENVELOPE_FLAGS:
        if flag in rec.columns:
            acted |= rec[flag] > 0.5
    return int(acted.sum())


def summarize(recordings: Mapping[str, Recording], interval: tuple[float, float]) -> dict[str, Any]:
    """The spec's table: per-run figures, between-run figures (if both ran), the paper's values,
    and the controller's settings that the figures depend on (books, envelope)."""
    first = next(iter(recordings.values()), None)
    summary: dict[str, Any] = {
        "controller": {
            "books": None if first is None else first.meta.get("books"),
            "envelope": None if first is None else first.meta.get("envelope"),
        },
        "contact_interval": list(interval),
        "runs": {v: summarize_run(r, interval) for v, r in recordings.items()},
        "paper": PAPER,
    }
    if "constant" in recordings and "bypass" in recordings:
        c, b = recordings["constant"], recordings["bypass"]
        if len(c) != len(b):
            raise ValueError("the two runs have different lengths")
        w = _window(c, interval)
        hw_rmse, hw_max = _diff(c.work_h[w], b.work_h[w])
        qe_rmse, qe_max = _diff(joint_error_norm(c)[w], joint_error_norm(b)[w])
        rc, rb = summary["runs"]["constant"], summary["runs"]["bypass"]
        summary["between"] = {
            "human_work_rmse": hw_rmse,
            "human_work_max_abs": hw_max,
            "human_work_rel_diff": abs(rb["human_work_end"] - rc["human_work_end"])
            / max(abs(rc["human_work_end"]), 1e-12),
            "joint_error_rmse": qe_rmse,
            "joint_error_max_abs": qe_max,
            "non_passive_ratio": rc["non_passive_energy"] / max(rb["non_passive_energy"], 1e-12),
            "stored_energy_swing_ratio": rc["stored_energy_swing"] / max(rb["stored_energy_swing"], 1e-12),
        }
    return summary


# ---- the table -----------------------------------------------------------------------------


def table_rows(summary: Mapping[str, Any]) -> list[tuple[str, str, str, str]]:
    """Rows ``(figure, constant, bypass, paper const → bypass)`` of the summary table."""
    runs = summary["runs"]
    c, b = runs.get("constant"), runs.get("bypass")
    bt = summary.get("between")

    def f(x: float | None, nd: int = 3) -> str:
        return "–" if x is None else f"{x:.{nd}f}"

    def g(run: Mapping[str, Any] | None, key: str, nd: int = 3) -> str:
        return "–" if run is None else f(run[key], nd)

    def gs(run: Mapping[str, Any] | None, keys: Sequence[str], nd: int = 3) -> str:
        return "–" if run is None else ", ".join(f(run[k], nd) for k in keys)

    def small(x: float) -> str:
        return f"{x:.4f}" if abs(x) >= 1e-3 or x == 0 else f"{x:.1e}"

    def ratio(key: str) -> float:
        return PAPER[key]["constant"] / PAPER[key]["bypass"]

    pt = PAPER_TEXT
    rows = [
        ("tank at the end [J]", g(c, "tank_end"), g(b, "tank_end"), pt["tank_end"]),
        ("non-passive energy [J]", g(c, "non_passive_energy"), g(b, "non_passive_energy"),
         pt["non_passive_energy"]),
        ("β min, max, end", gs(c, ["beta_min", "beta_max", "beta_end"]),
         gs(b, ["beta_min", "beta_max", "beta_end"]), pt["beta"]),
        ("stored-energy swing [J]", g(c, "stored_energy_swing"), g(b, "stored_energy_swing"),
         pt["stored_energy_swing"]),
        ("human work at the end [J]", g(c, "human_work_end"), g(b, "human_work_end"),
         pt["human_work_end"]),
    ]  # fmt: skip
    if bt is not None:
        rows += [
            ("human work between runs: RMSE, max [J]",
             f"{small(bt['human_work_rmse'])}, {small(bt['human_work_max_abs'])}", "",
             pt["human_work_between"]),
            ("joint error between runs: RMSE, max [rad]",
             f"{small(bt['joint_error_rmse'])}, {small(bt['joint_error_max_abs'])}", "",
             pt["joint_error_between"]),
        ]  # fmt: skip
    rows += [
        ("regulated error β‖q_d − q‖ min, max, mean [rad]",
         gs(c, ["regulated_error_min", "regulated_error_max", "regulated_error_mean"]),
         gs(b, ["regulated_error_min", "regulated_error_max", "regulated_error_mean"]),
         pt["regulated_error"]),
        ("‖q_d − q‖ min, max [rad]", gs(c, ["joint_error_min", "joint_error_max"]),
         gs(b, ["joint_error_min", "joint_error_max"]), ""),
        ("tank min over the run [J]", g(c, "tank_min"), g(b, "tank_min"), ""),
    ]  # fmt: skip
    if bt is not None:
        rows += [
            ("ratio const/bypass: non-passive energy, swing",
             f"{bt['non_passive_ratio']:.1f}×, {bt['stored_energy_swing_ratio']:.1f}×", "",
             f"{ratio('non_passive_energy'):.1f}×, {ratio('stored_energy_swing'):.1f}×"),
            ("human work at the end, relative difference",
             f"{100 * bt['human_work_rel_diff']:.2f} %", "",
             f"{100 * PAPER['human_work_between']['rmse'] / PAPER['human_work_end']['constant']:.1f} %"),
        ]  # fmt: skip
    return rows


def format_table(summary: Mapping[str, Any], markdown: bool = False) -> str:
    """The summary table as aligned text, or as a Markdown table."""
    header = ("figure (contact interval unless 'end')", "constant", "bypass", "paper (real robot)")
    rows = [header, *table_rows(summary)]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
        return "\n".join(lines) + "\n"
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(len(header))).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    t0, t1 = summary["contact_interval"]
    settings = summary.get("controller", {})
    acted = {v: r.get("envelope_steps", 0) for v, r in summary["runs"].items()}
    note = f"; {settings.get('books')} books, envelope {settings.get('envelope')!r}" if settings else ""
    note += f" (acted in {', '.join(f'{n} {v}' for v, n in acted.items())} steps)" if settings else ""
    return "\n".join(lines) + f"\n(contact interval {t0:g}–{t1:g} s{note})\n"


# ---- output --------------------------------------------------------------------------------


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def _atomic_write(path: Path, write: Callable[[Any], None]) -> Path:
    """Writes ``path`` through ``write(file)`` into a temporary file next to it, then renames it
    into place: an interruption (SIGINT) leaves the old file or none, never half a file."""
    tmp = path.with_name(f".{path.name}.partial")
    try:
        with open(tmp, "wb") as f:
            write(f)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_npz(rec: Recording, stem: Path) -> Path:
    """Writes ``rec`` as ``<stem>.npz`` (every array, the report with its column names);
    atomically (a temporary file renamed into place)."""
    path = stem.with_suffix(".npz")
    arrays = {name: getattr(rec, name) for name in Recording.ARRAYS}
    return _atomic_write(
        path,
        lambda f: np.savez_compressed(
            f,
            dt=np.float64(rec.dt),
            columns=np.array(rec.columns, dtype=str),
            meta=np.array(json.dumps(_jsonable(rec.meta))),
            **arrays,
        ),
    )


def read_npz(path: str | Path) -> Recording:
    """Reads a recording written by :func:`write_npz`."""
    with np.load(path) as z:
        fields = {name: z[name] for name in Recording.ARRAYS}
        return Recording(
            dt=float(z["dt"]),
            columns=tuple(str(c) for c in z["columns"]),
            meta=json.loads(str(z["meta"])),
            **fields,
        )


def write_mcap(rec: Recording, stem: Path) -> Path:
    """Puts the run's MCAP log (written during the run, ``rec.meta["mcap"]``) at
    ``<stem>.mcap``; a copy unless it is already there. Raises ``ValueError`` for a run that was
    not logged (``run(..., log=False)``)."""
    source = rec.meta.get("mcap")
    if not source:
        raise ValueError("format 'mcap': this run was not logged (run it with log=True)")
    path = stem.with_suffix(".mcap")
    src = Path(source)
    if not (path.exists() and path.resolve() == src.resolve()):
        with open(src, "rb") as source:
            _atomic_write(path, lambda f: shutil.copyfileobj(source, f))
    return path


RecordingWriter = Callable[[Recording, Path], Path]
"""``writer(recording, stem) -> path written``; ``stem`` is the path without suffix."""

WRITERS: dict[str, RecordingWriter] = {"mcap": write_mcap, "npz": write_npz}
"""Raw-recording writers by format name (add one to support another format)."""

DEFAULT_FORMATS = ("mcap", "npz")
"""What :func:`write` writes by default: the MCAP log (controller) and the ``.npz`` (everything,
person included); ``"mcap"`` is left out for runs that were not logged."""


def write(
    result: Result,
    out: str | Path,
    *,
    formats: Sequence[str] | None = None,
    plots: bool = True,
) -> dict[str, Path]:
    """Writes the summary (txt, md, json), the plots and the raw recordings into ``out``.

    ``formats`` names :data:`WRITERS` (default :data:`DEFAULT_FORMATS`). Returns the written
    paths by name (``"summary.txt"``, ``"tank.png"``, ``"bypass.mcap"``, ``"bypass.npz"``…).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    summary = result.summary or summarize(result.recordings, result.config.contact_interval)
    books = summary.get("books")
    extra = "" if not books else "\nEnergy books, paper vs sampled (spec §5b):\n" + format_books(books)
    doc = {"config": _jsonable(asdict(result.config)), **_jsonable(summary)}
    texts = {
        "summary.txt": format_table(summary) + extra,
        "summary.md": format_table(summary, markdown=True)
        + ("" if not books else "\n```\n" + extra.lstrip("\n") + "```\n"),
        "summary.json": json.dumps(doc, indent=2, allow_nan=True) + "\n",
    }
    for name, text in texts.items():
        data = text.encode()
        _atomic_write(out / name, lambda f: f.write(data))  # noqa: B023 - called at once
    for name in ("summary.txt", "summary.md", "summary.json"):
        paths[name] = out / name
    if formats is None:
        logged = all("mcap" in r.meta for r in result.recordings.values())
        formats = [f for f in DEFAULT_FORMATS if f != "mcap" or logged]
    for fmt in formats:
        try:
            writer = WRITERS[fmt]
        except KeyError:
            raise ValueError(f"format: unknown recording format {fmt!r} (have {sorted(WRITERS)})") from None
        for variant, rec in result.recordings.items():
            p = writer(rec, out / variant)
            paths[p.name] = p
    if plots:
        from nsb import plots as _plots

        for p in _plots.write_all(result.recordings, result.config.contact_interval, out):
            paths[p.name] = p
    return paths


# ---- video ---------------------------------------------------------------------------------


def render(
    result: Result | Mapping[str, Recording],
    path: str | Path,
    *,
    fps: int = 30,
    size: tuple[int, int] = (960, 540),
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Writes the video of the runs (MP4, H.264): the runs side by side (constant | bypass) at
    ``fps`` frames per second and ``size`` = (width, height) pixels, with the hand target and
    the TCP path in the scene and the tank level and β below, up to the current time.

    Reads the recordings only (it renders its own copy of the model), so the runs and their
    figures are unchanged. ``progress(frames_done, frames_total)`` is called after each frame.
    Needs the ``video`` extra (``imageio-ffmpeg``) and an OpenGL context (headless:
    ``MUJOCO_GL=egl``); see :mod:`nsb.video`.
    """
    from nsb import video

    if isinstance(result, Result):
        recordings: Mapping[str, Recording] = result.recordings
        contact: tuple[float, float] | None = result.config.contact_interval
    else:
        recordings = result
        first = next(iter(recordings.values()))
        touching = first.t[first.contact]
        contact = (float(touching[0]), float(touching[-1])) if touching.size else None
    duration = max(len(r) * r.dt for r in recordings.values())
    times = video.frame_times(duration, fps)
    images = video.frames(recordings, times, size=size, contact=contact)
    return video.write_mp4(path, images, size=size, fps=fps, total=len(times), progress=progress)
