"""MCAP logging from Python: ``nsb.Logger`` (the Rust core logger) and ``nsb.read_log``.

A 2000-step run of the bypass controller on a smooth joint trajectory is logged; the file is read
back with the ``mcap`` package directly (not only through ``read_log``) and every step is found,
in order, with exactly the values of the reports collected in Python at the time (the writer
prints f64 with serde_json's shortest round-trip form, ``json.loads`` parses it correctly
rounded, so floats compare with ``==``). Crashes (``Logger.abort()`` and a SIGKILLed child
process) leave files that ``read_log`` reads up to the last complete chunk: exactly the
``flushed`` steps. ``nsb plot`` draws PNGs from logs, and the experiment's MCAP files hold the
same curves as its in-memory recordings.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader

import nsb
from nsb import experiment
from nsb.log import TOPICS

STEPS = 2000
MAGIC = b"\x89MCAP0\r\n"


def trajectory(k: int, dt: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """A smooth joint trajectory around the start pose (q, dq at step ``k``)."""
    t = k * dt
    q0 = np.array(experiment.Q0)
    amp = np.array([0.10, 0.08, 0.06, 0.10, 0.05, 0.08, 0.10])
    w = 2 * np.pi * np.array([0.5, 0.4, 0.3, 0.45, 0.6, 0.35, 0.55])
    return q0 + amp * np.sin(w * t), amp * w * np.cos(w * t)


def run_logged(
    path: Path, steps: int, controller: nsb.Controller | None = None, **options: Any
) -> tuple[list[dict[str, Any]], list[tuple[np.ndarray, np.ndarray]], nsb.Logger]:
    """Steps a controller along :func:`trajectory`, pushing every step; returns the reports
    (``as_dict``), the ``(q, dq)`` and the still open logger."""
    c = controller or nsb.Controller()
    q, _ = trajectory(0)
    c.reset(q)
    logger = nsb.Logger(path, c, {"test": "test_log", "steps": str(steps)}, **options)
    reports, states = [], []
    for k in range(steps):
        q, dq = trajectory(k)
        c.step(q, dq)
        assert logger.push(c, q, dq, block=True)
        reports.append(c.report.as_dict())
        states.append((q, dq))
    return reports, states, logger


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    reports, states, logger = run_logged(path, STEPS)
    stats = logger.finish()
    return {"path": path, "reports": reports, "states": states, "stats": stats}


def _as_json_value(v: Any) -> Any:
    return v.tolist() if isinstance(v, np.ndarray) else v


def _messages_by_topic(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {t: [] for t in TOPICS}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out[channel.topic].append(message)
    return out


def _check_messages(by_topic: dict[str, list[Any]], reports: list[dict[str, Any]], states: list[Any]) -> None:
    """Every message of the first ``len(by_topic[...])`` steps equals what Python saw."""
    n = len(by_topic["/nsb/controller"])
    assert len(by_topic["/nsb/state"]) == len(by_topic["/nsb/command"]) == n
    for k in range(n):
        report = reports[k]
        q, dq = states[k]
        ctrl = by_topic["/nsb/controller"][k]
        state = by_topic["/nsb/state"][k]
        command = by_topic["/nsb/command"][k]
        expected_ns = round(report["time"] * 1e9)
        for m in (ctrl, state, command):
            assert m.log_time == m.publish_time == expected_ns, k
            assert m.sequence == report["step_index"], k
        got = json.loads(ctrl.data)
        assert set(got) == set(report), set(got) ^ set(report)
        for key, value in report.items():
            assert got[key] == _as_json_value(value), (k, key, got[key], value)
            assert type(got[key]) is type(_as_json_value(value)) or isinstance(value, float)
        assert json.loads(state.data) == {"q": q.tolist(), "dq": dq.tolist()}, k
        assert json.loads(command.data) == {"tau": report["torque"].tolist()}, k


# ---- a finished file, read with the mcap package directly --------------------------------------


def test_stats(logged: dict[str, Any]) -> None:
    s = logged["stats"]
    assert s["pushed"] == s["written"] == s["flushed"] == STEPS, s
    assert s["dropped"] == 0 and s["chunks"] >= 1, s


def test_every_step_in_order_with_exact_values(logged: dict[str, Any]) -> None:
    by_topic = _messages_by_topic(logged["path"])
    assert len(by_topic["/nsb/controller"]) == STEPS
    steps = [json.loads(m.data)["step_index"] for m in by_topic["/nsb/controller"]]
    assert steps == list(range(STEPS))
    _check_messages(by_topic, logged["reports"], logged["states"])


def test_topics_channels_and_metadata(logged: dict[str, Any]) -> None:
    with open(logged["path"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(TOPICS)
        for c in channels.values():
            assert c.message_encoding == "json"
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema"
        names = {c.topic: summary.schemas[c.schema_id].name for c in channels.values()}
        assert names == {
            "/nsb/state": "nsb.State",
            "/nsb/command": "nsb.Command",
            "/nsb/controller": "nsb.ControllerReport",
        }
        assert summary.statistics is not None
        assert summary.statistics.message_count == 3 * STEPS
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    m = meta["nsb"]
    assert m["robot"] == "panda" and m["tcp"] == nsb.PANDA_TCP
    assert m["variant"] == "bypass" and m["dof"] == "7" and m["start_time_ns"] == "0"
    assert m["nsb_version"] == nsb.__version__
    assert m["test"] == "test_log" and m["steps"] == str(STEPS)
    params = json.loads(m["params"])
    expected = nsb.Controller().params
    assert params["dt"] == expected["dt"] and params["tank_initial"] == expected["tank_initial"]
    assert params["q_desired"] == expected["q_desired"].tolist()


def _check_against_schema(schema: dict[str, Any], message: dict[str, Any]) -> None:
    """The subset of JSON Schema the logger's schemas use, checked by hand."""

    def check(s: dict[str, Any], v: Any, where: str) -> None:
        t = s.get("type")
        if t == "number":
            assert isinstance(v, (int, float)) and not isinstance(v, bool), where
        elif t == "integer":
            assert isinstance(v, int) and not isinstance(v, bool), where
            assert v >= s.get("minimum", v), where
        elif t == "boolean":
            assert isinstance(v, bool), where
        elif t == "array":
            assert isinstance(v, list), where
            assert s.get("minItems", 0) <= len(v) <= s.get("maxItems", len(v)), where
            for i, item in enumerate(v):
                check(s.get("items", {}), item, f"{where}[{i}]")
        elif t == "object":
            assert isinstance(v, dict), where
        else:
            raise AssertionError(f"{where}: unexpected schema type {t!r}")

    assert set(message) == set(schema["properties"]) == set(schema["required"])
    for key, value in message.items():
        check(schema["properties"][key], value, key)


