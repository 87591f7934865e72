"""The world process: the protocol shell around any `WorldBackend`.

It publishes every robot's reading each tick, collects the commands, steps the backend and
records the run. Two clocks: `lockstep` (tick k ends when every live robot's answer to tick
k is in, bounded by a counted timeout; the same seed gives the same run, number for number)
and `realtime` (ticks at the wall-clock period dt; commands apply when they arrive, late or
missing ones are counted).

Faults act on the data inside the messages (`fleet.node.links.OutLink`), never on the envelope
that ends a tick. Scheduled process faults: a robot kills itself at its tick (the world then
drops it from the barrier and keeps its last pose), the world asks its launcher to restart
it at `restart_at`; the world kills itself at its `kill_at`, and `--resume` continues the
recorded run.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import zenoh

from fleet.faults import SensorFaults, build_link, build_sensor, fault_event
from fleet.node.inbox import Inbox
from fleet.node.links import LinkCounters, OutLink, merge_link_counts
from fleet.node.session import SessionOptions, make_config
from fleet.runfolder.writer import RunRecorder, last_recorded_tick
from fleet.scenario.config import ScenarioConfig
from fleet.wire.can_codec import FrameError, pack_frame, unpack_frame
from fleet.wire.contract import (
    CanMsg,
    Command,
    CommandMsg,
    ControlMsg,
    Keys,
    MessageError,
    Reading,
    SensorMsg,
    can_rx_link,
    can_tx_link,
    command_link,
    decode_can,
    decode_command,
    decode_stats,
    encode_can,
    encode_control,
    encode_sensor,
    newest,
    sensor_link,
)
from fleet.world.backend import WorldBackend
from robots.control import ellipse_value
from sim_world.kinematics import formation_errors_truth

log = logging.getLogger("fleet.world")

STATS_TIMEOUT_S = 2.0  # how long the world waits for the robots' counters at the end
EPS_T = 1e-9  # s: scheduled instants compare on the tick grid, not bit for bit


class RunStopped(Exception):
    """SIGINT/SIGTERM asked the world to stop."""


class RobotLost(Exception):
    """A configured robot's liveliness token vanished mid-run, unscheduled."""


@dataclass
class WorldStats:
    tick_timeouts: dict[int, int] = field(default_factory=dict)
    late_commands: dict[int, int] = field(default_factory=dict)
    missing_commands: dict[int, int] = field(default_factory=dict)
    last_command_tick: dict[int, int] = field(default_factory=dict)
    last_error: dict[int, str] = field(default_factory=dict)

    def bump(self, table: dict[int, int], robot: int) -> None:
        table[robot] = table.get(robot, 0) + 1


