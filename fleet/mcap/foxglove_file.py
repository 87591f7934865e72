"""Finish a recording for Foxglove: stable topics, one time base, the well-known channels.

`finish_recording` runs once after a run (`fleet run --record`), on the file that
`fleet.mcap.record.record_run_folder` completed, and rewrites it so that

* every raw channel's topic is its key without ``fleet/<run_id>`` (``/world/sensor/2``,
  ``/robot/2/cmd``, ``/alive/robot/2``): a saved layout carries to the next run. The full key
  stays in the channel's ``key`` metadata (`fleet.mcap.record` reads it back from there), the
  run id in the ``fleet.foxglove`` metadata record;
* ``log_time`` is simulated time in lockstep (ns from the run's start: monotonic, one tick
  apart), the wall clock in realtime; ``publish_time`` is the other one. The ``fleet.time``
  metadata record says which;
* beside the raw channels, the well-known ones of `fleet.mcap.foxglove_view` (``/tf``,
  ``/scene``, ``/ellipses``, ``/errors/*``, ``/commands/*``, ``/can/*``, ``/events``), made
  from the recorded ``world/truth`` and CAN messages and the run's events. Their channels'
  ``source`` metadata is ``foxglove``.

Message bytes of the raw channels are copied untouched, so the replay and the run folder
rebuilt from the file are what they were.
"""

from __future__ import annotations

import base64
import json
import logging
import math
import os
from pathlib import Path

import yaml
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from fleet.mcap import foxglove_view as view
from fleet.mcap.format import (
    PAYLOAD_FIELD,
    SOURCE_DELETE,
    SOURCE_LIVELINESS,
    SOURCE_PUT,
    SOURCE_RUN,
    raw_records,
)
from fleet.mcap.rebuild import record_run_folder
from fleet.wire.contract import MessageError, decode_can
from fleet.wire.keys import ROOT
from fleet.wire.truth_msg import decode_truth

log = logging.getLogger("fleet.mcap.foxglove")

SOURCE_FOXGLOVE = "foxglove"
TIME_METADATA = "fleet.time"
FOXGLOVE_METADATA = "fleet.foxglove"
RAW_SOURCES = (SOURCE_PUT, SOURCE_DELETE, SOURCE_LIVELINESS)
SIM_TIME = "simulated time, ns from the run's start (lockstep)"
WALL_TIME = "wall clock, ns since the Unix epoch (realtime)"


def stable_topic(key: str) -> tuple[str, str | None]:
    """(topic, run id) of a key ``fleet/<run>/rest``: ``/rest``; other keys unchanged."""
    parts = key.split("/", 2)
    if len(parts) == 3 and parts[0] == ROOT:
        return "/" + parts[2], parts[1]
    return key, None


def _sim_ns(data: bytes) -> int | None:
    """The simulated time of a raw put's JSON view (its ``t``), if it has one."""
    try:
        t = json.loads(data).get("t")
    except (ValueError, AttributeError):
        return None
    if type(t) in (int, float) and math.isfinite(t) and 0 <= t < 1e9:
        return int(round(t * 1e9))
    return None


def _clock(run_dir: Path, attachments: dict[str, bytes]) -> str:
    text = attachments.get("config.yaml")
    if text is None and (run_dir / "config.yaml").is_file():
        text = (run_dir / "config.yaml").read_bytes()
    try:
        clock = (yaml.safe_load(text) or {}).get("clock") if text else None
    except yaml.YAMLError:
        clock = None
    return "realtime" if clock == "realtime" else "lockstep"


