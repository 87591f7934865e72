"""One robot's process: subscribes, joins the fleet, serves until the run ends.

The robot depends only on the topic contract (`fleet.wire.contract`, `fleet.wire.keys`): its
leader's reading from ``world/sensor/<id>``, its leader's velocity v_i from the leader's
``robot/<i>/cmd``; it publishes its command once per tick on ``robot/<id>/cmd``, which the
world and its follower both hear (issue 14), each through the faults of its own link
(`cmd/<id>` at the world, `lead/<id>-><id+1>` here at the follower,
`fleet.node.links.InLink`). What it does with each message is `robots.logic.RobotLogic`'s;
this module declares, waits, serves and ends.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable

import zenoh

from fleet.node.inbox import Inbox, Item
from fleet.node.links import OutLink
from fleet.node.session import MSGPACK, SessionOptions, make_config
from fleet.scenario.runtime import ScenarioConfig
from fleet.wire.contract import encode_stats
from fleet.wire.keys import Keys, can_tx_link, command_link
from robots.logic import RobotLogic

log = logging.getLogger("fleet.robot")

WORLD_EXIT_GRACE_S = 10.0  # s of wall time a robot ended by the world waits for it to go


class RobotNode(RobotLogic):
    """The state of one robot process; `run()` serves until the run ends or a signal."""

    def __init__(self, config: ScenarioConfig, robot_id: int, keys: Keys) -> None:
        super().__init__(config, robot_id)
        self.keys = keys
        self.inbox = Inbox()
        self.lock = threading.Lock()  # the state, shared by Zenoh's callback threads
        self.serving = False  # alive: data is handled as it arrives
        self.last_heard = time.monotonic()
        self.session: zenoh.Session | None = None
        if self.use_can:
            from robots.can_side import RobotCanSide

            self.can = RobotCanSide(self)

    # --- inbox ---------------------------------------------------------------------------

    def _on_data(self, kind: str) -> Callable[[zenoh.Sample], None]:
        """Readings, leader velocities and driver frames are handled in Zenoh's callback
        thread, under the lock: each hop down the column costs no thread hand-off. Before
        the robot is alive they wait in the inbox."""
        def callback(sample: zenoh.Sample) -> None:
            item = (kind, str(sample.key_expr), sample.payload.to_bytes())
            with self.lock:
                if not self.serving:
                    self.inbox.queue.put(item)
                    return
                self.last_heard = time.monotonic()
                self._handle(*item)
                if self.done:
                    self.inbox.put("done")
        return callback

    def _on_leader_token(self, sample: zenoh.Sample) -> None:
        kind = "leader_joined" if sample.kind == zenoh.SampleKind.PUT else "leader_left"
        with self.lock:
            if not self.serving:
                self.inbox.put(kind)
                return
            self._handle(kind, str(sample.key_expr), b"")

    def _report_error(self) -> None:
        """Mid-run stats carrying last_error: the world shows it in `fleet status`."""
        if self.session is not None:
            self.session.put(self.keys.stats(self.id),
                             encode_stats(self.id, self.counters.as_dict(), self.last_error),
                             encoding=MSGPACK)

    # --- the run -------------------------------------------------------------------------

    def run(self, session: zenoh.Session, startup_timeout: float) -> None:
        keys = self.keys
        inbox = self.inbox
        with contextlib.ExitStack() as stack:
            enter = stack.enter_context
            enter(session.declare_subscriber(keys.sensor(self.id), self._on_data("sensor")))
            enter(session.declare_subscriber(keys.control(), self._on_data("control")))
            if not self.is_head:
                enter(session.declare_subscriber(keys.leader_velocity(self.leader, self.use_can),
                                                 self._on_data("lead")))
                enter(session.liveliness().declare_subscriber(
                    keys.alive_robot(self.leader), self._on_leader_token))
            wanted = {"cmd"}
            if self.use_can:
                enter(session.declare_subscriber(keys.can_rx(self.id), self._on_data("can_rx")))
            cmd_pub = enter(session.declare_publisher(
                keys.can_tx(self.id) if self.use_can else keys.command(self.id), encoding=MSGPACK))
            self.cmd_pub, self.session = cmd_pub, session
            enter(cmd_pub.declare_matching_listener(inbox.matching("cmd")))
            name = can_tx_link(self.id) if self.use_can else command_link(self.id)
            # The link's faults act at the world (issue 14); this end only counts.
            self.cmd_out = OutLink(name, cmd_pub, self.counters)
            # A match alone proves little (a recorder's `**` matches every key); a process
            # declares its token after its subscriptions, so its token proves them.
            enter(session.liveliness().declare_subscriber(
                keys.alive_world(), inbox.tokens("matched", "unmatched", "world"), history=True))
            wanted.add("world")
            if self.has_follower:
                enter(session.liveliness().declare_subscriber(
                    keys.alive_robot(self.id + 1),
                    inbox.tokens("matched", "unmatched", "follower"), history=True))
                wanted.add("follower")
            early = self.inbox.await_matches(wanted, startup_timeout, f"robot {self.id}")
            if self.can is not None:
                self.can.arm()  # a robot whose drives are not armed does not join
            # Alive only once the world and the follower hear us: nothing sent is lost.
            enter(session.liveliness().declare_token(keys.alive_robot(self.id)))
            log.info("robot %d alive", self.id)
            # Left first: the stop begins (under the lock) before any publisher goes.
            stack.callback(self._halt)
            with self.lock:
                # What came before we serve, in the order it came, before any callback
                # handles what comes next: a reading handled ahead of an earlier one would
                # move the clock past it, and the earlier one would be refused (issue 15's
                # bound of one tick ahead) -- as would every reading after it, forever.
                for item in [*early, *self.inbox.drain()]:
                    self._take(item)
                self.serving = True
                self.last_heard = time.monotonic()
            self._serve()
            if self.can is not None:
                self.can.disarm()
            self.guard.log.close()
            session.put(keys.stats(self.id), encode_stats(
                self.id, self._counters_with_faults(), self.last_error,
                controller_errors=0 if self.is_head else self.controller.errors),
                encoding=MSGPACK)
            if self.ended_by_world:
                self._wait_for_world_to_go()

    def _wait_for_world_to_go(self) -> None:
        """The world exits last: compose's `up --exit-code-from world` stops every container
        when the first one exits, so the world's status is the run's only if it goes first."""
        if not self.inbox.await_item(lambda item: item[:2] == ("unmatched", "world")
                                     or item[0] == "stop", WORLD_EXIT_GRACE_S):
            log.warning("robot %d: the world still there %g s after the end", self.id,
                        WORLD_EXIT_GRACE_S)

    def _serve(self) -> None:
        """The main thread keeps the control plane: signals, the end, and the silence
        watchdog; the data arrives in the callback threads."""
        limit = self.safety.max_reading_age
        while True:
            with self.lock:
                if self.done:
                    return
                now = time.monotonic()
                if self.lockstep.grace_over(now):
                    self._try_lockstep()
                quiet = now - self.last_heard
                if quiet >= limit:
                    self._on_silence()
                    self.last_heard = now
                    quiet = 0.0
                wait = limit - quiet
                grace = self.lockstep.grace_until
                if grace is not None:
                    wait = min(wait, max(0.0, grace - now))
            try:
                item = self.inbox.get(timeout=wait)
            except queue.Empty:
                continue
            with self.lock:
                self._take(item)

    def _take(self, item: Item) -> None:
        """One inbox item, under the lock."""
        if item[0] in ("sensor", "lead", "can_rx", "control", "leader_joined", "leader_left"):
            self.last_heard = time.monotonic()
        self._handle(*item)

    def _halt(self) -> None:
        """No callback publishes once this has run (issue 10: undeclared publisher)."""
        with self.lock:
            self.done = True


def main(config: ScenarioConfig, robot_id: int, *, run_id: str, options: SessionOptions,
         startup_timeout: float = 60.0, handle_signals: bool = True) -> None:
    """Serve one robot until the world ends the run or a signal stops it."""
    node = RobotNode(config, robot_id, Keys(run_id))
    if handle_signals:
        node.inbox.stop_on_signals()
    with node.inbox.session(make_config(options), startup_timeout) as session:
        node.run(session, startup_timeout)
