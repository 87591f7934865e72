"""`fleet view`: serve a run live to Foxglove over its WebSocket protocol (foxglove-sdk).

It subscribes to the run's Zenoh traffic (``world/truth`` once per tick, the CAN frames,
the end of the run) and logs the same channels as a finished recording
(`fleet.mcap.foxglove_view`) on foxglove-sdk's server, on 127.0.0.1. It is an observer
only: nothing in the run waits for it. It converts a tick only while some client is
subscribed (the first tick is converted anyway: its channels exist before the server
starts), and when it falls behind it drops ticks rather than queue them: a slow viewer
never holds the run back. Log times are simulated time (ns from the run's start).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import queue
import socket
import threading
import time
from collections.abc import Callable, Iterable

import foxglove
import zenoh
from foxglove.websocket import ChannelView, Client, ServerListener, WebSocketServer

from fleet.mcap import foxglove_view as view
from fleet.mcap.options import DEFAULT_PORT, HOST
from fleet.node.inbox import stoppable_session
from fleet.node.session import (
    OBSERVER_CONNECT_S,
    OBSERVER_OPEN_S,
    SessionOptions,
    free_loopback_port,
    make_config,
    options_from_args,
    wait_for_endpoints,
)
from fleet.node.stop import install_stop_handlers
from fleet.wire.contract import ControlMsg, MessageError, decode_can, decode_control
from fleet.wire.keys import Keys
from fleet.wire.truth_msg import decode_truth as decode_truth_msg

log = logging.getLogger("fleet.mcap.live")

EXIT_NO_SERVER = 1
MAX_BACKLOG = 256  # queued Zenoh messages beyond which ticks are dropped, not converted


class _Subscribers(ServerListener):
    """How many client subscriptions the server has (its listener callbacks)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.count = 0

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self.count += 1

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self.count = max(0, self.count - 1)


class LiveChannels:
    """Foxglove channels made on first use, in one context (the server's)."""

    def __init__(self, context: foxglove.Context) -> None:
        self.context = context
        self.channels: dict[str, foxglove.Channel] = {}
        self.logged = 0

    def declare(self, messages: Iterable[view.ViewMessage]) -> None:
        for msg in messages:
            if msg.topic not in self.channels:
                s = msg.schema
                self.channels[msg.topic] = foxglove.Channel(
                    msg.topic, schema=foxglove.Schema(name=s.name, encoding=s.encoding,
                                                      data=s.data),
                    message_encoding=s.message_encoding, context=self.context)

    def log(self, messages: list[view.ViewMessage]) -> None:
        self.declare(messages)
        for msg in messages:
            self.channels[msg.topic].log(msg.data, log_time=msg.log_time_ns)
            self.logged += 1

    def close(self) -> None:
        for channel in self.channels.values():
            channel.close()


def convert(keys: Keys, key: str, payload: bytes) -> list[view.ViewMessage]:
    """The well-known messages of one Zenoh sample of the run."""
    if key == keys.truth():
        msg = decode_truth_msg(key, payload)
        ns = int(round(msg.t * 1e9))
        out = view.view_truth(msg, ns)
        for line in msg.events:
            event = view.view_event(line, ns)
            if event is not None:
                out.append(event)
        return out
    if key == keys.control():
        control: ControlMsg = decode_control(key, payload)
        return [view.view_log(f"run ended at tick {control.tick}", 0)]
    msg_can = decode_can(key, payload)
    direction = key.rsplit("/", 1)[1]
    return list(view.view_can(keys.robot_of(key), direction, msg_can.t, msg_can.frames,
                              int(round(msg_can.t * 1e9))))


