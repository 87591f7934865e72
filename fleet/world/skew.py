"""The pipelined column (issue 14): in a lockstep run, each robot at its own tick.

In tick k a follower answers with its leader's command of tick k, so a barrier tick resolves
down the column one hop per robot, N hops in series. But robot n's reading of tick k needs
only its own pose and its leader's at k, which depend on nothing after tick k - 1 of the
two. In a world whose robots move independently (`WorldKind.separable`), robot n can then
compute tick k while its leader computes k + 1: in step s robot n is at tick s - n. Each
step is a barrier of its own (every robot taking part answers its own tick), and nobody in
it waits for anybody: the lead a robot needs was sent in the step before. The run is the
same, number for number: each robot's readings, noise draws, link faults and commands are
those of its own ticks, in the same order (the noise of a tick is drawn for all followers
at once, `sim_world.backend`).

Who takes part in a step: robot n if its tick is behind its leader's (that tick's lead is
out) and before the window's end. From equal ticks the column fills, the head first and one
robot more each step, and before the window's end it drains, so that a window begins and
ends with every robot at one tick; the barrier clock (`fleet.world.lockstep`) takes over
there: at a process fault, a readmission, the end of the run. A tick is recorded once the
last robot has left it; until then its rows wait in a ring of N + 2 ticks.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Protocol

import numpy as np

from fleet.scenario.config import ScenarioConfig
from fleet.world.answers import Answer
from fleet.world.backend import Sensed, SkewedWorld, WorldBackend
from fleet.world.events import EventLog
from fleet.world.tick import HeldCommands, TickStep


class SkewedBackend(SkewedWorld, Protocol):
    """A separable world: `WorldBackend`'s ground truth with `SkewedWorld`'s rows."""

    def truth(self) -> np.ndarray | None: ...


class Pipeline:
    """One window of the pipelined column, ticks `start` to `end` (exclusive)."""

    def __init__(self, config: ScenarioConfig, backend: WorldBackend, held: HeldCommands,
                 step: TickStep, events: EventLog, start: int, end: int) -> None:
        if not backend.kind.separable:
            raise ValueError(f"{type(backend).__name__} is not separable: its robots cannot "
                             f"be at different ticks")
        self.config, self.held, self.step, self.events = config, held, step, events
        self.world: SkewedBackend = backend  # type: ignore[assignment]
        self.ids = backend.robot_ids
        self.index = {robot: n for n, robot in enumerate(self.ids)}
        n = len(self.ids)
        self.size = n + 2  # ticks in flight: the head is at most N - 1 ahead of the tail
        self.next = np.full(n, start, dtype=np.int64)  # each robot's open or next tick
        self.begin, self.end, self.recorded = start, end, start
        self.pose = np.zeros((self.size, n, 3))
        self.v = np.zeros((self.size, n))
        self.w = np.zeros((self.size, n))
        self.ex = np.zeros((self.size, n - 1))
        self.ey = np.zeros((self.size, n - 1))
        self.ellipses: list[dict[int, float]] = [{} for _ in range(self.size)]
        self.sent: list[dict[int, tuple[float, float]]] = [{} for _ in range(self.size)]
        self.rows = np.empty(0, dtype=np.int64)  # the robots (column indices) in the step
        self.every = np.arange(n)

    def tick_of(self, robot: int) -> int:
        """The tick robot `robot` is at: the one it is asked, or will be asked next."""
        n = self.index.get(robot)
        return int(self.next.min() if n is None else self.next[n])

    def head_next(self) -> int | None:
        """The head's tick in the next step, known before this one ends: the head takes
        part in every step up to the window's end (None: it has reached it, or is not in
        this step)."""
        rows = self.rows
        if not len(rows) or rows[0] != 0:
            return None
        k = int(self.next[0]) + 1
        return k if k < self.end else None

    def drain(self) -> None:
        """End the window as soon as the column has caught up with its head: no robot
        starts a tick the head has not started yet."""
        self.end = min(self.end, int(self.next.max()))

    def over(self) -> bool:
        """Every robot at the window's end: the barrier clock goes on from there."""
        return self.recorded >= self.end  # `recorded` is the tail's tick: the column's least

    def open(self) -> tuple[dict[int, int], Sensed | None, list[int]]:
        """The next step: each participant's tick (by robot id), and the readings of the
        followers among them (column order, robots `followers`)."""
        ticks_now = self.next.tolist()
        # Python ints, not numpy: a column is short, and this runs once per step.
        rows_list = [n for n, k in enumerate(ticks_now) if k < self.end
                     and (n == 0 or k < ticks_now[n - 1])]
        self.rows = rows = self.every if len(rows_list) == len(ticks_now) \
            else np.array(rows_list, dtype=np.int64)
        expect = {self.ids[n]: ticks_now[n] for n in rows_list}
        followers = rows[1:] if rows_list[:1] == [0] else rows
        if not len(followers):
            return expect, None, []
        ticks = self.next[followers]
        slots = ticks % self.size
        # The leader left tick k already (it is behind its leader): its pose at k is kept.
        leaders = self.pose[slots, followers - 1]
        sensed, (ex, ey) = self.world.sense_rows(followers, ticks, leaders)
        self.ex[slots, followers - 1] = ex
        self.ey[slots, followers - 1] = ey
        return expect, sensed, [self.ids[n] for n in rows_list if n > 0]

    def advance(self, pending: Mapping[int, Answer]) -> Callable[[], None]:
        """The open step ends: the answers taken, each participant moved on by a tick.
        Returns the recording of the ticks every robot has now left (run it once the next
        step's readings are out)."""
        rows, size = self.rows, self.size
        for robot, msg in pending.items():
            self.step.hold(robot, msg)
        every = rows is self.every
        slots = (self.next if every else self.next[rows]) % size
        poses = self.world.truth()
        assert poses is not None  # a separable world knows its poses
        self.pose[slots, rows] = poses if every else poses[rows]
        v, w = self.world.step_rows(rows, self.held.v if every else self.held.v[rows],
                                    self.held.w if every else self.held.w[rows],
                                    self.config.dt)
        if every:
            self.next += 1
        else:
            self.next[rows] += 1
        tail = int(self.next.min())
        done, self.recorded = range(self.recorded, tail), tail
        events: list[list[str]] = []
        if done:
            self.step.tick_walls.extend([time.perf_counter()] * len(done))
            # Taken now, as the barrier's step does: what the next step logs is the next
            # tick's.
            events = [self.events.take(), *([] for _ in done[1:])]

        def record() -> None:
            # What only the rows need waits until the next step's readings are out
            # (`fleet.world.lockstep`: the world's work before them is on the column's path).
            self.v[slots, rows], self.w[slots, rows] = v, w
            for robot, msg in pending.items():
                slot = msg.tick % size
                self.step.note_sent(robot, msg, self.ellipses[slot], self.sent[slot])
            for tick, logged in zip(done, events):
                slot = tick % size
                self.step.record(tick, tick * self.config.dt, self.pose[slot],
                                 (self.v[slot], self.w[slot]), (self.ex[slot], self.ey[slot]),
                                 self.ellipses[slot], self.sent[slot], logged)
                self.ellipses[slot], self.sent[slot] = {}, {}
        return record
