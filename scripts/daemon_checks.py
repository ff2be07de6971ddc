"""The daemon's regression, fault and end-to-end checks (run by scripts/test.sh).

    python scripts/daemon_checks.py --daemon target/release/examples/daemon \
        --franka-python .venv-franka/bin/python

Runs the daemon binary (built with the `franka` feature) as a user would, and reads its MCAP
logs back with the `mcap` package and `nsb.read_log`:

* argument and configuration errors: `--duration -1 / nan / inf`, `duration = nan`, `dt` not
  the loop period, an absurd `log_queue`, missing SCHED_FIFO rights (as `nobody`);
* stop signals on the simulated Panda: SIGINT, SIGTERM, SIGHUP each stop it cleanly, with a
  stop message and a finished log;
* a NaN state (test hook `--inject-nan-at`) on both backends: a fault, the safe torque, exit 1;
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
        assert len(read_complete(log).t) == int(stop["steps"]) > 500


@check("a NaN state is a fault: safe torque, reason logged, exit 1 (simulation)")
def nan_state_simulation(daemon, tmp):
    log = tmp / "nan_sim.mcap"
    r = run_daemon(daemon, "--config", SIM_CONFIG, "--duration", "3", "--log", log, "--inject-nan-at", "700")
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "FAULT: controller step 700 refused the state" in r.stderr and "dq" in r.stderr, r.stderr
    assert "safe torque (gravity only) reached" in r.stderr, r.stderr
    stop = stop_record(log)
    assert stop["kind"] == "fault" and "refused the state" in stop["reason"], stop
    assert len(read_complete(log).t) == 700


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
    assert len(read_complete(log).t) == 1500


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
    steps = len(read_complete(log).t)
    assert steps == int(stop["steps"]) > 100, (steps, stop)
    TIMING["killed"] = f"daemon stopped {reaction:.2f} s after the server was killed: {stderr.strip().splitlines()[-1]}"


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
            realtime_rights,
            signals,
            nan_state_simulation,
        ]
        franka = [franka_end_to_end, franka_nan_state, franka_server_killed]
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
