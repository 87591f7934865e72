"""The lockstep clock: tick k ends when every robot in the barrier has answered it, bounded
by the scenario's `tick_timeout`; the same seed gives the same run, number for number.

Who ends a tick (issue 14). The barrier completes in Zenoh's callback thread, on the last
answer. When nothing about the next tick needs the main thread, that callback ends the tick
itself: the commands applied, the world stepped, the next readings out, and only then tick
k's rows and truth message, while the column already computes tick k + 1. That is the bare
Zenoh floor's pattern (`bench.floor`): no hand-off to another thread on the column's serial
path, and the recording off it. Otherwise the callback hands the tick to the main thread,
which ends it as before: a process fault due at the next tick (a world kill, a restart to
wait for), a CAN world (its drivers' lifecycle is served by the main thread), a backend
that says it must be stepped from one thread (`WorldKind.any_thread`), the last tick, a
timeout, or a barrier that completed because a robot died (the main thread hears that).

The head's tick opens early. The head reads no sensor, so once it has answered tick k the
callback opens tick k + 1 for it alone, and `Answers` holds its answer until k + 1 opens
for all: the head's lead of k + 1 is at its follower by then, one hop fewer in series per
tick (N + 1 hops become N). Its followers answer each tick with the leads up to that tick
(`robots.logic`), so the run is the same, number for number.

Everything the two threads share is under the world's lock (reentrant): the answers, the
roster, the held commands, the backend, the sensor side's seeded fault streams, the run
folder, and the main thread's handling of its inbox. Each step is the same calls in the
same order in either thread, so the CSVs do not depend on which thread ended a tick.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

from fleet.node.inbox import Inbox
from fleet.scenario.config import ScenarioConfig
from fleet.world.answers import Answer, Answers
from fleet.world.backend import WorldBackend
from fleet.world.process_faults import ProcessFaults
from fleet.world.roster import Roster
from fleet.world.sensing import SensorSide
from fleet.world.summary import WorldStats
from fleet.world.tick import TickStep

if TYPE_CHECKING:  # python-can and cantools only in a run with CAN on (sim_world.driven)
    from fleet.world.can_side import CanSide

log = logging.getLogger("fleet.world")


class WorldNode(Protocol):
    """What the clock uses of the world shell (`fleet.world.shell.WorldNode`)."""

    config: ScenarioConfig
    lock: threading.RLock
    answers: Answers
    faults: ProcessFaults
    roster: Roster
    stats: WorldStats
    backend: WorldBackend
    step: TickStep
    inbox: Inbox
    can: CanSide | None
    first_tick: int
    ticks_done: int

    def wait(self, until: Callable[[], bool], timeout: float) -> bool: ...

    def end_tick(self, pending: dict[int, Answer], t: float) -> None: ...


class LockstepClock:
    """`run()` in the main thread drives the ticks from the node's first to its last."""

    def __init__(self, node: WorldNode, sensors: SensorSide, fault_timeout: float) -> None:
        self.node, self.sensors, self.fault_timeout = node, sensors, fault_timeout
        self.main_owns = False  # the open tick's end was handed to the main thread
        self.finished = False
        self.opened_at = 0.0  # monotonic time the open tick's readings went out
        self.in_callback = node.can is None and node.backend.kind.any_thread
        self.ended_in_callback = 0  # ticks the callback ended
        self.head = node.config.robots[0].id
        self.head_sent = -1  # the last tick whose head message went out ahead of the others'
        self.head_ahead = 0  # ticks opened for the head ahead of the others
        self.failure: Exception | None = None  # raised in the callback, re-raised in main

    # --- the main thread -------------------------------------------------------------------

    def run(self) -> None:
        node = self.node
        if node.first_tick >= node.config.n_ticks:
            return
        node.answers.on_complete, node.answers.on_answer = self._completed, self._answered
        try:
            self._begin(node.first_tick)
            while self._next():
                pass
        finally:
            with node.lock:
                node.answers.on_complete = node.answers.on_answer = None

    def _next(self) -> bool:
        """Wait for the open tick's end; end it here if it is the main thread's. False once
        the last tick has ended."""
        node, timeout = self.node, self.node.config.tick_timeout
        with node.lock:
            if self.finished:
                return False
            k, deadline = node.answers.tick, self.opened_at + timeout

        def ended_or_ours() -> bool:
            return self.finished or node.answers.tick != k or self.main_owns \
                or node.answers.complete()  # complete without a callback: a robot died

        in_time = node.wait(ended_or_ours, max(0.0, deadline - time.monotonic()))
        with node.lock:
            if self.failure is not None:
                raise self.failure
            if self.finished:
                return False
            if node.answers.tick != k:  # the callback ended it and opened the next
                return True
            self.main_owns = True
            if not in_time:
                missing = node.answers.missing()
                for robot in missing:
                    node.stats.bump(node.stats.tick_timeouts, robot)
                log.warning("tick %d: no answer from %s within %g s", k, missing, timeout)
            node.end_tick(node.answers.close(), k * node.config.dt)
            if k + 1 >= node.config.n_ticks:
                self.finished = True
                return False
        self._begin(k + 1)
        return True

    def _begin(self, k: int) -> None:
        """Open tick k and send its readings (the lock not held while a process fault
        waits for a restarted robot: its token and subscription arrive through Zenoh's
        threads, which the lock would hold up)."""
        node, t = self.node, k * self.node.config.dt
        node.answers.open(k)
        node.faults.at(t, self.fault_timeout)
        with node.lock:
            self._publish(k, t)

    def _publish(self, k: int, t: float) -> None:
        node = self.node
        self.main_owns = False
        self.opened_at = time.monotonic()
        self.sensors.publish(node.backend.sense_arrays(k, t), k, t, node.roster.active,
                             head=self.head_sent != k)
        if self.head in (node.answers.pending or ()):
            self._open_head_ahead()  # its answer came while tick k was open for it alone

    # --- Zenoh's callback thread, under the lock -------------------------------------------

    def _answered(self, robot: int) -> None:
        """A robot answered the open tick, and others have yet to."""
        if robot == self.head:
            self._open_head_ahead()

    def _open_head_ahead(self) -> None:
        """The head answered open tick k: open tick k + 1 for it now. Its message carries
        only the tick (the head reads no sensor), and its command is the trajectory's at
        t_{k+1}, so the run is the same, number for number; but the head's lead of k + 1 is
        then at its follower when tick k + 1 opens, which takes one hop off the column's
        serial path. Only where the callback could end tick k itself: no process fault
        falling on k + 1 (a kill of the head included), no CAN, not past the last tick."""
        node = self.node
        k = node.answers.tick
        t_next = (k + 1) * node.config.dt
        if (self.in_callback and not self.main_owns and not self.finished
                and node.answers.running and k + 1 < node.config.n_ticks
                and self.head_sent <= k and self.head in node.roster.active
                and node.faults.quiet_at(t_next)
                and not node.faults.schedule.robot_down(self.head, t_next)):
            node.answers.ahead[self.head] = self.head_sent = k + 1
            self.sensors.publish_head(k + 1, t_next)
            self.head_ahead += 1

    def _completed(self) -> None:
        """The open tick's barrier is complete (the last answer just came in)."""
        node = self.node
        if self.main_owns or self.finished:
            return
        k, dt = node.answers.tick, node.config.dt
        t_next = (k + 1) * dt
        if not (self.in_callback and node.answers.running and k + 1 < node.config.n_ticks
                and node.faults.quiet_at(t_next)):
            self.main_owns = True
            node.inbox.put("barrier")  # wakes the main thread's wait
            return
        try:
            record = node.step.advance(k, k * dt, node.answers.close(),
                                       node.answers.take_frames())
            node.ticks_done = k + 1
            node.answers.open(k + 1)
            node.faults.at(t_next, 0.0)  # quiet: at most a returned robot readmitted
            self._publish(k + 1, t_next)
            self.ended_in_callback += 1
            record()  # tick k's rows and truth, while the column computes tick k + 1
        except Exception as exc:  # the main thread raises it, as if it had stepped
            self.failure, self.main_owns = exc, True
            node.inbox.put("barrier")
