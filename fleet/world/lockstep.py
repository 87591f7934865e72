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

The column pipelined. With a world whose robots move independently (a kinematic one), the
clock runs windows of `fleet.world.skew` steps instead of barrier ticks: robot n at tick
s - n in step s, nobody waiting for anybody within a step. A window opens at a tick where
every robot is in the barrier and lasts up to the next tick that is not quiet (a process
fault, a robot's scheduled kill or restart) or the end of the run; there the column has
drained back to one tick and the barrier clock goes on. A lost robot that is back ends the
window early (the column drains to its head's tick), so that the barrier readmits it.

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
from fleet.world.events import EventLog
from fleet.world.process_faults import ProcessFaults
from fleet.world.roster import Roster
from fleet.world.sensing import SensorSide
from fleet.world.skew import Pipeline
from fleet.world.summary import WorldStats
from fleet.world.tick import HeldCommands, TickStep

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
    held: HeldCommands
    events: EventLog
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
        self.separable = self.in_callback and node.backend.kind.separable
        self.skew: Pipeline | None = None  # the open window of the pipelined column
        self.begin_at: int | None = None  # a window ended here: the main thread opens it
        self.opened = 0  # ticks and steps opened so far: the main thread waits on a change
        self.closed_windows_ticks = 0  # ticks of the windows over so far
        self.pipelined_steps = 0
        schedule = node.faults.schedule
        self.killed = sorted({f.robot_id for f in schedule.robot_faults if f.robot_id is not None})

    @property
    def ticks_pipelined(self) -> int:
        """Ticks recorded in windows of the pipelined column (a drained window ends early;
        a stopped run, in the open window)."""
        skew = self.skew
        return self.closed_windows_ticks + (0 if skew is None else skew.recorded - skew.begin)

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
        """Wait for the open tick's (or step's) end; end it here if it is the main thread's.
        False once the last tick has ended."""
        node, timeout = self.node, self.node.config.tick_timeout
        with node.lock:
            begin, self.begin_at = self.begin_at, None
            if self.finished:
                return False
            opened, deadline = self.opened, self.opened_at + timeout
        if begin is not None:  # a window ended at a tick that is not quiet
            self._begin(begin)
            return True

        def ended_or_ours() -> bool:
            return self.finished or self.opened != opened or self.main_owns \
                or node.answers.complete()  # complete without a callback: a robot died

        in_time = node.wait(ended_or_ours, max(0.0, deadline - time.monotonic()))
        with node.lock:
            if self.failure is not None:
                raise self.failure
            if self.finished:
                return False
            if self.opened != opened or self.begin_at is not None:
                return True  # the callback ended it (and opened the next, or handed it on)
            self.main_owns = True
            k = node.answers.tick
            if not in_time:
                missing = node.answers.missing()
                for robot in missing:
                    node.stats.bump(node.stats.tick_timeouts, robot)
                log.warning("tick %d: no answer from %s within %g s", k, missing, timeout)
            if self.skew is not None:
                self._end_step()
                return not self.finished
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
            self._open(k)

    def _open(self, k: int) -> None:
        """Tick k's process faults are done: open it, or a window of the pipelined column
        from it."""
        end = self._window_end(k)
        if end is None:
            self._publish(k, k * self.node.config.dt)
            return
        node = self.node
        self.skew = Pipeline(node.config, node.backend, node.held, node.step, node.events,
                             k, end)
        node.answers.pipelined = self.skew.tick_of
        self._open_step()

    def _window_could_start(self, k: int) -> bool:
        """Whether tick k may begin a window: a separable world, every robot in the
        barrier, and k quiet."""
        node = self.node
        return (self.separable and not self.finished and k < node.config.n_ticks
                and len(node.roster.active) == len(node.config.robots)
                and not node.roster.lost and self._quiet(k))

    def _quiet(self, k: int) -> bool:
        t = k * self.node.config.dt
        schedule = self.node.faults.schedule
        return self.node.faults.quiet_at(t) and not any(
            schedule.robot_down(robot, t) for robot in self.killed)

    def _window_end(self, k: int) -> int | None:
        """The end of a window opening at tick k (the first tick that is not quiet, or the
        end of the run); None if no window opens there."""
        if self.head_sent == k or not self._window_could_start(k):
            # The head's tick k is out already: it went ahead while a lost robot kept the
            # window shut, and the robot was readmitted at k. Tick k is a barrier tick then
            # (the window opens at k + 1), so the head is not asked for k twice.
            return None
        end, n_ticks = k + 1, self.node.config.n_ticks
        if self.killed or self.node.faults.schedule.world_faults:
            while end < n_ticks and self._quiet(end):
                end += 1
        else:
            end = n_ticks
        return end if end - k >= 2 else None

    def _open_step(self, head_sent: int | None = None) -> None:
        """The next step of the open window goes out (under the lock); `head_sent`: the
        head's message of its tick in it went out already (`_end_step`)."""
        node, skew = self.node, self.skew
        assert skew is not None
        expect, sensed, followers = skew.open()
        assert head_sent is None or expect.get(self.head) == head_sent, (head_sent, expect)
        self.main_owns = False
        self.opened += 1
        self.pipelined_steps += 1
        self.opened_at = time.monotonic()
        node.answers.open_step(expect)
        self.sensors.publish_rows(sensed, followers, expect, node.config.dt,
                                  node.roster.active, head=head_sent is None)

    def _end_step(self) -> None:
        """The open step's answers are in (or its time is up): the column moves on; the next
        step opens, or the window is over and the barrier clock goes on at its end."""
        node, skew = self.node, self.skew
        assert skew is not None
        roster = node.roster
        # A lost robot is back: the window drains, so that the barrier readmits it
        # (ProcessFaults.at).
        draining = any(roster.ready(robot) for robot in roster.lost)
        # The head's message of its next tick carries no reading, so it goes out before the
        # world steps: the head computes while the world does, on the other core, and its
        # answer waits on the lock (held until this step is out) like every other answer.
        # Measured (issue 14): world work before the readings go out costs the step as
        # much time again, after them about a fifth of it.
        head_next = None if draining else skew.head_next()
        if head_next is not None:
            self.sensors.publish_head(head_next, head_next * node.config.dt)
        record = skew.advance(node.answers.close())
        node.ticks_done = skew.recorded
        if draining:
            skew.drain()
        if not skew.over():
            self._open_step(head_next)
            if node.answers.complete():
                # Every robot of this step is out of the barrier (the lost tail, draining
                # for its readmission): no answer will end it, the main thread does.
                node.inbox.put("barrier")
        else:
            self.skew = None
            self.closed_windows_ticks += skew.end - skew.begin
            node.answers.pipelined = None
            node.answers.tick = skew.end
            if skew.end >= node.config.n_ticks:
                self.finished = True
            else:  # not quiet there: the main thread opens it (a fault may wait)
                self.begin_at = skew.end
            self.main_owns = True
            node.inbox.put("barrier")
        record()

    def _publish(self, k: int, t: float) -> None:
        node = self.node
        self.main_owns = False
        self.opened += 1
        self.opened_at = time.monotonic()
        self.sensors.publish(node.backend.sense_arrays(k, t), k, t, node.roster.active,
                             head=self.head_sent != k)
        if self.head in (node.answers.pending or ()):
            self._open_head_ahead()  # its answer came while tick k was open for it alone

    # --- Zenoh's callback thread, under the lock -------------------------------------------

    def _answered(self, robot: int) -> None:
        """A robot answered the open tick, and others have yet to."""
        if robot == self.head and self.skew is None:  # a window's steps open on their own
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
                and not node.faults.schedule.robot_down(self.head, t_next)
                and not self._window_could_start(k + 1)):  # a window sends it itself
            node.answers.ahead[self.head] = self.head_sent = k + 1
            self.sensors.publish_head(k + 1, t_next)
            self.head_ahead += 1

    def _completed(self) -> None:
        """The open tick's barrier is complete (the last answer just came in)."""
        node = self.node
        if self.main_owns or self.finished:
            return
        if self.skew is not None:
            if not node.answers.running:
                self.main_owns = True
                node.inbox.put("barrier")
                return
            try:
                self._end_step()
                self.ended_in_callback += 1
            except Exception as exc:  # the main thread raises it, as if it had stepped
                self.failure, self.main_owns = exc, True
                node.inbox.put("barrier")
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
            self._open(k + 1)
            self.ended_in_callback += 1
            record()  # tick k's rows and truth, while the column computes tick k + 1
        except Exception as exc:  # the main thread raises it, as if it had stepped
            self.failure, self.main_owns = exc, True
            node.inbox.put("barrier")