class WorldNode:
    """One world process's state; `run()` drives it start to end."""

    def __init__(self, config: ScenarioConfig, backend: WorldBackend, keys: Keys,
                 out_dir: Path, progress: TextIO | None, resume: bool = False) -> None:
        self.config = config
        self.backend = backend
        self.keys = keys
        self.out_dir = out_dir
        self.progress = progress
        self.resume = resume
        self.robot_ids = backend.robot_ids
        self.inbox = Inbox()
        self.counters = LinkCounters()
        self.stats = WorldStats()
        self.alive: set[int] = set()
        self.matched: set[int] = set()
        self.active: set[int] = set(self.robot_ids)  # robots in the lockstep barrier
        self.robot_stats: dict[int, dict[str, dict[str, int]]] = {}
        self.robot_errors: dict[int, str] = {}
        self.running = False
        self.lost: list[str] = []  # unscheduled robot deaths
        self.tick = 0
        self.ticks_done = 0  # ticks stepped, counted from tick 0 (a resumed run included)
        self.first_tick = 0
        self.held = {r: Command(-1, -math.inf, 0.0, 0.0) for r in self.robot_ids}
        self.frames_in: dict[int, list[CanMsg]] = {}  # CAN envelopes for the next step
        # The answers to the open tick (None between ticks), filled by Zenoh's callback
        # thread; `lock` guards them and everything that thread touches.
        self.pending: dict[int, CommandMsg | CanMsg] | None = None
        self.lock = threading.Lock()
        self.tick_walls: list[float] = []  # perf_counter at the end of every tick
        self._followers = slice(1, len(config.robots))  # robot k follows k-1: views
        self._leaders = slice(0, len(config.robots) - 1)
        self._d = np.array([r.d for r in config.robots[1:]])
        plan = config.faults
        self.sensor_faults: dict[int, SensorFaults | None] = {
            r: build_sensor(plan, r, config.seed) for r in self.robot_ids[1:]}
        self.robot_faults = [f for f in plan.processes if f.robot_id is not None]
        self.world_faults = [f for f in plan.processes if f.target == "world"]
        self.restarts_requested: set[tuple[int, float]] = set()
        self._events_file: TextIO | None = None

    # --- inbox ---------------------------------------------------------------------------

    def _on_answer(self, kind: str) -> Callable[[zenoh.Sample], None]:
        """Robots' answers are taken in Zenoh's callback thread, under the lock: the main
        thread is woken once per tick, when the barrier is complete, not once per robot."""
        def callback(sample: zenoh.Sample) -> None:
            with self.lock:
                self._handle_command(kind, str(sample.key_expr), sample.payload.to_bytes(),
                                     self.pending)
                if self.pending is not None and self.pending.keys() >= self.active:
                    self.inbox.put("barrier")
        return callback

    def _handle(self, item: tuple[str, str, bytes]) -> None:
        """Apply one inbox item (control plane: liveliness, stats, signals) to the state."""
        kind, key, payload = item
        if kind == "stop":
            raise RunStopped(key)
        if kind in ("joined", "left"):
            with self.lock:
                self._handle_liveliness(kind, key)
        elif kind in ("matched", "unmatched"):
            self._handle_liveliness(kind, key)
            (self.matched.add if kind == "matched" else self.matched.discard)(int(key))
        elif kind == "stats":
            try:
                robot, links, last_error = decode_stats(key, payload)
            except MessageError as exc:
                log.warning("dropped invalid stats: %s", exc)
                return
            self.robot_stats[robot] = links
            self.robot_errors[robot] = last_error

    def _handle_command(self, kind: str, key: str, payload: bytes,
                        pending: dict[int, CommandMsg | CanMsg] | None) -> None:
        """A robot's answer to a tick: (v, w) commands, or CAN frames for its drivers."""
        robot = 0  # a key without a robot id is counted on link cmd/0
        link_of = can_tx_link if kind == "can" else command_link
        try:
            robot = self.keys.robot_of(key)
            if robot not in self.robot_ids:
                raise MessageError(key, "key", f"robot {robot} is not in this run")
            msg: CommandMsg | CanMsg = (decode_can if kind == "can" else decode_command)(
                key, payload)
        except MessageError as exc:
            self.counters.add(link_of(robot), "invalid")
            self.stats.last_error[robot] = str(exc)
            log.warning("dropped invalid command: %s", exc)
            return
        link = link_of(robot)
        self.counters.add(link, "received",
                          len(msg.frames if isinstance(msg, CanMsg) else msg.commands))
        self.stats.last_command_tick[robot] = msg.tick
        if isinstance(msg, CanMsg) and msg.tick <= self.tick and self.running:
            # A bus has no ticks: every frame reaches the drivers, even a late one.
            self.frames_in.setdefault(robot, []).append(msg)
        if pending is None or msg.tick < self.tick:
            self.counters.add(link, "late")
            self.stats.bump(self.stats.late_commands, robot)
        elif msg.tick == self.tick or self.config.clock == "realtime":
            pending[robot] = msg
        else:
            self.counters.add(link, "invalid")
            self.stats.last_error[robot] = f"{key}: answer to future tick {msg.tick}"

    def _handle_liveliness(self, kind: str, key: str) -> None:
        try:
            robot = self.keys.robot_of(key)
        except MessageError:
            return
        t = self.tick * self.config.dt
        self.event(t, f"robot_{kind}", f"robot:{robot}")
        log.info("robot %d %s at t=%.3f s", robot, kind, t)
        if kind == "joined":
            self.alive.add(robot)
            return
        self.alive.discard(robot)
        self.matched.discard(robot)
        if not self.running or robot not in self.robot_ids:
            return
        scheduled = any(f.robot_id == robot and f.kill_at - EPS_T <= t < f.down_until
                        for f in self.robot_faults)
        self.active.discard(robot)
        # A dead robot's wheels get no more commands: it stands where it died.
        self.held[robot] = Command(self.tick, t, 0.0, 0.0)
        self.event(t, "robot_killed" if scheduled else "robot_lost", f"robot:{robot}")
        if not scheduled:
            # The run goes on without it, as a real column would, and ends in error.
            self.lost.append(f"robot {robot} left at t={t:.3f} s (tick {self.tick})")
            log.error("robot %d lost at t=%.3f s: going on without it", robot, t)

    def _holds(self, until: Callable[[], bool]) -> bool:
        with self.lock:
            return until()

    def _wait(self, until: Callable[[], bool], timeout: float) -> bool:
        """Handle inbox items until `until()` holds or `timeout` s pass; True if it holds."""
        deadline = time.monotonic() + timeout
        while not self._holds(until):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            try:
                item = self.inbox.get(timeout=remaining)
            except queue.Empty:
                return self._holds(until)
            self._handle(item)
        return True

    def _open_tick(self, k: int) -> None:
        with self.lock:
            self.tick = k
            self.pending = {}

    def _close_tick(self) -> dict[int, CommandMsg | CanMsg]:
        """The answers of the tick; what arrives from now on is late."""
        with self.lock:
            pending, self.pending = self.pending or {}, None
            return pending

    # --- events and the launcher -----------------------------------------------------------

    def event(self, t: float, kind: str, target: str, **params: Any) -> None:
        """Append one event to events.jsonl at once: it must survive a crash."""
        if self._events_file is None:
            return
        record = fault_event(round(t, 9), kind, target, **params)
        record["wall"] = round(time.time(), 6)
        self._events_file.write(json.dumps(record) + "\n")
        self._events_file.flush()

    def status(self) -> dict[str, Any]:
        """A snapshot for `fleet status` (read from Zenoh's thread: copies only)."""
        links = self.counters.as_dict()
        robots = {}
        for robot in self.robot_ids:
            mine = {name: counts for name, counts in links.items()
                    if name.split("/")[1].split("->")[-1] == str(robot)}
            robots[str(robot)] = {
                "alive": robot in self.alive, "in_barrier": robot in self.active,
                "last_command_tick": self.stats.last_command_tick.get(robot),
                "last_error": self.stats.last_error.get(robot, ""), "links": mine}
        return {"run_id": self.keys.run_id, "clock": self.config.clock, "tick": self.tick,
                "t": round(self.tick * self.config.dt, 9), "ticks": self.config.n_ticks,
                "running": self.running, "robots": robots}

    def _on_status_query(self, query: zenoh.Query) -> None:
        try:
            payload = json.dumps(self.status())
        except RuntimeError:  # a dict changed size under us: the next query gets it
            payload = json.dumps({"run_id": self.keys.run_id, "busy": True})
        query.reply(self.keys.status(), payload)

    def _tell_launcher(self, message: dict[str, Any]) -> None:
        if self.progress is not None:
            self.progress.write(json.dumps(message) + "\n")
            self.progress.flush()

    def _record_planned_faults(self) -> None:
        plan = self.config.faults
        for pattern, spec in plan.links:
            params = {k: v for k, v in spec.as_dict().items()
                      if v not in (0, 0.0, (), None)}
            self.event(0.0, "link_faults", pattern, **params)
            for t_start, t_end in spec.partitions:
                self.event(t_start, "partition", pattern, t_end=t_end)
        for robot, spec in plan.sensors:
            params = {k: v for k, v in spec.as_dict().items()
                      if v not in (0, 0.0, (), None, (0.0, 0.0, 0.0))}
            self.event(0.0, "sensor_faults", f"robot:{robot}", **params)
        for fault in plan.processes:
            self.event(fault.kill_at, "process_fault", fault.target,
                       kill_at=fault.kill_at, restart_at=fault.restart_at)

    # --- the run -------------------------------------------------------------------------

    def run(self, session: zenoh.Session, startup_timeout: float) -> dict[str, Any]:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with contextlib.ExitStack() as stack:
            enter = stack.enter_context
            self._events_file = enter(open(self.out_dir / "events.jsonl",
                                           "a" if self.resume else "w"))
            enter(session.declare_subscriber(self.keys.all_commands(), self._on_answer("cmd")))
            self.can_rx: dict[int, OutLink] = {}
            if self.config.can.enabled:
                enter(session.declare_subscriber(self.keys.all_can_tx(), self._on_answer("can")))
                for robot in self.robot_ids:
                    name = can_rx_link(robot)
                    self.can_rx[robot] = OutLink(
                        name, enter(session.declare_publisher(self.keys.can_rx(robot))),
                        self.counters, build_link(self.config.faults, name, self.config.seed))
                self.can_log = enter(_open_can_log(self.out_dir, self.config.can.log,
                                                   self.resume))
            enter(session.declare_subscriber(self.keys.all_stats(), self.inbox.samples("stats")))
            enter(session.liveliness().declare_subscriber(
                self.keys.alive_robots(), self.inbox.tokens("joined", "left"), history=True))
            sensors = {}
            for robot in self.robot_ids:
                pub = enter(session.declare_publisher(self.keys.sensor(robot)))
                enter(pub.declare_matching_listener(self.inbox.matching(str(robot))))
                if pub.matching_status.matching:
                    self.matched.add(robot)
                name = sensor_link(robot)
                sensors[robot] = OutLink(name, pub, self.counters,
                                         build_link(self.config.faults, name, self.config.seed))
            control = enter(session.declare_publisher(self.keys.control()))
            enter(session.declare_queryable(self.keys.status(), self._on_status_query))
            enter(session.liveliness().declare_token(self.keys.alive_world()))
            recorder = enter(RunRecorder(self.out_dir, self.config, append=self.resume))
            self.recorder = recorder
            if self.resume:
                self._resume_from(recorder)
            else:
                self._record_planned_faults()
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
            log.info("all robots alive after %.3f s: starting the %s clock at tick %d", startup,
                     self.config.clock, self.first_tick)
            t_sim = time.monotonic()
            outcome, error = "completed", None
            try:
                self.running = True
                if self.config.clock == "lockstep":
                    self._run_lockstep(sensors, recorder, startup_timeout)
                else:
                    self._run_realtime(sensors, recorder)
            except RunStopped as exc:
                outcome, error = "stopped", f"stopped by {exc}"
            except RobotLost as exc:
                outcome, error = "robot_lost", str(exc)
            finally:
                if self.lost and outcome == "completed":
                    outcome, error = "robot_lost", "; ".join(self.lost)
                self.running = False
                sim_wall = time.monotonic() - t_sim
            reporting = everyone & self.alive  # those alive now answer at once
            control.put(encode_control(ControlMsg("end", self.tick)))
            with contextlib.suppress(RunStopped, RobotLost):
                self._wait(lambda: set(self.robot_stats) >= reporting, STATS_TIMEOUT_S)
            summary = self._summary(outcome, error, startup, sim_wall, sensors)
            recorder.write_summary(summary)
            return summary

    def _resume_from(self, recorder: RunRecorder) -> None:
        """Continue a recorded run: the next tick's poses from the last recorded ones."""
        last = last_recorded_tick(self.out_dir, self.config)
        if last is None:
            return
        k, poses, applied = last
        self.backend.restore(poses)
        self.backend.actuate({r: applied[r] for r in self.robot_ids}, self.config.dt)
        self.held = {r: Command(k, k * self.config.dt, *applied[r]) for r in self.robot_ids}
        self.first_tick = k + 1
        self.tick = k + 1
        self.ticks_done = k + 1
        self.event(self.first_tick * self.config.dt, "world_resumed", "world",
                   tick=self.first_tick)

    def _process_faults_at(self, t: float, startup_timeout: float) -> None:
        """Scheduled world kill and robot restarts that fall on this tick."""
        for fault in self.world_faults:
            if fault.kill_at - EPS_T <= t < fault.kill_at + self.config.dt - EPS_T \
                    and not self.resume:
                self.event(t, "world_killed", "world", downtime_s=fault.down_until - t)
                log.warning("scheduled world kill at t=%.3f s", t)
                self.recorder.flush()  # the fault is the kill, not the loss of 50 ms of rows
                if self.can_rx:
                    self.can_log.flush()
                logging.shutdown()
                os.kill(os.getpid(), signal.SIGKILL)
        for fault in self.robot_faults:
            robot = fault.robot_id
            key = (robot, fault.down_until)
            if fault.restart_at is None or key in self.restarts_requested \
                    or t < fault.restart_at - EPS_T:
                continue
            self.restarts_requested.add(key)
            if robot in self.active:
                continue
            self._tell_launcher({"request": "start", "robot": robot, "t": t})
            self.event(t, "robot_restart_requested", f"robot:{robot}")
            if not self._wait(lambda r=robot: r in self.alive and r in self.matched,
                              startup_timeout):
                raise RobotLost(f"robot {robot} did not come back by t={t:.3f} s")
            self.active.add(robot)
            self.event(t, "robot_restarted", f"robot:{robot}")

    def _run_lockstep(self, sensors: dict[int, OutLink], recorder: RunRecorder,
                      startup_timeout: float) -> None:
        for k in range(self.first_tick, self.config.n_ticks):
            t = k * self.config.dt
            self._open_tick(k)
            self._process_faults_at(t, startup_timeout)
            self._publish_sensors(sensors, k, t)
            # `active` shrinks when a robot dies mid-tick: the tick ends without it.
            if not self._wait(lambda: self.pending.keys() >= self.active,
                              self.config.tick_timeout):
                with self.lock:
                    missing = sorted(self.active - self.pending.keys())
                for robot in missing:
                    self.stats.bump(self.stats.tick_timeouts, robot)
                log.warning("tick %d: no answer from %s within %g s", k, missing,
                            self.config.tick_timeout)
            self._step(self._close_tick(), t, recorder)

    def _run_realtime(self, sensors: dict[int, OutLink], recorder: RunRecorder) -> None:
        dt = self.config.dt
        start = time.monotonic() - self.first_tick * dt
        for k in range(self.first_tick, self.config.n_ticks):
            t = k * dt
            self._open_tick(k)
            self._process_faults_at(t, 0.0)
            self._publish_sensors(sensors, k, t)
            # Answers to tick k arrive during the period; whatever is in by the next tick
            # boundary applies over it.
            self._wait(lambda: False, max(0.0, start + (k + 1) * dt - time.monotonic()))
            pending = self._close_tick()
            for robot in self.robot_ids:
                msg = pending.get(robot)
                if msg is None or msg.tick < k:
                    self.stats.bump(self.stats.missing_commands, robot)
            self._step(pending, t, recorder)

    def _publish_sensors(self, sensors: dict[int, OutLink], k: int, t: float) -> None:
        """One envelope per robot. Faults run on the tick clock t: simulated time in
        lockstep, and in realtime the ticks follow the wall clock."""
        readings = self.backend.sense(k, t)
        for robot in self.robot_ids:
            reading = self._sensor_faults(robot, readings.get(robot), t)
            lead_expected = robot - 1 in self.active
            sensors[robot].send(reading, t, lambda due, expected=lead_expected: encode_sensor(
                SensorMsg(k, t, due, expected)))

    def _sensor_faults(self, robot: int, reading: Reading | None, t: float) -> Reading | None:
        faults = self.sensor_faults.get(robot)
        if faults is None or reading is None:
            return reading
        out = faults.apply((reading.l, reading.psi, reading.beta), t)
        if out is None:
            return None
        return Reading(reading.tick, reading.t, max(0.0, out[0]), out[1], out[2])

    def _step(self, pending: dict[int, CommandMsg | CanMsg], t: float,
              recorder: RunRecorder) -> None:
        ellipses: dict[int, float] = {}
        sent: dict[int, tuple[float, float]] = {}
        with self.lock:
            frames_in, self.frames_in = self.frames_in, {}
        for robot, envelopes in frames_in.items():
            for envelope in envelopes:
                self._deliver_frames(robot, envelope, t)
        for robot, msg in pending.items():
            if not isinstance(msg, CanMsg):
                fresh = newest(msg.commands)
                if fresh is not None and fresh.t >= self.held[robot].t:
                    self.held[robot] = fresh
            if msg.sent is not None:
                spec = self.config.robot(robot)
                sent[robot] = msg.sent
                ellipses[robot] = ellipse_value(msg.sent[0], msg.sent[1], spec.a, spec.b)
        poses = self.backend.truth()
        applied = self.backend.actuate({r: (c.v, c.w) for r, c in self.held.items()},
                                       self.config.dt)
        self._publish_driver_frames(self.tick, t + self.config.dt)
        self.ticks_done = self.tick + 1
        self.tick_walls.append(time.perf_counter())
        if poses is not None:
            errors = formation_errors_truth(poses, self._leaders, self._followers, self._d)
            recorder.record_tick(t, poses, applied, errors,
                                 {r: ellipses.get(r, math.nan) for r in self.robot_ids}, sent)
        else:
            recorder.record_commands(t, sent)  # a world without ground truth
        if self.tick % 50 == 0 or self.tick == self.config.n_ticks - 1:
            self._tell_launcher({"tick": self.tick + 1, "ticks": self.config.n_ticks})

    def _deliver_frames(self, robot: int, msg: CanMsg, t: float) -> None:
        """Frames a robot sent, as its motor drivers take them; refusals are counted."""
        link = can_tx_link(robot)
        frames = []
        for raw in msg.frames:
            try:
                frame = unpack_frame(raw)
            except FrameError as exc:
                self.counters.add(link, f"refused_{exc.reason}")
                continue
            frame.channel = f"robot{robot}"
            frames.append(frame)
            self.can_log.on_message_received(frame)
        for reason in self.backend.deliver_frames(robot, frames, t):
            if reason is not None and reason != "other_node":
                self.counters.add(link, f"refused_{reason}")

    def _publish_driver_frames(self, tick: int, t: float) -> None:
        """Heartbeats and encoder estimates due from every robot's drivers."""
        for robot, out in self.can_rx.items():
            frames = self.backend.driver_frames(robot, t)
            for frame in frames:
                frame.channel = f"robot{robot}"
                self.can_log.on_message_received(frame)
            out.send_all(tuple(pack_frame(f) for f in frames), t,
                         lambda due: encode_can(CanMsg(tick, t, due)))
        if self.can_rx:
            self.can_log.flush()

    def _summary(self, outcome: str, error: str | None, startup: float, sim_wall: float,
                 sensors: dict[int, OutLink]) -> dict[str, Any]:
        for out in sensors.values():
            for name, n in out.fault_stats().items():
                if name not in ("offered", "delivered"):
                    self.counters.add(out.name, f"fault_{name}", n)
        robot_sides = [self.robot_stats[r] for r in sorted(self.robot_stats)]
        links = merge_link_counts(self.counters.as_dict(), *robot_sides)
        sensor_stats = {str(r): f.stats() for r, f in self.sensor_faults.items() if f}
        return {
            "outcome": outcome,
            "error": error,
            "ticks_completed": self.ticks_done,
            "ticks_planned": self.config.n_ticks,
            "resumed_at_tick": self.first_tick if self.resume else None,
            "wall_time_s": {"startup": round(startup, 4), "simulation": round(sim_wall, 4)},
            "tick_wall_ms": _tick_percentiles(self.tick_walls),
            "links": links,
            "messages_dropped": sum(c["dropped"] for c in links.values()),
            "robots_reporting": sorted(self.robot_stats),
            "world": {
                "saturations": {str(k): v for k, v in self.backend.saturations().items()},
                "tick_timeouts": {str(k): v for k, v in self.stats.tick_timeouts.items()},
                "late_commands": {str(k): v for k, v in self.stats.late_commands.items()},
                "missing_commands": {str(k): v for k, v in self.stats.missing_commands.items()},
                "last_errors": {str(k): v for k, v in self.stats.last_error.items()},
                "sensor_faults": sensor_stats,
                "wheels": {str(k): v for k, v in self.backend.wheel_report().items()},
            },
            "robot_errors": {str(k): v for k, v in self.robot_errors.items() if v},
        }


