"""The world's CAN side: robots' frames to the backend's motor drivers, the drivers' frames
back to the robots over their faulty links, and every frame in the run's CAN log."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import zenoh

from fleet.faults import build_link
from fleet.node.links import LinkCounters, OutLink
from fleet.scenario.config import ScenarioConfig
from fleet.wire.can_codec import FrameError, pack_frame, unpack_frame
from fleet.wire.contract import CanMsg, Keys, can_rx_link, can_tx_link, encode_can
from fleet.world.backend import WorldBackend


class CanLog(contextlib.AbstractContextManager["CanLog"]):
    """Every frame of the run in a standard CAN log (python-can's writers), flushed per
    tick so that a crash leaves a readable file."""

    def __init__(self, path: Path, append: bool) -> None:
        import can

        self.path = path
        self.writer = can.Logger(str(path), append=append)

    def on_message_received(self, frame: Any) -> None:
        self.writer.on_message_received(frame)

    def flush(self) -> None:
        file = getattr(self.writer, "file", None)
        if file is not None and not file.closed:
            file.flush()

    def __exit__(self, *exc: object) -> None:
        self.writer.stop()


def open_can_log(out_dir: Path, kind: str, append: bool) -> CanLog:
    # BLF cannot be appended to; a resumed world writes a second BLF file.
    if kind == "blf":
        name = "can-resumed.blf" if append else "can.blf"
        return CanLog(out_dir / name, False)
    return CanLog(out_dir / "can.log", append)


class CanSide:
    """Declared in the world's session; `deliver` and `publish_driver_frames` run per tick."""

    def __init__(self, config: ScenarioConfig, backend: WorldBackend, keys: Keys,
                 counters: LinkCounters, out_dir: Path, resume: bool,
                 stack: contextlib.ExitStack, session: zenoh.Session) -> None:
        self.backend = backend
        self.counters = counters
        self.rx: dict[int, OutLink] = {}
        for robot in backend.robot_ids:
            name = can_rx_link(robot)
            self.rx[robot] = OutLink(
                name, stack.enter_context(session.declare_publisher(keys.can_rx(robot))),
                counters, build_link(config.faults, name, config.seed))
        self.log = stack.enter_context(open_can_log(out_dir, config.can.log, resume))

    def deliver(self, robot: int, msg: CanMsg, t: float) -> None:
        """Frames a robot sent, as its motor drivers take them; refusals are counted."""
        link = can_tx_link(robot)
        frames = []
        for raw in msg.frames:
            try:
                frame = unpack_frame(raw)
            except FrameError as exc:
                self.counters.add(link, f"refused_{exc.reason}")
                continue
            frame.channel = f"robot{robot}"
            frames.append(frame)
            self.log.on_message_received(frame)
        for reason in self.backend.deliver_frames(robot, frames, t):
            if reason is not None and reason != "other_node":
                self.counters.add(link, f"refused_{reason}")

    def publish_driver_frames(self, tick: int, t: float) -> None:
        """Heartbeats and encoder estimates due from every robot's drivers."""
        for robot, out in self.rx.items():
            frames = self.backend.driver_frames(robot, t)
            for frame in frames:
                frame.channel = f"robot{robot}"
                self.log.on_message_received(frame)
            out.send_all(tuple(pack_frame(f) for f in frames), t,
                         lambda due: encode_can(CanMsg(tick, t, due)))
        self.log.flush()
