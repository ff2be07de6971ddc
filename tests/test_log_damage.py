"""Issue 12, the log items: ``read_log`` on damaged, cut and odd files, and what the ``Logger``
accepts. The log fuzzing is here: hypothesis over mutated MCAP bytes (bit flips, byte
overwrites, cuts) of a real log, finished or crashed. The invariant: ``read_log`` raises
nothing but ``nsb.LogError``, and what it returns is exactly what was logged (every step it
returns equals the original step with the same index; a CRC never disowns returned data).

The oracle is independent of ``read_log``: the steps come from the reports collected in
Python while logging, and the chunk layout (which steps a cut leaves) from the ``mcap``
package's own seeking reader on the intact file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import nsb
from nsb import experiment

Q0 = np.array(experiment.Q0)
STEPS = 120


def _trajectory(k: int) -> tuple[np.ndarray, np.ndarray]:
    t = k * 0.001
    return Q0 + 0.05 * np.sin(3 * t + np.arange(7)), 0.15 * np.cos(3 * t + np.arange(7))


def _write(path: Path, finish: bool) -> list[dict[str, Any]]:
    c = nsb.Controller()
    c.reset(Q0)
    reports = []
    # Small chunks: a 120-step log has ~15 chunks, so flips and cuts land everywhere.
    log = nsb.Logger(path, c, {"test": "damage"}, chunk_size=4096)
    for k in range(STEPS):
        q, dq = _trajectory(k)
        c.step(q, dq)
        assert log.push(c, q, dq, block=True)
        reports.append(c.report.as_dict())
    if finish:
        log.finish()
    else:
        # Wait until every step is in a flushed chunk but the last one, then crash.
        import time

        deadline = time.monotonic() + 10
        while log.stats["written"] < STEPS and time.monotonic() < deadline:
            time.sleep(0.01)
        log.abort()
    return reports


class _Logs(dict):  # type: ignore[type-arg]
    """The fixture's files and reports, with a short repr (hypothesis prints its arguments)."""

    def __repr__(self) -> str:
        return "<logs>"


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp("damage")
    finished, crashed = folder / "finished.mcap", folder / "crashed.mcap"
    reports = _write(finished, finish=True)
    crashed_reports = _write(crashed, finish=False)
    # Deterministic: both files hold the same steps.
    assert [r["tank_energy"] for r in reports] == [r["tank_energy"] for r in crashed_reports]
    return _Logs(
        reports=reports,
        finished=finished.read_bytes(),
        crashed=crashed.read_bytes(),
        folder=folder,
    )


def _chunks(data: bytes) -> list[tuple[int, int, int]]:
    """``(start offset, end offset, last log time)`` of each chunk that holds messages, from the
    mcap package's own summary (ChunkIndex) of the intact file: what a cut at an offset must
    leave."""
    import io

    from mcap.reader import SeekingReader

    summary = SeekingReader(io.BytesIO(data)).get_summary()
    assert summary is not None
    chunks = []
    for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
        if not index.message_index_offsets:
            continue  # a chunk of schemas and channels only
        end = index.chunk_start_offset + index.chunk_length
        chunks.append((index.chunk_start_offset, end, index.message_end_time))
    return chunks


# A chunk record's opcode (1 byte), length (8) and message start and end times (8 + 8).
CHUNK_TIMES_END = 25


def _check_against_original(log: nsb.log.Log, reports: list[dict[str, Any]]) -> None:
    """Every returned step is the logged one: same values, bit for bit."""
    by_index = {r["step_index"]: r for r in reports}
    for row, k in enumerate(log.fields.get("step_index", [])):
        original = by_index[int(k)]
        for name in ("tank_energy", "beta", "budget", "power_out"):
            assert log[name][row] == original[name], (name, k)
        np.testing.assert_array_equal(log.tau[row], original["torque"])
        q, dq = _trajectory(int(k))
        np.testing.assert_array_equal(log.q[row], q)
        np.testing.assert_array_equal(log.dq[row], dq)


def _read(path: Path, data: bytes) -> nsb.log.Log | None:
    path.write_bytes(data)
    try:
        return nsb.read_log(path)
    except nsb.LogError:
        return None
    # Anything else propagates and fails the test.


