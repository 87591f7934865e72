"""The world process: the protocol shell around any `WorldBackend`.

It publishes every robot's reading each tick, collects the commands, steps the backend and
records the run. Two clocks: `lockstep` (tick k ends when every robot's command for tick k
is in, bounded by a counted timeout; the same seed gives the same run, number for number)
and `realtime` (ticks at the wall-clock period dt; commands apply when they arrive, late or
missing ones are counted).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import queue
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import zenoh

from fleet.config import ScenarioConfig
from fleet.contract import (
    CommandMsg,
    ControlMsg,
    Keys,
    MessageError,
    SensorMsg,
    command_link,
    decode_command,
    decode_stats,
    encode_control,
    encode_sensor,
    sensor_link,
)
from fleet.links import LinkCounters, OutLink, merge_link_counts
from fleet.recorder import RunRecorder
from fleet.world_api import WorldBackend
from fleet.zenoh_conf import SessionOptions, make_config
from robots.control import ellipse_value
from sim_world.kinematics import formation_errors_truth

log = logging.getLogger("fleet.world")

STATS_TIMEOUT_S = 2.0  # how long the world waits for the robots' counters at the end


class RunStopped(Exception):
    """SIGINT/SIGTERM asked the world to stop."""


class RobotLost(Exception):
    """A configured robot's liveliness token vanished mid-run."""


@dataclass
class WorldStats:
    tick_timeouts: dict[int, int] = field(default_factory=dict)
    late_commands: dict[int, int] = field(default_factory=dict)
    missing_commands: dict[int, int] = field(default_factory=dict)
    last_command_tick: dict[int, int] = field(default_factory=dict)
    last_error: dict[int, str] = field(default_factory=dict)


def install_stop_handlers(inbox: queue.SimpleQueue) -> None:
    """SIGINT/SIGTERM put a stop item in the inbox (SimpleQueue.put is signal-safe)."""

    def handler(signum: int, _frame: object) -> None:
        inbox.put(("stop", signal.Signals(signum).name, b""))

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


