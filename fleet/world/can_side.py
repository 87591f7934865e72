"""The world's CAN side: robots' frames to the backend's motor drivers, the drivers' frames
back to the robots over their faulty links, and every frame in the run's CAN log."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from fleet.faults import build_link
from fleet.node.links import LinkCounters, OutLink
from fleet.node.session import MSGPACK
from fleet.scenario.config import ScenarioConfig
from fleet.wire.can_codec import FrameError, pack_frame, unpack_frame
from fleet.wire.contract import CanMsg, MessageError, decode_can, encode_can
from fleet.wire.keys import Keys, can_rx_link, can_tx_link
from fleet.world.backend import WorldBackend
from fleet.world.can_log import open_can_log
from fleet.world.guard import WorldGuard

DRIVER_POLL_S = 0.05  # s (wall): hardware drivers' frames forwarded while the clock stands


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
                name, stack.enter_context(session.declare_publisher(keys.can_rx(robot),
                                                                    encoding=MSGPACK)),
                counters, build_link(config.faults, name, config.seed))
        self.log = stack.enter_context(open_can_log(
            out_dir, config.can.log, resume, [n for r in config.robots for n in r.can_nodes]))

    def _unpack(self, robot: int, msg: CanMsg, t: float) -> list[Any]:
        """A robot's frames as python-can messages, each in the log; a frame that does not
        unpack is counted as refused (by its reason) and goes no further."""
        frames = []
        for raw in msg.frames:
            try:
                frame = unpack_frame(raw)
            except FrameError as exc:
                self.counters.add(can_tx_link(robot), f"refused_{exc.reason}")
                continue
            frames.append(frame)
            self.log.robot_frame(robot, frame, t)
        return frames

    def deliver(self, robot: int, msg: CanMsg, t: float) -> None:
        """Frames a robot sent, as its motor drivers take them; refusals are counted."""
        link = can_tx_link(robot)
        frames = self._unpack(robot, msg, t)
        for reason in self.backend.deliver_frames(robot, frames, t):
            if reason is not None and reason != "other_node":
                self.counters.add(link, f"refused_{reason}")

    def publish_driver_frames(self, tick: int, t: float) -> None:
        """Heartbeats and encoder estimates due from every robot's drivers."""
        for robot, out in self.rx.items():
            frames = self.backend.driver_frames(robot, t)
            for frame in frames:
                self.log.driver_frame(robot, frame)
            out.send_all(tuple(pack_frame(f) for f in frames), t,
                         lambda due: encode_can(CanMsg(tick, t, due)))
        self.log.flush()

    def wait_serving_drivers(self, wait: Callable[[Callable[[], bool], float], bool],
                             until: Callable[[], bool], timeout: float, tick: int, t: float
                             ) -> bool:
        """`wait(until, timeout)`, forwarding hardware drivers' frames while the clock stands
        (their heartbeats answer the robots' start-up); simulated drivers answer at once."""
        if self.backend.drivers_answer_at_once:
            return wait(until, timeout)
        deadline = time.monotonic() + timeout
        while not wait(until, min(DRIVER_POLL_S, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                return False
            self.publish_driver_frames(tick, t)
        return True

    def lifecycle_message(self, keys: Keys, key: str, payload: bytes, guard: WorldGuard,
                          tick: int, t: float) -> None:
        """A lifecycle message as the inbox hands it over: validated (a bad one is refused
        by the guard and goes no further), then served."""
        try:
            robot = keys.robot_of(key)
            if robot not in self.backend.robot_ids:
                raise MessageError(key, "key", f"robot {robot} is not in this run")
            msg = decode_can(key, payload)
        except MessageError as exc:
            guard.refused("invalid lifecycle frames", exc)
            return
        self.serve_lifecycle(robot, msg, tick, t)

    def serve_lifecycle(self, robot: int, msg: CanMsg, tick: int, t: float) -> None:
        """A robot's drive start-up or shutdown frames, outside the tick clock: its drivers
        take them at ``t`` (the end of the last step, which keeps the log's time monotonic)
        and answer at once, as the clock stands and no cyclic heartbeat would come."""
        frames = self._unpack(robot, msg, t)
        self.counters.add(can_tx_link(robot), "lifecycle", len(frames))
        answer = self.backend.lifecycle_frames(robot, frames, t)
        for frame in answer:
            self.log.driver_frame(robot, frame)
        self.log.flush()
        self.rx[robot].send_unfaulted(encode_can(CanMsg(
            tick, t, tuple(pack_frame(f) for f in answer), lifecycle=True)))
