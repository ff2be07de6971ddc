"""Reading the MCAP logs written by :class:`nsb.Logger` (and the Rust ``nsb_core::log``).

A log holds, per control step, three JSON messages (log time = the report's control time in ns,
plus the metadata's ``start_time_ns``):

- ``/nsb/state`` (schema ``nsb.State``): ``{"q": [7], "dq": [7]}``;
- ``/nsb/command`` (``nsb.Command``): ``{"tau": [7]}``, the commanded torque (gravity included);
- ``/nsb/controller`` (``nsb.ControllerReport``): every field of :class:`nsb.Report`;

and one metadata record ``nsb`` (robot, tcp, variant, params as JSON, nsb_version, dof,
start_time_ns and the logger's ``extra`` entries). :func:`read_log` turns a file into numpy
arrays (:class:`Log`). Needs the ``mcap`` package (in the ``sim`` and ``test`` extras).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

TOPIC_STATE = "/nsb/state"
"""Topic of the measured joint state ``{q, dq}``."""
TOPIC_COMMAND = "/nsb/command"
"""Topic of the commanded torque ``{tau}``."""
TOPIC_CONTROLLER = "/nsb/controller"
"""Topic of the controller's report (every :class:`nsb.Report` field)."""
TOPICS = (TOPIC_STATE, TOPIC_COMMAND, TOPIC_CONTROLLER)
"""The three topics of an nsb log, in the order their channels are written."""
METADATA_NAME = "nsb"
"""Name of the metadata record."""

Array = npt.NDArray[Any]


@dataclass
class Log:
    """One MCAP log as arrays; row ``k`` is the ``k``-th step in the file.

    ``t`` is the log time in s (``(log_time − start_time_ns)·1e-9``; equal to the report's
    ``time`` up to the ns rounding), ``q``, ``dq`` (``/nsb/state``) and ``tau``
    (``/nsb/command``) are ``(N, 7)``; ``fields`` holds every ``/nsb/controller`` field by
    name: scalars ``(N,)`` float64, vectors ``(N, k)`` float64, flags ``(N,)`` bool,
    ``step_index`` ``(N,)`` int64. ``log["tank_energy"]``, ``log.tank_energy`` and
    ``log.vector("joint_error")`` read them (the last two as :class:`nsb.sim.Recording` does, so
    :mod:`nsb.plots` draws logs and recordings alike). ``metadata`` is the ``nsb`` record with
    ``params`` parsed from JSON and ``dof``/``start_time_ns`` as ints. ``complete`` is False for
    a file without footer (a crash, :meth:`nsb.Logger.abort`, a cut), which was read up to its
    last complete chunk, for a file with a damaged chunk skipped, and for a finished run whose
    ``end_status`` says it was cut short (interrupted, or a fault).
    """

    path: Path
    t: Array
    q: Array
    dq: Array
    tau: Array
    fields: dict[str, Array]
    metadata: dict[str, Any]
    complete: bool
    schemas: dict[str, str] = field(default_factory=dict)
    """JSON Schema text of each topic."""
    damage: str | None = None
    """Where and how a file cut short ends (None for a finished file)."""
    lost_steps: int = 0
    """Steps known to be missing: gaps in the ``step_index`` of the CRC-checked messages (steps
    the logger dropped). The steps of a chunk the file ends inside are in :attr:`cut_chunk_steps`."""
    cut_chunk_steps: int = 0
    """Steps that the chunk the file ends inside claims past the last step read, from its
    header's time range and the log's ``dt`` (0 when the file does not end inside a chunk's
    records). An estimate: no CRC covers a chunk's header or, in a cut file, the metadata, so
    damaged bytes there can make it wrong in either direction (a chunk of schemas and channels
    only reads as one step)."""
    end_status: str | None = None
    """How the run ended: ``"complete"``, ``"interrupted: <why>"`` (e.g. ``"interrupted:
    KeyboardInterrupt"``, ``"interrupted: SIGTERM"``) or ``"fault: <why>"``, from the ``nsb_end``
    metadata (for an older daemon log, whose ``nsb_end`` said ``complete`` whatever happened, from
    its ``nsb.stop`` record); None when the file has no end record (a crash or a cut, see
    :attr:`damage`, or a file older than the record)."""
    stop: dict[str, str] | None = None
    """The daemon's ``nsb.stop`` record (``kind``, ``reason``, ``phase``, ``safe_stop``, ``steps``,
    …), or None (not a daemon log, or one cut before its end)."""

    @property
    def end_kind(self) -> str:
        """How the run ended, in one word: ``"complete"``, ``"interrupted"`` or ``"fault"`` (the
        part of :attr:`end_status` before ``":"``), ``"cut"`` (no footer: the file ends after its
        last complete chunk) or ``"unknown"`` (a finished file without an end record)."""
        if self.end_status is not None:
            return self.end_status.partition(":")[0].strip()
        return "cut" if self.damage is not None else "unknown"

    @property
    def end_reason(self) -> str:
        """The part of :attr:`end_status` after ``"kind: "`` (``""`` if none)."""
        return (self.end_status or "").partition(":")[2].strip()

    def __len__(self) -> int:
        return len(self.t)

    def __getitem__(self, name: str) -> Array:
        if name in self.fields:
            return self.fields[name]
        if name in ("t", "q", "dq", "tau"):
            arr: Array = getattr(self, name)
            return arr
        raise KeyError(f"no signal {name!r} in {self.path}")

    def __getattr__(self, name: str) -> Array:
        # Only called for names that are not attributes: the report fields.
        fields = self.__dict__.get("fields")
        if fields is not None and name in fields:
            arr: Array = fields[name]
            return arr
        raise AttributeError(name)

    def vector(self, name: str) -> Array:
        """A vector report field, ``(N, k)`` (as :meth:`nsb.sim.Recording.vector`)."""
        arr = self[name]
        if arr.ndim != 2:
            raise KeyError(f"{name!r} is not a vector field")
        return arr

    @property
    def variant(self) -> str:
        """The controller variant, named as :attr:`nsb.Controller.variant` (one of
        :data:`nsb.VARIANTS`; logs written before the names were unified say ``"constant_gain"``)."""
        v = str(self.metadata.get("variant", ""))
        return "constant" if v == "constant_gain" else v

    @property
    def params(self) -> dict[str, Any]:
        """The controller parameters from the metadata."""
        p: dict[str, Any] = self.metadata.get("params", {})
        return p


