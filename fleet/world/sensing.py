"""The world's sensor side: each robot's reading, through its injected sensor faults, out on
its faulty link, one envelope per robot per tick."""

from __future__ import annotations

import contextlib
from collections.abc import Collection, Mapping
from typing import Any

import zenoh

from fleet.faults import SensorFaults, build_link, build_sensor
from fleet.node.inbox import Inbox
from fleet.node.links import LinkCounters, OutLink
from fleet.node.session import MSGPACK
from fleet.scenario.config import ScenarioConfig
from fleet.wire.contract import Keys, Reading, SensorMsg, encode_sensor, sensor_link


class SensorSide:
    """`faults.sensors` act here, on any world's readings (a simulator's or hardware's);
    the simulator's own `noise:` is its sensor model and stays inside it."""

    def __init__(self, config: ScenarioConfig, robot_ids: tuple[int, ...], keys: Keys,
                 counters: LinkCounters, inbox: Inbox, stack: contextlib.ExitStack,
                 session: zenoh.Session) -> None:
        plan = config.faults
        self.faults: dict[int, SensorFaults | None] = {
            r: build_sensor(plan, r, config.seed) for r in robot_ids[1:]}
        self.links: dict[int, OutLink] = {}
        self.matched_at_start: set[int] = set()
        for robot in robot_ids:
            pub = stack.enter_context(session.declare_publisher(keys.sensor(robot),
                                                                encoding=MSGPACK))
            stack.enter_context(pub.declare_matching_listener(inbox.matching(str(robot))))
            status: Any = pub.matching_status  # a MatchingStatus; the stubs say bool
            if status.matching:
                self.matched_at_start.add(robot)
            name = sensor_link(robot)
            self.links[robot] = OutLink(name, pub, counters,
                                        build_link(plan, name, config.seed))

    def publish(self, readings: Mapping[int, Reading | None], k: int, t: float,
                active: Collection[int]) -> None:
        """Faults run on the tick clock t: simulated time in lockstep, and in realtime the
        ticks follow the wall clock."""
        for robot, out in self.links.items():
            reading = self._faulty(robot, readings.get(robot), t)
            lead_expected = robot - 1 in active
            def envelope(due: tuple[Reading, ...], expected: bool = lead_expected) -> bytes:
                return encode_sensor(SensorMsg(k, t, due, expected))

            out.send(reading, t, envelope)

    def _faulty(self, robot: int, reading: Reading | None, t: float) -> Reading | None:
        faults = self.faults.get(robot)
        if faults is None or reading is None:
            return reading
        out = faults.apply((reading.l, reading.psi, reading.beta), t)
        if out is None:
            return None
        return Reading(reading.tick, reading.t, max(0.0, out[0]), out[1], out[2])