def test_intact_logs_read_back_exactly(logs: dict[str, Any]) -> None:
    folder = logs["folder"]
    finished = nsb.read_log(folder / "finished.mcap")
    assert finished.complete and finished.end_status == "complete" and finished.damage is None
    assert len(finished) == STEPS and finished.lost_steps == 0
    _check_against_original(finished, logs["reports"])
    crashed = nsb.read_log(folder / "crashed.mcap")
    assert not crashed.complete and crashed.damage is not None and 0 < len(crashed) <= STEPS
    _check_against_original(crashed, logs["reports"])


# ---- item 3: bit flips -------------------------------------------------------------------


def test_bit_flips_are_caught_or_harmless_exhaustive_sample(logs: dict[str, Any], tmp_path: Path) -> None:
    """300 single-bit flips spread over the finished file (on main 119 of 300 read back
    ``complete=True`` with different numbers, others raised JSONDecodeError, ZstdError, …)."""
    data = logs["finished"]
    rng = np.random.default_rng(3)
    accepted = 0
    for bit in rng.choice(len(data) * 8, size=300, replace=False):
        mutated = bytearray(data)
        mutated[bit // 8] ^= 1 << (bit % 8)
        log = _read(tmp_path / "flip.mcap", bytes(mutated))
        if log is not None:
            accepted += 1
            _check_against_original(log, logs["reports"])
    # Most flips hit CRC-covered bytes; the rest are in bytes no reader needs (indexes, ...).
    assert accepted < 300


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_bytes_never_give_wrong_data(logs: dict[str, Any], tmp_path: Path, data: Any) -> None:
    """Hypothesis over mutations of the finished or the crashed file: up to 4 bit flips or byte
    overwrites, then possibly a cut."""
    source = logs[data.draw(st.sampled_from(["finished", "crashed"]))]
    mutated = bytearray(source)
    for _ in range(data.draw(st.integers(1, 4))):
        offset = data.draw(st.integers(0, len(mutated) - 1))
        if data.draw(st.booleans()):
            mutated[offset] ^= 1 << data.draw(st.integers(0, 7))
        else:
            mutated[offset] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        mutated = mutated[: data.draw(st.integers(0, len(mutated)))]
    log = _read(tmp_path / "mutated.mcap", bytes(mutated))
    if log is not None:
        _check_against_original(log, logs["reports"])
        assert len(log) + log.lost_steps <= STEPS


# ---- item 4: cuts ---------------------------------------------------------------------------


def test_a_log_missing_its_last_200_bytes_keeps_every_step(logs: dict[str, Any], tmp_path: Path) -> None:
    log = _read(tmp_path / "cut.mcap", logs["finished"][:-200])
    assert log is not None  # on main: struct.error
    assert len(log) == STEPS and not log.complete and log.damage and log.lost_steps == 0
    _check_against_original(log, logs["reports"])


def test_every_cut_recovers_every_complete_chunk(logs: dict[str, Any], tmp_path: Path) -> None:
    data = logs["finished"]
    chunks = _chunks(data)
    first_end = min(end for _, end, _ in chunks)
    ends = {end for _, end, _ in chunks}
    offsets = sorted(set(np.linspace(first_end, len(data) - 1, 250).astype(int)) | ends)
    dt_ns = 1_000_000
    cut_inside = 0
    for cut in offsets:
        log = _read(tmp_path / "cut.mcap", data[:cut])
        assert log is not None, cut
        complete_chunks = [t for _, end, t in chunks if end <= cut]
        expected = 0 if not complete_chunks else max(complete_chunks) // dt_ns + 1
        assert len(log) == expected, (cut, len(log), expected)
        assert not log.complete
        _check_against_original(log, logs["reports"])
        assert log.lost_steps == 0, cut  # every step was pushed (block=True): none dropped
        # A chunk cut after its header's times claims the steps up to its last log time.
        inside = [t for start, end, t in chunks if start + CHUNK_TIMES_END <= cut < end]
        claimed = inside[0] // dt_ns + 1 - len(log) if inside else 0
        assert log.cut_chunk_steps == claimed, (cut, log.cut_chunk_steps, claimed)
        cut_inside += bool(inside)
    assert cut_inside > 100


def test_a_damaged_cut_chunk_header_is_no_lost_step(logs: dict[str, Any], tmp_path: Path) -> None:
    """Found by hypothesis in CI (test_mutated_bytes_never_give_wrong_data): a byte of a cut
    chunk's end time overwritten made ``lost_steps`` 135 in a 120-step log. No CRC covers a chunk
    header, so what it claims is ``cut_chunk_steps``, not ``lost_steps``."""
    data = logs["finished"]
    start, end, _ = _chunks(data)[1]
    mutated = bytearray(data[: (start + end) // 2])
    mutated[start + 17 : start + CHUNK_TIMES_END] = (10**12).to_bytes(8, "little")  # 1000 s
    log = _read(tmp_path / "cut.mcap", bytes(mutated))
    assert log is not None and not log.complete
    _check_against_original(log, logs["reports"])
    assert 0 < len(log) < STEPS and log.lost_steps == 0
    assert log.cut_chunk_steps == 10**6 + 1 - len(log)  # steps 0 … 10⁶ claimed, reported as a claim


# ---- item 17: empty files ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("content", "needle"),
    [(b"", "empty"), (b"\x89MCAP0\r\n", "no header"), (b"\x89MCAP0\r", "magic"), (b"not mcap", "magic")],
)
def test_empty_file_or_bare_magic_is_not_a_log(tmp_path: Path, content: bytes, needle: str) -> None:
    path = tmp_path / "empty.mcap"
    path.write_bytes(content)
    with pytest.raises(nsb.LogError, match=needle):
        nsb.read_log(path)


def test_a_missing_file_is_a_log_error(tmp_path: Path) -> None:
    with pytest.raises(nsb.LogError, match="cannot read"):
        nsb.read_log(tmp_path / "nope.mcap")


# ---- item 6: what the Logger accepts, a reader reads ------------------------------------


def test_pushes_the_log_cannot_hold_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "pushes.mcap"
    c = nsb.Controller()
    with nsb.Logger(path, c) as log:
        with pytest.raises(nsb.LogError, match="not stepped"):
            log.push(c, Q0, np.zeros(7))  # before the first step
        for k in range(5):
            q, dq = _trajectory(k)
            c.step(q, dq)
            log.push(c, q, dq, block=True)
        with pytest.raises(nsb.InputError):
            c.step(Q0, [np.nan] * 7)
        with pytest.raises(nsb.LogError, match="step 4 is not after step 4"):
            log.push(c, Q0, np.zeros(7))  # after the failed step: the same report again
        c.reset(Q0)
        with pytest.raises(nsb.LogError, match="not stepped"):
            log.push(c, Q0, np.zeros(7))
        c.step(Q0, np.zeros(7))
        with pytest.raises(nsb.LogError, match="new run after reset"):
            log.push(c, Q0, np.zeros(7))
    assert log.stats["refused"] == 4 and log.stats["pushed"] == 5
    back = nsb.read_log(path)  # on main: "steps out of order"
    assert back.complete and list(back["step_index"]) == [0, 1, 2, 3, 4]


# ---- item 12: an interrupted run is marked --------------------------------------------------


def test_a_log_left_by_an_exception_is_marked_interrupted(tmp_path: Path) -> None:
    path = tmp_path / "interrupted.mcap"
    c = nsb.Controller()
    with pytest.raises(KeyboardInterrupt):
        with nsb.Logger(path, c) as log:
            for k in range(10):
                q, dq = _trajectory(k)
                c.step(q, dq)
                log.push(c, q, dq, block=True)
            raise KeyboardInterrupt
    back = nsb.read_log(path)
    assert len(back) == 10
    assert back.end_status == "interrupted: KeyboardInterrupt"
    assert not back.complete  # on main: complete, with no mark of the interruption
    assert back.damage is None


def test_finish_records_a_status(tmp_path: Path) -> None:
    path = tmp_path / "status.mcap"
    c = nsb.Controller()
    log = nsb.Logger(path, c)
    c.step(Q0, np.zeros(7))
    log.push(c, Q0, np.zeros(7))
    log.finish(status="stopped: SIGTERM")
    back = nsb.read_log(path)
    assert back.end_status == "stopped: SIGTERM" and not back.complete