def _parse_metadata(entries: dict[str, str]) -> dict[str, Any]:
    meta: dict[str, Any] = dict(entries)
    if "params" in meta:
        meta["params"] = json.loads(meta["params"])
    for key in ("dof", "start_time_ns"):
        if key in meta:
            meta[key] = int(meta[key])
    return meta


def _columns(rows: list[dict[str, Any]], path: Path) -> dict[str, Array]:
    if not rows:
        return {}
    out: dict[str, Array] = {}
    for key, first in rows[0].items():
        values = [r[key] for r in rows]
        if isinstance(first, bool):
            out[key] = np.array(values, dtype=bool)
        elif isinstance(first, int):
            out[key] = np.array(values, dtype=np.int64)
        else:
            # Floats; lists of floats give (N, k). JSON has no NaN: a null would be an error.
            try:
                out[key] = np.array(values, dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise _error(f"{path}: field {key!r} is not numeric: {e}") from None
    return out


def _error(message: str) -> Exception:
    import nsb

    return nsb.LogError(message)


_MAGIC = b"\x89MCAP0\r\n"

END_METADATA_NAME = "nsb_end"
"""Name of the metadata record the logger writes last: how the run ended (``status``)."""
STOP_METADATA_NAME = "nsb.stop"
"""Name of the daemon's record of how its run ended (``kind``: duration, signal or fault)."""
STATUS_COMPLETE = "complete"
"""The ``status`` of a run that ended normally."""
STATUS_INTERRUPTED = "interrupted"
"""The kind of status (``interrupted: <why>``) of a run stopped on request."""
STATUS_FAULT = "fault"
"""The kind of status (``fault: <why>``) of a run ended by an error."""

MAX_CHUNK_BYTES = 1 << 30
"""Largest uncompressed chunk :func:`read_log` decompresses (the logger writes at most 256 MiB
plus one step): a damaged size field is refused before anything is allocated for it."""


class _Damaged(Exception):
    """A structural problem found while scanning (mapped to :class:`nsb.LogError`)."""


@functools.lru_cache(maxsize=1)
def _exact_stream_class() -> Any:
    """A ``mcap.data_stream.ReadDataStream`` over one record's body that refuses short reads
    (mcap's own returns fewer bytes silently, which a damaged length field would exploit).
    Built once, on first use (``mcap`` is imported lazily)."""
    import io

    from mcap.data_stream import ReadDataStream

    class ExactStream(ReadDataStream):
        def __init__(self, data: bytes) -> None:
            super().__init__(io.BytesIO(b""))
            self._data = data
            self._pos = 0

        @property
        def count(self) -> int:
            return self._pos

        def read(self, length: int) -> bytes:
            if length < 0 or self._pos + length > len(self._data):
                raise _Damaged(f"a field of {length} bytes runs past its record")
            out = self._data[self._pos : self._pos + length]
            self._pos += length
            return out

        def remaining(self) -> int:
            return len(self._data) - self._pos

    return ExactStream


@dataclass
class _Scan:
    """What one pass over the file's records found."""

    header: bool = False
    metadata: dict[str, str] | None = None
    end: dict[str, str] | None = None
    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    stop: dict[str, str] | None = None
    footer: bool = False
    damage: str | None = None
    cut_chunk_end_time: int | None = None
    skipped: list[Any] = field(default_factory=list)
    """The summary's ``ChunkIndex`` of each damaged chunk skipped."""
    statistics: Any = None
    """The summary's ``Statistics``, once read for a skip."""


def _records(data: bytes, start: int, end: int) -> Iterator[tuple[int, int, bytes]]:
    """``(offset, opcode, body)`` of the records in ``data[start:end]``; stops (without error)
    at a record that runs past ``end`` after recording nothing: the caller checks ``offset``."""
    pos = start
    while pos + 9 <= end:
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        if pos + 9 + length > end:
            return
        yield pos, opcode, data[pos + 9 : pos + 9 + length]
        pos += 9 + length


def _decompressed(chunk: Any, size: int) -> bytes:
    """A chunk's data decompressed, at most ``size + 1`` bytes of it."""
    if chunk.compression == "zstd":
        import io

        import zstandard

        reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data))
        return bytes(reader.read(size + 1))
    if chunk.compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size + 1))
    return bytes(chunk.data)


