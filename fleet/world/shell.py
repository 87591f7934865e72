"""The world process: the thin protocol shell around any `WorldBackend`.

It owns the clocks, the lockstep barrier, liveliness, validation of what arrives and the
status reply. Everything else is a collaborator it calls: the backend (`sense`, `actuate`,
ground truth), the sensor side (`fleet.world.sensing`: sensor faults, one envelope per
robot), the CAN side (`fleet.world.can_side`), the process-fault schedule
(`fleet.faults.ProcessSchedule`), the event log (`fleet.world.events`), the run folder
(`fleet.runfolder.writer`) and the summary (`fleet.world.summary`).

Two clocks: `lockstep` (tick k ends when every live robot's answer to tick k is in, bounded
by a counted timeout; the same seed gives the same run, number for number) and `realtime`
(ticks at the wall-clock period dt; commands apply when they arrive, late or missing ones
are counted). Faults act on the data inside the messages (`fleet.node.links.OutLink` for the
readings sent, `InLink` for the commands received), never on the envelope that ends a tick.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import queue
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import zenoh

from fleet.faults import ProcessSchedule, build_link
from fleet.node.idclaim import IdAllocator, serve_claims
from fleet.node.inbox import Inbox
from fleet.node.links import LinkCounters
from fleet.node.session import JSON, MSGPACK, SessionOptions, make_config
from fleet.runfolder.writer import RunRecorder, last_recorded_tick
from fleet.scenario.config import ScenarioConfig
from fleet.scenario.constraints import ellipse_value
from fleet.wire.contract import (
    CanMsg,
    Command,
    ControlMsg,
    Keys,
    MessageError,
    decode_can,
    encode_control,
    newest,
)
from fleet.wire.truth_msg import encode_truth
from fleet.world.answers import Answer, Answers
from fleet.world.backend import WorldBackend
from fleet.world.can_side import CanSide
from fleet.world.events import EventLog
from fleet.world.guard import RouterLost, RouterWatch, WorldGuard
from fleet.world.reports import RobotReports
from fleet.world.sensing import SensorSide
from fleet.world.summary import WorldStats, build_summary, status_snapshot
from fleet.world.truth import truth_message

log = logging.getLogger("fleet.world")

STATS_TIMEOUT_S = 2.0  # how long the world waits for the robots' counters at the end
DRIVER_POLL_S = 0.05  # s (wall): hardware drivers' frames forwarded while the clock stands


class RunStopped(Exception):
    """SIGINT/SIGTERM asked the world to stop."""


class RobotLost(Exception):
    """A configured robot's liveliness token vanished mid-run, unscheduled."""


