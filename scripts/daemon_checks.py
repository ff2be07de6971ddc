"""The daemon's regression, fault and end-to-end checks (run by scripts/test.sh).

    python scripts/daemon_checks.py --daemon target/release/examples/daemon \
        --franka-python .venv-franka/bin/python

Runs the daemon binary (built with the `franka` feature) as a user would, and reads its MCAP
logs back with the `mcap` package and `nsb.read_log`:

* argument and configuration errors: `--duration -1 / nan / inf`, `duration = nan`, `dt` not
  the loop period, an absurd `log_queue`, missing SCHED_FIFO rights (as `nobody`); every key of
  `[daemon]`, `[simulation]`, `[realtime]` and `[franka]` out of its bound (and a parameter):
  exit 2, the key and its bound named, no log written;
* stop signals on the simulated Panda: SIGINT, SIGTERM, SIGHUP each stop it cleanly, with a
  stop message and a finished log whose end status says `interrupted`;
* every phase (setup, starting, running, stopping; connecting on franka-sim) against SIGINT,
  SIGTERM and its time limit (test hook `--hold PHASE SECONDS`: the phase blocks, deaf to
  signals, as a call to a frozen robot would): a bounded exit and a log whose end status says
  how and in which phase the run ended;
* every way a run ends, and its log's end status: complete, interrupted, fault (a NaN state,
  test hook `--inject-nan-at`; a state the controller refuses after a hard push);
* a NaN state on both backends: a fault, the safe torque, exit 1;
* franka-sim frozen (SIGSTOP) before the daemon connects, while it starts, and mid-run: a
  fault within the time limits, a log that says so, no allocation in the loop's steady state;
* end to end against franka-sim (FCI v10, FR3) on 127.0.0.1, communication and motion-limit
  checks on, a simulated hand pushing the arm: cycles served, no reflex or error, the log
  complete, tank, β and passivity plausible; then franka-sim killed mid-run.

Every server binds 127.0.0.1 and is stopped by its PID; every process runs under a timeout. If
`unshare -n` works (root, or user namespaces), the whole run happens in a fresh network namespace
that has nothing but a loopback interface. Prints `N passed, M failed`; exits 1 if any failed.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SIM_CONFIG = ROOT / "crates/nsb-core/examples/daemon.toml"
FRANKA_CONFIG = ROOT / "crates/nsb-core/examples/daemon_franka.toml"
SERVER = ROOT / "scripts/franka_sim_server.py"

RESULTS: list[tuple[str, bool, str]] = []
TIMING: dict[str, str] = {}


def check(name):
    def wrap(fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            started = time.monotonic()
            try:
                fn(*args, **kwargs)
                RESULTS.append((name, True, ""))
                print(f"PASS {name} ({time.monotonic() - started:.1f} s)", flush=True)
            except Exception as exc:  # a failed check is reported, the others still run
                RESULTS.append((name, False, f"{type(exc).__name__}: {exc}"))
                print(f"FAIL {name}: {exc}", flush=True)
                traceback.print_exc()

        return run

    return wrap


def run_daemon(daemon: Path, *args, timeout: float = 60.0, user: str | None = None) -> subprocess.CompletedProcess:
    command = [str(daemon), *map(str, args)]
    if user:
        command = ["setpriv", f"--reuid={user}", f"--regid={user}", "--clear-groups", *command]
    try:
        return subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:  # say what it printed before it hung
        raise AssertionError(f"{command} timed out after {timeout} s:\n{exc.stdout}\n{exc.stderr}") from None


def write_config(tmp: Path, name: str, base: Path, edits: dict[str, str]) -> Path:
    """`base` with `key = ...` lines replaced (key `section.key` for a table's)."""
    text = base.read_text()
    for key, value in edits.items():
        section, _, key = key.rpartition(".")
        pattern = re.compile(rf"^({re.escape(key)}\s*=\s*)[^#\n]*", re.M)
        if section:
            header = re.search(rf"^\[{section}\]\s*$", text, re.M)
            if header is None:
                text = text.rstrip("\n") + f"\n\n[{section}]\n"
                header = re.search(rf"^\[{section}\]\s*$", text, re.M)
            start = header.start()
            end = text.find("\n[", start + 1)
            end = len(text) if end < 0 else end
            body, n = pattern.subn(rf"\g<1>{value}  ", text[start:end], count=1)
            if n == 0:
                body = body.rstrip("\n") + f"\n{key} = {value}\n"
            text = text[:start] + body + text[end:]
        else:
            text, n = pattern.subn(rf"\g<1>{value}  ", text, count=1)
            assert n == 1, key
    # The URDF path in daemon.toml is relative to the config file.
    text = text.replace('"../../../assets/panda/panda.urdf"', json.dumps(str(ROOT / "assets/panda/panda.urdf")))
    path = tmp / name
    path.write_text(text)
    path.chmod(0o644)
    return path


def stop_record(path: Path) -> dict[str, str]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == "nsb.stop":
                return dict(record.metadata)
    raise AssertionError(f"{path}: no nsb.stop metadata record")


def read_complete(path: Path):
    import nsb

    log = nsb.read_log(str(path))
    assert log.complete, f"{path}: log not complete"
    return log


def read_ended(path: Path, status: str):
    """The log at `path`, whose end status must start with `status` (`complete` exactly)."""
    import nsb

    log = nsb.read_log(str(path))
    ok = log.end_status == status if status == "complete" else (log.end_status or "").startswith(status)
    assert ok, f"{path}: end status {log.end_status!r}, expected {status!r}"
    assert log.complete == (status == "complete"), (path, log.complete, log.end_status)
    return log


def run_and_signal(command: list, wait_for: str, sig: signal.Signals | None, timeout: float = 30.0, count: int = 1):
    """Starts `command`, waits (bounded) for `wait_for` on its stderr, sends `sig` `count` times
    0.2 s apart (None: none) and waits for the exit; returns (exit code, stdout, stderr, seconds
    from the last signal to the exit)."""
    process = subprocess.Popen([str(c) for c in command], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen, deadline = "", time.monotonic() + timeout
        while wait_for not in seen:
            line = process.stderr.readline()
            assert line or process.poll() is None, (command, seen)
            assert time.monotonic() < deadline, (command, "never printed", wait_for, seen)
            seen += line
        for k in range(count if sig is not None else 0):
            time.sleep(0.2 if k else 0.0)
            process.send_signal(sig)
        sent = time.monotonic()
        stdout, stderr = process.communicate(timeout=timeout)
        return process.returncode, stdout, seen + stderr, time.monotonic() - sent
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)


# ---------------------------------------------------------------------------------------------
# Argument and configuration errors (issue 12 items 2, 8, 9).


@check("--duration -1 / nan / inf are errors that name --duration")
def duration_flags(daemon, tmp):
    for value in ["-1", "nan", "inf", "-inf"]:
        r = run_daemon(daemon, "--config", SIM_CONFIG, "--duration", value)
        assert r.returncode == 2, (value, r.returncode, r.stderr)
        assert "--duration" in r.stderr and "finite" in r.stderr, r.stderr


@check("duration = nan / -1 in the config are errors that name [daemon] duration")
def duration_config(daemon, tmp):
    for value in ["nan", "-1.0", "inf"]:
        config = write_config(tmp, "duration.toml", SIM_CONFIG, {"daemon.duration": value})
        r = run_daemon(daemon, "--config", config)
        assert r.returncode == 2, (value, r.returncode, r.stderr)
        assert "[daemon] duration" in r.stderr, r.stderr


@check("dt different from the loop period is an error")
def dt_mismatch(daemon, tmp):
    config = write_config(tmp, "dt.toml", SIM_CONFIG, {"dt": "0.002"})
    r = run_daemon(daemon, "--config", config, "--duration", "1")
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "dt = 0.002" in r.stderr and "period_us" in r.stderr, r.stderr


@check("an absurd log_queue is an error, not an abort")
def log_queue(daemon, tmp):
    for value in ["1000000000000", "0", "300000"]:
        config = write_config(tmp, "queue.toml", SIM_CONFIG, {"daemon.log_queue": value})
        r = run_daemon(daemon, "--config", config, "--duration", "1", "--log", tmp / "queue.mcap")
        assert r.returncode == 2, (value, r.returncode, r.stderr)
        assert "log_queue" in r.stderr, r.stderr


@check("missing SCHED_FIFO rights: a clear warning, or an error when required")
def realtime_rights(daemon, tmp):
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        raise AssertionError("needs root and setpriv to run the daemon without privileges")
    edits = {"realtime.fifo_priority": "80", "realtime.mlockall": "true"}
    config = write_config(tmp, "rt.toml", SIM_CONFIG, edits)
    r = run_daemon(daemon, "--config", config, "--duration", "0.2", user="65534")
    assert r.returncode == 0, (r.returncode, r.stderr)
    assert "cannot set SCHED_FIFO priority 80" in r.stderr and "CAP_SYS_NICE" in r.stderr, r.stderr
    config = write_config(tmp, "rt_required.toml", SIM_CONFIG, {**edits, "realtime.required": "true"})
    r = run_daemon(daemon, "--config", config, "--duration", "0.2", user="65534")
    assert r.returncode == 2 and "required = true" in r.stderr, (r.returncode, r.stderr)
    # With the rights (root here) the same settings apply.
    r = run_daemon(daemon, "--config", config, "--duration", "0.2")
    assert r.returncode == 0 and "SCHED_FIFO priority 80" in r.stdout and "mlockall" in r.stdout, (r.stdout, r.stderr)


HAND_TORQUE = "[20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0]"
HAND_FORCE = "[20.0, 20.0, 20.0, 25.0, 25.0, 25.0]"
# (base config, key, values out of bounds, what the error names) for every key the daemon reads.
BOUNDS = [
    (SIM_CONFIG, "daemon.period_us", ["0", "2000000"], "[daemon] period_us must be in 1 ..= 1000000"),
    (SIM_CONFIG, "daemon.spin_us", ["1001"], "[daemon] spin_us must be in 0 ..= period_us"),
    (SIM_CONFIG, "daemon.duration", ["1e10", "-0.5"], "[daemon] duration must be a finite number of seconds in 0 ..="),
    (SIM_CONFIG, "daemon.q_start", ["[0.0, 0.0, 0.0, -2.2, 0.0, 2.0, nan]"], "[daemon] q_start components must"),
    (SIM_CONFIG, "daemon.q_start", ["[3.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]"], "[daemon] q_start[0] must be within"),
    (SIM_CONFIG, "daemon.log_queue", ["0", "300000"], "[daemon] log_queue must be in 1 ..= 262144"),
    (SIM_CONFIG, "daemon.start_timeout", ["0.0", "nan", "1e9"], "[daemon] start_timeout must be in 0.1 ..= 300"),
    (SIM_CONFIG, "daemon.cycle_timeout", ["0.005", "nan", "100.0"], "[daemon] cycle_timeout must be in 0.01 ..= 60"),
    (SIM_CONFIG, "daemon.stop_timeout", ["0.0", "inf"], "[daemon] stop_timeout must be in 0.1 ..= 300"),
    (SIM_CONFIG, "daemon.variant", ['"nope"'], "unknown variant `nope`"),
    (SIM_CONFIG, "daemon.backend", ['"nope"'], "unknown variant `nope`"),
    (SIM_CONFIG, "daemon.urdf", ['"missing.urdf"'], "[daemon] urdf, tcp"),
    (SIM_CONFIG, "daemon.tcp", ['"no_such_link"'], "[daemon] urdf, tcp"),
    (SIM_CONFIG, "daemon.no_such_key", ["1"], "unknown field `no_such_key`"),
    (SIM_CONFIG, "simulation.substeps", ["0", "100000000"], "[simulation] substeps must be in 1 ..= 1000"),
    (SIM_CONFIG, "simulation.damping", ["nan", "-1.0", "1e6"], "[simulation] damping must be in 0 ..= 10"),
    (SIM_CONFIG, "realtime.fifo_priority", ["100", "-1"], "[realtime] fifo_priority must be 0 (off) or 1 ..= 99"),
    (SIM_CONFIG, "realtime.cpu", ["5000"], "[realtime] cpu must be in 0 ..= 1023"),
    (FRANKA_CONFIG, "franka.address", ['""', '"127.0.0.1:0"', '"127.0.0.1:99999"'], "[franka] address must be"),
    (FRANKA_CONFIG, "franka.realtime", ['"maybe"'], "[franka] realtime must be `ignore` or `enforce`"),
    (
        FRANKA_CONFIG,
        "franka.collision_torque",
        [
            f"[[nan, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0], {HAND_TORQUE}]",
            f"[{HAND_TORQUE}, [-1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]]",
        ],
        "[franka] collision_torque values must be in 0 ..= 1000",
    ),
    (
        FRANKA_CONFIG,
        "franka.collision_force",
        [f"[{HAND_FORCE}, [1e9, 1.0, 1.0, 1.0, 1.0, 1.0]]"],
        "[franka] collision_force values must be in 0 ..= 1000",
    ),
    (
        FRANKA_CONFIG,
        "franka.connect_timeout",
        ["0.0", "nan", "1000.0"],
        "[franka] connect_timeout must be in 0.1 ..= 300",
    ),
    (SIM_CONFIG, "virtual_mass", ["-1.0", "nan"], "virtual_mass"),
]
# (push key, value out of bounds, what the error names): one [[simulation.push]] entry each.
PUSH_BOUNDS = [
    ("start", "nan", "[simulation] push[2].start must be in 0 ..="),
    ("start", "-1.0", "[simulation] push[2].start must be in 0 ..="),
    ("duration", "0.0", "[simulation] push[2].duration must be in (0,"),
    ("force", "[1e9, 0.0, 0.0]", "[simulation] push[2].force components must be finite with |v| ≤ 1000"),
    ("moment", "[nan, 0.0, 0.0]", "[simulation] push[2].moment components must be finite with |v| ≤ 100"),
]


@check("every configuration key out of its bound: exit 2, the key and its bound named, no log")
def config_bounds(daemon, tmp):
    log = tmp / "bounds.mcap"
    cases = 0

    def refused(config: Path, what: str, needle: str):
        r = run_daemon(daemon, "--config", config, "--duration", "0.2", "--log", log, timeout=20)
        assert r.returncode == 2, (what, r.returncode, r.stdout, r.stderr)
        assert needle in r.stderr, (what, needle, r.stderr)
        assert not log.exists(), (what, "a configuration error wrote a log")

    for base, key, values, needle in BOUNDS:
        for value in values:
            refused(write_config(tmp, "bounds.toml", base, {key: value}), f"{key} = {value}", needle)
            cases += 1
    for key, value, needle in PUSH_BOUNDS:
        config = write_config(tmp, "push.toml", SIM_CONFIG, {})
        push = {"start": "1.0", "duration": "1.0", key: value}
        entry = "".join(f"{k} = {v}\n" for k, v in push.items())
        config.write_text(config.read_text() + f"\n[[simulation.push]]\n{entry}")
        refused(config, f"push {key} = {value}", needle)
        cases += 1
    print(f"  {cases} out-of-bound values refused", flush=True)


def hold_and_signal(daemon, tmp, name, phase, sig, extra=(), hold=20.0, config=SIM_CONFIG, wait_for=None):
    """Runs the daemon held in `phase` (test hook), signals it there (sig None: waits for the
    time limit); returns (exit code, stdout, stderr, seconds to exit, log path)."""
    log = tmp / f"{name}.mcap"
    command = [daemon, "--config", config, "--log", log, "--hold", phase, hold, *extra]
    code, out, err, took = run_and_signal(command, wait_for or f"holding in {phase}", sig)
    return code, out, err, took, log


# What a stop signal in each phase of the simulation ends with (the daemon held there, deaf).
PHASE_SIGNAL = {
    "setup": ("interrupted: {sig} while setting up", 0),
    "starting": ("interrupted: {sig} while starting", 0),
    "running": ("interrupted: {sig}", 0),
}


@check("a stop signal in every phase: a bounded exit, a log whose end status names it")
def phase_signals(daemon, tmp):
    for phase, (status, steps) in PHASE_SIGNAL.items():
        for sig in [signal.SIGINT, signal.SIGTERM]:
            hold = 1.0 if phase == "running" else 20.0  # a running cycle answers once it ends
            code, out, err, took, log = hold_and_signal(
                daemon, tmp, f"{phase}_{sig.name}", phase, sig, ["--duration", "0"], hold
            )
            assert code == 0 and took < hold / 2 + 2.0, (phase, sig.name, code, took, err)
            back = read_ended(log, status.format(sig=sig.name))
            assert len(back) == steps and stop_record(log)["phase"] == phase, (phase, len(back))
    # Stopping: one signal lets the safe stop finish (the run had completed); a second cuts it short.
    for sig in [signal.SIGINT, signal.SIGTERM]:
        code, out, err, took, log = hold_and_signal(
            daemon, tmp, f"stopping_{sig.name}", "stopping", sig, ["--duration", "0.3"], 1.0
        )
        assert code == 0 and "a stop signal came while stopping" in out, (code, out, err)
        assert "motion finished" in stop_record(log)["safe_stop"] and len(read_ended(log, "complete")) == 300
        log = tmp / f"stopping_twice_{sig.name}.mcap"
        command = [daemon, "--config", SIM_CONFIG, "--log", log, "--hold", "stopping", 20, "--duration", "0.3"]
        code, out, err, took = run_and_signal(command, "holding in stopping", sig, count=2)
        assert code == 0 and took < 1.0, (code, took, err)
        assert len(read_ended(log, f"interrupted: {sig.name} while stopping")) == 300


# Each phase held past its time limit: the fault names the phase and the key.
PHASE_TIMEOUT = {
    "setup": ("daemon.start_timeout", "fault: setup did not end within 1 s ([daemon] start_timeout)"),
    "starting": ("daemon.start_timeout", "fault: starting did not end within 1 s ([daemon] start_timeout)"),
    "running": ("daemon.cycle_timeout", "fault: control cycle 0 did not end within 1 s ([daemon] cycle_timeout)"),
    "stopping": (
        "daemon.stop_timeout",
        "fault: stopping did not end within 1 s ([daemon] stop_timeout) (the run had stopped: duration reached)",
    ),
}


@check("a phase stuck past its time limit: a fault (exit 1) within the limit, a log that says so")
def phase_timeouts(daemon, tmp):
    for phase, (key, status) in PHASE_TIMEOUT.items():
        config = write_config(tmp, f"timeout_{phase}.toml", SIM_CONFIG, {key: "1.0"})
        code, out, err, took, log = hold_and_signal(
            daemon, tmp, f"timeout_{phase}", phase, None, ["--duration", "0.3"], config=config
        )
        assert code == 1 and took < 3.0, (phase, code, took, err)
        assert f"FAULT: {status.removeprefix('fault: ')}" in err, (phase, err)
        read_ended(log, status)


@check("every way a run ends, and its log's end status (simulation)")
def run_endings(daemon, tmp):
    log = tmp / "complete.mcap"
    r = run_daemon(daemon, "--config", SIM_CONFIG, "--duration", "0.5", "--log", log)
    assert r.returncode == 0 and len(read_ended(log, "complete")) == 500, (r.returncode, r.stderr)
    assert stop_record(log)["kind"] == "duration"
    # A state the controller refuses (a hard push drives a joint past its velocity bound).
    config = write_config(tmp, "shove.toml", SIM_CONFIG, {})
    shove = "\n[[simulation.push]]\nstart = 0.1\nduration = 5.0\nforce = [0.0, 900.0, 0.0]\n"
    config.write_text(config.read_text() + shove)
    log = tmp / "refused.mcap"
    r = run_daemon(daemon, "--config", config, "--duration", "5", "--log", log)
    assert r.returncode == 1 and "FAULT: controller step" in r.stderr, (r.returncode, r.stderr)
    back = read_ended(log, "fault: controller step")
    assert "velocity" in back.end_reason and 100 < len(back) < 5000, back.end_status
    # (interrupted: `signals`; a NaN state: `nan_state_simulation`; configuration errors, which
    # write no log: `config_bounds`.)


# ---------------------------------------------------------------------------------------------
# Signals and faults on the simulated Panda (issue 12 items 5 and 18).


@check("SIGINT, SIGTERM and SIGHUP stop the daemon cleanly (message, finished log)")
def signals(daemon, tmp):
    for sig in [signal.SIGTERM, signal.SIGHUP, signal.SIGINT]:
        log = tmp / f"signal_{sig.name}.mcap"
        process = subprocess.Popen(
            [str(daemon), "--config", SIM_CONFIG, "--duration", "0", "--log", str(log)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            time.sleep(1.5)
            process.send_signal(sig)
            stdout, stderr = process.communicate(timeout=20)
        finally:
            if process.poll() is None:
                process.kill()
        assert process.returncode == 0, (sig.name, process.returncode, stderr)
        assert f"({sig.name} received)" in stdout, stdout
        stop = stop_record(log)
        assert stop["kind"] == "signal" and sig.name in stop["reason"], stop
        assert "motion finished" in stop["safe_stop"], stop
        assert len(read_ended(log, f"interrupted: {sig.name}").t) == int(stop["steps"]) > 500


@check("a NaN state is a fault: safe torque, reason logged, exit 1 (simulation)")
def nan_state_simulation(daemon, tmp):
    log = tmp / "nan_sim.mcap"
    r = run_daemon(daemon, "--config", SIM_CONFIG, "--duration", "3", "--log", log, "--inject-nan-at", "700")
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "FAULT: controller step 700 refused the state" in r.stderr and "dq" in r.stderr, r.stderr
    assert "safe torque (gravity only) reached" in r.stderr, r.stderr
    stop = stop_record(log)
    assert stop["kind"] == "fault" and "refused the state" in stop["reason"], stop
    assert len(read_ended(log, "fault: controller step 700 refused the state").t) == 700
    assert "allocations in the control loop: 0 (steady state; the faulting cycle" in r.stdout, r.stdout


# ---------------------------------------------------------------------------------------------
# franka-sim (FCI v10) on 127.0.0.1.


class FrankaSim:
    """franka-sim in its own process (scripts/franka_sim_server.py), stopped by its PID."""

    def __init__(self, python: Path, tmp: Path, port: int, *extra: str):
        self.log_path = tmp / f"franka_sim_{port}_{time.monotonic_ns()}.log"
        self.log = open(self.log_path, "w")
        self.process = subprocess.Popen(
            [
                str(python),
                str(SERVER),
                "--port",
                str(port),
                "--workdir",
                str(tmp / "mjcf"),
                "--max-seconds",
                "120",
                *extra,
            ],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.port = port
        deadline = time.monotonic() + 90
        while "READY" not in self.output():
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise AssertionError(f"franka-sim did not start:\n{self.output()}")
            time.sleep(0.1)

    def output(self) -> str:
        self.log.flush()
        return self.log_path.read_text()

    def kill(self):
        os.kill(self.process.pid, signal.SIGKILL)
        self.process.wait(timeout=10)

    def stop(self):
        if self.process.poll() is None:
            os.kill(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=10)
        self.log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


REFLEX = re.compile(r"reflex|violation|Traceback|ERROR|abort", re.I)
PUSH_N = 5.0


def parse_timing(stdout: str) -> dict[str, float]:
    numbers = {}
    for key, pattern in {
        "steps": r"stopped after (\d+) steps in ([\d.]+) s",
        "robot_time": r"robot time ([\d.]+) s, cycles lost (\d+), lowest control_command_success_rate ([\d.]+)",
        "jitter": r"period jitter \(T_k - T\)\s+mean\s+([+-][\d.]+) µs\s+std\s+([\d.]+) µs\s+max \|dev\|\s+([\d.]+)",
        "cycle": r"cycle \(read\+step\+push\+write\)\s+mean\s+([\d.]+) µs\s+std\s+([\d.]+) µs\s+max\s+([\d.]+)",
        "step": r"controller step\s+mean\s+([\d.]+) µs\s+std\s+([\d.]+) µs\s+max\s+([\d.]+)",
    }.items():
        match = re.search(pattern, stdout)
        assert match, (key, stdout)
        numbers[key] = [float(g) for g in match.groups()]
    return numbers


@check("end to end: the franka backend drives franka-sim for 6 s with a hand push")
def franka_end_to_end(daemon, tmp, python):
    log = tmp / "franka.mcap"
    # With the real-time settings a real arm would use (as root here, so they apply).
    config = write_config(
        tmp, "franka_rt.toml", FRANKA_CONFIG, {"realtime.fifo_priority": "80", "realtime.mlockall": "true"}
    )
    with FrankaSim(
        python, tmp, 13371, "--push-force", "0", str(PUSH_N), "0", "--push-start", "2", "--push-duration", "1"
    ) as sim:
        r = run_daemon(
            daemon, "--config", config, "--address", "127.0.0.1:13371", "--duration", "6", "--log", log, timeout=120
        )
        server = sim.output()
    print(r.stdout)
    print(r.stderr, file=sys.stderr)
    assert r.returncode == 0, (r.returncode, r.stderr, server[-3000:])
    assert "torque control started" in server, server
    assert not REFLEX.search(server), server
    assert not REFLEX.search(r.stderr), r.stderr
    t = parse_timing(r.stdout)
    steps, wall = t["steps"]
    robot_time, lost, _ = t["robot_time"]
    # The robot's cycles: its time stamps span robot_time from the first state to the last.
    robot_cycles = round(robot_time * 1000) + 1
    served = steps / robot_cycles
    TIMING.update(
        served=f"{steps:.0f} cycles served of {robot_cycles} robot cycles ({100 * served:.1f} %), "
        f"{lost:.0f} lost; wall-clock rate {steps / wall:.0f} Hz ({wall:.2f} s for {robot_time:.3f} s of robot time)",
        step="controller step mean {:.2f} µs, std {:.2f} µs, max {:.2f} µs".format(*t["step"]),
        cycle="cycle (read→write) mean {:.2f} µs, std {:.2f} µs, max {:.2f} µs".format(*t["cycle"]),
        jitter="wall-clock period jitter mean {:+.2f} µs, std {:.2f} µs, max |dev| {:.2f} µs".format(*t["jitter"]),
    )
    assert served >= 0.9, TIMING["served"]
    assert "allocations in the control loop: 0" in r.stdout, r.stdout
    if os.geteuid() == 0:
        assert "real time: SCHED_FIFO priority 80" in r.stdout, r.stdout

    stop = stop_record(log)
    assert stop["kind"] == "duration" and "motion finished" in stop["safe_stop"], stop
    data = read_complete(log)
    fields = data.fields
    assert len(data.t) == steps, (len(data.t), steps)
    params = data.params
    tank, beta = fields["tank_energy"], fields["beta"]
    assert np.all(np.isfinite(data.tau)) and np.all(np.abs(data.tau) <= 87.0), "torque"
    assert 0.0 < tank.min() and tank.max() <= params["tank_max"] + 1e-9, (tank.min(), tank.max())
    assert 0.0 <= beta.min() and beta.max() <= params["beta_max"], (beta.min(), beta.max())
    assert not fields["tank_empty"].any()
    # Passivity (spec §5, eq. 22, with the human's port): H_c(k) + Σ P_out dt − Σ P_ext dt ≤ H_c(0).
    h = fields["controller_energy"]
    period = np.diff(fields["time"], prepend=0.0)[1:]
    out = np.concatenate([[0.0], np.cumsum(fields["power_out"][:-1] * period)])
    external = np.concatenate([[0.0], np.cumsum(fields["power_external"][:-1] * period)])
    excess = (h + out - external - h[0]).max()
    assert excess < 1e-3, excess
    assert external[-1] > 0.1, external[-1]  # the hand did put energy in
    # The hand's push: the observer sees it, and the arm yields along it.
    force_y = fields["external_wrench"][:, 1]
    assert 0.5 * PUSH_N < force_y.max() < 1.5 * PUSH_N, force_y.max()
    moved = fields["tcp_position"][:, 1] - fields["tcp_position"][0, 1]
    assert moved.max() > 0.05, moved.max()
    TIMING["controller"] = (
        f"tank {tank.min():.3f}..{tank.max():.3f} J, β {beta.min():.3f}..{beta.max():.3f}, "
        f"max |F_e,y| {force_y.max():.2f} N for a {PUSH_N} N push, TCP moved {moved.max():.3f} m, "
        f"passivity excess {excess:.1e} J"
    )


@check("a NaN state is a fault on the franka backend: safe torque, motion finished, exit 1")
def franka_nan_state(daemon, tmp, python):
    log = tmp / "franka_nan.mcap"
    with FrankaSim(python, tmp, 13372) as sim:
        r = run_daemon(
            daemon,
            "--config",
            FRANKA_CONFIG,
            "--address",
            "127.0.0.1:13372",
            "--duration",
            "5",
            "--log",
            log,
            "--inject-nan-at",
            "1500",
            timeout=60,
        )
        server = sim.output()
    assert r.returncode == 1, (r.returncode, r.stderr, server[-3000:])
    assert "FAULT: controller step 1500 refused the state" in r.stderr, r.stderr
    assert "safe torque (gravity only) reached" in r.stderr and "motion finished" in r.stderr, r.stderr
    assert not REFLEX.search(server), server
    stop = stop_record(log)
    assert stop["kind"] == "fault", stop
    assert len(read_ended(log, "fault: controller step 1500 refused the state").t) == 1500


@check("franka-sim killed mid-run: a communication fault, a clear message, exit 1, log readable")
def franka_server_killed(daemon, tmp, python):
    log = tmp / "franka_killed.mcap"
    with FrankaSim(python, tmp, 13373) as sim:
        process = subprocess.Popen(
            [
                str(daemon),
                "--config",
                str(FRANKA_CONFIG),
                "--address",
                "127.0.0.1:13373",
                "--duration",
                "30",
                "--log",
                str(log),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            # Kill it once the motion runs (and has logged a while: the log's first chunk).
            deadline = time.monotonic() + 60
            while "torque control started" not in sim.output() and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(2.0)
            assert process.poll() is None, process.communicate()
            sim.kill()
            killed = time.monotonic()
            stdout, stderr = process.communicate(timeout=30)
            reaction = time.monotonic() - killed
        finally:
            if process.poll() is None:
                process.kill()
    assert process.returncode == 1, (process.returncode, stderr)
    assert "FAULT: communication" in stderr, stderr
    stop = stop_record(log)
    assert stop["kind"] == "fault" and "communication" in stop["reason"], stop
    steps = len(read_ended(log, "fault: communication").t)
    assert steps == int(stop["steps"]) > 100, (steps, stop)
    TIMING["killed"] = f"daemon stopped {reaction:.2f} s after the server was killed: {stderr.strip().splitlines()[-1]}"


def franka_run(daemon, python, tmp, name, port, wait_for, action, extra=(), edits=None):
    """franka-sim on `port`, then the daemon against it; once its stderr (or, with `wait_for`
    starting with `sim:`, the server's output) shows `wait_for`, `action(sim, process)` runs.
    Returns (exit code, stdout, stderr, seconds from the action to the exit, log)."""
    log = tmp / f"{name}.mcap"
    config = write_config(tmp, f"{name}.toml", FRANKA_CONFIG, edits or {})
    command = [daemon, "--config", config, "--address", f"127.0.0.1:{port}", "--log", log, *extra]
    with FrankaSim(python, tmp, port) as sim:
        if wait_for == "frozen":
            freeze(sim, None)
        try:
            process = subprocess.Popen(
                [str(c) for c in command], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
            try:
                deadline = time.monotonic() + 60
                if wait_for.startswith("sim:"):
                    while wait_for[4:] not in sim.output():
                        assert time.monotonic() < deadline and process.poll() is None, sim.output()[-2000:]
                        time.sleep(0.05)
                    time.sleep(1.0)
                elif wait_for != "frozen":
                    seen = ""
                    while wait_for not in seen:
                        seen += process.stderr.readline()
                        assert time.monotonic() < deadline and (process.poll() is None), seen
                action(sim, process)
                acted = time.monotonic()
                stdout, stderr = process.communicate(timeout=30)
                return process.returncode, stdout, stderr, time.monotonic() - acted, log
            finally:
                if process.poll() is None:
                    process.kill()
                    process.wait(timeout=10)
        finally:
            os.killpg(sim.process.pid, signal.SIGCONT)


def freeze(sim, process):
    """Stops franka-sim's whole process group (its own session), as a frozen robot."""
    os.killpg(sim.process.pid, signal.SIGSTOP)


def send(sig):
    return lambda sim, process: process.send_signal(sig)


@check("franka-sim frozen (SIGSTOP) before the daemon connects: a fault at connect_timeout, or a signal")
def franka_frozen_connect(daemon, tmp, python):
    edits = {"franka.connect_timeout": "2.0"}
    code, out, err, took, log = franka_run(
        daemon, python, tmp, "frozen_connect", 13374, "frozen", lambda sim, p: None, ["--duration", "5"], edits
    )
    assert code == 1 and took < 4.0, (code, took, err)
    # The handshake's answer never comes (connect_timeout), or came from a part of franka-sim
    # that had not frozen yet and the first state never does (franka-rs's 1 s UDP timeout).
    assert "FAULT: connecting" in err, err
    assert len(read_ended(log, "fault: connecting")) == 0
    TIMING["frozen_connect"] = f"a fault {took:.2f} s after the daemon started: {err.strip().splitlines()[-1]}"
    for port, sig in [(13375, signal.SIGINT), (13376, signal.SIGTERM)]:

        def later(sim, process, sig=sig):
            time.sleep(0.5)
            process.send_signal(sig)

        code, out, err, took, log = franka_run(
            daemon, python, tmp, f"frozen_connect_{sig.name}", port, "frozen", later, ["--duration", "5"], edits
        )
        assert code == 0 and took < 1.5, (sig.name, code, took, err)
        read_ended(log, f"interrupted: {sig.name} while connecting")


@check("franka-sim frozen while the daemon starts, runs or stops: a fault within the time limits")
def franka_frozen_phases(daemon, tmp, python):
    cases = [
        # The first state read times out (1 s, franka-rs's UDP timeout), or, if a state was
        # already queued, start_torque_control waits for its answer without a limit: start_timeout.
        ("starting", 13377, ["--hold", "starting", "1", "--duration", "5"], "daemon: holding in starting",
         "fault: starting"),
        ("running", 13378, ["--duration", "30"], "sim:torque control started", "fault: communication: "),
        ("stopping", 13379, ["--hold", "stopping", "1", "--duration", "2"], "daemon: holding in stopping",
         "fault: the safe stop failed (after: duration reached)"),
    ]  # fmt: skip
    edits = {"daemon.start_timeout": "3.0", "daemon.stop_timeout": "3.0"}
    for phase, port, extra, wait_for, status in cases:
        code, out, err, took, log = franka_run(
            daemon, python, tmp, f"frozen_{phase}", port, wait_for, freeze, extra, edits
        )
        assert code == 1 and took < 5.0, (phase, code, took, err)
        back = read_ended(log, status)
        assert stop_record(log)["phase"] == ("running" if phase == "stopping" else phase), stop_record(log)
        if phase != "starting":
            assert "allocations in the control loop: 0" in out, out
            assert len(back) > 100, len(back)
        TIMING[f"frozen_{phase}"] = f"a fault {took:.2f} s after franka-sim froze: {back.end_status}"


@check("franka: SIGINT and SIGTERM mid-run stop the arm (motion finished) and say interrupted")
def franka_signals(daemon, tmp, python):
    for port, sig in [(13380, signal.SIGINT), (13381, signal.SIGTERM)]:
        code, out, err, took, log = franka_run(
            daemon,
            python,
            tmp,
            f"franka_{sig.name}",
            port,
            "sim:torque control started",
            send(sig),
            ["--duration", "0"],
        )
        assert code == 0 and took < 5.0, (sig.name, code, took, err)
        assert "motion finished" in stop_record(log)["safe_stop"], stop_record(log)
        assert len(read_ended(log, f"interrupted: {sig.name}")) > 100

    # Frozen, then signalled: the blocked read fails first, and the fault says the signal came.
    def freeze_and_signal(sim, process):
        freeze(sim, process)
        process.send_signal(signal.SIGTERM)

    code, out, err, took, log = franka_run(
        daemon,
        python,
        tmp,
        "frozen_signalled",
        13382,
        "sim:torque control started",
        freeze_and_signal,
        ["--duration", "0"],
    )
    assert code == 1 and took < 5.0, (code, took, err)
    back = read_ended(log, "fault: communication")
    assert back.end_status.endswith("(SIGTERM had been received)"), back.end_status


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--daemon", type=Path, required=True)
    parser.add_argument("--franka-python", type=Path, required=True)
    parser.add_argument("--only", default="", help="run only the checks whose function name contains this")
    args = parser.parse_args()

    if os.environ.get("NSB_NETNS") is None and shutil.which("unshare") and shutil.which("ip"):
        probe = subprocess.run(["unshare", "-n", "true"], capture_output=True)
        if probe.returncode == 0:
            env = {**os.environ, "NSB_NETNS": "1"}
            script = 'ip link set lo up && exec "$0" "$@"'
            return subprocess.call(["unshare", "-n", "sh", "-c", script, sys.executable, *sys.argv], env=env)
    print(
        "daemon checks: in a fresh network namespace (loopback only)"
        if os.environ.get("NSB_NETNS")
        else "daemon checks: no network namespace available; everything binds 127.0.0.1",
        flush=True,
    )

    with tempfile.TemporaryDirectory(prefix="nsb-daemon-") as name:
        tmp = Path(name)
        tmp.chmod(0o755)
        simulation = [
            duration_flags,
            duration_config,
            dt_mismatch,
            log_queue,
            config_bounds,
            realtime_rights,
            signals,
            phase_signals,
            phase_timeouts,
            run_endings,
            nan_state_simulation,
        ]
        franka = [
            franka_end_to_end,
            franka_nan_state,
            franka_server_killed,
            franka_frozen_connect,
            franka_frozen_phases,
            franka_signals,
        ]
        for fn in simulation:
            if args.only in fn.__qualname__:
                fn(args.daemon, tmp)
        for fn in franka:
            if args.only in fn.__qualname__:
                fn(args.daemon, tmp, args.franka_python)
    for key, value in TIMING.items():
        print(f"franka-sim {key}: {value}")
    failed = [r for r in RESULTS if not r[1]]
    for name, _, why in failed:
        print(f"FAILED: {name}: {why}")
    print(f"daemon_checks: {len(RESULTS) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