def _decompress(chunk: Any) -> bytes:
    """A chunk's records, decompressed with a bounded output and checked against its CRC."""
    import zlib

    size = chunk.uncompressed_size
    if size > MAX_CHUNK_BYTES:
        raise _Damaged(f"chunk claims {size} uncompressed bytes (more than {MAX_CHUNK_BYTES})")
    if chunk.compression not in ("", "zstd", "lz4"):
        raise _Damaged(f"chunk has an unknown compression {chunk.compression!r}")
    try:
        records = _decompressed(chunk, size)
    except Exception as e:  # zstandard's and lz4's own errors: damaged data
        raise _Damaged(f"chunk does not decompress ({type(e).__name__}: {e})") from None
    if len(records) != size:
        raise _Damaged(f"chunk decompresses to {len(records)} bytes, its header says {size}")
    crc = zlib.crc32(records)
    if crc != chunk.uncompressed_crc:
        raise _Damaged(f"chunk CRC mismatch (stored {chunk.uncompressed_crc:#010x}, computed {crc:#010x})")
    return records


# A footer record: opcode, length, summary start, summary offset start, summary CRC.
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4


def _summary_index(data: bytes) -> tuple[dict[int, Any], Any] | None:
    """The summary's chunk index (chunk start offset → ``ChunkIndex``) and ``Statistics``, if
    the file ends with its footer and magic and the summary's CRC is set and matches (so the
    index can be trusted to find the chunks after a damaged one); else None."""
    import zlib

    from mcap.opcode import Opcode
    from mcap.records import ChunkIndex, Statistics

    footer = len(data) - len(_MAGIC) - _FOOTER_BYTES
    if footer <= len(_MAGIC) or data[footer + _FOOTER_BYTES :] != _MAGIC or data[footer] != Opcode.FOOTER:
        return None
    start = int.from_bytes(data[footer + 9 : footer + 17], "little")
    crc = int.from_bytes(data[footer + 25 : footer + 29], "little")
    if crc == 0 or not len(_MAGIC) < start <= footer or zlib.crc32(data[start : footer + 25]) != crc:
        return None
    chunks: dict[int, Any] = {}
    statistics = None
    try:
        for _, opcode, body in _records(data, start, footer):
            if opcode == Opcode.CHUNK_INDEX:
                index = ChunkIndex.read(_exact_stream_class()(body))
                chunks[index.chunk_start_offset] = index
            elif opcode == Opcode.STATISTICS:
                statistics = Statistics.read(_exact_stream_class()(body))
    except (_Damaged, ValueError, KeyError):
        return None
    return chunks, statistics


