"""The world process: the thin protocol shell around any `WorldBackend`.

It owns the clocks, the lockstep barrier, the inbox and the status reply. Everything else is
a collaborator it calls: the Zenoh declarations (`fleet.world.wiring`), who is in the run
(`fleet.world.roster`), the robots' answers (`fleet.world.answers`), the process-fault
schedule (`fleet.world.process_faults`), the backend (`sense`, `actuate`, ground truth), the
sensor side (`fleet.world.sensing`: sensor faults, one envelope per robot), the end of a
tick (`fleet.world.tick`: held commands, the step, the CAN drivers' frames, the run folder,
the truth message), the CAN side (`fleet.world.can_side`), the event log
(`fleet.world.events`) and the summary (`fleet.world.summary`).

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
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import zenoh

from fleet.faults import ProcessSchedule, build_link
from fleet.node.inbox import Inbox
from fleet.node.links import LinkCounters
from fleet.node.session import SessionOptions, make_config
from fleet.runfolder.writer import RunRecorder, last_recorded_tick
from fleet.scenario.config import ScenarioConfig
from fleet.wire.contract import ControlMsg, MessageError, encode_control
from fleet.wire.keys import Keys
from fleet.world.answers import Answer, Answers
from fleet.world.backend import WorldBackend
from fleet.world.events import EventLog
from fleet.world.guard import RouterLost, RouterWatch, WorldGuard
from fleet.world.lockstep import LockstepClock
from fleet.world.process_faults import ProcessFaults, RobotLost
from fleet.world.realtime import RealtimeClock
from fleet.world.reports import RobotReports
from fleet.world.roster import Roster
from fleet.world.sensing import SensorSide
from fleet.world.summary import WorldStats, build_summary, status_snapshot
from fleet.world.tick import HeldCommands, TickStep
from fleet.world.wiring import declare_world

if TYPE_CHECKING:  # python-can and cantools only in a run with CAN on (sim_world.driven)
    from fleet.world.can_side import CanSide

log = logging.getLogger("fleet.world")

STATS_TIMEOUT_S = 2.0  # how long the world waits for the robots' counters at the end


class RunStopped(Exception):
    """SIGINT/SIGTERM asked the world to stop."""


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
        schedule = ProcessSchedule(config.faults.processes, config.dt)
        self.events = EventLog(out_dir / "events.jsonl", append=resume)
        # What Zenoh's threads touch: the answers, the barrier and, when a callback ends a
        # lockstep tick (fleet.world.lockstep), the whole step; reentrant, as the main
        # thread's inbox handling holds it too.
        self.lock = threading.RLock()
        self.guard = WorldGuard(config, keys, list(self.robot_ids))  # issue 15: what is refused
        self.roster = Roster(self.robot_ids, schedule, self.events, lock=self.lock,
                             router_lost=lambda: self.guard.router is not None
                             and self.guard.router.lost())  # issue 15: no lost robots
        self.held = HeldCommands(self.robot_ids)
        self.answers = Answers(keys, self.robot_ids, config.clock == "realtime", self.counters,
                               self.stats, self.inbox, self.roster.active,
                               lambda link: build_link(config.faults, link, config.seed),
                               lock=self.lock)
        self.answers.guard, self.answers.held_tick = self.guard, self.held.tick_of
        self.faults = ProcessFaults(schedule, self.roster, self.events, resume=resume,
                                    tell_launcher=self._tell_launcher, wait=self.wait,
                                    flush=self._flush_files)
        self.reports = RobotReports(self.guard)
        self.ticks_done = self.first_tick = 0  # ticks_done counts from tick 0
        self.can: CanSide | None = None
        self.lockstep: LockstepClock | None = None

    # --- what arrives ----------------------------------------------------------------------

    def _handle(self, item: tuple[str, str, bytes]) -> None:
        """Apply one inbox item (control plane: liveliness, stats, signals) to the state,
        under the lock: a Zenoh callback may be ending a tick meanwhile."""
        kind, key, payload = item
        if kind == "stop":
            raise RunStopped(key)
        with self.lock:
            self._apply(kind, key, payload)

    def _apply(self, kind: str, key: str, payload: bytes) -> None:
        if kind in ("joined", "left"):
            self._liveliness(kind, key)
        elif kind in ("matched", "unmatched"):  # the key is the robot's id
            self.roster.matching(int(key), kind == "matched")
        elif kind == "claim":  # fleet.node.idclaim: who got which id, or why not
            robot, refusal = json.loads(payload)
            self.events.event(self.answers.tick * self.config.dt,
                              "id_refused" if refusal else "id_claimed",
                              f"robot:{robot}" if robot else "world", claim_key=key,
                              **({"refusal": refusal} if refusal else {}))
        elif kind == "stats":
            self.reports.take(key, payload, lambda robot: robot not in self.roster.alive
                              and not self.answers.running)
        elif kind == "lifecycle" and self.can is not None:
            self.can.lifecycle_message(self.keys, key, payload, self.guard, self.ticks_done,
                                       self.ticks_done * self.config.dt)

    def _liveliness(self, kind: str, key: str) -> None:
        try:
            robot = self.keys.robot_of(key)
        except MessageError:
            return
        tick = self.answers.tick_of(robot)
        t = tick * self.config.dt  # its own tick where the column is pipelined
        if kind == "joined":
            self.roster.joined(robot, t)
        elif self.roster.left(robot, t, tick, self.answers.running):
            self.held.stand(robot, tick, t)

    def wait(self, until: Callable[[], bool], timeout: float) -> bool:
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
                               self.answers.running, self.backend, self.roster.alive,
                               self.roster.active, self.stats, self.counters,
                               self.reports.errors)

    def _tell_launcher(self, message: dict[str, Any]) -> None:
        if self.progress is not None:
            self.progress.write(json.dumps(message) + "\n")
            self.progress.flush()

    def _flush_files(self) -> None:
        self.recorder.flush()
        if self.can is not None:
            self.can.log.flush()

    # --- the run ---------------------------------------------------------------------------

    def run(self, session: zenoh.Session, startup_timeout: float) -> dict[str, Any]:
        dt = self.config.dt
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with contextlib.ExitStack() as stack:
            stack.enter_context(self.events)
            self.guard.router = RouterWatch(session)  # issue 15: a lost router is no lost robot
            wired = declare_world(session, stack, config=self.config, backend=self.backend,
                                  keys=self.keys, counters=self.counters, inbox=self.inbox,
                                  answers=self.answers, guard=self.guard,
                                  out_dir=self.out_dir, resume=self.resume,
                                  status=self.status)
            self.can, sensors = wired.can, wired.sensors
            self.roster.matched |= sensors.matched_at_start
            self._tell_launcher({"listening": True})  # every declaration is in place
            self.recorder = stack.enter_context(
                RunRecorder(self.out_dir, self.config, append=self.resume))
            self.step = TickStep(self.config, self.backend, self.held, self.recorder,
                                 wired.truth, self.events, self.can, self._tell_launcher)
            if self.resume:
                self._resume_from()
            else:
                self.events.planned_faults(self.config.faults)
            log.info("waiting for robots %s", sorted(self.robot_ids))
            t0 = time.monotonic()
            def ready() -> bool:
                return self.roster.everyone_ready() or bool(self.reports.refused)

            if not (self.wait(ready, startup_timeout) if self.can is None else
                    self.can.wait_serving_drivers(self.wait, ready, startup_timeout,
                                                  self.ticks_done, self.ticks_done * dt)):
                raise TimeoutError(f"robots not alive after {startup_timeout:g} s: "
                                   f"{self.roster.not_ready()}")
            startup = time.monotonic() - t0
            error = self.reports.refusal()
            outcome = "completed" if error is None else "start_failed"
            if error is not None:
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
                if self.roster.lost and outcome == "completed":
                    outcome, error = "robot_lost", "; ".join(self.roster.lost.values())
                outcome, error = self.guard.verdict(outcome, error)
                with self.lock:  # after a callback's step, if one is under way
                    self.answers.running = False
                sim_wall = time.monotonic() - t_sim
            self.guard.sent_end = True  # the control messages heard from now on are ours
            self.reports.links.clear()  # a robot's mid-run report is not its final one
            wired.control.put(encode_control(ControlMsg("end", self.answers.tick)))
            # Every robot still alive answers at once; one that leaves meanwhile (each of
            # them when the router goes) is not waited for.
            ids = set(self.robot_ids)
            with contextlib.suppress(RunStopped, RobotLost):
                self.wait(lambda: set(self.reports.links) >= ids & self.roster.alive,
                          STATS_TIMEOUT_S)
            summary = build_summary(
                outcome=outcome, error=error, ticks_done=self.ticks_done,
                ticks_planned=self.config.n_ticks, dt=self.config.dt,
                resumed_at=self.first_tick if self.resume else None, startup=startup,
                sim_wall=sim_wall, tick_walls=self.step.tick_walls, counters=self.counters,
                ends=[*sensors.links.values(), *self.answers.in_links.values()],
                robot_stats=self.reports.links,
                robot_errors=self.reports.errors, stats=self.stats,
                controller_errors=self.reports.controller_errors,
                sensor_faults=sensors.faults, backend=self.backend)
            summary["robots_rejoined"] = self.roster.rejoined
            # Issue 14: how many lockstep ticks ended in the callback that completed them,
            # and how many opened for the head before the others.
            clock = self.lockstep
            summary["ticks_ended_in_callback"] = 0 if clock is None else clock.ended_in_callback
            summary["ticks_opened_ahead_for_head"] = 0 if clock is None else clock.head_ahead
            # ... and how many ran pipelined down the column (fleet.world.skew), in how
            # many steps.
            summary["ticks_pipelined"] = 0 if clock is None else clock.ticks_pipelined
            summary["pipelined_steps"] = 0 if clock is None else clock.pipelined_steps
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
        self.held.restore(k, k * self.config.dt, applied)
        self.first_tick = self.answers.tick = self.ticks_done = k + 1
        self.events.event(self.first_tick * self.config.dt, "world_resumed", "world",
                          tick=self.first_tick)

    def _run_clock(self, sensors: SensorSide, startup_timeout: float) -> None:
        if self.config.clock == "lockstep":
            self.lockstep = LockstepClock(self, sensors, startup_timeout)
            self.lockstep.run()
            return
        RealtimeClock(self, sensors).run()

    def end_tick(self, pending: dict[int, Answer], t: float) -> None:
        self.step.step(self.answers.tick, t, pending, self.answers.take_frames())
        self.ticks_done = self.answers.tick + 1


def main(config: ScenarioConfig, *, run_id: str, out_dir: Path, options: SessionOptions,
         backend: WorldBackend, progress: TextIO | None = None,
         startup_timeout: float = 60.0, handle_signals: bool = True,
         resume: bool = False) -> dict[str, Any]:
    """Run the world of one scenario to its end; returns the summary written."""
    node = WorldNode(config, backend, Keys(run_id), Path(out_dir), progress, resume)
    if handle_signals:
        node.inbox.stop_on_signals()
    try:
        with node.inbox.session(make_config(options), startup_timeout) as session:
            return node.run(session, startup_timeout)
    except RunStopped as exc:  # before the clock started: nothing to summarise
        log.info("stopped by %s before the clock started", exc)
        return {"outcome": "stopped", "error": f"stopped by {exc} before the start"}
    finally:
        backend.close()
