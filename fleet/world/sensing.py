"""The world's sensor side: each robot's reading, through its injected sensor faults, out on
its faulty link, one envelope per robot per tick."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

import zenoh

from fleet.faults import SensorFaults, build_link, build_sensor
from fleet.node.inbox import Inbox
from fleet.node.links import LinkCounters, OutLink
from fleet.node.session import MSGPACK
from fleet.scenario.config import ScenarioConfig
from fleet.wire.contract import Reading, SensorMsg, encode_sensor
from fleet.wire.keys import Keys, sensor_link
from fleet.world.backend import Sensed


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
        self.head = robot_ids[0]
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

    def publish(self, sensed: Sensed, k: int, t: float, active: Collection[int],
                head: bool = True) -> None:
        """One message per robot (the head's carries no reading; `head` False: it went out
        already, `publish_head`), made from the rows of the arrays. Faults run on the tick
        clock t: simulated time in lockstep, and in realtime the ticks follow the wall
        clock."""
        # Two envelopes per tick, by whether the robot's leader is in the barrier.
        envelope = {expected: self._envelope(k, t, expected) for expected in (False, True)}
        links = iter(self.links.items())
        next(links)
        if head:
            self.publish_head(k, t)
        present = None if sensed.present is None else sensed.present.tolist()
        for n, ((robot, out), l_ij, psi, beta) in enumerate(zip(
                links, sensed.l.tolist(), sensed.psi.tolist(), sensed.beta.tolist())):
            out.send(self._reading(robot, present is None or present[n], l_ij, psi, beta, k, t),
                     t, envelope[robot - 1 in active])

    def publish_rows(self, sensed: Sensed | None, followers: Sequence[int],
                     ticks: Mapping[int, int], dt: float, active: Collection[int],
                     head: bool = True) -> None:
        """A step of the pipelined column (`fleet.world.skew`): each robot's message of its
        own tick `ticks[robot]`; `sensed` holds the rows of `followers`, in that order
        (`head` False: the head's went out already, `publish_head`)."""
        if head and self.head in ticks:
            self.publish_head(ticks[self.head], ticks[self.head] * dt)
        if sensed is None:
            return
        for robot, l_ij, psi, beta in zip(followers, sensed.l.tolist(), sensed.psi.tolist(),
                                          sensed.beta.tolist()):
            k = ticks[robot]
            t = k * dt
            self.links[robot].send(self._reading(robot, True, l_ij, psi, beta, k, t), t,
                                   self._envelope(k, t, robot - 1 in active))

    def _reading(self, robot: int, present: bool, l_ij: float, psi: float, beta: float,
                 k: int, t: float) -> Reading | None:
        """A follower's reading of tick k through its sensor faults (None: none read)."""
        if not present:
            return None
        faults = self.faults.get(robot)
        if faults is None:
            return Reading(k, t, l_ij, psi, beta)
        got = faults.apply((l_ij, psi, beta), t)
        return None if got is None else Reading(k, t, max(0.0, got[0]), got[1], got[2])

    def publish_head(self, k: int, t: float) -> None:
        """The head's message of tick k: its tick and time only (it reads no sensor, and has
        no leader to expect), so it may go out before the world has stepped to tick k."""
        self.links[self.head].send(None, t, self._envelope(k, t, False))

    @staticmethod
    def _envelope(k: int, t: float, lead_expected: bool
                  ) -> Callable[[tuple[Reading, ...]], bytes]:
        def envelope(due: tuple[Reading, ...]) -> bytes:
            return encode_sensor(SensorMsg(k, t, due, lead_expected))
        return envelope
