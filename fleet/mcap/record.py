"""Record a run's Zenoh traffic to an MCAP file, read it back, rebuild the run folder from it.

Layout of a recording (see `read_mcap` for reading it):

* One channel per key expression and per kind of sample, named by its ``source`` channel
  metadata: ``put`` (a Zenoh put, topic = the key, e.g. ``fleet/<run>/world/sensor/2``),
  ``delete`` (a Zenoh delete), ``liveliness`` (a token appearing or vanishing, topic = the
  token's key) and ``run`` (the run folder's CSV rows, topics ``/run/states`` and
  ``/run/errors``).
* Every message is JSON (message encoding ``json``, schema encoding ``jsonschema``) so that
  Foxglove can list and plot its fields. A Zenoh put holds the msgpack payload decoded to JSON,
  with the contract's item lists named (``readings[0].l``, ``commands[0].v``, ``sent.v``), plus
  ``_msgpack``: the ORIGINAL payload bytes in base64. The replay and the tests use those bytes,
  never the JSON view, so "message for message equal to what was published" is a byte compare.
* ``log_time`` is the wall-clock receive time (ns since the epoch); ``publish_time`` is the
  message's simulated ``t`` in ns when it has one, else its ``log_time``.
* `record_run_folder` adds ``/run/states`` and ``/run/errors`` (one message per CSV row, the
  row's exact text in ``_line``), the run folder's ``config.yaml``, ``summary.json`` and
  ``events.jsonl`` as attachments (exact bytes) and a ``fleet.run`` metadata record, so that
  `csvs_from_mcap` gives the folder back byte for byte.

The writer is chunked (`CHUNK_SIZE`) and flushed every `FLUSH_PERIOD_S` of wall time, so a
SIGKILLed recorder loses at most its last unflushed chunk; a clean stop writes the summary and
index (`Writer.finish`). `read_mcap` reads sequentially and stops quietly at a truncation.

Nothing in the world or the robots waits for the recorder, so it must be linked before the
first tick: either it connects to the world's endpoint with ``wait_for=("alive/world",)``
(ready once it sees the world's token; start the robots after that), or it listens on its own
endpoint and the world and robots also connect to it (ready at once).
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import csv
import json
import logging
import math
import os
import queue
import re
import signal
import struct
import time
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NamedTuple

import msgpack
import zenoh
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

from fleet.node.session import SessionOptions, make_config
from fleet.wire.contract import ROOT, Keys

log = logging.getLogger("fleet.mcap")

CHUNK_SIZE = 64 * 1024  # bytes: what a SIGKILL can cost at most, besides FLUSH_PERIOD_S
FLUSH_PERIOD_S = 0.5  # a quiet run still reaches the disk this often
PAYLOAD_FIELD = "_msgpack"
LINE_FIELD = "_line"

SOURCE_PUT = "put"
SOURCE_DELETE = "delete"
SOURCE_LIVELINESS = "liveliness"
SOURCE_RUN = "run"
ZENOH_SOURCES = (SOURCE_PUT, SOURCE_DELETE)
ALL_SOURCES = (SOURCE_PUT, SOURCE_DELETE, SOURCE_LIVELINESS, SOURCE_RUN)
ALIVE, GONE = "alive", "gone"  # a liveliness token appeared, vanished (inbox items)

STATES_TOPIC = "/run/states"
ERRORS_TOPIC = "/run/errors"
RUN_CSVS = {STATES_TOPIC: "states.csv", ERRORS_TOPIC: "errors.csv"}
RUN_ATTACHMENTS = {"config.yaml": "application/yaml", "summary.json": "application/json",
                   "events.jsonl": "application/jsonl"}
RUN_METADATA = "fleet.run"
INT_COLUMNS = {"robot", "leader", "follower"}

_B64 = {"type": "string", "contentEncoding": "base64",
        "description": "the original msgpack payload, byte for byte"}
_NUM = {"type": ["number", "null"]}
_INT = {"type": "integer"}


def _object(properties: dict[str, Any], title: str) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties}


SCHEMAS: dict[str, dict[str, Any]] = {
    "fleet.Sensor": _object({
        "schema": _INT, "tick": _INT, "t": _NUM, "lead_expected": {"type": "boolean"},
        "readings": {"type": "array", "items": _object(
            {"tick": _INT, "t": _NUM, "l": _NUM, "psi": _NUM, "beta": _NUM}, "Reading")},
        PAYLOAD_FIELD: _B64}, "fleet.Sensor"),
    "fleet.Command": _object({
        "schema": _INT, "tick": _INT, "t": _NUM,
        "commands": {"type": "array", "items": _object(
            {"tick": _INT, "t": _NUM, "v": _NUM, "w": _NUM}, "Command")},
        "sent": _object({"v": _NUM, "w": _NUM}, "Sent"),
        PAYLOAD_FIELD: _B64}, "fleet.Command"),
    "fleet.Control": _object({"schema": _INT, "kind": {"type": "string"}, "tick": _INT,
                              PAYLOAD_FIELD: _B64}, "fleet.Control"),
    "fleet.Stats": _object({"schema": _INT, "robot": _INT, "links": {"type": "object"},
                            "last_error": {"type": "string"}, PAYLOAD_FIELD: _B64},
                           "fleet.Stats"),
    "fleet.Truth": _object({"schema": _INT, "tick": _INT, "t": _NUM,
                            "robots": {"type": "array"}, "errors": {"type": "array"},
                            "events": {"type": "array"}, PAYLOAD_FIELD: _B64}, "fleet.Truth"),
    "fleet.Raw": _object({PAYLOAD_FIELD: _B64, "value": {},
                          "_error": {"type": "string"}}, "fleet.Raw"),
    "fleet.Liveliness": _object({"alive": {"type": "boolean"}, "key": {"type": "string"}},
                                "fleet.Liveliness"),
    "fleet.StateRow": _object({"t": _NUM, "robot": _INT, "x": _NUM, "y": _NUM, "theta": _NUM,
                               "v": _NUM, "w": _NUM, LINE_FIELD: {"type": "string"}},
                              "fleet.StateRow"),
    "fleet.ErrorRow": _object({"t": _NUM, "leader": _INT, "follower": _INT, "x_err": _NUM,
                               "y_err": _NUM, "E": _NUM, "ellipse": _NUM,
                               LINE_FIELD: {"type": "string"}}, "fleet.ErrorRow"),
}
ROW_SCHEMAS = {STATES_TOPIC: "fleet.StateRow", ERRORS_TOPIC: "fleet.ErrorRow"}

_KINDS = (
    (re.compile(r"^world/sensor/[^/]+$"), "fleet.Sensor"),
    (re.compile(r"^robot/[^/]+/(cmd|lead)$"), "fleet.Command"),
    (re.compile(r"^world/control$"), "fleet.Control"),
    (re.compile(r"^robot/[^/]+/stats$"), "fleet.Stats"),
    (re.compile(r"^world/truth$"), "fleet.Truth"),
)


class RecordedMessage(NamedTuple):
    """One recorded message. `payload` is the original bytes: the msgpack payload of a Zenoh
    put, b"" for a delete or a liveliness change, the CSV line of a run row."""

    topic: str
    log_time_ns: int
    payload: bytes
    decoded: dict[str, Any]


@dataclass(frozen=True)
class Record:
    """What the internal reader yields: a message with its channel's source."""

    source: str
    topic: str
    log_time_ns: int
    publish_time_ns: int
    payload: bytes
    decoded: dict[str, Any]


