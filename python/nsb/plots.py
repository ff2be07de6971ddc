"""The experiment's plots (in the spirit of the paper's Figs. 4–8), one PNG each.

Drawn with matplotlib's object API on the Agg canvas (no pyplot, no global backend change):
tank level, β, stored energy ``T_adm + V_pi + V_n``, human work, ``‖q_d − q‖`` with
``β‖q_d − q‖``, and the TCP path against the hand's path in the x–y plane. The contact
interval is shaded on the time plots.

:func:`tank`, :func:`beta`, :func:`stored_energy` and :func:`joint_error` need only controller
signals: they take anything shaped like a :class:`~nsb.sim.Recording` (:class:`Run`), e.g. the
:class:`nsb.log.Log` of an MCAP file (``nsb plot``); ``interval=None`` shades nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import nsb
from nsb.sim import Recording

# Keyed by the core's variant list (nsb.VARIANTS, baseline first), styles by position: the
# baseline is drawn red and wide underneath, the next variant blue and thin on top, so that both
# stay visible where they coincide (the human work, the joint error, the path).
COLORS = dict(zip(nsb.VARIANTS, ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")))
WIDTHS = dict(zip(nsb.VARIANTS, (2.6, 1.1, 1.1, 1.1, 1.1)))
LABELS = nsb.VARIANT_LABELS
"""A legend label for each variant, from the core."""
PLOTS = ("tank", "beta", "stored_energy", "human_work", "joint_error", "path")
"""The plot names; each is written as ``<name>.png``."""
CONTROLLER_PLOTS = ("tank", "beta", "stored_energy", "joint_error")
"""The plots drawn from controller signals alone (what an MCAP log holds)."""


class Run(Protocol):
    """What the controller plots read from a run: a :class:`~nsb.sim.Recording` or an
    :class:`nsb.log.Log` (times ``t``, report fields by name, vector fields as ``(n, k)``)."""

    @property
    def t(self) -> npt.NDArray[Any]:
        """Time of each step, s."""
        ...

    def __getitem__(self, name: str) -> npt.NDArray[Any]:
        """A scalar report field by name, shape ``(n,)``."""
        ...

    def vector(self, name: str) -> npt.NDArray[Any]:
        """A vector report field by name, shape ``(n, k)``."""
        ...


def describe_end(log: Any) -> str:
    """How the run of an :class:`nsb.log.Log` ended, in words: its end status, and what the
    file lost (no footer, a damaged chunk skipped, steps missing)."""
    status = log.end_status or {"cut": "no end record", "unknown": "no end record (an older log)"}[log.end_kind]
    parts = [f"end status: {status}"]
    if log.damage:
        parts.append(f"damaged: {log.damage}")
    if log.lost_steps:
        parts.append(f"{log.lost_steps} steps lost")
    return "; ".join(parts)


def _label(variant: str, run: Run) -> str:
    """The legend label of a run: its variant's, and how it ended if it did not complete (a
    log's end kind; a :class:`~nsb.sim.Recording` has none)."""
    label = LABELS.get(variant, variant)
    kind = getattr(run, "end_kind", "complete")
    return label if kind in ("complete", "unknown") else f"{label} ({kind})"


def _figure() -> tuple[Figure, Axes]:
    fig = Figure(figsize=(7.0, 3.6), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def _shade(ax: Axes, interval: tuple[float, float] | None) -> None:
    if interval is None:
        return
    ax.axvspan(*interval, color="0.85", alpha=0.6, lw=0, label="contact")


def _time_plot(
    recordings: Mapping[str, Run],
    interval: tuple[float, float] | None,
    series: Mapping[str, np.ndarray],
    ylabel: str,
    title: str,
) -> Figure:
    fig, ax = _figure()
    _shade(ax, interval)
    for variant, y in series.items():
        rec = recordings[variant]
        ax.plot(rec.t, y, color=COLORS.get(variant), lw=WIDTHS.get(variant, 1.2), alpha=0.85,
                label=_label(variant, rec))  # fmt: skip
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def tank(recordings: Mapping[str, Run], interval: tuple[float, float] | None) -> Figure:
    """Tank level ``E_t`` of each run (paper Fig. 4)."""
    s = {v: r["tank_energy"] for v, r in recordings.items()}
    return _time_plot(recordings, interval, s, "$E_t$ [J]", "Energy tank level")


def beta(recordings: Mapping[str, Run], interval: tuple[float, float] | None) -> Figure:
    """β of the bypass run (paper Fig. 5); of every run if there is no bypass run."""
    runs = {v: r for v, r in recordings.items() if v == "bypass"} or dict(recordings)
    s = {v: r["beta"] for v, r in runs.items()}
    return _time_plot(runs, interval, s, "β", "Adaptive null-space gain β")


def stored_energy(recordings: Mapping[str, Run], interval: tuple[float, float] | None) -> Figure:
    """``T_adm + V_pi + V_n`` of each run (paper Fig. 6)."""
    s = {v: r["admittance_energy"] + r["task_potential"] + r["nullspace_potential"] for v, r in recordings.items()}
    return _time_plot(
        recordings, interval, s, "$T_{adm} + V_{pi} + V_n$ [J]", "Stored energy (admittance + null space)"
    )


def human_work(recordings: Mapping[str, Recording], interval: tuple[float, float]) -> Figure:
    """The human's work ``Σ dqᵀ τ_h dt`` of each run (paper Fig. 7)."""
    s = {v: r.work_h for v, r in recordings.items()}
    return _time_plot(recordings, interval, s, "work [J]", "Work done by the human on the robot")


def joint_error(recordings: Mapping[str, Run], interval: tuple[float, float] | None) -> Figure:
    """``‖q_d − q‖`` of each run and ``β‖q_d − q‖`` of the bypass run (paper Fig. 8)."""
    fig, ax = _figure()
    _shade(ax, interval)
    for variant, rec in recordings.items():
        e = np.linalg.norm(rec.vector("joint_error"), axis=1)
        ax.plot(rec.t, e, color=COLORS.get(variant), lw=WIDTHS.get(variant, 1.2), alpha=0.85,
                label=f"‖q_d − q‖, {_label(variant, rec)}")  # fmt: skip
        if variant == "bypass":
            ax.plot(rec.t, rec["beta"] * e, color="tab:green", lw=1.2, ls="--",
                    label="β‖q_d − q‖, null-space bypass")  # fmt: skip
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[rad]")
    ax.set_title("Joint error norm")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def path(recordings: Mapping[str, Recording], interval: tuple[float, float]) -> Figure:
    """The TCP path of each run against the hand's path, x–y plane (contact interval only)."""
    fig = Figure(figsize=(5.6, 5.6), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    first = True
    for variant, rec in recordings.items():
        w = (rec.t >= interval[0]) & (rec.t <= interval[1])
        if first:
            ax.plot(rec.hand[w, 0], rec.hand[w, 1], color="k", lw=2.0, alpha=0.35,
                    label="hand target $p_h$")  # fmt: skip
            first = False
        ax.plot(rec.tcp[w, 0], rec.tcp[w, 1], color=COLORS.get(variant), lw=WIDTHS.get(variant, 1.0),
                label=f"TCP, {LABELS.get(variant, variant)}")  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"TCP path vs hand path ({interval[0]:g}–{interval[1]:g} s)")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def write_all(recordings: Mapping[str, Recording], interval: tuple[float, float], out: str | Path) -> list[Path]:
    """Writes the six plots as PNGs into ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in PLOTS:
        fig = globals()[name](recordings, interval)
        p = out / f"{name}.png"
        fig.savefig(p)
        paths.append(p)
    return paths
