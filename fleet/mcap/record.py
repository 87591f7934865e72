"""`fleet record`: the recorder process. Every Zenoh sample and liveliness change of one run
goes to an MCAP file (`fleet.mcap.format`) as it arrives.

The writer is flushed every `FLUSH_PERIOD_S` of wall time, so a SIGKILLed recorder loses at
most that and its last chunk; a clean stop (SIGINT/SIGTERM) writes the summary and index.

Nothing in the world or the robots waits for the recorder, so it must be linked before the
first tick: either it connects to the world's endpoint with ``wait_for=("alive/world",)``
(ready once it sees the world's token; start the robots after that), or it listens on its own
endpoint and the world and robots also connect to it (ready at once).
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import logging
import math
import os
import queue
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path

import zenoh

from fleet.mcap.format import (
    CHUNK_SIZE,
    PAYLOAD_FIELD,
    SOURCE_DELETE,
    SOURCE_LIVELINESS,
    SOURCE_PUT,
    McapSink,
    dumps,
    json_view,
    schema_name_for,
    sim_time_ns,
)
from fleet.node.inbox import stoppable_session
from fleet.node.session import (
    OBSERVER_CONNECT_S,
    OBSERVER_OPEN_S,
    SessionOptions,
    make_config,
    options_from_args,
    wait_for_endpoints,
)
from fleet.node.stop import install_stop_handlers
from fleet.node.wait import get_until
from fleet.wire.keys import Keys

log = logging.getLogger("fleet.mcap")

FLUSH_PERIOD_S = 0.5  # a quiet run still reaches the disk this often
ALIVE, GONE = "alive", "gone"  # a liveliness token appeared, vanished (inbox items)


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
            self.sink.write(channel, log_time_ns, dumps({"alive": source == ALIVE, "key": key}))
            return
        schema_name = schema_name_for(self.run_id, key) if source == SOURCE_PUT else "fleet.Raw"
        channel = self.sink.channel(source, key, schema_name,
                                    {"run_id": self.run_id, "payload_field": PAYLOAD_FIELD,
                                     "payload_encoding": "msgpack"})
        view = (json_view(schema_name, payload) if source == SOURCE_PUT
                else {PAYLOAD_FIELD: base64.b64encode(payload).decode("ascii")})
        self.sink.write(channel, log_time_ns, dumps(view), sim_time_ns(view))


def recorder_key(run_id: str) -> str:
    """The recorder's liveliness token: a launcher can wait for it."""
    return f"{Keys(run_id).prefix}/alive/recorder"


def recorder_config(options: SessionOptions) -> zenoh.Config:
    """The session config, retrying a connect endpoint every 0.1-0.5 s instead of Zenoh's
    1-4 s: a recorder started before the world must be linked before the world's first tick."""
    conf = wait_for_endpoints(make_config(options), OBSERVER_CONNECT_S)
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
        # SimpleQueue.put is reentrant: safe from a signal handler.
        install_stop_handlers(lambda name: inbox.put(("stop", name, b"", 0)))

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
            with stoppable_session(inbox, recorder_config(options), OBSERVER_OPEN_S) as session:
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
        item = get_until(inbox, deadline)
        # (a stream of samples, each queued before the last is written, ends it on time too)
        if item is None or time.monotonic() > deadline:
            raise TimeoutError(f"recorder: no liveliness token {sorted(wanted - seen)} "
                               f"after {timeout:g} s")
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
        if time.monotonic() >= deadline:
            log.info("recorder: %g s elapsed, stopping", duration)
            return
        item = get_until(inbox, min(next_flush, deadline))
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


# --- command line ---------------------------------------------------------------------------


def run_from_args(args: argparse.Namespace) -> int:
    def ready() -> None:
        if args.ready_file is not None:
            args.ready_file.parent.mkdir(parents=True, exist_ok=True)
            args.ready_file.write_text(f"{os.getpid()}\n")
        if args.ready_line:
            print(json.dumps({"ready": recorder_key(args.run_id), "out": str(args.out)}),
                  flush=True)

    return main(args.run_id, options_from_args(args), args.out, ready=ready,
                duration=args.duration, wait_for=args.wait_for)


__all__ = ["main", "recorder_key", "run_from_args"]
