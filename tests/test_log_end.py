"""Issue 27, the log items: how a run ended, as ``read_log`` and ``nsb plot`` show it, and the
steps after a damaged chunk.

- End statuses: every way a run can end reads back as what happened. ``nsb guide --headless``
  (a real process): complete, interrupted by SIGINT, interrupted by SIGTERM, a fault (a refused
  step; tests/test_guide.py has more). Older daemon logs, whose ``nsb_end`` said ``complete``
  whatever happened, read back from their ``nsb.stop`` record; a finished file without any end
  record (an older logger) stays complete, of unknown ending. (The daemon's own runs, every
  phase against every signal, are in scripts/daemon_checks.py.)
- ``nsb plot`` prints each log's end status and marks a run that did not complete in the legend.
- A damaged chunk in a finished file (a length of 2⁶², a CRC mismatch, a length off by one)
  no longer drops the steps after it: with the summary intact, the reader skips to the next
  chunk through the summary's chunk index, and ``lost_steps`` counts exactly the steps of the
  damaged chunk. The oracle is independent of ``read_log``: the steps logged (collected in
  Python while logging) and the chunk layout from the ``mcap`` package's seeking reader.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import nsb
from nsb import cli, experiment

Q0 = np.array(experiment.Q0)
STEPS = 120


def _write(path: Path) -> list[dict[str, Any]]:
    c = nsb.Controller()
    c.reset(Q0)
    reports = []
    with nsb.Logger(path, c, {"test": "end"}, chunk_size=4096) as log:
        for k in range(STEPS):
            q, dq = Q0 + 0.01 * np.sin(k * 0.003 + np.arange(7)), 0.03 * np.cos(k * 0.003 + np.arange(7))
            c.step(q, dq)
            assert log.push(c, q, dq, block=True)
            reports.append(c.report.as_dict())
    return reports


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[dict[str, Any]]]:
    path = tmp_path_factory.mktemp("end") / "finished.mcap"
    reports = _write(path)
    return path.read_bytes(), reports


def _message_chunks(data: bytes) -> list[Any]:
    """The ChunkIndex of each chunk with messages, from the mcap package's own summary."""
    from mcap.reader import SeekingReader

    summary = SeekingReader(io.BytesIO(data)).get_summary()
    assert summary is not None
    indexes = sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset)
    return [i for i in indexes if i.message_index_offsets]


def _steps_in(index: Any, reports: list[dict[str, Any]]) -> set[int]:
    """The step indices whose log time lies in the chunk's time range."""
    return {
        r["step_index"] for r in reports if index.message_start_time <= round(r["time"] * 1e9) <= index.message_end_time
    }


def _damage(data: bytes, index: Any, how: str) -> bytes:
    out = bytearray(data)
    start = index.chunk_start_offset
    length = int.from_bytes(out[start + 1 : start + 9], "little")
    if how == "length 2^62":
        out[start + 1 : start + 9] = (1 << 62).to_bytes(8, "little")
    elif how == "length + 1":
        out[start + 1 : start + 9] = (length + 1).to_bytes(8, "little")
    elif how == "length - 1":
        out[start + 1 : start + 9] = (length - 1).to_bytes(8, "little")
    else:  # a flipped byte in the compressed records: the chunk's CRC (or decompression) fails
        out[start + index.chunk_length - 20] ^= 0x40
    return bytes(out)


