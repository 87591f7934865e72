"""The end of one tick, once its answers are in: the commands each robot's wheels hold, the
backend's step, the CAN drivers' frames, the run folder's rows and the ground truth on the
wire, and the progress line for the launcher."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any

from fleet.runfolder.writer import RunRecorder
from fleet.scenario.config import ScenarioConfig
from fleet.scenario.constraints import ellipse_value
from fleet.wire.contract import CanMsg, Command, CommandMsg, newest
from fleet.wire.truth_msg import encode_truth
from fleet.world.answers import Answer
from fleet.world.backend import WorldBackend
from fleet.world.can_side import CanSide
from fleet.world.events import EventLog
from fleet.world.truth import truth_message

PROGRESS_EVERY = 50  # ticks between progress lines to the launcher


class HeldCommands:
    """The command each robot's wheels hold: the newest heard (by its `t`), kept until a
    newer one comes, so that a lost or late message leaves the last one applied."""

    def __init__(self, robot_ids: tuple[int, ...]) -> None:
        self.robot_ids = robot_ids
        self.by_robot = {r: Command(-1, -math.inf, 0.0, 0.0) for r in robot_ids}

    def tick_of(self, robot: int) -> int:
        """The tick of the command the robot's next one would replace (issue 15)."""
        return self.by_robot[robot].tick

    def take(self, robot: int, msg: CommandMsg) -> None:
        fresh = newest(msg.commands)
        if fresh is not None and fresh.t >= self.by_robot[robot].t:
            self.by_robot[robot] = fresh

    def stand(self, robot: int, tick: int, t: float) -> None:
        """A dead robot's wheels get no more commands: it stands where it died."""
        self.by_robot[robot] = Command(tick, t, 0.0, 0.0)

    def restore(self, tick: int, t: float, applied: Mapping[int, tuple[float, float]]) -> None:
        """A resumed world: every robot holds what it applied at the last recorded tick."""
        self.by_robot = {r: Command(tick, t, *applied[r]) for r in self.robot_ids}

    def commands(self) -> dict[int, tuple[float, float]]:
        return {r: (c.v, c.w) for r, c in self.by_robot.items()}


class TickStep:
    """`step(tick, t, pending, frames)` once per tick, in the world's main thread."""

    def __init__(self, config: ScenarioConfig, backend: WorldBackend, held: HeldCommands,
                 recorder: RunRecorder, truth: Any, events: EventLog,
                 can: CanSide | None, tell_launcher: Callable[[dict[str, Any]], None]) -> None:
        self.config, self.backend, self.held = config, backend, held
        self.recorder, self.truth, self.events, self.can = recorder, truth, events, can
        self.tell_launcher = tell_launcher
        self.tick_walls: list[float] = []  # perf_counter at the end of every tick

    def step(self, tick: int, t: float, pending: Mapping[int, Answer],
             frames: Mapping[int, list[CanMsg]]) -> None:
        """Tick `tick` (at time t) ends: `pending` are the robots' answers to it, `frames`
        the CAN envelopes heard since the last step, in robot order."""
        config, backend = self.config, self.backend
        ellipses: dict[int, float] = {}
        sent: dict[int, tuple[float, float]] = {}
        for robot, envelopes in frames.items():
            for envelope in envelopes:
                self.can.deliver(robot, envelope, t)  # type: ignore[union-attr]
        for robot, msg in pending.items():
            if not isinstance(msg, CanMsg):
                self.held.take(robot, msg)
            if msg.sent is not None:
                spec = config.robot(robot)
                sent[robot] = msg.sent
                ellipses[robot] = ellipse_value(msg.sent[0], msg.sent[1], spec.a, spec.b)
        poses, errors = backend.truth(), backend.formation_errors()
        applied = backend.actuate({} if self.can is not None else self.held.commands(),
                                  config.dt)
        if self.can is not None:
            self.can.publish_driver_frames(tick, t + config.dt)
        self.tick_walls.append(time.perf_counter())
        if poses is not None and errors is not None:
            self.recorder.record_tick(t, poses, applied, errors,
                                      {r: ellipses.get(r, math.nan) for r in backend.robot_ids},
                                      sent)
            # One message per tick for observers (recorder, viewer): poses live only here.
            self.truth.put(encode_truth(truth_message(
                config, tick, t, poses, applied, sent, errors, self.events.take())))
        else:
            self.recorder.record_commands(t, sent)  # a world without ground truth
        if tick % PROGRESS_EVERY == 0 or tick == config.n_ticks - 1:
            self.tell_launcher({"tick": tick + 1, "ticks": config.n_ticks})
