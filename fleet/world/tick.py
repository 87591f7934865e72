"""The end of one tick, once its answers are in: the commands each robot's wheels hold, the
backend's step, the CAN drivers' frames, the run folder's rows and the ground truth on the
wire, and the progress line for the launcher."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from fleet.runfolder.writer import RunRecorder, TickRows
from fleet.scenario.config import ScenarioConfig
from fleet.scenario.constraints import ellipse_value
from fleet.wire.contract import CanMsg, Command, CommandMsg, newest
from fleet.wire.truth_msg import encode_truth
from fleet.world.answers import Answer
from fleet.world.backend import WorldBackend
from fleet.world.events import EventLog
from fleet.world.truth import truth_message

if TYPE_CHECKING:  # python-can and cantools only in a run with CAN on (sim_world.driven)
    from fleet.world.can_side import CanSide

PROGRESS_EVERY = 50  # ticks between progress lines to the launcher


class HeldCommands:
    """The command each robot's wheels hold: the newest heard (by its `t`), kept until a
    newer one comes, so that a lost or late message leaves the last one applied. Held as
    arrays in column order, as the backend takes them (`WorldBackend.actuate_arrays`)."""

    def __init__(self, robot_ids: tuple[int, ...]) -> None:
        self.robot_ids = robot_ids
        self.index = {r: n for n, r in enumerate(robot_ids)}
        m = len(robot_ids)
        self.tick = np.full(m, -1, dtype=np.int64)
        self.t = np.full(m, -math.inf)
        self.v = np.zeros(m)
        self.w = np.zeros(m)

    def tick_of(self, robot: int) -> int:
        """The tick of the command the robot's next one would replace (issue 15)."""
        return int(self.tick[self.index[robot]])

    def _hold(self, robot: int, command: Command) -> None:
        n = self.index[robot]
        self.tick[n], self.t[n], self.v[n], self.w[n] = command

    def take(self, robot: int, msg: CommandMsg) -> None:
        # Strictly newer: a command of the instant held is a duplicate, or the answer of a
        # robot that died in that tick, after it answered (`stand`).
        fresh = newest(msg.commands)
        if fresh is not None and fresh.t > self.t[self.index[robot]]:
            self._hold(robot, fresh)

    def stand(self, robot: int, tick: int, t: float) -> None:
        """A dead robot's wheels get no more commands: it stands where it died, from its
        tick `tick` on, even if its answer to that tick is still to be applied."""
        self._hold(robot, Command(tick, t, 0.0, 0.0))

    def restore(self, tick: int, t: float, applied: Mapping[int, tuple[float, float]]) -> None:
        """A resumed world: every robot holds what it applied at the last recorded tick."""
        for robot in self.robot_ids:
            self._hold(robot, Command(tick, t, *applied[robot]))