@pytest.mark.parametrize("how", ["length 2^62", "length + 1", "length - 1", "flipped record byte"])
def test_the_steps_after_a_damaged_chunk_are_recovered(
    finished: tuple[bytes, list[dict[str, Any]]], tmp_path: Path, how: str
) -> None:
    """Every chunk with messages, damaged in turn (on main, a length of 2⁶² dropped every step
    after it; a CRC mismatch raised)."""
    data, reports = finished
    chunks = _message_chunks(data)
    assert len(chunks) > 5
    for index in chunks:
        path = tmp_path / "damaged.mcap"
        path.write_bytes(_damage(data, index, how))
        log = nsb.read_log(path)
        lost = _steps_in(index, reports)
        assert 0 < len(lost) < STEPS
        expected = [r for r in reports if r["step_index"] not in lost]
        assert list(log["step_index"]) == [r["step_index"] for r in expected], (how, index.chunk_start_offset)
        for name in ("tank_energy", "beta", "power_out"):
            assert list(log[name]) == [r[name] for r in expected]
        np.testing.assert_array_equal(log.tau, np.array([r["torque"] for r in expected]))
        assert log.lost_steps == len(lost), (how, log.lost_steps, len(lost))
        assert not log.complete and "skipped through the summary's chunk index" in (log.damage or "")
        assert log.end_status == "complete"  # the run did complete; the file lost a chunk


def test_without_an_intact_summary_a_damaged_chunk_is_not_skipped(
    finished: tuple[bytes, list[dict[str, Any]]], tmp_path: Path
) -> None:
    """The summary vouches for the chunk index by its CRC: a flipped summary byte, and the
    reader keeps its old behaviour (a cut at the bad length; a CRC mismatch raises)."""
    data, reports = finished
    index = _message_chunks(data)[2]
    footer = len(data) - 8 - 29
    summary_start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    for how in ["length 2^62", "flipped record byte"]:
        damaged = bytearray(_damage(data, index, how))
        damaged[summary_start + 12] ^= 0x01
        path = tmp_path / "no_summary.mcap"
        path.write_bytes(bytes(damaged))
        if how == "flipped record byte":
            with pytest.raises(nsb.LogError, match="CRC|decompress"):
                nsb.read_log(path)
            continue
        log = nsb.read_log(path)
        before = min(_steps_in(index, reports))
        assert list(log["step_index"]) == [r["step_index"] for r in reports if r["step_index"] < before]
        assert not log.complete and "cut inside a CHUNK record" in (log.damage or "")


# ---- end statuses ---------------------------------------------------------------------------


