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

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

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
    a file without summary (a crash, or :meth:`nsb.Logger.abort`: no footer either), which was
    read up to its last complete chunk.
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


def _stream_messages(f: IO[bytes], complete: bool) -> Iterator[tuple[Any, Any, Any]]:
    """Yields ``(schema, channel, message)`` in file order; stops at a crashed file's end."""
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader, SeekingReader

    if complete:
        yield from SeekingReader(f).iter_messages(log_time_order=False)
        return
    # No summary: a file cut after its last complete chunk. Read it as a stream (the seeking
    # reader starts at the footer); `log_time_order=False`, since sorting would read the whole
    # stream, hit the end of file and yield nothing.
    try:
        yield from NonSeekingReader(f).iter_messages(log_time_order=False)
    except EndOfFile:
        return


def _read_metadata(path: Path, complete: bool) -> dict[str, str]:
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader, SeekingReader

    with open(path, "rb") as f:
        if complete:
            for record in SeekingReader(f).iter_metadata():
                if record.name == METADATA_NAME:
                    return dict(record.metadata)
            return {}
        try:
            # The metadata record precedes the first chunk: stop at it.
            for record in NonSeekingReader(f).iter_metadata():
                if record.name == METADATA_NAME:
                    return dict(record.metadata)
        except EndOfFile:
            pass
    return {}


_MAGIC = b"\x89MCAP0\r\n"


def _has_summary(path: Path) -> bool:
    """Whether ``path`` ends with a footer (and magic) that points to a summary section."""
    from mcap.exceptions import McapError
    from mcap.reader import SeekingReader

    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < 2 * len(_MAGIC):
            return False
        f.seek(-len(_MAGIC), 2)
        if f.read(len(_MAGIC)) != _MAGIC:
            return False  # cut off: no footer
        f.seek(0)
        try:
            return SeekingReader(f).get_summary() is not None
        except (McapError, OSError, ValueError, EOFError):
            return False


def read_log(path: str | Path) -> Log:
    """Reads an MCAP log of :class:`nsb.Logger` into a :class:`Log` of numpy arrays.

    A finished file (summary and footer present) is read with ``mcap``'s seeking reader. A file
    without summary — the process died, or :meth:`nsb.Logger.abort` — is read with the
    non-seeking (streaming) reader, ``NonSeekingReader.iter_messages(log_time_order=False)``,
    up to its last complete chunk (the writer only ever writes whole chunks, so that is every
    step it had flushed: ``flushed`` of the logger's counters); ``Log.complete`` is then
    False.

    Checks that the three topics hold the same steps (same log times), with strictly
    increasing step indices (in file order, no duplicates; gaps are dropped steps); raises
    :class:`nsb.LogError` otherwise, or if the file is not an MCAP file.
    """
    from mcap.exceptions import McapError

    path = Path(path)
    complete = _has_summary(path)
    state: list[dict[str, Any]] = []
    command: list[dict[str, Any]] = []
    report: list[dict[str, Any]] = []
    times: dict[str, list[int]] = {t: [] for t in TOPICS}
    schemas: dict[str, str] = {}
    sinks = {TOPIC_STATE: state, TOPIC_COMMAND: command, TOPIC_CONTROLLER: report}
    loads = json.loads
    try:
        with open(path, "rb") as f:
            for schema, channel, message in _stream_messages(f, complete):
                sink = sinks.get(channel.topic)
                if sink is None:
                    continue
                if channel.topic not in schemas and schema is not None:
                    schemas[channel.topic] = schema.data.decode()
                sink.append(loads(message.data))
                times[channel.topic].append(message.log_time)
        metadata = _parse_metadata(_read_metadata(path, complete))
    except McapError as e:
        raise _error(f"{path}: not a readable MCAP file: {e}") from e

    n = len(report)
    if not (len(state) == len(command) == n):
        raise _error(
            f"{path}: topics disagree: {len(state)} state, {len(command)} command, "
            f"{n} controller messages"
        )
    log_time = np.array(times[TOPIC_CONTROLLER], dtype=np.int64)
    for topic in (TOPIC_STATE, TOPIC_COMMAND):
        if not np.array_equal(np.array(times[topic], dtype=np.int64), log_time):
            raise _error(f"{path}: {topic} and {TOPIC_CONTROLLER} have different log times")
    fields = _columns(report, path)
    steps = fields.get("step_index", np.zeros(0, dtype=np.int64))
    if n and np.any(np.diff(steps) <= 0):
        k = int(np.argmax(np.diff(steps) <= 0))
        raise _error(
            f"{path}: steps out of order or duplicated: step {steps[k + 1]} after {steps[k]}"
        )
    start = int(metadata.get("start_time_ns", 0))
    dof = int(metadata.get("dof", 7))

    def vec(rows: list[dict[str, Any]], key: str) -> Array:
        if not rows:
            return np.zeros((0, dof))
        return np.array([r[key] for r in rows], dtype=np.float64)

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
    )


__all__ = ["Log", "TOPICS", "TOPIC_COMMAND", "TOPIC_CONTROLLER", "TOPIC_STATE", "read_log"]
