"""Guiding the simulated arm by hand (``nsb guide``): the controller against the MuJoCo plant,
pulled by the user's mouse in MuJoCo's viewer, or by a scripted pull without a window.

- :class:`Session`: the bundled Panda (the plant, with its meshes, and by default the Panda's
  identified joint friction, :mod:`nsb.sim.friction`, which the controller does not model: its
  observer reads it as part of the external torque, as on the real arm), an nsb controller at
  the plant's 1 kHz and the MCAP log. Every :meth:`Session.step` is one control step: the
  controller sees only ``(q, dq)`` and estimates the person's wrench with its momentum
  observer; the person's wrench reaches the plant only, through ``xfrc_applied`` (a Cartesian
  force and torque at a body's centre of mass, as MuJoCo's viewer applies its mouse
  perturbation), as on a real arm.
- :func:`run_script`: a scripted session without a window (tests, reproducing a session).
- :func:`run_viewer`: the interactive session in ``mujoco.viewer.launch_passive``, simulated
  time paced to the wall clock.

A script is JSON: a list of pulls ``{"time": s, "body": name, "wrench": [fx, fy, fz, mx, my,
mz]}`` (N, N·m, world axes), each holding for its body until the body's next pull (a zero
wrench ends it); or ``{"duration": s, "pulls": [...]}``. Every number must be finite and a
number (``true`` is refused), times ≥ 0, the duration > 0. The interactive session writes the
mouse's pulls in this form next to its log (``<log>.script.json``), so ``nsb guide --headless
--script`` replays them.

Each run of a controller is one MCAP segment: the session's first at ``log``, one more
(``<stem>-1.mcap``, ``-2``…) after each variant switch or reset; log time is session time.

A step the session cannot take stops the arm like a real arm's reflex: when the controller
refuses the plant's state (:class:`nsb.InputError`, e.g. a joint past ``velocity_limit_factor``
× its limit after a hard pull through a singularity) or the plant diverges
(:class:`nsb.sim.DivergenceError`), the plant is braked where it was (:meth:`Plant.brake`:
velocities zero, time kept), the segment's log ends with the status ``fault: <message>``, the
fault is listed in :attr:`Session.faults`, and no step is taken until a reset (F10) or a switch
(F9, the other controller at the braked pose) starts a new segment.

A stop signal ends a session the same way whether it runs in the window or headless: SIGINT
(Ctrl-C) and SIGTERM raise :class:`Stopped` (a ``KeyboardInterrupt``) in the main thread, and
the segment's log ends with the status ``interrupted: SIGINT`` (or ``SIGTERM``) before it
propagates.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

import nsb
from nsb.sim import DivergenceError, JointFriction, Plant

Array = npt.NDArray[np.float64]

Q0 = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)
"""Start configuration, rad (the experiment's)."""
VARIANTS = ("bypass", "constant")
KEY_SWITCH = 298
"""GLFW key code of F9: switch the controller variant (bypass ↔ constant)."""
KEY_RESET = 299
"""GLFW key code of F10: reset the arm to the start pose."""
HAND = "panda_hand"
"""The body a script pulls by default."""


@dataclass
class Pull:
    """From ``time`` on, ``body`` is pulled with ``wrench`` ([F; m] at its centre of mass)."""

    time: float
    body: str
    wrench: tuple[float, ...]
    """``(fx, fy, fz, mx, my, mz)``, N and N·m, world axes."""


def read_script(path: str | os.PathLike[str]) -> tuple[list[Pull], float | None]:
    """Reads a script file; returns its pulls (in time order) and its duration (or None)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"script: cannot read {path}: {error}") from None
    duration = None
    if isinstance(doc, dict):
        duration = doc.get("duration")
        doc = doc.get("pulls", [])
    if duration is not None and not (_is_number(duration) and duration > 0):
        raise ValueError(f"script: {path}: duration must be a finite number > 0, got {duration!r}")
    if not isinstance(doc, list):
        raise ValueError(f"script: {path}: expected a list of pulls")
    pulls = []
    for i, entry in enumerate(doc):
        try:
            if isinstance(entry, dict):
                t, body, wrench = entry["time"], entry.get("body", HAND), entry["wrench"]
            else:
                t, body, wrench = entry
            if not (_is_number(t) and t >= 0 and len(wrench) == 6 and all(_is_number(x) for x in wrench)):
                raise ValueError
            w = tuple(float(x) for x in wrench)
        except (KeyError, TypeError, ValueError):
            raise ValueError(
                f'script: {path}: pull {i} must be {{"time": t ≥ 0, "body": name, '
                f'"wrench": [6 finite numbers]}}, got {entry!r}'
            ) from None
        pulls.append(Pull(float(t), str(body), w))
    pulls.sort(key=lambda p: p.time)
    return pulls, None if duration is None else float(duration)


def _is_number(x: Any) -> bool:
    """A finite JSON number: an int or a float, not a bool (``true`` is no duration)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class Fault:
    """A step the session could not take, after which the arm was braked."""

    time: float
    """Session time of the step, s."""
    variant: str
    message: str
    """The controller's refusal or the plant's divergence, as raised."""


class Stopped(KeyboardInterrupt):
    """A stop signal (SIGINT or SIGTERM) ended the session; ``signal`` is its name."""

    def __init__(self, signum: int) -> None:
        self.signal = signal.Signals(signum).name
        super().__init__(self.signal)


@contextlib.contextmanager
def _stop_signals(session: Session) -> Iterator[None]:
    """While the session runs: SIGINT and SIGTERM raise :class:`Stopped` (in the main thread;
    elsewhere signals cannot be handled), and a ``KeyboardInterrupt`` of any origin ends the
    open log segment as interrupted; the previous handlers come back after."""
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():

        def stop(signum: int, frame: object) -> None:
            raise Stopped(signum)

        previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    except KeyboardInterrupt as interrupt:
        session.interrupt(interrupt.signal if isinstance(interrupt, Stopped) else "SIGINT")
        raise
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


@dataclass
class Session:
    """A guiding session: plant, controller, log; see the module docstring."""

    variant: str = "bypass"
    log: str | os.PathLike[str] | None = None
    params: dict[str, Any] = field(default_factory=dict)
    q0: Sequence[float] = Q0
    friction: JointFriction | str | None = "gaz2019"
    """The plant's joint friction (:class:`nsb.sim.Plant`'s ``friction``): the Panda's identified
    model by default, None for a frictionless arm."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: {self.variant!r} is not one of {VARIANTS}")
        self.robot = nsb.Robot()
        probe = nsb.Controller(self.robot, variant=self.variant, **self.params)
        self.plant = Plant(timestep=float(probe.dt), friction=self.friction)
        self.dt = self.plant.dt
        self.logs: list[Path] = []
        self.applied: list[Pull] = []
        """The pulls of the session, as they were applied (the viewer's, or the script's)."""
        self.faults: list[Fault] = []
        """The session's faults, in order (see the module docstring)."""
        self.stopped: Fault | None = None
        """The fault the arm is stopped by, until a reset or a switch; else None."""
        self._segment_start = 0.0
        self._tau = np.zeros(self.plant.dof)
        self._logger: nsb.Logger | None = None
        self._last_xfrc = np.zeros_like(self.plant.data.xfrc_applied)
        self.plant.reset(self.q0)
        self._start(self.variant, "start")

    @property
    def time(self) -> float:
        """Session time, s (continues across resets and switches)."""
        return self._segment_start + self.plant.time

    def _start(self, variant: str, reason: str) -> None:
        self._finish_log()
        self.stopped = None
        self.variant = variant
        self.controller = nsb.Controller(self.robot, variant=variant, **self.params)
        self.controller.reset(self.plant.q.copy())
        if self.log is not None:
            base = Path(self.log)
            base.parent.mkdir(parents=True, exist_ok=True)
            n = len(self.logs)
            path = base if n == 0 else base.with_name(f"{base.stem}-{n}{base.suffix}")
            extra = {"generator": "nsb.guide", "segment": str(n), "reason": reason}
            self._logger = nsb.Logger(path, self.controller, extra, start_time_ns=int(round(self.time * 1e9)))
            self.logs.append(path)

    def _finish_log(self, status: str | None = None) -> None:
        if self._logger is not None:
            stats = self._logger.finish(status=status)
            if stats["dropped"]:
                raise nsb.LogError(f"{self._logger.path}: {stats['dropped']} steps dropped")
            self._logger = None

    def step(self, n: int = 1) -> int:
        """``n`` control steps; the plant keeps whatever ``xfrc_applied`` holds. A fault stops
        the arm and ends the steps (none is taken while :attr:`stopped`). Returns the steps
        taken."""
        if self.stopped is not None:
            return 0
        plant, controller, tau, logger = self.plant, self.controller, self._tau, self._logger
        for k in range(n):
            try:
                controller.step(plant.q, plant.dq, out=tau)
            except nsb.InputError as error:
                self._fault(str(error))
                return k
            if logger is not None:
                logger.push(controller, plant.q, plant.dq, block=True)
            q, t = plant.q.copy(), plant.time  # where a diverged step started (MuJoCo resets it)
            try:
                plant.step(tau)
            except DivergenceError as error:
                plant.brake(q, t)
                self._fault(str(error))
                return k
        return n

    def _fault(self, message: str) -> None:
        """Brakes the arm where it is, ends the segment's log with the fault, stops stepping."""
        self.plant.brake()
        fault = Fault(round(self.time, 6), self.variant, message)
        self.faults.append(fault)
        self.stopped = fault
        self._finish_log(status=f"fault: {message}")

    def interrupt(self, why: str) -> None:
        """Ends the open log segment with the status ``interrupted: <why>`` (a stop signal)."""
        self._finish_log(status=f"interrupted: {why}")

    def pull(self, body: str, wrench: Sequence[float] | Array) -> None:
        """Sets the wrench on ``body`` (held until changed)."""
        try:
            body_id = self.plant.model.body(body).id
        except KeyError:
            raise ValueError(f"body: the model has no body named {body!r}") from None
        self.plant.data.xfrc_applied[body_id] = wrench

    def note_pulls(self) -> None:
        """Appends to :attr:`applied` every body whose ``xfrc_applied`` changed since the last
        call; called before stepping, so :attr:`applied` is what the plant felt."""
        xfrc = self.plant.data.xfrc_applied
        changed = np.flatnonzero(np.any(xfrc != self._last_xfrc, axis=1))
        for b in changed:
            name = self.plant.model.body(int(b)).name
            self.applied.append(Pull(round(self.time, 6), name, tuple(float(x) for x in xfrc[b])))
        self._last_xfrc[:] = xfrc

    def switch(self) -> None:
        """Starts the other variant at the current state (a fresh controller: tank at its
        initial level, admittance at the current pose); a new log segment."""
        self._start("constant" if self.variant == "bypass" else "bypass", "switch")

    def reset(self) -> None:
        """Puts the arm back at rest at ``q0`` with a fresh controller; a new log segment."""
        self._segment_start = self.time
        self.plant.reset(self.q0)
        self._last_xfrc[:] = 0.0
        self._start(self.variant, "reset")

    def key(self, key: int) -> bool:
        """Acts on a viewer key (GLFW code): :data:`KEY_SWITCH` switches the variant,
        :data:`KEY_RESET` resets; returns whether the key was one of them."""
        if key == KEY_SWITCH:
            self.switch()
        elif key == KEY_RESET:
            self.reset()
        else:
            return False
        return True

    def overlay(self) -> tuple[str, str]:
        """The overlay's two columns: names and values of ``E_t``, ``w2``, β and the variant."""
        r = self.controller.report
        force = np.linalg.norm(r.external_wrench[:3])
        names = "variant\nE_t\nw2\nbeta\nF estimated\ntime\n\nF9\nF10\nCtrl+right drag\nTab, Shift+Tab"
        variant = self.variant if self.stopped is None else f"{self.variant}: STOPPED (fault), F9 or F10"
        values = (
            f"{variant}\n{r.tank_energy:.3f} J\n{r.budget:.4f} J\n{r.beta:.3f}\n"
            f"{force:.2f} N\n{self.time:.2f} s\n\nswitch variant\nreset\npull the arm\nviewer panels"
        )
        return names, values

    def close(self) -> list[Path]:
        """Finishes the log; returns the segments written."""
        self._finish_log()
        return list(self.logs)

    def write_pulls(self, path: str | os.PathLike[str]) -> Path:
        """Writes :attr:`applied` as a script (see :func:`read_script`)."""
        path = Path(path)
        doc = {
            "duration": round(self.time, 6),
            "pulls": [{"time": p.time, "body": p.body, "wrench": list(p.wrench)} for p in self.applied],
        }
        path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
        return path


def _schedule(session: Session, pulls: Sequence[Pull]) -> Callable[[float], None]:
    """A function of session time that applies every pull that is due (and re-applies the
    current ones: the viewer's sync clears ``xfrc_applied``)."""
    pending = list(pulls)
    current: dict[str, Array] = {}
    for i, p in enumerate(pending):
        if mujoco.mj_name2id(session.plant.model, mujoco.mjtObj.mjOBJ_BODY, p.body) < 0:
            raise ValueError(f"script: pull {i}: the model has no body named {p.body!r}")

    def apply(t: float) -> None:
        while pending and pending[0].time <= t + 1e-9:
            p = pending.pop(0)
            current[p.body] = np.array(p.wrench)
        for body, wrench in current.items():
            session.pull(body, wrench)

    return apply


def run_script(
    session: Session,
    pulls: Sequence[Pull],
    duration: float,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Runs ``session`` for ``duration`` s without a window, applying ``pulls`` on time, or until
    a fault stops the arm; returns a summary (steps taken, the fault's message or None, TCP start
    and end, tank minimum over the steps taken: None if none was). A duration that is not finite
    or shorter than one step is a ``ValueError``."""
    if not (_is_number(duration) and duration >= session.dt):
        raise ValueError(f"duration: must be finite and at least one control step ({session.dt:g} s), got {duration!r}")
    n = int(round(duration / session.dt))
    apply = _schedule(session, pulls)
    p_start = session.plant.tcp_position.copy()
    tank_min: float | None = None
    steps = 0
    with _stop_signals(session):
        for k in range(n):
            apply(session.time)
            session.note_pulls()
            steps += session.step()
            if session.stopped is not None:
                break
            tank = session.controller.report.tank_energy
            tank_min = tank if tank_min is None else min(tank_min, tank)
            if progress is not None and ((k + 1) % 500 == 0 or k + 1 == n):
                progress(k + 1, n)
    return {
        "steps": steps,
        "fault": None if session.stopped is None else session.stopped.message,
        "tcp_start": p_start.tolist(),
        "tcp_end": session.plant.tcp_position.tolist(),
        "tank_min": tank_min,
        "tank_end": session.controller.report.tank_energy,
        "beta_end": session.controller.report.beta,
    }


class DisplayError(RuntimeError):
    """The viewer's window cannot open (no display that GLFW can use)."""


def require_display() -> None:
    """Initializes GLFW (what the viewer's window needs) or raises :class:`DisplayError` saying
    what to do instead. Done before the viewer: when the viewer's own thread fails to initialize
    GLFW, MuJoCo's error handler ends the process (``ERROR: could not initialize GLFW``, status
    1), which nothing can catch. Once initialized, the viewer's call is a no-op."""
    import warnings

    import glfw

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ready = glfw.init()
    if not ready:
        why = "; ".join(str(w.message) for w in caught) or "GLFW could not initialize"
        raise DisplayError(
            f"cannot open the viewer's window ({why}): check DISPLAY, run in a virtual display "
            "(xvfb-run nsb guide ...), or without a window (--headless --script FILE)"
        )


def run_viewer(
    session: Session,
    *,
    timeout: float | None = None,
    pulls: Sequence[Pull] = (),
    max_lag: float = 0.1,
) -> dict[str, Any]:
    """The interactive session in MuJoCo's passive viewer until the window closes (or
    ``timeout`` s of wall time after it opened); :class:`DisplayError` when no window opens.
    Simulated time follows the wall clock; when the simulation falls more than ``max_lag`` s
    behind it slows down instead of catching up. ``pulls`` (a script) are applied on time on top
    of the mouse's. Returns a summary (steps, real-time factor)."""
    keys: list[int] = []
    apply = _schedule(session, pulls)
    model, data = session.plant.model, session.plant.data
    steps = 0
    import mujoco.viewer

    from nsb import video

    video.light(model)  # visual settings only
    before = set(threading.enumerate())
    require_display()
    with (
        _stop_signals(session),
        mujoco.viewer.launch_passive(
            model, data, key_callback=keys.append, show_left_ui=False, show_right_ui=False
        ) as viewer,
    ):
        with viewer.lock():
            video.add_floor(viewer.user_scn)
        viewer.cam.lookat[:] = (0.3, 0.0, 0.4)
        viewer.cam.distance = 1.6
        viewer.cam.azimuth = 145.0
        viewer.cam.elevation = -20.0
        start = time.perf_counter()  # the timeout counts from the open window
        wall0, sim0 = start, session.time
        seen = data.time
        while viewer.is_running():
            now = time.perf_counter()
            if timeout is not None and now - start >= timeout:
                break
            with viewer.lock():
                if data.time < seen:  # the viewer's own reset rewound the simulation
                    session.reset()
                    wall0, sim0 = now, session.time
                while keys:
                    if session.key(keys.pop(0)):
                        wall0, sim0 = now, session.time
                due = int((sim0 + (now - wall0) - session.time) / session.dt)
                if due * session.dt > max_lag:  # too slow for real time: let time slip
                    due = int(max_lag / session.dt)
                    wall0, sim0 = now, session.time + due * session.dt
                apply(session.time)
                session.note_pulls()  # what the steps below apply: mouse and script
                steps += session.step(max(due, 0))
                seen = data.time
            viewer.set_texts((None, mujoco.mjtGridPos.mjGRID_TOPLEFT, *session.overlay()))
            viewer.sync()  # draws, and writes the mouse's pull into xfrc_applied
            time.sleep(max(0.0, 1 / 60 - (time.perf_counter() - now)))
    # Closing the window from here: wait for the viewer's thread to tear down its GLFW window
    # before the interpreter may exit (exiting while it does crashes, google-deepmind/mujoco#790).
    for thread in set(threading.enumerate()) - before:
        thread.join(timeout=10.0)
    wall = time.perf_counter() - start
    return {
        "steps": steps,
        "wall": wall,
        "real_time_factor": steps * session.dt / wall if wall else 0.0,
        "faults": [{"time": f.time, "variant": f.variant, "message": f.message} for f in session.faults],
    }