class WorldNode:
    """One world process's state; `run()` drives it start to end."""

    def __init__(self, config: ScenarioConfig, backend: WorldBackend, keys: Keys,
                 out_dir: Path, progress: TextIO | None, resume: bool = False) -> None:
        self.config, self.backend, self.keys = config, backend, keys
        self.out_dir, self.progress, self.resume = out_dir, progress, resume
        self.robot_ids = backend.robot_ids
        self.inbox = Inbox()
        self.counters = LinkCounters()
        self.stats = WorldStats()
        self.schedule = ProcessSchedule(config.faults.processes, config.dt)
        self.events = EventLog(out_dir / "events.jsonl", append=resume)
        self.alive: set[int] = set()
        self.matched: set[int] = set()
        self.active: set[int] = set(self.robot_ids)  # robots in the lockstep barrier
        self.lost: dict[int, str] = {}  # unscheduled robot deaths, until they rejoin
        self.rejoined: list[dict[str, Any]] = []  # lost robots that came back
        self.ticks_done = self.first_tick = 0  # ticks_done counts from tick 0
        self.held = {r: Command(-1, -math.inf, 0.0, 0.0) for r in self.robot_ids}
        self.answers = Answers(keys, self.robot_ids, config.clock == "realtime", self.counters,
                               self.stats, self.inbox, self.active,
                               lambda link: build_link(config.faults, link, config.seed))
        self.lock = self.answers.lock
        self.guard = WorldGuard(config, keys, list(self.robot_ids))  # issue 15: what is refused
        self.answers.guard, self.answers.held_tick = self.guard, lambda r: self.held[r].tick
        self.reports = RobotReports(self.guard)
        self.tick_walls: list[float] = []  # perf_counter at the end of every tick
        self.can: CanSide | None = None

    # --- what arrives ----------------------------------------------------------------------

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
        elif kind == "claim":  # fleet.node.idclaim: who got which id, or why not
            robot, refusal = json.loads(payload)
            self.events.event(self.answers.tick * self.config.dt,
                              "id_refused" if refusal else "id_claimed",
                              f"robot:{robot}" if robot else "world", claim_key=key,
                              **({"refusal": refusal} if refusal else {}))
        elif kind == "stats":
            self.reports.take(key, payload, lambda robot: robot not in self.alive
                              and not self.answers.running)
        elif kind == "lifecycle" and self.can is not None:
            try:
                robot = self.keys.robot_of(key)
                if robot not in self.robot_ids:
                    raise MessageError(key, "key", f"robot {robot} is not in this run")
                msg = decode_can(key, payload)
            except MessageError as exc:
                self.guard.refused("invalid lifecycle frames", exc)
                return
            self.can.serve_lifecycle(robot, msg, self.ticks_done,
                                     self.ticks_done * self.config.dt)

    def _handle_liveliness(self, kind: str, key: str) -> None:
        try:
            robot = self.keys.robot_of(key)
        except MessageError:
            return
        t = self.answers.tick * self.config.dt
        self.events.event(t, f"robot_{kind}", f"robot:{robot}")
        log.info("robot %d %s at t=%.3f s", robot, kind, t)
        if kind == "joined":
            self.alive.add(robot)
            return
        self.alive.discard(robot)
        self.matched.discard(robot)
        if not self.answers.running or robot not in self.robot_ids:
            return
        scheduled = self.schedule.robot_down(robot, t)
        self.active.discard(robot)
        # A dead robot's wheels get no more commands: it stands where it died.
        self.held[robot] = Command(self.answers.tick, t, 0.0, 0.0)
        if not scheduled and self.guard.router is not None and self.guard.router.lost():
            raise RouterLost(f"the world lost its router at t={t:.3f} s (tick {self.answers.tick})")
        self.events.event(t, "robot_killed" if scheduled else "robot_lost", f"robot:{robot}")
        if not scheduled:
            # The run goes on without it, as a real column would, and ends in error.
            self.lost[robot] = f"robot {robot} left at t={t:.3f} s (tick {self.answers.tick})"
            log.error("robot %d lost at t=%.3f s: going on without it", robot, t)

    def _wait_serving_drivers(self, until: Callable[[], bool], timeout: float) -> bool:
        """`_wait`, forwarding hardware drivers' frames while the clock stands (their
        heartbeats answer the robots' start-up); simulated drivers answer at once."""
        if self.can is None or self.backend.drivers_answer_at_once:
            return self._wait(until, timeout)
        deadline = time.monotonic() + timeout
        while not self._wait(until, min(DRIVER_POLL_S, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                return False
            self.can.publish_driver_frames(self.ticks_done, self.ticks_done * self.config.dt)
        return True

    def _wait(self, until: Callable[[], bool], timeout: float) -> bool:
        """Handle inbox items until `until()` holds or `timeout` s pass; True if it holds."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                if until():
                    return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            with contextlib.suppress(queue.Empty):
                self._handle(self.inbox.get(timeout=remaining))

    # --- status and the launcher -----------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """A snapshot for `fleet status` (read from Zenoh's thread: copies only)."""
        return status_snapshot(self.keys.run_id, self.config, self.answers.tick,
                               self.answers.running, self.backend, self.alive, self.active,
                               self.stats, self.counters, self.reports.errors)

    def _on_status_query(self, query: zenoh.Query) -> None:
        try:
            payload = json.dumps(self.status())
        except RuntimeError:  # a dict changed size under us: the next query gets it
            payload = json.dumps({"run_id": self.keys.run_id, "busy": True})
        query.reply(self.keys.status(), payload, encoding=JSON)

    def _tell_launcher(self, message: dict[str, Any]) -> None:
        if self.progress is not None:
            self.progress.write(json.dumps(message) + "\n")
            self.progress.flush()

    # --- the run ---------------------------------------------------------------------------

    def run(self, session: zenoh.Session, startup_timeout: float) -> dict[str, Any]:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with contextlib.ExitStack() as stack:
            enter = stack.enter_context
            enter(self.events)
            self.guard.router = RouterWatch(session)  # issue 15: a lost router is no lost robot
            enter(session.declare_subscriber(self.keys.control(), self.guard.on_control))
            answer = self.answers.callback
            enter(session.declare_subscriber(self.keys.all_commands(), answer("cmd")))
            if self.backend.kind.can_wheels:
                enter(session.declare_subscriber(self.keys.all_can_tx(), answer("can")))
                self.can = CanSide(self.config, self.backend, self.keys, self.counters,
                                   self.out_dir, self.resume, stack, session)
            enter(session.declare_subscriber(self.keys.all_stats(), self.inbox.samples("stats")))
            enter(session.liveliness().declare_subscriber(
                self.keys.alive_robots(), self.inbox.tokens("joined", "left"), history=True))
            sensors = SensorSide(self.config, self.robot_ids, self.keys, self.counters,
                                 self.inbox, stack, session)
            self.matched |= sensors.matched_at_start
            control = enter(session.declare_publisher(self.keys.control(), encoding=MSGPACK))
            self.truth = enter(session.declare_publisher(self.keys.truth(), encoding=MSGPACK))
            enter(session.declare_queryable(self.keys.status(), self._on_status_query))
            enter(serve_claims(session, self.keys, IdAllocator(self.robot_ids),
                               lambda key, robot, refusal: self.inbox.put(
                                   "claim", key, json.dumps([robot, refusal]).encode())))
            enter(session.liveliness().declare_token(self.keys.alive_world()))
            self._tell_launcher({"listening": True})  # every declaration is in place
            self.recorder = enter(RunRecorder(self.out_dir, self.config, append=self.resume))
            if self.resume:
                self._resume_from()
            else:
                self.events.planned_faults(self.config.faults)
            everyone = set(self.robot_ids)
            log.info("waiting for robots %s", sorted(everyone))
            t0 = time.monotonic()
            if not self._wait_serving_drivers(
                    lambda: (self.alive >= everyone and self.matched >= everyone)
                    or bool(self.reports.refused), startup_timeout):
                raise TimeoutError(
                    f"robots not alive after {startup_timeout:g} s: "
                    f"missing {sorted(everyone - self.alive)}, "
                    f"not subscribed {sorted(everyone - self.matched)}")
            startup = time.monotonic() - t0
            outcome, error = "completed", None
            if self.reports.refused:
                outcome = "start_failed"
                refused = self.reports.refused
                error = "; ".join(refused[r] for r in sorted(refused))
                log.error("not starting: %s", error)
            log.info("all robots alive after %.3f s: starting the %s clock at tick %d", startup,
                     self.config.clock, self.first_tick)
            t_sim = time.monotonic()
            try:
                self.answers.running = outcome == "completed"
                if self.answers.running:
                    self._run_clock(sensors, startup_timeout)
            except RunStopped as exc:
                outcome, error = "stopped", f"stopped by {exc}"
            except RouterLost as exc:
                outcome, error = "router_lost", str(exc)
            except RobotLost as exc:
                outcome, error = "robot_lost", str(exc)
            finally:
                if self.lost and outcome == "completed":
                    outcome, error = "robot_lost", "; ".join(self.lost.values())
                outcome, error = self.guard.verdict(outcome, error)
                self.answers.running = False
                sim_wall = time.monotonic() - t_sim
            reporting = everyone & self.alive  # those alive now answer at once
            self.guard.sent_end = True  # the control messages heard from now on are ours
            self.reports.links.clear()  # a robot's mid-run report is not its final one
            control.put(encode_control(ControlMsg("end", self.answers.tick)))
            with contextlib.suppress(RunStopped, RobotLost):
                self._wait(lambda: set(self.reports.links) >= reporting, STATS_TIMEOUT_S)
            summary = build_summary(
                outcome=outcome, error=error, ticks_done=self.ticks_done,
                ticks_planned=self.config.n_ticks, dt=self.config.dt,
                resumed_at=self.first_tick if self.resume else None, startup=startup,
                sim_wall=sim_wall, tick_walls=self.tick_walls, counters=self.counters,
                ends=[*sensors.links.values(), *self.answers.in_links.values()],
                robot_stats=self.reports.links,
                robot_errors=self.reports.errors, stats=self.stats,
                controller_errors=self.reports.controller_errors,
                sensor_faults=sensors.faults, backend=self.backend)
            summary["robots_rejoined"] = self.rejoined
            summary.update(self.guard.summary(summary["links"]))  # issue 15: data_refused, ...
            self.recorder.write_summary(summary)
            return summary

    def _resume_from(self) -> None:
        """Continue a recorded run: the next tick's poses from the last recorded ones."""
        last = last_recorded_tick(self.out_dir, self.config)
        if last is None:
            return
        k, poses, applied = last
        self.backend.restore(poses)
        self.backend.actuate({} if self.backend.kind.can_wheels else applied, self.config.dt)
        self.held = {r: Command(k, k * self.config.dt, *applied[r]) for r in self.robot_ids}
        self.first_tick = self.answers.tick = self.ticks_done = k + 1
        self.events.event(self.first_tick * self.config.dt, "world_resumed", "world",
                          tick=self.first_tick)

    def _process_faults_at(self, t: float, startup_timeout: float) -> None:
        """Scheduled world kill and robot restarts that fall on this tick; lost robots that
        are back rejoin."""
        self._readmit_returned(t)
        fault = None if self.resume else self.schedule.world_kill_at(t)
        if fault is not None:
            self.events.event(t, "world_killed", "world", downtime_s=fault.down_until - t)
            log.warning("scheduled world kill at t=%.3f s", t)
            self.recorder.flush()  # the fault is the kill, not the loss of 50 ms of rows
            if self.can is not None:
                self.can.log.flush()
            logging.shutdown()
            os.kill(os.getpid(), signal.SIGKILL)
        for robot in self.schedule.restarts_due(t):
            if robot in self.active:
                continue
            self._tell_launcher({"request": "start", "robot": robot, "t": t})
            self.events.event(t, "robot_restart_requested", f"robot:{robot}")
            def back(r: int = robot) -> bool:
                return r in self.alive and r in self.matched

            if not self._wait(back, startup_timeout):
                raise RobotLost(f"robot {robot} did not come back by t={t:.3f} s")
            self.active.add(robot)
            self.events.event(t, "robot_restarted", f"robot:{robot}")

    def _readmit_returned(self, t: float) -> None:
        """A robot lost mid-run, alive and subscribed again (a container killed and started
        again, its id claimed back), rejoins the barrier at this tick, as a restarted one."""
        with self.lock:
            back = sorted(r for r in self.lost if r in self.alive and r in self.matched)
            self.active.update(back)
        for robot in back:
            left = self.lost.pop(robot)
            self.rejoined.append({"robot": robot, "lost": left, "rejoined_t": round(t, 9)})
            self.events.event(t, "robot_rejoined", f"robot:{robot}")
            log.warning("robot %d rejoined at t=%.3f s", robot, t)

    def _run_clock(self, sensors: SensorSide, startup_timeout: float) -> None:
        dt, lockstep = self.config.dt, self.config.clock == "lockstep"
        start = time.monotonic() - self.first_tick * dt
        for k in range(self.first_tick, self.config.n_ticks):
            t = k * dt
            self.answers.open(k)
            self._process_faults_at(t, startup_timeout if lockstep else 0.0)
            sensors.publish(self.backend.sense(k, t), k, t, self.active)
            if lockstep:
                # `active` shrinks when a robot dies mid-tick: the tick ends without it.
                if not self._wait(self.answers.complete, self.config.tick_timeout):
                    missing = self.answers.missing()
                    for robot in missing:
                        self.stats.bump(self.stats.tick_timeouts, robot)
                    log.warning("tick %d: no answer from %s within %g s", k, missing,
                                self.config.tick_timeout)
                self._step(self.answers.close(), t)
                continue
            # Realtime: answers to tick k arrive during the period; whatever is in by the next
            # tick boundary applies over it.
            self._wait(lambda: False, max(0.0, start + (k + 1) * dt - time.monotonic()))
            pending = self.answers.close()
            for robot in self.robot_ids:
                msg = pending.get(robot)
                if msg is None or msg.tick < k:
                    self.stats.bump(self.stats.missing_commands, robot)
            self._step(pending, t)

    def _step(self, pending: dict[int, Answer], t: float) -> None:
        ellipses: dict[int, float] = {}
        sent: dict[int, tuple[float, float]] = {}
        for robot, envelopes in self.answers.take_frames().items():
            for envelope in envelopes:
                self.can.deliver(robot, envelope, t)  # type: ignore[union-attr]
        for robot, msg in pending.items():
            if not isinstance(msg, CanMsg):
                fresh = newest(msg.commands)
                if fresh is not None and fresh.t >= self.held[robot].t:
                    self.held[robot] = fresh
            if msg.sent is not None:
                spec = self.config.robot(robot)
                sent[robot] = msg.sent
                ellipses[robot] = ellipse_value(msg.sent[0], msg.sent[1], spec.a, spec.b)
        poses, errors = self.backend.truth(), self.backend.formation_errors()
        commands = {} if self.can is not None else {r: (c.v, c.w) for r, c in self.held.items()}
        applied = self.backend.actuate(commands, self.config.dt)
        if self.can is not None:
            self.can.publish_driver_frames(self.answers.tick, t + self.config.dt)
        self.ticks_done = self.answers.tick + 1
        self.tick_walls.append(time.perf_counter())
        if poses is not None and errors is not None:
            self.recorder.record_tick(t, poses, applied, errors,
                                      {r: ellipses.get(r, math.nan) for r in self.robot_ids},
                                      sent)
            # One message per tick for observers (recorder, viewer): poses live only here.
            self.truth.put(encode_truth(truth_message(
                self.config, self.answers.tick, t, poses, applied, sent, errors,
                self.events.take())))
        else:
            self.recorder.record_commands(t, sent)  # a world without ground truth
        if self.answers.tick % 50 == 0 or self.answers.tick == self.config.n_ticks - 1:
            self._tell_launcher({"tick": self.answers.tick + 1, "ticks": self.config.n_ticks})


def main(config: ScenarioConfig, *, run_id: str, out_dir: Path, options: SessionOptions,
         backend: WorldBackend, progress: TextIO | None = None,
         startup_timeout: float = 60.0, handle_signals: bool = True,
         resume: bool = False) -> dict[str, Any]:
    """Run the world of one scenario to its end; returns the summary written."""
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
