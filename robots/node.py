"""One robot's process: reads its sensor, computes its command, publishes it.

The robot depends only on the topic contract (`fleet.contract`): its leader's reading from
``world/sensor/<id>``, its leader's velocity v_i from ``robot/<i>/lead``; it publishes its
command on ``robot/<id>/cmd`` (to the world) and ``robot/<id>/lead`` (to its follower).

In lockstep the robot answers tick k with its leader's command of tick k (the tick resolves
down the column, head first), which keeps the paper's zero-delay assumption. In realtime it
answers every reading with the latest leader velocity it has.

Safe behaviour: a reading older than `max_reading_age` (wall time) makes the robot command a
stop; a leader velocity older than `max_leader_age` readings is taken as 0 (leader stopped).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from fleet.config import ScenarioConfig
from fleet.contract import (
    CommandMsg,
    Keys,
    MessageError,
    SensorMsg,
    command_link,
    decode_command,
    decode_control,
    decode_sensor,
    encode_command,
    encode_stats,
    lead_link,
    sensor_link,
)
from fleet.links import LinkCounters, OutLink
from fleet.zenoh_conf import SessionOptions, make_config
from robots.control import create_controller, formation_errors
from robots.trajectory import create_trajectory

log = logging.getLogger("fleet.robot")


@dataclass(frozen=True)
class SafetyLimits:
    """What a robot does when data stops (docs/contract.md)."""

    max_reading_age: float = 0.5  # s of wall time without a reading -> command a stop
    max_leader_age: int = 50  # readings answered with a stale leader velocity -> assume 0


class RobotNode:
    """The state of one robot process; `run()` serves until the run ends or a signal."""

    def __init__(self, config: ScenarioConfig, robot_id: int, keys: Keys,
                 safety: SafetyLimits) -> None:
        if not 1 <= robot_id <= len(config.robots):
            raise ValueError(f"--id {robot_id}: the scenario has robots 1..{len(config.robots)}")
        self.config = config
        self.spec = config.robot(robot_id)
        self.id = robot_id
        self.keys = keys
        self.safety = safety
        self.is_head = robot_id == 1
        self.has_follower = robot_id < len(config.robots)
        self.leader = robot_id - 1
        if self.is_head:
            self.trajectory = create_trajectory(self.spec.trajectory or {"kind": "paper"})
        else:
            c = self.spec.controller
            self.controller = create_controller(c.kind, self.spec.a, self.spec.b,
                                                self.spec.d, c.k1, c.k2)  # type: ignore[arg-type]
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.counters = LinkCounters()
        self.sensor_buffer: dict[int, SensorMsg] = {}
        self.leader_buffer: dict[int, CommandMsg] = {}
        self.latest_leader: CommandMsg | None = None
        self.leader_age = 0  # readings answered since the last leader velocity arrived
        self.last_tick = -1
        self.last_error = ""
        self.stopped_for_age = False
        self.done = False

    def _push(self, kind: str) -> Callable[[zenoh.Sample], None]:
        def callback(sample: zenoh.Sample) -> None:
            self.inbox.put((kind, str(sample.key_expr), sample.payload.to_bytes()))
        return callback

    def _on_match(self, name: str) -> Callable[[zenoh.MatchingStatus], None]:
        def callback(status: zenoh.MatchingStatus) -> None:
            self.inbox.put(("matched" if status.matching else "unmatched", name, b""))
        return callback

    # --- computing -----------------------------------------------------------------------

    def command_for(self, reading_msg: SensorMsg, leader_v: float) -> tuple[float, float]:
        """The pure step: a reading (and the leader's v_i) in, (v_j, w_j) out."""
        if self.is_head:
            return self.trajectory(reading_msg.t)
        reading = reading_msg.reading
        if reading is None:
            return 0.0, 0.0  # no sight of the leader: stand still rather than guess
        x_ij, y_ij = formation_errors(reading.l, reading.psi, self.spec.d)  # type: ignore[arg-type]
        v, w = self.controller(x_ij, y_ij, leader_v, reading.beta)
        if not (math.isfinite(v) and math.isfinite(w)):
            self.last_error = f"tick {reading_msg.tick}: non-finite command ({v}, {w}); stopping"
            return 0.0, 0.0
        return v, w

    def _publish(self, tick: int, t: float, v: float, w: float) -> None:
        payload = encode_command(CommandMsg(tick, t, v, w))
        if self.has_follower:
            self.lead_out.send(payload)  # first down the column: the follower waits on it
        self.cmd_out.send(payload)
        self.last_tick = tick

    def _answer(self, msg: SensorMsg, leader: CommandMsg | None) -> None:
        if leader is None:
            leader_v = 0.0
        else:
            leader_v = leader.v
        v, w = self.command_for(msg, leader_v)
        self._publish(msg.tick, msg.t, v, w)

    def _try_lockstep(self, tick: int) -> None:
        msg = self.sensor_buffer.get(tick)
        if msg is None:
            return
        if not self.is_head:
            leader = self.leader_buffer.get(tick)
            if leader is None:
                return
            self._answer(msg, leader)
        else:
            self._answer(msg, None)
        for buffer in (self.sensor_buffer, self.leader_buffer):
            for old in [k for k in buffer if k <= tick]:
                del buffer[old]

    def _answer_realtime(self, msg: SensorMsg) -> None:
        leader = self.latest_leader
        self.leader_age += 1
        if leader is not None and self.leader_age > self.safety.max_leader_age:
            leader = None  # too old: assume the leader stopped
        self._answer(msg, leader)

    # --- inbox ---------------------------------------------------------------------------

    def _handle(self, kind: str, key: str, payload: bytes) -> None:
        if kind == "stop":
            log.info("robot %d: stopping on %s", self.id, key)
            self.done = True
        elif kind == "sensor":
            self._handle_sensor(key, payload)
        elif kind == "lead":
            self._handle_lead(key, payload)
        elif kind == "control":
            try:
                decode_control(key, payload)
            except MessageError as exc:
                log.warning("dropped invalid control: %s", exc)
                return
            log.info("robot %d: the world ended the run", self.id)
            self.done = True

    def _handle_sensor(self, key: str, payload: bytes) -> None:
        link = sensor_link(self.id)
        try:
            msg = decode_sensor(key, payload)
        except MessageError as exc:
            self.counters.add(link, "invalid")
            self.last_error = str(exc)
            log.warning("dropped invalid reading: %s", exc)
            return
        self.counters.add(link, "received")
        if self.stopped_for_age:
            log.info("robot %d: readings are back at tick %d", self.id, msg.tick)
            self.stopped_for_age = False
        if self.config.clock == "lockstep":
            self.sensor_buffer[msg.tick] = msg
            self._try_lockstep(msg.tick)
        else:
            self._answer_realtime(msg)

    def _handle_lead(self, key: str, payload: bytes) -> None:
        link = lead_link(self.leader, self.id)
        try:
            msg = decode_command(key, payload)
        except MessageError as exc:
            self.counters.add(link, "invalid")
            self.last_error = str(exc)
            log.warning("dropped invalid leader velocity: %s", exc)
            return
        self.counters.add(link, "received")
        self.latest_leader = msg
        self.leader_age = 0
        if self.config.clock == "lockstep":
            self.leader_buffer[msg.tick] = msg
            self._try_lockstep(msg.tick)

    def _on_reading_timeout(self) -> None:
        """No reading for max_reading_age: command a stop, once, and say so."""
        if self.last_tick >= 0 and not self.stopped_for_age:
            log.warning("robot %d: no reading for %.3f s: commanding a stop", self.id,
                        self.safety.max_reading_age)
            self._publish(self.last_tick, math.nan if False else 0.0, 0.0, 0.0)
            self.stopped_for_age = True

    # --- the run -------------------------------------------------------------------------

    def run(self, session: zenoh.Session, startup_timeout: float) -> None:
        keys = self.keys
        with contextlib.ExitStack() as stack:
            enter = stack.enter_context
            enter(session.declare_subscriber(keys.sensor(self.id), self._push("sensor")))
            enter(session.declare_subscriber(keys.control(), self._push("control")))
            if not self.is_head:
                enter(session.declare_subscriber(keys.lead(self.leader), self._push("lead")))
            wanted = {"cmd"}
            cmd_pub = enter(session.declare_publisher(keys.command(self.id)))
            enter(cmd_pub.declare_matching_listener(self._on_match("cmd")))
            self.cmd_out = OutLink(command_link(self.id), cmd_pub, self.counters)
            if self.has_follower:
                wanted.add("lead")
                lead_pub = enter(session.declare_publisher(keys.lead(self.id)))
                enter(lead_pub.declare_matching_listener(self._on_match("lead")))
                self.lead_out = OutLink(lead_link(self.id, self.id + 1), lead_pub,
                                        self.counters)
            self._wait_for_subscribers(wanted, startup_timeout)
            # Alive only once the world and the follower hear us: nothing sent is lost.
            enter(session.liveliness().declare_token(keys.alive_robot(self.id)))
            log.info("robot %d alive", self.id)
            while not self.done:
                try:
                    item = self.inbox.get(timeout=self.safety.max_reading_age)
                except queue.Empty:
                    self._on_reading_timeout()
                    continue
                self._handle(*item)
            session.put(keys.stats(self.id),
                        encode_stats(self.id, self.counters.as_dict(), self.last_error))

    def _wait_for_subscribers(self, wanted: set[str], timeout: float) -> None:
        matched: set[str] = set()
        deadline = time.monotonic() + timeout
        early: list[tuple[str, str, bytes]] = []
        while not matched >= wanted:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"robot {self.id}: no subscriber for {sorted(wanted - matched)}"
                                   f" after {timeout:g} s (is the world running?)")
            try:
                kind, name, payload = self.inbox.get(timeout=remaining)
            except queue.Empty:
                continue
            if kind == "matched":
                matched.add(name)
            elif kind == "unmatched":
                matched.discard(name)
            elif kind == "stop":
                raise KeyboardInterrupt
            else:
                early.append((kind, name, payload))
        for item in early:
            self.inbox.put(item)


def install_stop_handlers(inbox: queue.SimpleQueue) -> None:
    def handler(signum: int, _frame: object) -> None:
        inbox.put(("stop", signal.Signals(signum).name, b""))

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def main(config: ScenarioConfig, robot_id: int, *, run_id: str, options: SessionOptions,
         safety: SafetyLimits | None = None, startup_timeout: float = 60.0,
         handle_signals: bool = True) -> None:
    """Serve one robot until the world ends the run or a signal stops it."""
    node = RobotNode(config, robot_id, Keys(run_id), safety or SafetyLimits())
    if handle_signals:
        install_stop_handlers(node.inbox)
    with zenoh.open(make_config(options)) as session:
        node.run(session, startup_timeout)