# --- JSON views of payloads ---------------------------------------------------------------


def _jsonable(value: Any) -> Any:
    """msgpack values as strict JSON: Foxglove rejects NaN, so non-finite numbers are null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (bytes, bytearray)):
        return base64.b64encode(value).decode("ascii")
    if isinstance(value, msgpack.ExtType):
        return {"ext": value.code, "data": base64.b64encode(value.data).decode("ascii")}
    return value


def _named(items: Any, names: tuple[str, ...]) -> Any:
    """Lists of fixed-width lists as objects, so a plot path reads ``readings[0].l``; any
    other shape is left as it is (a broken sender is recorded, not repaired)."""
    if isinstance(items, list) and all(isinstance(i, list) and len(i) == len(names)
                                       for i in items):
        return [dict(zip(names, i)) for i in items]
    return items


def schema_name_for(run_id: str, key: str) -> str:
    rel = key[len(f"{ROOT}/{run_id}/"):] if key.startswith(f"{ROOT}/{run_id}/") else key
    for pattern, name in _KINDS:
        if pattern.match(rel):
            return name
    return "fleet.Raw"


def json_view(schema_name: str, payload: bytes) -> dict[str, Any]:
    """The JSON message of one Zenoh payload: its decoded fields plus the original bytes."""
    raw = base64.b64encode(payload).decode("ascii")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        return {PAYLOAD_FIELD: raw, "_error": f"not msgpack ({type(exc).__name__})"}
    body = _jsonable(body)
    if not isinstance(body, dict) or schema_name == "fleet.Raw":
        return {PAYLOAD_FIELD: raw, "value": body}
    if schema_name == "fleet.Sensor":
        body["readings"] = _named(body.get("readings"), ("tick", "t", "l", "psi", "beta"))
    elif schema_name == "fleet.Command":
        body["commands"] = _named(body.get("commands"), ("tick", "t", "v", "w"))
        sent = body.get("sent")
        if isinstance(sent, list) and len(sent) == 2:
            body["sent"] = {"v": sent[0], "w": sent[1]}
    body[PAYLOAD_FIELD] = raw
    return body


def _sim_time_ns(view: dict[str, Any]) -> int | None:
    t = view.get("t")
    if type(t) in (int, float) and math.isfinite(t) and 0 <= t < 1e9:
        return int(round(t * 1e9))
    return None


def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# --- writing --------------------------------------------------------------------------------


class McapSink:
    """An MCAP writer with the fleet's channel layout: channels and schemas made on first use."""

    def __init__(self, stream: IO[bytes], chunk_size: int = CHUNK_SIZE,
                 library: str = "fleet.mcap.record") -> None:
        self._stream = stream
        self.writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._dirty = False
        self.count = 0

    def schema(self, name: str) -> int:
        if name not in self._schemas:
            self._schemas[name] = self.writer.register_schema(
                name, "jsonschema", json.dumps(SCHEMAS[name]).encode())
        return self._schemas[name]

    def channel(self, source: str, topic: str, schema_name: str,
                metadata: dict[str, str] | None = None) -> int:
        if (source, topic) not in self._channels:
            meta = {"source": source, **(metadata or {})}
            self._channels[(source, topic)] = self.writer.register_channel(
                topic, "json", self.schema(schema_name), meta)
        return self._channels[(source, topic)]

    def write(self, channel_id: int, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        self.writer.add_message(channel_id, log_time_ns, data,
                                log_time_ns if publish_time_ns is None else publish_time_ns,
                                sequence=self.count)
        self.count += 1
        self._dirty = True

    def flush(self) -> None:
        """Close the chunk in progress and push it to the OS: after this a SIGKILL keeps it."""
        if self._dirty:
            self.writer.flush()
            self._dirty = False

    def finish(self) -> None:
        self.writer.finish()
        self._stream.flush()


@dataclass
class ZenohRecorder:
    """The inbox-to-MCAP side of the recorder process, apart from Zenoh so it can be tested."""

    run_id: str
    sink: McapSink

    def write_sample(self, source: str, key: str, payload: bytes, log_time_ns: int) -> None:
        """One inbox item: `source` is put, delete, or alive/gone for a liveliness token."""
        if source in (ALIVE, GONE):
            channel = self.sink.channel(SOURCE_LIVELINESS, key, "fleet.Liveliness",
                                        {"run_id": self.run_id})
            self.sink.write(channel, log_time_ns, _dumps({"alive": source == ALIVE, "key": key}))
            return
        schema_name = schema_name_for(self.run_id, key) if source == SOURCE_PUT else "fleet.Raw"
        channel = self.sink.channel(source, key, schema_name,
                                    {"run_id": self.run_id, "payload_field": PAYLOAD_FIELD,
                                     "payload_encoding": "msgpack"})
        view = (json_view(schema_name, payload) if source == SOURCE_PUT
                else {PAYLOAD_FIELD: base64.b64encode(payload).decode("ascii")})
        self.sink.write(channel, log_time_ns, _dumps(view), _sim_time_ns(view))


def _install_stop_handlers(inbox: queue.SimpleQueue) -> None:
    """SIGINT/SIGTERM put a stop item in the inbox (SimpleQueue.put is signal-safe)."""

    def handler(signum: int, _frame: object) -> None:
        inbox.put(("stop", signal.Signals(signum).name, b"", 0))

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def recorder_key(run_id: str) -> str:
    """The recorder's liveliness token: a launcher can wait for it."""
    return f"{Keys(run_id).prefix}/alive/recorder"


def recorder_config(options: SessionOptions) -> zenoh.Config:
    """The session config, retrying a connect endpoint every 0.1-0.5 s instead of Zenoh's
    1-4 s: a recorder started before the world must be linked before the world's first tick."""
    conf = make_config(options)
    conf.insert_json5("connect/retry", json.dumps(
        {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}))
    return conf


def main(run_id: str, options: SessionOptions, out_path: Path, *,
         ready: Callable[[], None] | None = None, handle_signals: bool = True,
         duration: float | None = None, wait_for: Collection[str] = (),
         wait_timeout: float = 60.0, chunk_size: int = CHUNK_SIZE,
         flush_period: float = FLUSH_PERIOD_S) -> int:
    """Record every sample under ``fleet/<run_id>/**`` and every liveliness change under
    ``fleet/<run_id>/alive/**`` to `out_path` until SIGINT/SIGTERM or `duration` s of wall
    time.

    The recorder's token ``fleet/<run_id>/alive/recorder`` is declared, and `ready` called,
    once the subscriptions are declared and the liveliness tokens `wait_for` (keys relative
    to the prefix, e.g. ``alive/world``) are seen, at most `wait_timeout` s (else
    TimeoutError). Seeing the world's token means the link to it is up and the world knows
    the subscription: what it publishes from then on is recorded."""
    keys = Keys(run_id)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    if handle_signals:
        _install_stop_handlers(inbox)

    def on_sample(sample: zenoh.Sample) -> None:
        source = SOURCE_PUT if sample.kind == zenoh.SampleKind.PUT else SOURCE_DELETE
        inbox.put((source, str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def on_alive(sample: zenoh.Sample) -> None:
        change = ALIVE if sample.kind == zenoh.SampleKind.PUT else GONE
        inbox.put((change, str(sample.key_expr), b"", time.time_ns()))

    with open(out_path, "wb") as stream:
        sink = McapSink(stream, chunk_size)
        recorder = ZenohRecorder(run_id, sink)
        try:
            with zenoh.open(recorder_config(options)) as session:
                with contextlib.ExitStack() as stack:
                    enter = stack.enter_context
                    enter(session.declare_subscriber(f"{keys.prefix}/**", on_sample))
                    enter(session.liveliness().declare_subscriber(
                        f"{keys.prefix}/alive/**", on_alive, history=True))
                    if not _wait_tokens(inbox, recorder, {f"{keys.prefix}/{k}" for k in wait_for},
                                        wait_timeout):
                        return 130
                    enter(session.liveliness().declare_token(recorder_key(run_id)))
                    log.info("recording %s/** to %s", keys.prefix, out_path)
                    if ready is not None:
                        ready()
                    _serve(inbox, recorder, duration, flush_period)
                # The subscriptions are gone now: what their callbacks queued is the rest.
                _drain(inbox, recorder)
        finally:
            sink.finish()
    log.info("recorded %d messages to %s", sink.count, out_path)
    return 0


def _wait_tokens(inbox: queue.SimpleQueue, recorder: ZenohRecorder, wanted: set[str],
                 timeout: float) -> bool:
    """Record while waiting for the tokens `wanted`; False if a signal stopped the wait."""
    seen: set[str] = set()
    deadline = time.monotonic() + timeout
    while not seen >= wanted:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"recorder: no liveliness token {sorted(wanted - seen)} "
                               f"after {timeout:g} s")
        try:
            item = inbox.get(timeout=remaining)
        except queue.Empty:
            continue
        if item[0] == "stop":
            return False
        if item[0] == ALIVE:
            seen.add(item[1])
        recorder.write_sample(*item)
    return True


def _serve(inbox: queue.SimpleQueue, recorder: ZenohRecorder, duration: float | None,
           flush_period: float) -> None:
    deadline = math.inf if duration is None else time.monotonic() + duration
    next_flush = time.monotonic() + flush_period
    while True:
        now = time.monotonic()
        if now >= deadline:
            log.info("recorder: %g s elapsed, stopping", duration)
            return
        try:
            item = inbox.get(timeout=max(0.0, min(next_flush, deadline) - now))
        except queue.Empty:
            item = None
        if item is not None:
            if item[0] == "stop":
                log.info("recorder: stopping on %s", item[1])
                return
            recorder.write_sample(*item)
        if time.monotonic() >= next_flush:
            recorder.sink.flush()
            next_flush = time.monotonic() + flush_period


def _drain(inbox: queue.SimpleQueue, recorder: ZenohRecorder) -> None:
    while True:
        try:
            item = inbox.get_nowait()
        except queue.Empty:
            return
        if item[0] != "stop":
            recorder.write_sample(*item)


# --- reading ----------------------------------------------------------------------------------

# What a file cut short by a SIGKILL raises somewhere in its last record: the end of the
# stream inside a record, a short struct, a chunk that fails its CRC or does not decompress.
_TRUNCATION = (McapError, struct.error, CRCValidationError, EOFError)


def _raw_records(path: Path | str) -> Iterator[Any]:
    """The records of the data section in file order (chunks opened); stops quietly where
    the file was cut, and at the end of the data section: the summary section after it only
    repeats schemas and channels."""
    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except InvalidMagic as exc:
                raise ValueError(f"{path}: not an MCAP file") from exc
            except _TRUNCATION as exc:
                log.info("%s: stops at byte %d (%s): truncated recording", path, f.tell(),
                         type(exc).__name__)
                return
            except Exception as exc:
                # zstandard's errors share no exported base type; anything else is a bug.
                if type(exc).__module__.startswith("zstd"):
                    log.info("%s: last chunk does not decompress: truncated recording", path)
                    return
                raise
            if isinstance(record, DataEnd):
                return
            yield record


def iter_records(path: Path | str, *, with_other: bool = False
                  ) -> Iterator[Record | Header | Attachment | Metadata]:
    """Every message in file order, and with `with_other` the header, attachments and
    metadata too."""
    channels: dict[int, Channel] = {}
    for record in _raw_records(path):
        if isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is not None:
                yield _decode_record(channel, record)
        elif with_other and isinstance(record, (Header, Attachment, Metadata)):
            yield record


def _decode_record(channel: Channel, message: Message) -> Record:
    source = channel.metadata.get("source", SOURCE_PUT)
    try:
        decoded = json.loads(message.data)
    except ValueError:
        decoded = {}
    if not isinstance(decoded, dict):
        decoded = {"value": decoded}
    if source in ZENOH_SOURCES:
        payload = base64.b64decode(decoded.pop(PAYLOAD_FIELD, ""))
    elif source == SOURCE_RUN:
        payload = str(decoded.get(LINE_FIELD, "")).encode()
    else:
        payload = b""
    # A finished recording names channels by stable topics; the key is in the metadata.
    topic = channel.metadata.get("key", channel.topic)
    return Record(source, topic, message.log_time, message.publish_time, payload, decoded)


def read_mcap(path: Path | str, *, sources: Collection[str] = ZENOH_SOURCES
              ) -> Iterator[RecordedMessage]:
    """(topic, log_time_ns, payload, decoded) of every recorded message, in file order (the
    order the recorder received them). Default: the Zenoh samples only; pass
    ``sources=ALL_SOURCES`` for liveliness changes and run-folder rows too. Reads a file
    whose writer was killed (no summary, a cut chunk) up to its last complete chunk."""
    for record in iter_records(path):
        if isinstance(record, Record) and record.source in sources:
            yield RecordedMessage(record.topic, record.log_time_ns, record.payload,
                                  record.decoded)


def message_counts(path: Path | str, *, sources: Collection[str] = ZENOH_SOURCES
                   ) -> dict[str, int]:
    counts: dict[str, int] = {}
    for msg in read_mcap(path, sources=sources):
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
    return counts


# --- the run folder in the recording -------------------------------------------------------------


def _split_lines(text: str) -> tuple[str, list[str], str]:
    """(header line, data lines, unterminated tail), every line with its own terminator, so
    that joining them gives the text back exactly."""
    lines = text.splitlines(keepends=True)
    tail = lines.pop() if lines and not lines[-1].endswith(("\n", "\r")) else ""
    header = lines.pop(0) if lines else ""
    return header, lines, tail


def _row_fields(names: list[str], line: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    try:
        fields = next(csv.reader([line]))
    except (csv.Error, StopIteration):
        return out
    if len(fields) != len(names):
        return out
    for name, text in zip(names, fields):
        try:
            value: Any = int(text) if name in INT_COLUMNS else float(text)
        except ValueError:
            value = None
        out[name] = value if not isinstance(value, float) or math.isfinite(value) else None
    return out


def record_run_folder(run_dir: Path, mcap_path: Path) -> Path:
    """Add the run folder's states.csv/errors.csv rows (``/run/states``, ``/run/errors``),
    config.yaml, summary.json and events.jsonl (attachments) to the recording at `mcap_path`.

    Call it after the recorder has exited. The file is rewritten (a finished MCAP cannot be
    appended to): Zenoh messages are kept, a previous run-folder copy is replaced, and a
    recording cut by a SIGKILL comes out whole. Without a recording it makes one holding the
    run folder only. Row log times follow the wall clock of the sensor messages of the same
    tick, so rows line up with the traffic in a viewer.
    """
    run_dir, mcap_path = Path(run_dir), Path(mcap_path)
    tmp = mcap_path.with_name(mcap_path.name + ".tmp")
    sim_to_wall: dict[int, int] = {}
    with open(tmp, "wb") as stream:
        sink = McapSink(stream, library="fleet.mcap.record (run folder)")
        if mcap_path.exists():
            _copy_recording(mcap_path, sink, sim_to_wall)
        _write_run_folder(run_dir, sink, sim_to_wall)
        sink.finish()
    os.replace(tmp, mcap_path)
    return mcap_path


def _copy_recording(path: Path, sink: McapSink, sim_to_wall: dict[int, int]) -> None:
    for record in iter_records(path, with_other=True):
        if isinstance(record, Attachment):
            if record.name not in RUN_ATTACHMENTS:
                sink.writer.add_attachment(record.create_time, record.log_time, record.name,
                                           record.media_type, record.data)
        elif isinstance(record, Metadata):
            if record.name != RUN_METADATA:
                sink.writer.add_metadata(record.name, record.metadata)
        elif isinstance(record, Record) and record.source not in (SOURCE_RUN, "foxglove"):
            data = dict(record.decoded)
            if record.source in ZENOH_SOURCES:
                data[PAYLOAD_FIELD] = base64.b64encode(record.payload).decode("ascii")
                schema_name = (schema_name_for(_run_id_of(record.topic), record.topic)
                               if record.source == SOURCE_PUT else "fleet.Raw")
                meta = {"run_id": _run_id_of(record.topic), "payload_field": PAYLOAD_FIELD,
                        "payload_encoding": "msgpack"}
                if "/world/sensor/" in record.topic and record.publish_time_ns != \
                        record.log_time_ns:
                    sim_to_wall.setdefault(record.publish_time_ns, record.log_time_ns)
            else:
                schema_name, meta = "fleet.Liveliness", {"run_id": _run_id_of(record.topic)}
            channel = sink.channel(record.source, record.topic, schema_name, meta)
            sink.write(channel, record.log_time_ns, _dumps(data), record.publish_time_ns)


def _run_id_of(key: str) -> str:
    parts = key.split("/")
    return parts[1] if len(parts) > 1 and parts[0] == ROOT else ""


def _write_run_folder(run_dir: Path, sink: McapSink, sim_to_wall: dict[int, int]) -> None:
    # Rows of ticks that no recorded sensor message covers (a resumed run, no recording)
    # keep the spacing of simulated time from the first known pairing, or from 0.
    offset = 0
    if sim_to_wall:
        first = min(sim_to_wall)
        offset = sim_to_wall[first] - first
    files: dict[str, str] = {}
    for topic, name in RUN_CSVS.items():
        path = run_dir / name
        if not path.is_file():
            continue
        text = path.read_bytes().decode("utf-8")
        header, lines, tail = _split_lines(text)
        names = next(csv.reader([header.rstrip("\r\n")])) if header else []
        channel = sink.channel(SOURCE_RUN, topic, ROW_SCHEMAS[topic],
                               {"file": name, "header": header, "tail": tail})
        for line in lines:
            fields = _row_fields(names, line)
            t = fields.get("t")
            sim_ns = int(round(t * 1e9)) if isinstance(t, float) and t >= 0 else 0
            wall_ns = max(0, sim_to_wall.get(sim_ns, offset + sim_ns))
            sink.write(channel, wall_ns, _dumps({**fields, LINE_FIELD: line}), sim_ns)
        files[name] = str(len(lines))
    now = time.time_ns()
    for name, media_type in RUN_ATTACHMENTS.items():
        path = run_dir / name
        if path.is_file():
            stat = path.stat()
            sink.writer.add_attachment(stat.st_mtime_ns, now, name, media_type,
                                       path.read_bytes())
            files[name] = "attachment"
    sink.writer.add_metadata(RUN_METADATA, {"run_dir": str(run_dir), **files})


def csvs_from_mcap(mcap_path: Path | str, out_dir: Path | str) -> list[Path]:
    """Rebuild the run folder (states.csv, errors.csv, config.yaml, summary.json, and
    events.jsonl if recorded) from a recording that `record_run_folder` completed. The
    files are byte-equal to the originals. Returns the paths written."""
    out_dir = Path(out_dir)
    channels: dict[str, dict[str, str]] = {}
    bodies: dict[str, list[str]] = {}
    attachments: dict[str, bytes] = {}
    ids_to_topic: dict[int, str] = {}
    for record in _raw_records(mcap_path):
        if isinstance(record, Channel) and record.metadata.get("source") == SOURCE_RUN:
            channels[record.topic] = dict(record.metadata)
            bodies[record.topic] = []
            ids_to_topic[record.id] = record.topic
        elif isinstance(record, Message) and record.channel_id in ids_to_topic:
            bodies[ids_to_topic[record.channel_id]].append(
                str(json.loads(record.data).get(LINE_FIELD, "")))
        elif isinstance(record, Attachment) and record.name in RUN_ATTACHMENTS:
            attachments[record.name] = record.data
    if not channels and not attachments:
        raise ValueError(f"{mcap_path}: no run folder in this recording "
                         "(record_run_folder was not called at the end of the run)")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for topic, meta in channels.items():
        path = out_dir / meta.get("file", RUN_CSVS.get(topic, topic.strip("/") + ".csv"))
        path.write_bytes((meta.get("header", "") + "".join(bodies[topic])
                          + meta.get("tail", "")).encode("utf-8"))
        written.append(path)
    for name, data in attachments.items():
        path = out_dir / name
        path.write_bytes(data)
        written.append(path)
    return written


def report_from_mcap(mcap_path: Path | str, out_dir: Path | str | None = None
                     ) -> tuple[Path, list[Path]]:
    """`fleet report RUN.mcap`: rebuild the run folder beside the recording (default
    ``RUN.run/``) and draw its figures there. Returns (folder, figures)."""
    from fleet.report import write_figures

    mcap_path = Path(mcap_path)
    folder = Path(out_dir) if out_dir is not None else mcap_path.with_suffix(".run")
    csvs_from_mcap(mcap_path, folder)
    return folder, write_figures(folder)


# --- command line ---------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser, *, zenoh_options: bool = True) -> None:
    """`fleet record`'s options. Pass zenoh_options=False if the caller adds its own
    --mode/--connect/--listen/--zenoh-config (the names `run_from_args` reads)."""
    parser.add_argument("--run-id", required=True, help="the run's key prefix fleet/<run-id>")
    parser.add_argument("--out", type=Path, required=True, help="the MCAP file to write")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop after this many s of wall time (default: at SIGINT/SIGTERM)")
    parser.add_argument("--wait-for", action="append", default=[], metavar="KEY",
                        help="liveliness token to see before recording counts as ready, "
                             "relative to fleet/<run-id>, e.g. alive/world (repeatable)")
    parser.add_argument("--ready-file", type=Path, default=None,
                        help="touch this file once recording (for a launcher without Zenoh)")
    parser.add_argument("--ready-line", action="store_true",
                        help='print {"ready": ...} as one JSON line on stdout once recording')
    if zenoh_options:
        add_zenoh_arguments(parser)


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mode", choices=("peer", "client"), default="peer", help="Zenoh mode")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file")


def session_options_from_args(args: argparse.Namespace) -> SessionOptions:
    return SessionOptions(mode=args.mode or "peer", connect=tuple(args.connect),
                          listen=tuple(args.listen), config_file=args.zenoh_config)


def run_from_args(args: argparse.Namespace) -> int:
    def ready() -> None:
        if args.ready_file is not None:
            args.ready_file.parent.mkdir(parents=True, exist_ok=True)
            args.ready_file.write_text(f"{os.getpid()}\n")
        if args.ready_line:
            print(json.dumps({"ready": recorder_key(args.run_id), "out": str(args.out)}),
                  flush=True)

    return main(args.run_id, session_options_from_args(args), args.out, ready=ready,
                duration=args.duration, wait_for=args.wait_for)


__all__ = ["ALL_SOURCES", "ZENOH_SOURCES", "Record", "RecordedMessage", "add_arguments",
           "csvs_from_mcap", "iter_records", "main", "message_counts", "read_mcap",
           "record_run_folder", "recorder_key", "report_from_mcap", "run_from_args"]