class WorldNode:
    """One world process's state; `run()` drives it start to end."""

    def __init__(self, config: ScenarioConfig, backend: WorldBackend, keys: Keys,
                 out_dir: Path, progress: TextIO | None) -> None:
        self.config = config
        self.backend = backend
        self.keys = keys
        self.out_dir = out_dir
        self.progress = progress
        self.robot_ids = backend.robot_ids
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.counters = LinkCounters()
        self.stats = WorldStats()
        self.alive: set[int] = set()
        self.matched: set[int] = set()
        self.robot_stats: dict[int, dict[str, dict[str, int]]] = {}
        self.robot_errors: dict[int, str] = {}
        self.events: list[dict[str, Any]] = []
        self.running = False
        self.tick = 0
        self._followers = np.arange(1, len(config.robots))  # indices into the pose array
        self._leaders = self._followers - 1
        self._d = np.array([r.d for r in config.robots[1:]])

    # --- inbox ---------------------------------------------------------------------------

    def _push(self, kind: str) -> Callable[[zenoh.Sample], None]:
        def callback(sample: zenoh.Sample) -> None:
            self.inbox.put((kind, str(sample.key_expr), sample.payload.to_bytes()))
        return callback

    def _on_alive(self, sample: zenoh.Sample) -> None:
        kind = "joined" if sample.kind == zenoh.SampleKind.PUT else "left"
        self.inbox.put((kind, str(sample.key_expr), b""))

    def _match_callback(self, robot: int) -> Callable[[zenoh.MatchingStatus], None]:
        def callback(status: zenoh.MatchingStatus) -> None:
            self.inbox.put(("matched" if status.matching else "unmatched", str(robot), b""))
        return callback

    def _handle(self, item: tuple[str, str, bytes], pending: dict[int, CommandMsg] | None
                ) -> None:
        """Apply one inbox item to the state; commands for the open tick go to `pending`."""
        kind, key, payload = item
        if kind == "stop":
            raise RunStopped(key)
        if kind == "cmd":
            self._handle_command(key, payload, pending)
        elif kind in ("joined", "left"):
            self._handle_liveliness(kind, key)
        elif kind in ("matched", "unmatched"):
            (self.matched.add if kind == "matched" else self.matched.discard)(int(key))
        elif kind == "stats":
            try:
                robot, links, last_error = decode_stats(key, payload)
            except MessageError as exc:
                log.warning("dropped invalid stats: %s", exc)
                return
            self.robot_stats[robot] = links
            self.robot_errors[robot] = last_error

    def _handle_command(self, key: str, payload: bytes, pending: dict[int, CommandMsg] | None
                        ) -> None:
        robot = 0  # a key without a robot id is counted on link cmd/0
        try:
            robot = self.keys.robot_of(key)
            if robot not in self.robot_ids:
                raise MessageError(key, "key", f"robot {robot} is not in this run")
            msg = decode_command(key, payload)
        except MessageError as exc:
            self.counters.add(command_link(robot), "invalid")
            self.stats.last_error[robot] = str(exc)
            log.warning("dropped invalid command: %s", exc)
            return
        link = command_link(robot)
        self.counters.add(link, "received")
        self.stats.last_command_tick[robot] = msg.tick
        if pending is None or msg.tick < self.tick:
            self.counters.add(link, "late")
            self.stats.late_commands[robot] = self.stats.late_commands.get(robot, 0) + 1
        elif msg.tick == self.tick or self.config.clock == "realtime":
            pending[robot] = msg
        else:
            self.counters.add(link, "invalid")
            self.stats.last_error[robot] = f"{key}: command for future tick {msg.tick}"

    def _handle_liveliness(self, kind: str, key: str) -> None:
        try:
            robot = self.keys.robot_of(key)
        except MessageError:
            return
        t = self.tick * self.config.dt
        self.events.append({"t": t, "kind": f"robot_{kind}", "robot": robot,
                            "wall": time.time()})
        log.info("robot %d %s at t=%.3f s", robot, kind, t)
        if kind == "joined":
            self.alive.add(robot)
        else:
            self.alive.discard(robot)
            if self.running and robot in self.robot_ids:
                raise RobotLost(f"robot {robot} left at t={t:.3f} s (tick {self.tick})")

    def _wait(self, until: Callable[[], bool], timeout: float,
              pending: dict[int, CommandMsg] | None = None) -> bool:
        """Handle inbox items until `until()` holds or `timeout` s pass; True if it holds."""
        deadline = time.monotonic() + timeout
        while not until():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            try:
                item = self.inbox.get(timeout=remaining)
            except queue.Empty:
                return until()
            self._handle(item, pending)
        return True

    # --- the run -------------------------------------------------------------------------

    def run(self, session: zenoh.Session, startup_timeout: float) -> dict[str, Any]:
        with contextlib.ExitStack() as stack:
            enter = stack.enter_context
            enter(session.declare_subscriber(self.keys.all_commands(), self._push("cmd")))
            enter(session.declare_subscriber(self.keys.all_stats(), self._push("stats")))
            enter(session.liveliness().declare_subscriber(
                self.keys.alive_robots(), self._on_alive, history=True))
            sensors = {}
            for robot in self.robot_ids:
                pub = enter(session.declare_publisher(self.keys.sensor(robot)))
                enter(pub.declare_matching_listener(self._match_callback(robot)))
                if pub.matching_status.matching:
                    self.matched.add(robot)
                sensors[robot] = OutLink(sensor_link(robot), pub, self.counters)
            control = enter(session.declare_publisher(self.keys.control()))
            enter(session.liveliness().declare_token(self.keys.alive_world()))
            everyone = set(self.robot_ids)
            log.info("waiting for robots %s", sorted(everyone))
            t0 = time.monotonic()
            if not self._wait(lambda: self.alive >= everyone and self.matched >= everyone,
                              startup_timeout):
                raise TimeoutError(
                    f"robots not alive after {startup_timeout:g} s: "
                    f"missing {sorted(everyone - self.alive)}, "
                    f"not subscribed {sorted(everyone - self.matched)}")
            startup = time.monotonic() - t0
            log.info("all robots alive after %.3f s: starting the %s clock", startup,
                     self.config.clock)
            with RunRecorder(self.out_dir, self.config) as recorder:
                self.recorder = recorder
                t_sim = time.monotonic()
                outcome = "completed"
                error: str | None = None
                try:
                    self.running = True
                    if self.config.clock == "lockstep":
                        self._run_lockstep(sensors, recorder)
                    else:
                        self._run_realtime(sensors, recorder)
                except RunStopped as exc:
                    outcome, error = "stopped", f"stopped by {exc}"
                except RobotLost as exc:
                    outcome, error = "robot_lost", str(exc)
                finally:
                    self.running = False
                    sim_wall = time.monotonic() - t_sim
                # Ask the robots for their counters; those still alive answer at once.
                reporting = everyone & self.alive  # those alive now answer at once
                control.put(encode_control(ControlMsg("end", self.tick)))
                with contextlib.suppress(RunStopped, RobotLost):
                    self._wait(lambda: set(self.robot_stats) >= reporting, STATS_TIMEOUT_S)
                summary = self._summary(outcome, error, startup, sim_wall)
                recorder.write_summary(summary)
                self._write_events()
                return summary

    def _run_lockstep(self, sensors: dict[int, OutLink], recorder: RunRecorder) -> None:
        held = {r: (0.0, 0.0) for r in self.robot_ids}
        everyone = set(self.robot_ids)
        pending: dict[int, CommandMsg] = {}
        for k in range(self.config.n_ticks):
            self.tick = k
            t = k * self.config.dt
            self._publish_sensors(sensors, k, t)
            pending.clear()
            if not self._wait(lambda: pending.keys() >= everyone, self.config.tick_timeout,
                              pending):
                for robot in everyone - set(pending):
                    self.stats.tick_timeouts[robot] = self.stats.tick_timeouts.get(robot, 0) + 1
                log.warning("tick %d: no command from %s within %g s", k,
                            sorted(everyone - set(pending)), self.config.tick_timeout)
            self._step(pending, held, t, recorder)

    def _run_realtime(self, sensors: dict[int, OutLink], recorder: RunRecorder) -> None:
        held = {r: (0.0, 0.0) for r in self.robot_ids}
        dt = self.config.dt
        start = time.monotonic()
        pending: dict[int, CommandMsg] = {}
        for k in range(self.config.n_ticks):
            self.tick = k
            t = k * dt
            self._publish_sensors(sensors, k, t)
            # Commands answering tick k arrive during the period; whatever is in by the
            # next tick boundary applies over it.
            self._wait(lambda: False, max(0.0, start + (k + 1) * dt - time.monotonic()),
                       pending)
            for robot in self.robot_ids:
                msg = pending.get(robot)
                if msg is None or msg.tick < k:
                    self.stats.missing_commands[robot] = (
                        self.stats.missing_commands.get(robot, 0) + 1)
            self._step(pending, held, t, recorder)

    def _publish_sensors(self, sensors: dict[int, OutLink], k: int, t: float) -> None:
        readings = self.backend.sense(k, t)
        for robot in self.robot_ids:
            sensors[robot].send(encode_sensor(SensorMsg(k, t, readings.get(robot))))

    def _step(self, pending: dict[int, CommandMsg], held: dict[int, tuple[float, float]],
              t: float, recorder: RunRecorder) -> None:
        ellipses: dict[int, float] = {}
        for robot in self.robot_ids:
            if robot in pending:
                msg = pending[robot]
                held[robot] = (msg.v, msg.w)
                spec = self.config.robot(robot)
                ellipses[robot] = ellipse_value(msg.v, msg.w, spec.a, spec.b)
        poses = self.backend.truth()
        applied = self.backend.actuate(dict(held), self.config.dt)
        if poses is not None:
            errors = formation_errors_truth(poses, self._leaders, self._followers, self._d)
            recorder.record_tick(t, poses, applied, errors,
                                 {r: ellipses.get(r, math.nan) for r in self.robot_ids})
        if self.progress is not None and (self.tick % 50 == 0
                                          or self.tick == self.config.n_ticks - 1):
            self.progress.write(json.dumps({"tick": self.tick + 1,
                                            "ticks": self.config.n_ticks}) + "\n")
            self.progress.flush()

    def _summary(self, outcome: str, error: str | None, startup: float, sim_wall: float
                 ) -> dict[str, Any]:
        robot_sides = [self.robot_stats[r] for r in sorted(self.robot_stats)]
        return {
            "outcome": outcome,
            "error": error,
            "ticks_completed": self.tick + 1 if outcome == "completed" else self.tick,
            "ticks_planned": self.config.n_ticks,
            "wall_time_s": {"startup": round(startup, 4), "simulation": round(sim_wall, 4)},
            "links": merge_link_counts(self.counters.as_dict(), *robot_sides),
            "robots_reporting": sorted(self.robot_stats),
            "world": {
                "saturations": {str(k): v for k, v in self.backend.saturations().items()},
                "tick_timeouts": {str(k): v for k, v in self.stats.tick_timeouts.items()},
                "late_commands": {str(k): v for k, v in self.stats.late_commands.items()},
                "missing_commands": {str(k): v for k, v in self.stats.missing_commands.items()},
                "last_errors": {str(k): v for k, v in self.stats.last_error.items()},
            },
            "robot_errors": {str(k): v for k, v in self.robot_errors.items() if v},
        }

    def _write_events(self) -> None:
        with open(self.out_dir / "events.jsonl", "w") as f:
            for event in self.events:
                f.write(json.dumps(event) + "\n")


def main(config: ScenarioConfig, *, run_id: str, out_dir: Path, options: SessionOptions,
         backend: WorldBackend | None = None, progress: TextIO | None = None,
         startup_timeout: float = 60.0, handle_signals: bool = True) -> dict[str, Any]:
    """Run the world of one scenario to its end; returns the summary written."""
    if backend is None:
        from sim_world.backend import SimWorld
        backend = SimWorld(config)
    node = WorldNode(config, backend, Keys(run_id), Path(out_dir), progress)
    if handle_signals:
        install_stop_handlers(node.inbox)
    try:
        with zenoh.open(make_config(options)) as session:
            return node.run(session, startup_timeout)
    finally:
        backend.close()


def iter_progress(stream: TextIO) -> Iterator[dict[str, int]]:
    """Parse the world's progress lines (one JSON object per line)."""
    for line in stream:
        with contextlib.suppress(ValueError):
            yield json.loads(line)
