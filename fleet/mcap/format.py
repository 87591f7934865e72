"""The fleet's MCAP file format: channels, schemas, JSON views, the writer and the reader.

Layout of a recording:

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
* `fleet.mcap.rebuild` adds the run folder: ``/run/states`` and ``/run/errors`` (one message
  per CSV row, the row's exact text in ``_line``), ``config.yaml``, ``summary.json`` and
  ``events.jsonl`` as attachments (exact bytes) and a ``fleet.run`` metadata record.

The writer is chunked (`CHUNK_SIZE`), so a SIGKILLed writer loses at most its last
unflushed chunk; `read_mcap` reads sequentially and stops quietly at a truncation.
"""

from __future__ import annotations

import base64
import json
import logging
import math
import re
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NamedTuple

import msgpack
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

from fleet.runfolder import layout
from fleet.wire.keys import ROOT

log = logging.getLogger("fleet.mcap")

CHUNK_SIZE = 64 * 1024  # bytes: what a SIGKILL can cost at most, besides a flush period
PAYLOAD_FIELD = "_msgpack"
LINE_FIELD = "_line"

SOURCE_PUT = "put"
SOURCE_DELETE = "delete"
SOURCE_LIVELINESS = "liveliness"
SOURCE_RUN = "run"
ZENOH_SOURCES = (SOURCE_PUT, SOURCE_DELETE)
ALL_SOURCES = (SOURCE_PUT, SOURCE_DELETE, SOURCE_LIVELINESS, SOURCE_RUN)

STATES_TOPIC = "/run/states"
ERRORS_TOPIC = "/run/errors"
RUN_CSVS = {STATES_TOPIC: layout.STATES_FILE, ERRORS_TOPIC: layout.ERRORS_FILE}
RUN_ATTACHMENTS = {layout.CONFIG_FILE: "application/yaml",
                   layout.SUMMARY_FILE: "application/json",
                   layout.EVENTS_FILE: "application/jsonl"}
RUN_METADATA = "fleet.run"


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
    "fleet.Can": _object({"schema": _INT, "tick": _INT, "t": _NUM,
                          "frames": {"type": "array", "items": {"type": "string",
                                                                "contentEncoding": "base64"}},
                          "sent": {"type": "array"}, PAYLOAD_FIELD: _B64}, "fleet.Can"),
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
    (re.compile(r"^robot/[^/]+/can/(tx|rx)$"), "fleet.Can"),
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


def sim_time_ns(view: dict[str, Any]) -> int | None:
    t = view.get("t")
    # Not a bool, although a bool is an int: a broken sender's True is no time.
    if isinstance(t, (int, float)) and type(t) is not bool and math.isfinite(t) \
            and 0 <= t < 1e9:
        return int(round(t * 1e9))
    return None


def dumps(obj: dict[str, Any]) -> bytes:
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


# --- reading ----------------------------------------------------------------------------------

# What a file cut short by a SIGKILL raises somewhere in its last record: the end of the
# stream inside a record, a short struct, a chunk that fails its CRC or does not decompress.
_TRUNCATION = (McapError, struct.error, CRCValidationError, EOFError)


def raw_records(path: Path | str) -> Iterator[Any]:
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
    for record in raw_records(path):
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
    return Record(source, topic, message.log_time, message.publish_time, payload,
                   decoded)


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


def run_id_of(key: str) -> str:
    """The run id of a key ``fleet/<run_id>/...`` ("" for any other key)."""
    parts = key.split("/")
    return parts[1] if len(parts) > 1 and parts[0] == ROOT else ""