class TickStep:
    """`step(tick, t, pending, frames)` once per tick, in the world's main thread."""

    def __init__(self, config: ScenarioConfig, backend: WorldBackend, held: HeldCommands,
                 recorder: RunRecorder, truth: Any, events: EventLog,
                 can: CanSide | None, tell_launcher: Callable[[dict[str, Any]], None]) -> None:
        self.config, self.backend, self.held = config, backend, held
        self.recorder, self.truth, self.events, self.can = recorder, truth, events, can
        self.tell_launcher = tell_launcher
        self.tick_walls: list[float] = []  # perf_counter at the end of every tick
        self.n_ticks = config.n_ticks  # a property that divides: once, not per tick

    def step(self, tick: int, t: float, pending: Mapping[int, Answer],
             frames: Mapping[int, list[CanMsg]]) -> None:
        """Tick `tick` (at time t) ends: `pending` are the robots' answers to it, `frames`
        the CAN envelopes heard since the last step, in robot order."""
        self.advance(tick, t, pending, frames)()

    def advance(self, tick: int, t: float, pending: Mapping[int, Answer],
                frames: Mapping[int, list[CanMsg]]) -> Callable[[], None]:
        """The part of `step` the next tick's readings depend on: the commands applied and
        the world moved on by dt. Returns the rest (tick `tick`'s rows, its truth message,
        the progress line), which the caller may run once the next readings are out: the
        column then computes while the world records (`fleet.world.lockstep`)."""
        config, backend = self.config, self.backend
        ellipses: dict[int, float] = {}
        sent: dict[int, tuple[float, float]] = {}
        for robot, envelopes in frames.items():
            for envelope in envelopes:
                self.can.deliver(robot, envelope, t)  # type: ignore[union-attr]
        for robot, msg in pending.items():
            self.take_answer(robot, msg, ellipses, sent)
        poses, errors = backend.truth(), backend.formation_errors()  # before the step
        applied = (backend.actuate_arrays(None, None, config.dt) if self.can is not None
                   else backend.actuate_arrays(self.held.v, self.held.w, config.dt))
        if self.can is not None:
            self.can.publish_driver_frames(tick, t + config.dt)
        self.tick_walls.append(time.perf_counter())
        if poses is not None and errors is not None and applied is None:
            raise ValueError(f"{type(backend).__name__} knows the poses but did not say "
                             f"every robot's applied (v, w)")
        # Taken now: what the next tick's start logs belongs to the next tick's message.
        events = self.events.take() if poses is not None and errors is not None else None

        def record() -> None:
            if poses is not None and errors is not None and applied is not None:
                self.record(tick, t, poses, applied, errors, ellipses, sent, events or [])
            else:
                self.recorder.record_commands(t, sent)  # a world without ground truth
                self.progress(tick)
        return record

    def record(self, tick: int, t: float, poses: np.ndarray,
               applied: tuple[np.ndarray, np.ndarray], errors: tuple[np.ndarray, np.ndarray],
               ellipses: Mapping[int, float], sent: Mapping[int, tuple[float, float]],
               events: list[str]) -> None:
        """Tick `tick`'s rows in the run folder and its truth message: the poses at t (N, 3),
        the applied (v, w), the pairs' (x_ij, y_ij), the ellipse value of each command as
        sent, the commands as sent."""
        rows = TickRows.of(poses, applied, errors)  # once, for the CSVs and the truth
        self.recorder.record_tick(t, rows, ellipses, sent)
        # One message per tick for observers (recorder, viewer): poses live only here.
        # Built only while one listens (a put nobody hears is lost anyway): the tick's end
        # is on the column's critical path.
        if self.truth.matching_status.matching:
            self.truth.put(encode_truth(truth_message(self.config, tick, t, rows, sent,
                                                      events)))
        self.progress(tick)

    def progress(self, tick: int) -> None:
        if tick % PROGRESS_EVERY == 0 or tick == self.n_ticks - 1:
            self.tell_launcher({"tick": tick + 1, "ticks": self.n_ticks})

    def take_answer(self, robot: int, msg: Answer, ellipses: dict[int, float],
                    sent: dict[int, tuple[float, float]]) -> None:
        """A robot's answer: its wheels hold its command; its command as sent is recorded."""
        self.hold(robot, msg)
        self.note_sent(robot, msg, ellipses, sent)

    def hold(self, robot: int, msg: Answer) -> None:
        """The part of `take_answer` the step needs: the wheels hold the command (CAN
        frames reach the wheels through their drivers instead)."""
        if not isinstance(msg, CanMsg):
            self.held.take(robot, msg)

    def note_sent(self, robot: int, msg: Answer, ellipses: dict[int, float],
                  sent: dict[int, tuple[float, float]]) -> None:
        """The part of `take_answer` that only the tick's rows need."""
        if msg.sent is not None:
            spec = self.config.robot(robot)
            sent[robot] = msg.sent
            ellipses[robot] = ellipse_value(msg.sent[0], msg.sent[1], spec.a, spec.b)
