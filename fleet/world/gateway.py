"""A hardware-gateway world: the worked example of swapping `sim_world` for real robots.

It honours the same topic contract as the simulator (it is driven by the same protocol
shell, `fleet.world.shell`), but its readings come from a pluggable `ReadingSource` (a range /
bearing sensor driver on a real robot; a scripted file in tests) and the robots' wheel frames
go to a python-can bus (socketcan on a real robot), with the drivers' frames coming back.
It knows no ground truth, so its run folder has commands.csv but no states/errors.
"""

from __future__ import annotations

import bisect
import csv
import math
import queue
import threading
from abc import ABC, abstractmethod
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import can

from fleet.scenario.config import ScenarioConfig
from fleet.wire.can_codec import CMD_GET_ENCODER_ESTIMATES, CMD_HEARTBEAT, split_id
from fleet.wire.contract import Reading
from fleet.world.backend import WorldBackend, WorldKind


class ReadingSource(ABC):
    """Where the readings of each follower's leader come from."""

    @abstractmethod
    def read(self, robot: int, tick: int, t: float) -> Reading | None:
        """The reading robot `robot` has of its leader at time t, or None."""


class ScriptedReadings(ReadingSource):
    """Readings from a CSV file ``t,robot,l,psi,beta``: each row holds until the next row of
    the same robot (a sensor that reports at its own rate)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        rows: dict[int, list[tuple[float, float, float, float]]] = {}
        with open(self.path, newline="") as f:
            reader = csv.DictReader(f)
            missing = {"t", "robot", "l", "psi", "beta"} - set(reader.fieldnames or [])
            if missing:
                raise ValueError(f"{self.path}: missing column(s) {sorted(missing)}")
            for line, row in enumerate(reader, start=2):
                try:
                    values = tuple(float(row[k]) for k in ("t", "l", "psi", "beta"))
                    robot = int(row["robot"])
                except ValueError as exc:
                    raise ValueError(f"{self.path}:{line}: {exc}") from exc
                if not all(math.isfinite(v) for v in values) or values[1] < 0:
                    raise ValueError(f"{self.path}:{line}: readings must be finite, l >= 0")
                rows.setdefault(robot, []).append(values)  # type: ignore[arg-type]
        self.rows = {r: sorted(v) for r, v in rows.items()}
        self.times = {r: [row[0] for row in v] for r, v in self.rows.items()}

    def read(self, robot: int, tick: int, t: float) -> Reading | None:
        times = self.times.get(robot)
        if not times:
            return None
        n = bisect.bisect_right(times, t + 1e-9) - 1
        if n < 0:
            return None
        _, l_ij, psi, beta = self.rows[robot][n]
        return Reading(tick, t, l_ij, psi, beta)


class _BusInbox(can.Listener):
    def __init__(self) -> None:
        self.frames: queue.SimpleQueue = queue.SimpleQueue()

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.put(msg)


class GatewayWorld(WorldBackend):
    """Readings from a source, wheel frames to and from a python-can bus."""

    def __init__(self, config: ScenarioConfig, source: ReadingSource,
                 bus: can.BusABC | None = None) -> None:
        self.robot_ids = tuple(r.id for r in config.robots)
        self.kind = WorldKind("hardware", can_wheels=config.can.enabled, ground_truth=False)
        self.source = source
        self.bus = bus
        self.node_owner = {node: r.id for r in config.robots for node in r.can_nodes}
        self.from_bus: dict[int, list[can.Message]] = {r: [] for r in self.robot_ids}
        self.sent_to_bus = 0
        self._lock = threading.Lock()
        self._listener = _BusInbox()
        self._notifier = can.Notifier(bus, [self._listener], timeout=0.1) if bus else None

    def sense(self, tick: int, t: float) -> dict[int, Reading | None]:
        readings: dict[int, Reading | None] = {self.robot_ids[0]: None}
        for robot in self.robot_ids[1:]:
            readings[robot] = self.source.read(robot, tick, t)
        return readings

    def actuate(self, commands: Mapping[int, tuple[float, float]], dt: float
                ) -> dict[int, tuple[float, float]]:
        # Without CAN a gateway has no wheels to drive: what it can do is say what it got.
        self.check_commands(commands)
        return dict(commands)

    drivers_answer_at_once = False  # real drives beat on their own cycle

    def deliver_frames(self, robot: int, frames: list[can.Message], now: float
                       ) -> list[str | None]:
        if self.bus is None:
            return ["no_bus"] * len(frames)
        out: list[str | None] = []
        for frame in frames:
            try:
                self.bus.send(frame, timeout=0.1)
                self.sent_to_bus += 1
                out.append(None)
            except can.CanError:
                out.append("bus_error")
        return out

    def driver_frames(self, robot: int, now: float) -> list[can.Message]:
        """Frames the bus carried from this robot's axes since the last call."""
        while True:
            try:
                frame = self._listener.frames.get_nowait()
            except queue.Empty:
                break
            if frame.is_extended_id or frame.is_error_frame:
                continue
            node, cmd = split_id(frame.arbitration_id)
            owner = self.node_owner.get(node)
            if owner is not None and cmd in (CMD_HEARTBEAT, CMD_GET_ENCODER_ESTIMATES):
                self.from_bus[owner].append(frame)
        frames, self.from_bus[robot] = self.from_bus[robot], []
        return frames

    def wheel_report(self) -> dict[int, dict[str, Any]]:
        return {0: {"frames_sent_to_bus": self.sent_to_bus}} if self.bus else {}

    def close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop()