class _Out:
    """The new file: schemas and channels registered once, by content."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.schemas: dict[tuple[str, str, bytes], int] = {}
        self.channels: dict[tuple[str, str], int] = {}
        self.count = 0

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        if key not in self.schemas:
            self.schemas[key] = self.writer.register_schema(name, encoding, data)
        return self.schemas[key]

    def channel(self, topic: str, message_encoding: str, schema_id: int,
                metadata: dict[str, str]) -> int:
        key = (topic, json.dumps(metadata, sort_keys=True))
        if key not in self.channels:
            self.channels[key] = self.writer.register_channel(topic, message_encoding,
                                                              schema_id, metadata)
        return self.channels[key]

    def write(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        self.writer.add_message(channel_id, log_time, data, publish_time, sequence=self.count)
        self.count += 1

    def view(self, msg: view.ViewMessage, publish_time: int) -> None:
        s = msg.schema
        channel = self.channel(msg.topic, s.message_encoding,
                               self.schema(s.name, s.encoding, s.data),
                               {"source": SOURCE_FOXGLOVE})
        self.write(channel, msg.log_time_ns, msg.data, publish_time)


def finish_recording(run_dir: Path | str, mcap_path: Path | str) -> Path:
    """Add the run folder (`record_run_folder`), then rewrite the file for Foxglove."""
    run_dir, mcap_path = Path(run_dir), Path(mcap_path)
    record_run_folder(run_dir, mcap_path)
    attachments = {r.name: r.data for r in raw_records(mcap_path) if isinstance(r, Attachment)}
    lockstep = _clock(run_dir, attachments) == "lockstep"
    events = _events(run_dir, attachments)
    tmp = mcap_path.with_name(mcap_path.name + ".foxglove.tmp")
    with open(tmp, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="fleet.mcap.foxglove_file")
        out = _Out(writer)
        run_id = _copy(mcap_path, out, lockstep, events)
        writer.add_metadata(TIME_METADATA, {
            "log_time": SIM_TIME if lockstep else WALL_TIME,
            "publish_time": WALL_TIME if lockstep else "simulated time, ns from the run's "
                                                        "start (t of the message)",
            "clock": "lockstep" if lockstep else "realtime"})
        writer.add_metadata(FOXGLOVE_METADATA, {
            "run_id": run_id or "", "layout": "docs/foxglove/layout.json",
            "topics": "raw keys without fleet/<run_id>; well-known: /tf /scene /ellipses "
                      "/errors/* /commands/* /can/* /events"})
        writer.finish()
    os.replace(tmp, mcap_path)
    return mcap_path


def _events(run_dir: Path, attachments: dict[str, bytes]) -> list[tuple[float, float, str]]:
    """(t, wall, line) of each event, in t order."""
    data = attachments.get("events.jsonl")
    if data is None and (run_dir / "events.jsonl").is_file():
        data = (run_dir / "events.jsonl").read_bytes()
    out = []
    for line in (data or b"").decode("utf-8", "replace").splitlines():
        try:
            event = json.loads(line)
            out.append((float(event["t"]), float(event.get("wall", 0.0)), line))
        except (ValueError, KeyError, TypeError):
            continue
    return sorted(out, key=lambda e: e[0])


def _copy(path: Path, out: _Out, lockstep: bool, events: list[tuple[float, float, str]]
          ) -> str | None:
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[Channel, int, str]] = {}  # old id -> (channel, new id, source)
    run_id: str | None = None
    sim_now = 0  # the latest simulated time seen: the time of a message that has none
    pending = list(events)

    def flush_events(until_ns: int | None) -> None:
        while pending and (until_ns is None or pending[0][0] * 1e9 <= until_ns):
            t, wall, line = pending.pop(0)
            sim, wall_ns = int(round(t * 1e9)), int(wall * 1e9)
            msg = view.view_event(line, sim if lockstep else wall_ns)
            if msg is not None:
                out.view(msg, wall_ns if lockstep else sim)

    for record in raw_records(path):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            source = record.metadata.get("source", SOURCE_PUT)
            if source == SOURCE_FOXGLOVE:
                continue  # made anew below from the raw messages
            schema = schemas.get(record.schema_id)
            schema_id = 0 if schema is None else out.schema(schema.name, schema.encoding,
                                                            schema.data)
            topic, meta = record.topic, dict(record.metadata)
            if source in RAW_SOURCES:
                topic, rid = stable_topic(record.topic)
                run_id = run_id or rid
                meta.setdefault("key", record.topic)
            channels[record.id] = (record, out.channel(topic, record.message_encoding,
                                                       schema_id, meta), source)
        elif isinstance(record, Message) and record.channel_id in channels:
            channel, new_id, source = channels[record.channel_id]
            wall = record.log_time
            if source == SOURCE_RUN:
                sim = record.publish_time  # a row's t
            else:
                sim_t = _sim_ns(record.data) if source == SOURCE_PUT else None
                if sim_t is not None:
                    sim_now = max(sim_now, sim_t)
                sim = sim_t if sim_t is not None else sim_now
            if source != SOURCE_RUN:
                flush_events(sim)
            if lockstep:
                out.write(new_id, sim, record.data, wall)
            else:
                out.write(new_id, wall, record.data, sim)
            if source == SOURCE_PUT:
                for msg in _derived(channel.metadata.get("key", channel.topic), record.data,
                                    sim if lockstep else wall):
                    out.view(msg, wall if lockstep else sim)
        elif isinstance(record, Attachment):
            out.writer.add_attachment(record.create_time, record.log_time, record.name,
                                      record.media_type, record.data)
        elif isinstance(record, Metadata):
            if record.name not in (TIME_METADATA, FOXGLOVE_METADATA):
                out.writer.add_metadata(record.name, record.metadata)
    flush_events(None)
    return run_id


def _derived(key: str, data: bytes, log_time_ns: int) -> list[view.ViewMessage]:
    """The well-known messages one raw put gives: a tick's truth, a message's CAN frames."""
    rest = stable_topic(key)[0]
    if rest == "/world/truth":
        kind = "truth"
    elif rest.endswith(("/can/tx", "/can/rx")) and rest.startswith("/robot/"):
        kind = "can"
    else:
        return []
    try:
        payload = base64.b64decode(json.loads(data).get(PAYLOAD_FIELD, ""))
        if kind == "truth":
            return view.view_truth(decode_truth(key, payload), log_time_ns)
        msg = decode_can(key, payload)
        robot = int(rest.split("/")[2])
        return list(view.view_can(robot, rest.rsplit("/", 1)[1], msg.t, msg.frames,
                                  log_time_ns))
    except (MessageError, ValueError) as exc:
        log.info("%s: not drawn (%s)", key, exc)
        return []