def _scan(data: bytes) -> _Scan:
    """Walks the file record by record (the ``mcap`` package parses each record), validating
    every CRC the writer stores: each chunk's (its records, after decompression), the data
    section's (``DataEnd``) and the summary's (``Footer``). Stops at a cut (a record that runs
    past the end of the file), noting it in ``damage``; raises ``_Damaged`` for anything else."""
    import zlib

    from mcap.opcode import Opcode
    from mcap.records import (
        Channel,
        Chunk,
        DataEnd,
        Footer,
        Header,
        Message,
        Metadata,
        Schema,
    )

    scan = _Scan(messages={t: [] for t in TOPICS})
    if len(data) == 0:
        raise _Damaged("the file is empty")
    if data[: len(_MAGIC)] != _MAGIC:
        raise _Damaged("not an MCAP file (no MCAP magic at the start)")
    if len(data) == len(_MAGIC):
        raise _Damaged("the file ends after the MCAP magic: no header record")

    def add_message(message: Any, into: dict[str, list[tuple[int, bytes]]]) -> None:
        channel = scan.channels.get(message.channel_id)
        if channel is None:
            raise _Damaged(f"message on channel {message.channel_id}, which was never declared")
        sink = into.get(channel.topic)
        if sink is not None:
            sink.append((message.log_time, message.data))

    def parse(opcode: int, body: bytes, inside_chunk: bool) -> Any:
        stream = _exact_stream_class()(body)
        record: Any
        if opcode == Opcode.SCHEMA:
            record = Schema.read(stream)
        elif opcode == Opcode.CHANNEL:
            record = Channel.read(stream)
        elif opcode == Opcode.MESSAGE:
            record = Message.read(stream, len(body))
        elif inside_chunk:
            raise _Damaged(f"record opcode {opcode:#04x} inside a chunk")
        elif opcode == Opcode.HEADER:
            record = Header.read(stream)
        elif opcode == Opcode.METADATA:
            record = Metadata.read(stream)
        elif opcode == Opcode.CHUNK:
            record = Chunk.read(stream)
        elif opcode == Opcode.DATA_END:
            record = DataEnd.read(stream)
        elif opcode == Opcode.FOOTER:
            record = Footer.read(stream)
        elif opcode in (
            Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.METADATA_INDEX, Opcode.STATISTICS,
            Opcode.SUMMARY_OFFSET, Opcode.ATTACHMENT, Opcode.ATTACHMENT_INDEX,
        ):  # fmt: skip
            return None  # indexes and statistics: not needed to read the steps
        else:
            raise _Damaged(f"unknown record opcode {opcode:#04x}")
        if stream.remaining():
            raise _Damaged(f"{type(record).__name__} record has {stream.remaining()} stray bytes")
        return record

    summary: list[tuple[dict[int, Any], Any] | None] = []  # read once, at the first damaged chunk

    def skip_damaged_chunk(pos: int, why: str) -> int | None:
        """The offset after the damaged chunk at ``pos``, from the summary's chunk index (None
        if the summary cannot vouch for it); notes the skip."""
        if not summary:
            summary.append(_summary_index(data))
        found = summary[0]
        index = None if found is None else found[0].get(pos)
        if index is None or not 9 <= index.chunk_length <= len(data) - pos:
            return None
        scan.statistics = found[1] if found is not None else None
        scan.skipped.append(index)
        note = f"chunk at byte {pos} damaged ({why}): skipped through the summary's chunk index"
        scan.damage = note if scan.damage is None else f"{scan.damage}; {note}"
        return int(pos + index.chunk_length)

    pos = len(_MAGIC)
    in_summary = False
    while True:
        if pos == len(data):
            scan.damage = "no footer: the file ends after its last complete record (a crash?)"
            return scan
        if len(data) - pos < 9:
            scan.damage = f"cut inside a record header at byte {pos}"
            return scan
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        end = pos + 9 + length
        if end > len(data) and opcode == Opcode.CHUNK and scan.header:
            after = skip_damaged_chunk(pos, f"its length {length} runs past the end of the file")
            if after is not None:
                pos = after
                continue
        if end > len(data):
            name = Opcode(opcode).name if opcode in Opcode._value2member_map_ else f"{opcode:#04x}"
            scan.damage = f"cut inside a {name} record at byte {pos} ({end - len(data)} bytes missing)"
            if opcode == Opcode.CHUNK and len(data) >= pos + 9 + 16:
                # The chunk's header survived: its last log time says how much was lost.
                scan.cut_chunk_end_time = int.from_bytes(data[pos + 17 : pos + 25], "little")
            return scan
        body = data[pos + 9 : end]
        if not scan.header and opcode != Opcode.HEADER:
            raise _Damaged(f"the first record is not a header (opcode {opcode:#04x})")
        try:
            record = parse(opcode, body, inside_chunk=False)
        except _Damaged as e:
            after = skip_damaged_chunk(pos, str(e)) if opcode == Opcode.CHUNK else None
            if after is None:
                raise _Damaged(f"record at byte {pos}: {e}") from None
            pos = after
            continue
        if isinstance(record, Header):
            if scan.header:
                raise _Damaged(f"a second header at byte {pos}")
            scan.header = True
        elif isinstance(record, Metadata) and not in_summary:
            if record.name == METADATA_NAME:
                scan.metadata = dict(record.metadata)
            elif record.name == END_METADATA_NAME:
                scan.end = dict(record.metadata)
            elif record.name == STOP_METADATA_NAME:
                scan.stop = dict(record.metadata)
        elif isinstance(record, (Schema, Channel)):
            target = scan.schemas if isinstance(record, Schema) else scan.channels
            target.setdefault(record.id, record)
        elif isinstance(record, Message):
            add_message(record, scan.messages)
        elif isinstance(record, Chunk):
            try:
                records = _decompress(record)
                staged: dict[str, list[tuple[int, bytes]]] = {t: [] for t in TOPICS}
                inner_end = 0
                for offset, inner_opcode, inner_body in _records(records, 0, len(records)):
                    inner = parse(inner_opcode, inner_body, inside_chunk=True)
                    inner_end = offset + 9 + len(inner_body)
                    if isinstance(inner, (Schema, Channel)):
                        target = scan.schemas if isinstance(inner, Schema) else scan.channels
                        target.setdefault(inner.id, inner)
                    elif isinstance(inner, Message):
                        add_message(inner, staged)
                if inner_end != len(records):
                    raise _Damaged("its records do not fill it")
            except _Damaged as e:
                after = skip_damaged_chunk(pos, str(e))
                if after is None:
                    raise _Damaged(f"chunk at byte {pos}: {e}") from None
                pos = after
                continue
            # The whole chunk is good: commit its messages.
            for topic, items in staged.items():
                scan.messages[topic].extend(items)
        elif isinstance(record, DataEnd):
            crc = zlib.crc32(data[:pos])
            # A skipped chunk explains a mismatch (the chunks read are each CRC-checked).
            if record.data_section_crc not in (0, crc) and not scan.skipped:
                raise _Damaged(
                    f"data section CRC mismatch (stored {record.data_section_crc:#010x}, computed {crc:#010x})"
                )
            in_summary = True
        elif isinstance(record, Footer):
            start = record.summary_start or pos
            crc = zlib.crc32(data[start : pos + 9 + 16])
            if record.summary_crc not in (0, crc):
                raise _Damaged(f"summary CRC mismatch (stored {record.summary_crc:#010x}, computed {crc:#010x})")
            tail = data[end:]
            if tail != _MAGIC:
                if len(tail) < len(_MAGIC) and _MAGIC.startswith(tail):
                    scan.damage = "cut inside the closing magic"
                    return scan
                raise _Damaged(f"{len(tail)} bytes after the footer are not the closing magic")
            scan.footer = True
            return scan
        pos = end