def _rewrite(source: Path, path: Path, stop: dict[str, str] | None, end: dict[str, str] | None) -> None:
    """``source``'s header, ``nsb`` metadata, schemas, channels and messages, written again by the
    mcap package's writer with the given ``nsb.stop`` and ``nsb_end`` records (None: left out):
    the forms older daemons and loggers wrote."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(source, "rb") as f:
        reader = make_reader(f)
        meta = next(m for m in reader.iter_metadata() if m.name == "nsb")
        messages = list(reader.iter_messages())
    with open(path, "wb") as out:
        writer = Writer(out)
        writer.start()
        writer.add_metadata("nsb", dict(meta.metadata))
        ids: dict[int, int] = {}
        for schema, channel, message in messages:
            if channel.id not in ids:
                schema_id = writer.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, schema_id)
            writer.add_message(ids[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
        if stop is not None:
            writer.add_metadata("nsb.stop", stop)
        if end is not None:
            writer.add_metadata("nsb_end", end)
        writer.finish()


OLD_DAEMON = [
    # (nsb.stop kind, reason) of an older daemon (its nsb_end said "complete") → what reads back
    ("duration", "duration reached", "complete", True),
    ("signal", "SIGTERM received", "interrupted: SIGTERM received", False),
    (
        "fault",
        "fault: controller step 500 refused the state: dq",
        "fault: controller step 500 refused the state: dq",
        False,
    ),
]


@pytest.mark.parametrize(("kind", "reason", "status", "complete"), OLD_DAEMON)
def test_an_older_daemon_log_reads_back_as_its_stop_record_says(
    finished: tuple[bytes, list[dict[str, Any]]], tmp_path: Path, kind: str, reason: str, status: str, complete: bool
) -> None:
    source = tmp_path / "source.mcap"
    source.write_bytes(finished[0])
    path = tmp_path / "old_daemon.mcap"
    _rewrite(source, path, {"kind": kind, "reason": reason, "steps": str(STEPS)}, {"status": "complete"})
    log = nsb.read_log(path)
    assert len(log) == STEPS and log.end_status == status and log.complete is complete
    assert log.end_kind == status.partition(":")[0] and log.stop is not None and log.stop["kind"] == kind


def test_a_finished_file_without_an_end_record_is_complete_of_unknown_ending(
    finished: tuple[bytes, list[dict[str, Any]]], tmp_path: Path
) -> None:
    source = tmp_path / "source.mcap"
    source.write_bytes(finished[0])
    path = tmp_path / "older.mcap"
    _rewrite(source, path, None, None)
    log = nsb.read_log(path)
    assert len(log) == STEPS and log.complete and log.end_status is None and log.end_kind == "unknown"
    # A crash (no footer) is "cut", with the damage said.
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(finished[0][: len(finished[0]) // 2])
    log = nsb.read_log(cut)
    assert not log.complete and log.end_status is None and log.end_kind == "cut" and log.damage


def _guide_process(log: Path, duration: float) -> subprocess.Popen[str]:
    command = [sys.executable, "-m", "nsb", "guide", "--headless", "--duration", str(duration), "--log", str(log)]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_to_nsb_guide_reads_back_as_interrupted(tmp_path: Path, sig: signal.Signals) -> None:
    """On main a SIGINT after 68,103 of 600,000 steps read back as complete; a SIGTERM left a
    file without footer."""
    log = tmp_path / "guide.mcap"
    proc = _guide_process(log, 600.0)
    try:
        deadline = time.monotonic() + 60
        while (not log.exists() or log.stat().st_size < 200_000) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        os.kill(proc.pid, sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 130, (proc.returncode, err)
    back = nsb.read_log(log)
    assert back.end_status == f"interrupted: {sig.name}" and back.end_kind == "interrupted", back.end_status
    assert not back.complete and back.damage is None and 0 < len(back) < 600_000


def test_nsb_guide_ends_complete_or_with_its_fault(tmp_path: Path) -> None:
    log = tmp_path / "done.mcap"
    proc = _guide_process(log, 0.5)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    back = nsb.read_log(log)
    assert back.complete and back.end_status == "complete" and len(back) == 500
    script = tmp_path / "hard.json"
    pull = {"time": 0.2, "body": "panda_link7", "wrench": [0, 15, 0, 0, 0, 0]}
    script.write_text(json.dumps({"duration": 3.0, "pulls": [pull]}))
    log = tmp_path / "fault.mcap"
    # Without the safety envelope (spec §8), which would hold the pull, and without friction.
    command = [sys.executable, "-m", "nsb", "guide", "--headless", "--script", str(script), "--log", str(log),
               "--param", "envelope=off", "--param", "books=paper", "--no-friction"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stderr
    back = nsb.read_log(log)
    assert back.end_kind == "fault" and "velocity_limit_factor" in back.end_reason and not back.complete


# ---- nsb plot ---------------------------------------------------------------------------------


def test_nsb_plot_shows_how_each_run_ended(
    finished: tuple[bytes, list[dict[str, Any]]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from nsb import plots

    source = tmp_path / "source.mcap"
    source.write_bytes(finished[0])
    fault = tmp_path / "fault.mcap"
    _rewrite(source, fault, {"kind": "fault", "reason": "fault: communication: timeout"}, {"status": "complete"})
    assert cli.main(["plot", str(source), str(fault), "--out", str(tmp_path / "plots")]) == 0
    out = capsys.readouterr().out
    assert f"{source}: {STEPS} steps" in out and "end status: complete" in out
    assert "end status: fault: communication: timeout" in out
    logs = {"bypass": nsb.read_log(fault)}
    figure = plots.tank(logs, None)
    labels = [t.get_text() for t in figure.axes[0].get_legend().get_texts()]
    assert labels == [f"{plots.LABELS['bypass']} (fault)"]
