"""`fleet can-bridge`: one robot's CAN frames between Zenoh and a python-can bus.

Frames the robot sends on ``robot/<id>/can/tx`` go onto the bus (socketcan on a real robot,
``virtual`` or ``udp_multicast`` in tests); the bus's Heartbeat and Get_Encoder_Estimates
frames from the robot's own axes come back on ``robot/<id>/can/rx``. The robot's code does
not change: only the other end of its key is real hardware.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import time
from typing import Any

import can
import zenoh

from fleet.node.inbox import stoppable_session
from fleet.node.links import LinkCounters
from fleet.node.session import MSGPACK, OBSERVER_OPEN_S, SessionOptions, make_config
from fleet.node.stop import install_stop_handlers
from fleet.scenario.config import ScenarioConfig
from fleet.wire.can_codec import (
    CMD_GET_ENCODER_ESTIMATES,
    CMD_HEARTBEAT,
    FrameError,
    pack_frame,
    split_id,
    unpack_frame,
)
from fleet.wire.contract import CanMsg, MessageError, decode_can, encode_can
from fleet.wire.keys import Keys

log = logging.getLogger("fleet.can_bridge")

DRIVER_TO_HOST = (CMD_HEARTBEAT, CMD_GET_ENCODER_ESTIMATES)


class _BusListener(can.Listener):
    def __init__(self, inbox: queue.SimpleQueue) -> None:
        self.inbox = inbox

    def on_message_received(self, msg: can.Message) -> None:
        self.inbox.put(("bus", "", msg))


class CanBridge:
    """Forwards frames both ways and counts them."""

    def __init__(self, config: ScenarioConfig, robot_id: int, keys: Keys, bus: can.BusABC
                 ) -> None:
        if not 1 <= robot_id <= len(config.robots):
            raise ValueError(f"--id {robot_id}: the scenario has robots 1..{len(config.robots)}")
        self.robot_id = robot_id
        self.nodes = set(config.robot(robot_id).can_nodes)
        self.keys = keys
        self.bus = bus
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.counters = LinkCounters()
        self.tick = 0
        self.t = 0.0

    def _on_tx(self, sample: zenoh.Sample) -> None:
        self.inbox.put(("tx", str(sample.key_expr), sample.payload.to_bytes()))

    def to_bus(self, key: str, payload: bytes) -> None:
        try:
            msg = decode_can(key, payload)
        except MessageError as exc:
            self.counters.add("zenoh->bus", "invalid")
            log.warning("dropped invalid frames: %s", exc)
            return
        self.tick, self.t = msg.tick, msg.t
        for raw in msg.frames:
            try:
                frame = unpack_frame(raw)
            except FrameError as exc:
                self.counters.add("zenoh->bus", f"refused_{exc.reason}")
                continue
            try:
                self.bus.send(frame, timeout=0.1)
                self.counters.add("zenoh->bus", "sent")
            except can.CanError as exc:
                self.counters.add("zenoh->bus", "bus_error")
                log.warning("bus refused a frame: %s", exc)

    def from_bus(self, frame: can.Message, rx: zenoh.Publisher) -> None:
        """Only the robot's own axes' driver-to-host frames reach the robot."""
        if frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            return
        node, cmd = split_id(frame.arbitration_id)
        if node not in self.nodes or cmd not in DRIVER_TO_HOST:
            return
        try:
            packed = pack_frame(frame)
        except ValueError:
            self.counters.add("bus->zenoh", "invalid")
            return
        rx.put(encode_can(CanMsg(self.tick, self.t, (packed,))))
        self.counters.add("bus->zenoh", "sent")

    def run(self, session: zenoh.Session, duration: float | None) -> None:
        deadline = None if duration is None else time.monotonic() + duration
        with contextlib.ExitStack() as stack:
            stack.enter_context(session.declare_subscriber(self.keys.can_tx(self.robot_id),
                                                           self._on_tx))
            rx = stack.enter_context(session.declare_publisher(
                self.keys.can_rx(self.robot_id), encoding=MSGPACK))
            notifier = can.Notifier(self.bus, [_BusListener(self.inbox)], timeout=0.1)
            stack.callback(notifier.stop)
            # After its subscription, as every process here: the token proves the bridge hears.
            stack.enter_context(session.liveliness().declare_token(
                self.keys.alive_bridge(self.robot_id)))
            log.info("bridging robot %d (nodes %s) to %s", self.robot_id, sorted(self.nodes),
                     self.bus.channel_info)
            while deadline is None or time.monotonic() < deadline:
                try:
                    kind, key, item = self.inbox.get(
                        timeout=1.0 if deadline is None else max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    continue
                if kind == "stop":
                    break
                if kind == "tx":
                    self.to_bus(key, item)
                else:
                    self.from_bus(item, rx)
        log.info("bridge counters: %s", self.counters.as_dict())


def main(config: ScenarioConfig, robot_id: int, *, run_id: str, options: SessionOptions,
         interface: str, channel: str, bus_options: dict[str, Any] | None = None,
         duration: float | None = None, handle_signals: bool = True) -> int:
    """Bridge one robot's frames until SIGINT/SIGTERM (or `duration` seconds)."""
    with can.Bus(interface=interface, channel=channel, **(bus_options or {})) as bus:
        bridge = CanBridge(config, robot_id, Keys(run_id), bus)
        if handle_signals:
            install_stop_handlers(lambda name: bridge.inbox.put(("stop", name, None)))
        with stoppable_session(bridge.inbox, make_config(options), OBSERVER_OPEN_S) as session:
            bridge.run(session, duration)
    return 0
