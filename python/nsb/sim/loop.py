"""The co-simulation loop: a controller, a plant and (optionally) a person, stepped together.

Every timestep ``k`` (``t_k = k·dt``), in this order:

1. the person computes its torque ``τ_h`` from the plant's state at ``t_k``;
2. the controller computes ``τ`` from ``(q_k, dq_k)`` only (it never sees ``τ_h``);
3. everything is recorded in preallocated arrays (row ``k``);
4. the plant advances one step with ``τ + τ_h`` held constant (zero-order hold).

The controller is anything with ``step(q, dq, out=...)`` returning the joint torque; if it also
has ``report_row(out=...)`` (as :class:`nsb.Controller` does), its whole report is recorded each
step, with column names from ``columns`` (default :data:`nsb.Report.COLUMNS`). With a
``logger`` (an :class:`nsb.Logger`), step 3 also pushes the step (``q_k``, ``dq_k`` and the
controller's report) into the logger's MCAP file, waiting for room rather than dropping.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

import nsb
from nsb.sim.person import Person
from nsb.sim.plant import DivergenceError, Plant

Array = npt.NDArray[np.float64]

Progress = Callable[[int, int], None]
"""``progress(steps_done, steps_total)``, called every few hundred steps and at the end."""


class SupportsStep(Protocol):
    """The controller interface the loop needs."""

    def step(self, q: Array, dq: Array, wrench: Any = None, out: Array | None = None) -> Array:
        """One control step at ``(q, dq)``; writes the joint torque into ``out`` and returns it."""
        ...


class SupportsLogPush(Protocol):
    """The logger interface the loop needs (:meth:`nsb.Logger.push`)."""

    def push(self, source: Any, q: Array, dq: Array, *, block: bool = False) -> bool:
        """Logs the step of ``source`` (a controller) at ``(q, dq)``; False if it was dropped."""
        ...


@dataclass
class Recording:
    """Everything one run recorded; row ``k`` belongs to ``t_k = k·dt``.

    ``report`` holds the controller's report of step ``k`` in ``columns`` order (use
    ``rec["tank_energy"]`` or ``rec.column(name)``). The person's quantities: ``wrench_h``
    (``[F; m]`` at the TCP), ``tau_h`` (``Jᵀ[F; m]``), ``power_h = dq_kᵀ τ_h,k`` and
    ``work_h[k] = Σ_{j≤k} power_h[j]·dt`` (the human's work up to ``t_{k+1}``, rectangle rule).
    ``q_end``/``dq_end`` is the state after the last step (at ``t = n·dt``).
    """

    dt: float
    t: Array
    q: Array
    dq: Array
    tau: Array
    tau_h: Array
    wrench_h: Array
    power_h: Array
    work_h: Array
    tcp: Array
    hand: Array
    contact: npt.NDArray[np.bool_]
    report: Array
    columns: tuple[str, ...]
    q_end: Array
    dq_end: Array
    meta: dict[str, Any] = field(default_factory=dict)

    ARRAYS = (
        "t", "q", "dq", "tau", "tau_h", "wrench_h", "power_h", "work_h", "tcp", "hand",
        "contact", "report", "q_end", "dq_end",
    )  # fmt: skip

    def column(self, name: str) -> Array:
        """One report column (a view), e.g. ``"tank_energy"`` or ``"torque[3]"``."""
        try:
            return self.report[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"no report column {name!r}") from None

    def vector(self, name: str) -> Array:
        """A vector report field as an ``(n, k)`` array, e.g. ``"joint_error"`` → (n, 7)."""
        idx = [i for i, c in enumerate(self.columns) if c.startswith(name + "[")]
        if not idx:
            raise KeyError(f"no vector report field {name!r}")
        return self.report[:, idx]

    def __getitem__(self, name: str) -> Array:
        if name in self.columns:
            return self.column(name)
        if name in self.ARRAYS:
            array: Array = getattr(self, name)
            return array
        return self.vector(name)

    def __len__(self) -> int:
        return len(self.t)


def _default_columns(controller: object) -> tuple[str, ...]:
    cols = getattr(controller, "columns", None) or getattr(controller, "COLUMNS", None)
    if cols is None:
        import nsb

        cols = nsb.Report.COLUMNS
    return tuple(cols)


def simulate(
    controller: SupportsStep,
    plant: Plant,
    person: Person | None = None,
    *,
    duration: float,
    q0: npt.ArrayLike,
    dq0: npt.ArrayLike | None = None,
    reset_controller: bool = True,
    columns: Sequence[str] | None = None,
    progress: Progress | None = None,
    progress_every: int = 500,
    meta: dict[str, Any] | None = None,
    logger: SupportsLogPush | None = None,
) -> Recording:
    """Runs ``controller`` against ``plant`` (and ``person``) for ``duration`` seconds.

    The plant starts at ``(q0, dq0)`` (default at rest). With ``reset_controller`` the
    controller's ``reset(q0)`` is called first, if it has one. The person, if any, holds the
    initial TCP orientation. The controller's ``dt`` (if it has one) must equal the plant's
    timestep. With ``logger``, every step is pushed with ``logger.push(controller, q_k, dq_k,
    block=True)`` (no step is dropped; the caller finishes the logger). Returns the
    :class:`Recording`.
    """
    dt = plant.dt
    c_dt = getattr(controller, "dt", None)
    if c_dt is not None and abs(float(c_dt) - dt) > 1e-12 * dt:
        raise ValueError(f"controller dt {c_dt} differs from the plant timestep {dt}")
    n = int(round(duration / dt))
    dof = plant.dof
    plant.reset(q0, dq0)
    if reset_controller and hasattr(controller, "reset"):
        controller.reset(plant.q.copy())
    if person is not None:
        person.start(plant.tcp_rotation)
    report_row = getattr(controller, "report_row", None)
    cols: tuple[str, ...] = ()
    if report_row is not None:
        cols = tuple(columns) if columns is not None else _default_columns(controller)

    t = np.arange(n, dtype=np.float64) * dt
    q_rec = np.empty((n, dof))
    dq_rec = np.empty((n, dof))
    tau_rec = np.empty((n, dof))
    tau_h_rec = np.zeros((n, dof))
    wrench_rec = np.zeros((n, 6))
    tcp_rec = np.empty((n, 3))
    hand_rec = np.full((n, 3), np.nan)
    contact_rec = np.zeros(n, dtype=bool)
    report = np.empty((n, len(cols)))

    def finish(steps: int, q_end: Array, dq_end: Array) -> Recording:
        """The recording of the first ``steps`` steps, ending in state ``(q_end, dq_end)``."""
        power_h = np.einsum("ij,ij->i", dq_rec[:steps], tau_h_rec[:steps])
        info: dict[str, Any] = {"limit_steps": plant.limit_steps}
        info.update(meta or {})
        return Recording(
            dt=dt, t=t[:steps], q=q_rec[:steps], dq=dq_rec[:steps], tau=tau_rec[:steps],
            tau_h=tau_h_rec[:steps], wrench_h=wrench_rec[:steps], power_h=power_h,
            work_h=np.cumsum(power_h) * dt, tcp=tcp_rec[:steps], hand=hand_rec[:steps],
            contact=contact_rec[:steps], report=report[:steps], columns=cols, q_end=q_end,
            dq_end=dq_end, meta=info,
        )  # fmt: skip

    tau_c = np.zeros(dof)
    tau_h = np.zeros(dof)
    tau_total = np.zeros(dof)
    q, dq = plant.q, plant.dq  # refreshed in place by the plant
    step = controller.step
    log_push = None if logger is None else logger.push
    every = max(1, int(progress_every))
    for k in range(n):
        if person is not None:
            contact = person.act(k * dt, plant.tcp_position, plant.tcp_rotation, plant.jacobian, dq, tau_h)
            contact_rec[k] = contact
            hand_rec[k] = person.hand_position
            if contact:
                tau_h_rec[k] = tau_h
                wrench_rec[k] = person.wrench
        try:
            step(q, dq, out=tau_c)
        except nsb.InputError as e:
            # The plant's state left what a controller accepts (e.g. |dq| beyond its velocity
            # policy): in a simulation that is the plant diverging, not a sensor glitch.
            error = DivergenceError(f"the simulation diverged at t = {k * dt:.4f} s (step {k}): {e}")
            error.recording = finish(k, q.copy(), dq.copy())
            raise error from e
        if report_row is not None:
            report_row(out=report[k])
        if log_push is not None:
            log_push(controller, q, dq, block=True)
        q_rec[k] = q
        dq_rec[k] = dq
        tau_rec[k] = tau_c
        tcp_rec[k] = plant.tcp_position
        np.add(tau_c, tau_h, out=tau_total)
        try:
            plant.step(tau_total)
        except DivergenceError as e:
            # MuJoCo reset the plant; the last good state is the one step k started from.
            e.recording = finish(k, q_rec[k].copy(), dq_rec[k].copy())
            raise
        if progress is not None and (k + 1) % every == 0:
            progress(k + 1, n)
    if progress is not None and n % every != 0:
        progress(n, n)

    return finish(n, plant.q.copy(), plant.dq.copy())
