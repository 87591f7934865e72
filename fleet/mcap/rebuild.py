"""The run folder inside a recording, and back: `record_run_folder` adds a finished run's
folder to its MCAP, and `csvs_from_mcap` gives the folder back byte for byte (what
``fleet report RUN.mcap`` draws from: `fleet.report.report_from_mcap`).
"""

from __future__ import annotations

import base64
import json
import os
import time
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata

from fleet.mcap.format import (
    LINE_FIELD,
    PAYLOAD_FIELD,
    ROW_SCHEMAS,
    RUN_ATTACHMENTS,
    RUN_CSVS,
    RUN_METADATA,
    SOURCE_PUT,
    SOURCE_RUN,
    ZENOH_SOURCES,
    McapSink,
    Record,
    dumps,
    iter_records,
    raw_records,
    run_id_of,
    schema_name_for,
)
from fleet.runfolder.reader import csv_lines, header_names, typed_fields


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
        sink = McapSink(stream, library="fleet.mcap.rebuild (run folder)")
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
        elif isinstance(record, Record) and record.source != SOURCE_RUN:
            data = dict(record.decoded)
            if record.source in ZENOH_SOURCES:
                data[PAYLOAD_FIELD] = base64.b64encode(record.payload).decode("ascii")
                schema_name = (schema_name_for(run_id_of(record.topic), record.topic)
                               if record.source == SOURCE_PUT else "fleet.Raw")
                meta = {"run_id": run_id_of(record.topic), "payload_field": PAYLOAD_FIELD,
                        "payload_encoding": "msgpack"}
                if "/world/sensor/" in record.topic and record.publish_time_ns != \
                        record.log_time_ns:
                    sim_to_wall.setdefault(record.publish_time_ns, record.log_time_ns)
            else:
                schema_name, meta = "fleet.Liveliness", {"run_id": run_id_of(record.topic)}
            channel = sink.channel(record.source, record.topic, schema_name, meta)
            sink.write(channel, record.log_time_ns, dumps(data), record.publish_time_ns)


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
        header, lines, tail = csv_lines(path)
        names = header_names(header) if header else []
        channel = sink.channel(SOURCE_RUN, topic, ROW_SCHEMAS[topic],
                               {"file": name, "header": header, "tail": tail})
        for line in lines:
            fields = typed_fields(names, line)
            t = fields.get("t")
            sim_ns = int(round(t * 1e9)) if isinstance(t, float) and t >= 0 else 0
            wall_ns = max(0, sim_to_wall.get(sim_ns, offset + sim_ns))
            sink.write(channel, wall_ns, dumps({**fields, LINE_FIELD: line}), sim_ns)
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
    for record in raw_records(mcap_path):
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