def main(config: ScenarioConfig, *, run_id: str, out_dir: Path, options: SessionOptions,
         backend: WorldBackend | None = None, progress: TextIO | None = None,
         startup_timeout: float = 60.0, handle_signals: bool = True,
         resume: bool = False) -> dict[str, Any]:
    """Run the world of one scenario to its end; returns the summary written."""
    if backend is None:
        from sim_world.backend import SimWorld
        backend = SimWorld(config)
    node = WorldNode(config, backend, Keys(run_id), Path(out_dir), progress, resume)
    if handle_signals:
        node.inbox.stop_on_signals()
    try:
        with zenoh.open(make_config(options)) as session:
            return node.run(session, startup_timeout)
    except RunStopped as exc:  # before the clock started: nothing to summarise
        log.info("stopped by %s before the clock started", exc)
        return {"outcome": "stopped", "error": f"stopped by {exc} before the start"}
    finally:
        backend.close()


class _CanLog(contextlib.AbstractContextManager):
    """Every frame of the run in a standard CAN log (python-can's writers), flushed per
    tick so that a crash leaves a readable file."""

    def __init__(self, path: Path, append: bool) -> None:
        import can

        self.path = path
        self.writer = can.Logger(str(path), append=append)

    def on_message_received(self, frame: Any) -> None:
        self.writer.on_message_received(frame)

    def flush(self) -> None:
        file = getattr(self.writer, "file", None)
        if file is not None and not file.closed:
            file.flush()

    def __exit__(self, *exc: object) -> None:
        self.writer.stop()


def _open_can_log(out_dir: Path, kind: str, append: bool) -> _CanLog:
    # BLF cannot be appended to; a resumed world writes a second BLF file.
    if kind == "blf":
        name = "can-resumed.blf" if append else "can.blf"
        return _CanLog(out_dir / name, False)
    return _CanLog(out_dir / "can.log", append)


def _tick_percentiles(ends: list[float]) -> dict[str, float] | None:
    """p50, p99 and mean of the wall time between consecutive tick ends, in ms."""
    if len(ends) < 2:
        return None
    spans = np.diff(np.array(ends)) * 1e3
    return {"p50": round(float(np.percentile(spans, 50)), 4),
            "p99": round(float(np.percentile(spans, 99)), 4),
            "mean": round(float(spans.mean()), 4)}