def _port_free(port: int) -> bool:
    """Whether `port` can be bound on 127.0.0.1 now: the server binds it later (after the
    first tick), so a taken port must fail here, before the run starts."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((HOST, port))
        except OSError:
            return False
    return True


def main(run_id: str, options: SessionOptions, *, port: int = DEFAULT_PORT,
         ready: Callable[[int], None] | None = None, handle_signals: bool = True,
         duration: float | None = None) -> int:
    """Serve run `run_id` on ws://127.0.0.1:`port` until SIGINT/SIGTERM or `duration` s;
    `ready(port)` once the subscriptions are declared.

    The server starts with the first tick, once the channels of a tick exist: a client then
    gets them all in its first advertisement. (A channel made while a client is connected
    is advertised at once, and foxglove-sdk 0.30 can refuse a subscription that answers
    that advertisement immediately: "unknown channel".)"""
    keys = Keys(run_id)
    if port == 0:  # any free port, drawn now: the address `ready` names is the real one
        port = free_loopback_port()
    if not _port_free(port):
        log.error("cannot serve on %s:%d: the port is taken", HOST, port)
        return EXIT_NO_SERVER
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    if handle_signals:
        install_stop_handlers(lambda name: inbox.put(("stop", name, b"")))

    def on_sample(sample: zenoh.Sample) -> None:
        inbox.put(("put", str(sample.key_expr), sample.payload.to_bytes()))

    context = foxglove.Context()
    subscribers = _Subscribers()
    channels = LiveChannels(context)
    server: WebSocketServer | None = None
    dropped = 0
    try:
        with stoppable_session(inbox, wait_for_endpoints(make_config(options), OBSERVER_CONNECT_S),
                               OBSERVER_OPEN_S) as session, contextlib.ExitStack() as stack:
            for expr in (keys.truth(), keys.all_can_tx(), f"{keys.prefix}/robot/*/can/rx",
                         keys.control()):
                stack.enter_context(session.declare_subscriber(expr, on_sample))
            if ready is not None:
                ready(port)
            deadline = None if duration is None else time.monotonic() + duration
            while True:
                timeout = 0.5 if deadline is None else max(0.0, deadline - time.monotonic())
                try:
                    kind, key, payload = inbox.get(timeout=min(timeout, 0.5))
                except queue.Empty:
                    if deadline is not None and time.monotonic() >= deadline:
                        break
                    continue
                if kind == "stop":
                    break
                if key == keys.truth() and server is not None:
                    # The tick's channels are advertised: convert only what someone sees.
                    behind = inbox.qsize() > MAX_BACKLOG
                    dropped += behind
                    if behind or not subscribers.count:
                        continue
                try:
                    messages = convert(keys, key, payload)
                except MessageError as exc:
                    log.warning("not shown: %s", exc)
                    continue
                if server is None and key == keys.truth():
                    channels.declare([*messages, view.view_log("", 0)])
                    try:
                        server = foxglove.start_server(
                            name=f"fleet {run_id}", host=HOST, port=port, context=context,
                            server_listener=subscribers)
                    except RuntimeError as exc:  # foxglove-sdk's FoxgloveError
                        log.error("cannot serve on %s:%d: %s", HOST, port, exc)
                        return EXIT_NO_SERVER
                    log.info("serving run %s on ws://%s:%d", run_id, HOST, server.port)
                channels.log(messages)
    finally:
        channels.close()
        if server is not None:
            server.stop()
    log.info("viewer: %d messages served, %d ticks dropped behind", channels.logged, dropped)
    return 0


# --- command line ---------------------------------------------------------------------------


def run_from_args(args: argparse.Namespace) -> int:
    def ready(port: int) -> None:
        url = f"ws://{HOST}:{port}"
        if args.ready_line:
            print(json.dumps({"ready": url, "port": port}), flush=True)
        else:
            print(f"serving run {args.run_id} on {url} (Foxglove: Open connection > "
                  f"Foxglove WebSocket)", flush=True)

    return main(args.run_id, options_from_args(args), port=args.port, ready=ready,
                duration=args.duration)


def viewer_args(run_id: str, port: int, network: list[str]) -> list[str]:
    """`fleet view`'s arguments for a launcher that starts it beside a run."""
    return ["view", "--run-id", run_id, "--port", str(port), "--ready-line", *network]