def read_log(path: str | Path) -> Log:
    """Reads an MCAP log of :class:`nsb.Logger` into a :class:`Log` of numpy arrays.

    The file is read record by record with the ``mcap`` package's record parsers, and every CRC
    the writer stores is checked: each chunk's (after a decompression bounded by the chunk's
    declared size), the data section's and the summary's. Any damage — a CRC mismatch, a
    malformed record, an empty file or a bare magic, a missing ``nsb`` metadata record — raises
    :class:`nsb.LogError` (never another exception, never data a CRC disowns).

    A file cut short (the process died, :meth:`nsb.Logger.abort`, or bytes lost at the end) is
    read up to its last complete chunk: every step in it is returned, ``Log.complete`` is False,
    ``Log.damage`` says where the file ends, ``Log.lost_steps`` counts the steps known to be
    missing (gaps in the step indices), and ``Log.cut_chunk_steps`` estimates the steps of a chunk
    cut in half from its header, which no CRC covers. (Nor, in a file without its data-end
    record, does one cover the records outside chunks, the ``nsb`` metadata among them: there
    only the chunks' messages are checked.) A finished file whose run was cut short
    (``with Logger(...)`` left by an exception) has the end status ``Log.end_status`` (e.g.
    ``"interrupted: KeyboardInterrupt"``; the daemon's: ``"interrupted: SIGTERM"``, ``"fault:
    <why>"``) and is not ``complete`` either; :attr:`Log.end_kind` names the ending in one word.

    A damaged chunk (a CRC mismatch, a malformed or absurd length) in a file whose footer and
    summary are intact (the summary's CRC matches) is skipped: the summary's chunk index says
    where the next record starts, the reading goes on from there, ``Log.damage`` says which
    chunk was skipped, ``Log.complete`` is False and ``Log.lost_steps`` counts its steps (a gap
    in the step indices, or, before the first or after the last step read, from the index's
    times). Without an intact summary such damage raises :class:`nsb.LogError` as before.

    Checks that the three topics hold the same steps (same log times), with strictly
    increasing step indices (in file order, no duplicates; gaps are dropped steps).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise _error(f"{path}: cannot read: {e.strerror or e}") from e
    try:
        return _read(path, data)
    except Exception as e:
        import nsb

        if isinstance(e, nsb.LogError):
            raise
        # Any other failure of the reader (a malformed JSON message, a bad metadata value, …)
        # means a damaged file: LogError, with the cause.
        detail = str(e) if isinstance(e, _Damaged) else f"{type(e).__name__}: {e}"
        raise _error(f"{path}: damaged or not an nsb log: {detail}") from e


def _read(path: Path, data: bytes) -> Log:
    scan = _scan(data)
    if scan.metadata is None:
        raise _Damaged(f"no `{METADATA_NAME}` metadata record: not an nsb log (or cut before it)")
    metadata = _parse_metadata(scan.metadata)
    schemas: dict[str, str] = {}
    for channel in scan.channels.values():
        schema = scan.schemas.get(channel.schema_id)
        if channel.topic in TOPICS and schema is not None:
            schemas.setdefault(channel.topic, schema.data.decode())
    loads = json.loads
    state = [loads(d) for _, d in scan.messages[TOPIC_STATE]]
    command = [loads(d) for _, d in scan.messages[TOPIC_COMMAND]]
    report = [loads(d) for _, d in scan.messages[TOPIC_CONTROLLER]]
    for rows, topic in ((state, TOPIC_STATE), (command, TOPIC_COMMAND), (report, TOPIC_CONTROLLER)):
        if any(not isinstance(r, dict) for r in rows):
            raise _Damaged(f"a {topic} message is not a JSON object")

    n = len(report)
    if not (len(state) == len(command) == n):
        raise _error(f"{path}: topics disagree: {len(state)} state, {len(command)} command, {n} controller messages")
    log_time = np.array([t for t, _ in scan.messages[TOPIC_CONTROLLER]], dtype=np.int64)
    for topic in (TOPIC_STATE, TOPIC_COMMAND):
        times = np.array([t for t, _ in scan.messages[topic]], dtype=np.int64)
        if not np.array_equal(times, log_time):
            raise _error(f"{path}: {topic} and {TOPIC_CONTROLLER} have different log times")
    fields = _columns(report, path)
    steps = fields.get("step_index", np.zeros(0, dtype=np.int64))
    if len(steps) != n:
        raise _Damaged("controller messages without a step_index")
    if n and np.any(np.diff(steps) <= 0):
        k = int(np.argmax(np.diff(steps) <= 0))
        raise _error(f"{path}: steps out of order or duplicated: step {steps[k + 1]} after {steps[k]}")
    start = int(metadata.get("start_time_ns", 0))
    dof = int(metadata.get("dof", 7))

    def vec(rows: list[dict[str, Any]], key: str) -> Array:
        if not rows:
            return np.zeros((0, dof))
        out = np.array([r[key] for r in rows], dtype=np.float64)
        if out.shape != (len(rows), dof):
            raise _Damaged(f"`{key}` has shape {out.shape}, expected ({len(rows)}, {dof})")
        return out

    # Steps known to be missing: gaps in the CRC-checked indices. Apart from them, what the
    # header of a chunk cut in half claims (nothing vouches for it).
    lost = int(np.sum(np.diff(steps) - 1)) if n > 1 else 0
    cut_chunk_steps = 0
    if scan.cut_chunk_end_time is not None:
        dt_ns = float(metadata.get("params", {}).get("dt", 0.0)) * 1e9
        last = int(log_time[-1]) if n else start - int(round(dt_ns))
        if dt_ns > 0 and scan.cut_chunk_end_time > last:
            cut_chunk_steps = int(round((scan.cut_chunk_end_time - last) / dt_ns))
    lost += _skipped_outside(scan, log_time, dt_ns=float(metadata.get("params", {}).get("dt", 0.0)) * 1e9)
    end_status = _end_status(scan)
    complete = scan.footer and not scan.skipped and end_status in (None, STATUS_COMPLETE)

    return Log(
        path=path,
        t=(log_time - start).astype(np.float64) * 1e-9,
        q=vec(state, "q"),
        dq=vec(state, "dq"),
        tau=vec(command, "tau"),
        fields=fields,
        metadata=metadata,
        complete=complete,
        schemas=schemas,
        damage=scan.damage,
        lost_steps=lost,
        cut_chunk_steps=cut_chunk_steps,
        end_status=end_status,
        stop=scan.stop,
    )


def _end_status(scan: _Scan) -> str | None:
    """The run's end status: the ``nsb_end`` record's, unless an older daemon's ``nsb.stop``
    record says the run did not complete (that daemon wrote ``complete`` whatever happened)."""
    status = None if scan.end is None else scan.end.get("status")
    stop = scan.stop or {}
    if status == STATUS_COMPLETE and stop.get("kind") in ("fault", "signal"):
        reason = stop.get("reason", "").removeprefix("fault: ")
        kind = STATUS_FAULT if stop["kind"] == "fault" else STATUS_INTERRUPTED
        return f"{kind}: {reason}" if reason else kind
    return status


def _skipped_outside(scan: _Scan, log_time: Array, dt_ns: float) -> int:
    """Steps of skipped chunks before the first or after the last step read (one between them
    shows as a gap in the step indices): from the CRC-checked chunk index's times and the step
    period (the steps' own, else the metadata's ``dt``), at most the steps the summary's
    statistics say the file holds beyond those read."""
    indexes = [i for i in scan.skipped if i.message_index_offsets]  # a chunk with messages
    if not indexes:
        return 0
    if len(log_time) >= 2:
        dt_ns = float(np.median(np.diff(log_time)))
    first, last = (int(log_time[0]), int(log_time[-1])) if len(log_time) else (None, None)
    steps = 0
    for index in indexes:
        start, end = int(index.message_start_time), int(index.message_end_time)
        if dt_ns <= 0:
            break
        if first is None or last is None:
            steps += int(round((end - start) / dt_ns)) + 1
            continue
        if start < first:
            steps += int(round((min(end, first - dt_ns) - start) / dt_ns)) + 1
        if end > last:
            steps += int(round((end - max(start, last + dt_ns)) / dt_ns)) + 1
    if scan.statistics is not None:
        channel = next((c.id for c in scan.channels.values() if c.topic == TOPIC_CONTROLLER), None)
        in_file = scan.statistics.channel_message_counts.get(channel)
        if in_file is not None:
            steps = min(steps, max(0, int(in_file) - len(log_time)))
    return max(0, steps)


__all__ = [
    "END_METADATA_NAME",
    "Log",
    "STATUS_COMPLETE",
    "STATUS_FAULT",
    "STATUS_INTERRUPTED",
    "STOP_METADATA_NAME",
    "TOPICS",
    "TOPIC_COMMAND",
    "TOPIC_CONTROLLER",
    "TOPIC_STATE",
    "read_log",
]