def test_schemas_are_json_schemas_and_validate_every_message(logged: dict[str, Any]) -> None:
    schemas: dict[str, dict[str, Any]] = {}
    count = 0
    with open(logged["path"], "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            assert schema is not None
            if channel.topic not in schemas:
                doc = json.loads(schema.data)  # valid JSON
                assert doc["$schema"].startswith("https://json-schema.org/")
                assert doc["type"] == "object" and doc["title"] == schema.name
                assert isinstance(doc["properties"], dict) and doc["properties"]
                for prop in doc["properties"].values():
                    assert prop["type"] in ("number", "integer", "boolean", "array")
                schemas[channel.topic] = doc
            _check_against_schema(schemas[channel.topic], json.loads(message.data))
            count += 1
    assert set(schemas) == set(TOPICS) and count == 3 * STEPS
    # The report schema covers exactly the Python Report's fields.
    assert set(schemas["/nsb/controller"]["properties"]) == set(logged["reports"][0])


# ---- read_log ---------------------------------------------------------------------------------


def test_read_log_matches_the_reports(logged: dict[str, Any]) -> None:
    log = nsb.read_log(logged["path"])
    assert isinstance(log, nsb.log.Log) and log.complete and len(log) == STEPS
    reports, states = logged["reports"], logged["states"]
    for key in reports[0]:
        expected = np.array([r[key] for r in reports])
        assert log[key].dtype == expected.dtype, key
        np.testing.assert_array_equal(log[key], expected, err_msg=key)
    assert log.fields["tank_full"].dtype == bool and log.vector("joint_error").shape == (STEPS, 7)
    np.testing.assert_array_equal(log.step_index, np.arange(STEPS))
    np.testing.assert_array_equal(log.q, np.array([s[0] for s in states]))
    np.testing.assert_array_equal(log.dq, np.array([s[1] for s in states]))
    np.testing.assert_array_equal(log.tau, log["torque"])
    np.testing.assert_allclose(log.t, log["time"], rtol=0, atol=1e-12)
    assert log.metadata["params"]["dt"] == 0.001 and log.metadata["dof"] == 7
    assert log.variant == "bypass" and log.metadata["test"] == "test_log"
    assert set(log.schemas) == set(TOPICS)


def test_read_log_rejects_a_non_mcap_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(nsb.LogError):
        nsb.read_log(bad)


# ---- crashes ----------------------------------------------------------------------------------


def _wait_written(logger: nsb.Logger, n: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while logger.stats["written"] < n:
        assert time.monotonic() < deadline, logger.stats
        time.sleep(0.005)


def test_abort_leaves_the_flushed_steps(tmp_path: Path) -> None:
    path = tmp_path / "aborted.mcap"
    # Chunks closed by size only (the time flush is far away), so the open chunk is lost.
    reports, states, logger = run_logged(path, 1000, flush_interval=3600.0)
    _wait_written(logger, 1000)
    stats = logger.abort()
    assert logger.closed and stats["written"] == 1000
    flushed = stats["flushed"]
    assert 0 < flushed <= 1000 and stats["chunks"] >= 1, stats
    assert path.read_bytes()[-8:] != MAGIC  # no footer
    # Directly with the streaming reader: every flushed step, then the end of the file.
    by_topic: dict[str, list[Any]] = {t: [] for t in TOPICS}
    with open(path, "rb") as f, pytest.raises(EndOfFile):
        for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
            by_topic[channel.topic].append(message)
    assert len(by_topic["/nsb/controller"]) == flushed
    _check_messages(by_topic, reports, states)
    # And through read_log.
    log = nsb.read_log(path)
    assert not log.complete and len(log) == flushed
    np.testing.assert_array_equal(log.step_index, np.arange(flushed))
    np.testing.assert_array_equal(log["tank_energy"], np.array([r["tank_energy"] for r in reports[:flushed]]))
    np.testing.assert_array_equal(log.q, np.array([s[0] for s in states[:flushed]]))
    assert log.metadata["variant"] == "bypass"


CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    import nsb
    sys.path.insert(0, sys.argv[2])
    from test_log import trajectory
    c = nsb.Controller()
    q, _ = trajectory(0)
    c.reset(q)
    logger = nsb.Logger(sys.argv[1], c, flush_interval=3600.0)
    for k in range(int(sys.argv[3])):
        q, dq = trajectory(k)
        c.step(q, dq)
        logger.push(c, q, dq, block=True)
    while logger.stats["written"] < int(sys.argv[3]):
        time.sleep(0.005)
    print(logger.stats["flushed"], flush=True)
    time.sleep(600)
    """
)


def test_sigkilled_process_leaves_the_flushed_steps(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    steps = 700
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), str(Path(__file__).parent), str(steps)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline()
        assert line.strip(), child.stderr.read() if child.stderr else ""
        flushed = int(line)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    assert 0 < flushed <= steps
    assert path.read_bytes()[-8:] != MAGIC
    log = nsb.read_log(path)
    assert not log.complete and len(log) == flushed
    # The same run replayed here gives the same values, bit for bit.
    c = nsb.Controller()
    c.reset(trajectory(0)[0])
    expected = []
    for k in range(flushed):
        c.step(*trajectory(k))
        expected.append(c.report.as_dict())
    np.testing.assert_array_equal(log.step_index, np.arange(flushed))
    for key in ("tank_energy", "beta", "torque", "joint_error", "rate_limited", "time"):
        np.testing.assert_array_equal(log[key], np.array([r[key] for r in expected]), err_msg=key)


# ---- the binding ------------------------------------------------------------------------------


def test_logger_api_and_errors(tmp_path: Path) -> None:
    c = nsb.Controller(variant="constant")
    q, dq = trajectory(0)
    c.reset(q)
    with pytest.raises(nsb.LogError) as e:
        nsb.Logger(tmp_path / "no" / "such" / "dir.mcap", c)
    assert isinstance(e.value, OSError) and "dir.mcap" in str(e.value)
    with pytest.raises(nsb.ParameterError, match="compression"):
        nsb.Logger(tmp_path / "x.mcap", c, compression="bz2")
    with pytest.raises(nsb.ParameterError, match="queue_capacity"):
        nsb.Logger(tmp_path / "x.mcap", c, queue_capacity=0)
    with pytest.raises(nsb.ParameterError, match="flush_interval"):
        nsb.Logger(tmp_path / "x.mcap", c, flush_interval=-1.0)
    path = tmp_path / "ctx.mcap"
    with nsb.Logger(str(path), c, compression="lz4") as logger:
        assert logger.path == path and not logger.closed
        c.step(q, dq)
        assert logger.push(c, q, dq)
        c.step(q, dq)
        assert logger.push(c.report, q, dq)  # a Report works too
        with pytest.raises(TypeError, match="source"):
            logger.push("nope", q, dq)
        with pytest.raises(nsb.InputError, match="q"):
            logger.push(c, q[:3], dq)
    assert logger.closed and "closed" in repr(logger)
    stats = logger.finish()  # again: the same counters
    assert stats == logger.stats and stats["flushed"] == 2 and stats["pushed"] == 2
    with pytest.raises(nsb.LogError, match="finished"):
        logger.push(c, q, dq)
    log = nsb.read_log(path)
    assert log.complete and len(log) == 2 and log.variant == "constant"
    np.testing.assert_array_equal(log.step_index, [0, 1])
    # The same step twice is not a log of a run: the logger refuses the second push (issue 12
    # item 6; it used to accept it, and read_log then refused the whole file).
    dup = tmp_path / "dup.mcap"
    with nsb.Logger(dup, c) as logger:
        logger.push(c, q, dq)
        with pytest.raises(nsb.LogError, match="not after"):
            logger.push(c, q, dq)
    assert len(nsb.read_log(dup)) == 1


def test_a_full_queue_drops_and_counts(tmp_path: Path) -> None:
    c = nsb.Controller()
    q, dq = trajectory(0)
    c.reset(q)
    logger = nsb.Logger(tmp_path / "small.mcap", c, queue_capacity=4)
    results = []
    for _ in range(2000):
        c.step(q, dq)  # a new step each time: the logger refuses the same report twice
        results.append(logger.push(c, q, dq))
    stats = logger.finish()
    assert stats["pushed"] + stats["dropped"] == 2000
    assert stats["pushed"] == sum(results) and stats["dropped"] == results.count(False)
    assert stats["flushed"] == stats["pushed"]


# ---- nsb plot and the experiment --------------------------------------------------------------


def test_nsb_plot_writes_pngs(logged: dict[str, Any], tmp_path: Path) -> None:
    nsb_exe = Path(sys.executable).with_name("nsb")
    out = tmp_path / "plots"
    result = subprocess.run(
        [str(nsb_exe), "plot", str(logged["path"]), "--out", str(out)],
        cwd=tmp_path, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    for name in ("tank", "beta", "stored_energy", "joint_error"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    missing = subprocess.run(
        [str(nsb_exe), "plot", str(tmp_path / "none.mcap")],
        cwd=tmp_path, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert missing.returncode == 1 and "none.mcap" in missing.stderr


def test_experiment_writes_mcap_logs_with_the_recorded_curves(tmp_path: Path) -> None:
    config = experiment.Config(duration=3.0)
    result = experiment.run(config)
    paths = experiment.write(result, tmp_path / "out", plots=False)
    for variant in ("constant", "bypass"):
        rec = result.recordings[variant]
        assert paths[f"{variant}.mcap"].is_file() and paths[f"{variant}.npz"].is_file()
        log = nsb.read_log(paths[f"{variant}.mcap"])
        assert log.complete and len(log) == len(rec) == 3000
        assert log.variant == variant
        np.testing.assert_array_equal(log["tank_energy"], rec["tank_energy"])
        np.testing.assert_array_equal(log["beta"], rec["beta"])
        np.testing.assert_array_equal(log.vector("joint_error"), rec.vector("joint_error"))
        np.testing.assert_array_equal(log.q, rec.q)
        np.testing.assert_array_equal(log.tau, rec.tau)
        np.testing.assert_allclose(log.t, rec.t, rtol=0, atol=1e-12)
        cfg = json.loads(log.metadata["experiment_config"])
        assert cfg["duration"] == 3.0 and rec.meta["log"]["dropped"] == 0
    # nsb plot on both files draws the controller plots.
    out = tmp_path / "replot"
    nsb_exe = Path(sys.executable).with_name("nsb")
    done = subprocess.run(
        [str(nsb_exe), "plot", str(paths["constant.mcap"]), str(paths["bypass.mcap"]),
         "--out", str(out)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.glob("*.png")) == [
        "beta.png", "joint_error.png", "stored_energy.png", "tank.png",
    ]  # fmt: skip
    # Unlogged runs still write the .npz (and only it) by default.
    bare = experiment.run(experiment.Config(duration=2.5, variants=("bypass",)), log=False)
    written = experiment.write(bare, tmp_path / "bare", plots=False)
    assert "bypass.npz" in written and "bypass.mcap" not in written
