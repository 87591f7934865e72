"""What a robot does with each message: the reading and its leader's velocity in, its
command out. No declaration, no loop, no lock of its own: the process (`robots.node`) holds
its lock around every call and gives it the publisher.

In lockstep the robot answers tick k with its leader's command of tick k (`robots.lockstep`:
the tick resolves down the column, head first), which keeps the paper's zero-delay
assumption. In realtime it answers every reading with the latest leader velocity it has.

Safe behaviour (docs/contract.md): the robot holds its last reading up to
`safety.max_reading_age`, then commands a stop; it uses a stale leader velocity up to
`safety.max_leader_age`, then assumes the leader stopped (v_i = 0). With no message at all
for `max_reading_age` of wall time (the world is gone) it commands a stop and says so.
"""

from __future__ import annotations

import logging
import os
import signal
from typing import TYPE_CHECKING

from fleet.faults import ProcessSchedule, build_link
from fleet.node.freshness import ReceiveGuard
from fleet.node.links import InLink, LinkCounters, OutLink
from fleet.scenario.runtime import SafetySpec, ScenarioConfig
from fleet.wire.contract import (
    CanMsg,
    Command,
    CommandMsg,
    MessageError,
    Reading,
    decode_can,
    decode_command,
    decode_control,
    decode_sensor,
    encode_can,
    encode_command,
    newest,
)
from fleet.wire.keys import control_link, lead_link, sensor_link
from robots.lockstep import LockstepQueue
from robots.registry import follower_spec, make_law, make_trajectory

if TYPE_CHECKING:
    from robots.can_side import RobotCanSide

log = logging.getLogger("fleet.robot")


class RobotLogic:
    """The state of one robot and its handling of every message; `robots.node.RobotNode`
    adds the process around it."""

    cmd_out: OutLink  # the command's publisher, once the process has declared it

    def __init__(self, config: ScenarioConfig, robot_id: int) -> None:
        if not 1 <= robot_id <= len(config.robots):
            raise ValueError(f"--id {robot_id}: the scenario has robots 1..{len(config.robots)}")
        self.config = config
        self.spec = config.robot(robot_id)
        self.id = robot_id
        self.safety: SafetySpec = config.safety
        self.is_head = robot_id == 1
        self.has_follower = robot_id < len(config.robots)
        self.leader = robot_id - 1
        if self.is_head:
            self.trajectory = make_trajectory(self.spec.trajectory)
        else:
            # Built-in or plugin, behind the guard of robots.api: a failing law stops the robot.
            self.controller = make_law(self.spec.controller, follower_spec(self.spec))
        self.halted = True  # no command computed yet, or stopped since: reset the law first
        self.schedule = ProcessSchedule(config.faults.processes, config.dt)
        self.counters = LinkCounters()
        self.lockstep = LockstepQueue(self.is_head)
        self.reading: Reading | None = None  # newest reading so far
        self.leader_cmd: Command | None = None  # newest leader velocity so far
        # Lockstep: the newest leader velocity after each lead tick heard. A tick is answered
        # with what the leads up to it said, even once a later lead is in (the world opens
        # the head's next tick early, `fleet.world.lockstep`).
        self.leader_by_tick: dict[int, Command | None] = {}
        self.leader_before: Command | None = None  # what the last answer used
        self.last_tick = -1
        self.last_t = 0.0
        self.last_error = ""
        self.stopped_for_silence = False
        self.done = False
        self.ended_by_world = False
        self.use_can = config.can.enabled
        self.leader_gone = False
        self.guard = ReceiveGuard(config, log)  # issue 15: tick/t against our clock
        # What this robot hears of its leader goes through the faults of `lead/<i>-><id>`.
        lead_name = lead_link(self.leader, robot_id)
        self.lead_in = InLink(lead_name, None if self.is_head else
                              build_link(config.faults, lead_name, config.seed))
        self.lead_name = lead_link(robot_id, robot_id + 1)  # what the follower hears of us
        self.can: RobotCanSide | None = None  # the wheels' frames and the axes' lifecycle

    # --- computing -----------------------------------------------------------------------

    def command_at(self, tick: int, t: float) -> tuple[float, float]:
        """The pure step: the newest reading and leader velocity in, (v_j, w_j) out."""
        if self.is_head:
            return self.trajectory(t)
        reading = self.reading
        if reading is None or t - reading.t > self.safety.max_reading_age + 1e-9:
            self.halted = True
            return 0.0, 0.0  # no fresh sight of the leader: stop rather than guess
        leader = self._leader_for(tick)
        if leader is None or t - leader.t > self.safety.max_leader_age + 1e-9:
            leader_v, leader_w, leader_t = 0.0, 0.0, None  # stale: assume the leader stopped
        else:
            leader_v, leader_w, leader_t = leader.v, leader.w, leader.t
        if self.halted:
            self.controller.reset()
            self.halted = False
        errors = self.controller.errors
        v, w = self.controller(reading.l, reading.psi, reading.beta, leader_v, leader_w, t,
                               reading.t, leader_t)
        if self.controller.errors != errors:
            self.last_error = f"tick {tick}: {self.controller.last_error}"
        return v, w

    def _leader_for(self, tick: int) -> Command | None:
        """The leader velocity tick `tick` is answered with: in lockstep, the newest after the
        leads up to that tick (their snapshots then go: ticks are answered in order)."""
        upto = [k for k in self.leader_by_tick if k <= tick]
        if upto:
            self.leader_before = self.leader_by_tick[max(upto)]
            for k in upto:
                del self.leader_by_tick[k]
        elif not self.leader_by_tick:  # no lead past the last answer: the newest is ours
            self.leader_before = self.leader_cmd
        return self.leader_before

    def _answer(self, tick: int, t: float) -> None:
        v, w = self.command_at(tick, t)
        if self.can is not None and self.can.axes.must_stop:
            v, w = 0.0, 0.0  # an axis dropped out of closed loop: stop, tell the follower
        self._publish(tick, t, v, w)

    def _publish(self, tick: int, t: float, v: float, w: float) -> None:
        if self.done:  # the stop has begun: the publishers may be undeclared already
            return
        # One put for the world and the follower; each applies its own link's faults.
        if self.has_follower:
            self.counters.add(self.lead_name, "sent")
        if self.can is not None:
            self.cmd_out.send_all(self.can.wheel_frames(v, w, t), t, lambda due: encode_can(
                CanMsg(tick, t, due, (v, w))))
        else:
            self.cmd_out.send(Command(tick, t, v, w), t, lambda due: encode_command(
                CommandMsg(tick, t, due, (v, w))))
        self.last_tick, self.last_t = tick, t

    def _try_lockstep(self) -> None:
        """Answer every buffered tick whose leader's lead is in (if expected)."""
        for msg in self.lockstep.ready(self.leader_gone):
            self._answer(msg.tick, msg.t)

    def _maybe_die(self, t: float) -> None:
        """A scheduled process fault: this robot SIGKILLs itself at its tick, so the kill
        falls on the same simulated instant in every run."""
        if self.schedule.robot_down(self.id, t):
            log.warning("robot %d: scheduled kill at t=%.3f s", self.id, t)
            logging.shutdown()
            os.kill(os.getpid(), signal.SIGKILL)

    # --- messages ------------------------------------------------------------------------

    def _handle(self, kind: str, key: str, payload: bytes) -> None:
        if kind == "stop":
            log.info("robot %d: stopping on %s", self.id, key)
            self.done = True
        elif kind == "sensor":
            self._handle_sensor(key, payload)
        elif kind == "lead":
            self._handle_lead(key, payload)
        elif kind == "can_rx" and self.can is not None:
            self.can.handle_rx(key, payload)
        elif kind in ("leader_joined", "leader_left"):
            log.info("robot %d: leader %d %s", self.id, self.leader, kind.split("_")[1])
            self.leader_gone = kind == "leader_left"
            if kind == "leader_left" and self.config.clock == "lockstep":
                # Whatever tick we wait on, the lead will not come: answer with the stale
                # leader velocity. Later ticks follow the world's `lead_expected`.
                self.lockstep.abandon_waiting()
                self._try_lockstep()
        elif kind == "unmatched" and key == "world" and self.config.clock == "lockstep":
            self._on_silence(world_gone=True)  # lockstep: the token says so, not wall time
        elif kind == "control":
            try:
                self.guard.check_control(key, decode_control(key, payload).tick)
            except MessageError as exc:
                self.counters.add(control_link(self.id), "invalid")
                self.guard.refused("invalid control", exc)
                return
            log.info("robot %d: the world ended the run", self.id)
            self.done = self.ended_by_world = True

    def _handle_sensor(self, key: str, payload: bytes) -> None:
        link = sensor_link(self.id)
        try:
            msg = decode_sensor(key, payload)
            self.guard.check(key, msg.tick, msg.t, msg.readings, self.reading, advance=True)
        except MessageError as exc:
            self.counters.add(link, "invalid")
            self.last_error = str(exc)
            self.guard.refused("invalid reading", exc)
            return
        self.counters.add(link, "received", len(msg.readings))
        if self.stopped_for_silence:
            log.info("robot %d: the world is back at tick %d", self.id, msg.tick)
            self.stopped_for_silence = False
        self._maybe_die(msg.t)
        fresh = newest(msg.readings)
        if fresh is not None and (self.reading is None or fresh.t >= self.reading.t):
            self.reading = fresh
        if self.config.clock == "lockstep":
            self.lockstep.add_reading(msg)
            self._try_lockstep()
        else:
            self._answer(msg.tick, msg.t)

    def _handle_lead(self, key: str, payload: bytes) -> None:
        link = self.lead_in.name
        try:
            items, tick, t = self._leader_items(key, payload)
            if items is None:
                return  # the leader's own stop, or its drives' lifecycle: not a velocity
            self.guard.check(key, tick, t, items, self.leader_cmd, lead=True)
        except MessageError as exc:
            self.counters.add(link, "invalid")
            self.last_error = str(exc)
            self.guard.refused("invalid leader velocity", exc)
            return
        delivered = self.lead_in.receive(items, t)
        self.counters.add(link, "received", len(delivered))
        fresh = newest(delivered)
        if fresh is not None and (self.leader_cmd is None or fresh.t >= self.leader_cmd.t):
            self.leader_cmd = fresh
        if self.config.clock == "lockstep":
            self.leader_by_tick[tick] = self.leader_cmd
            self.lockstep.add_lead(tick)
            self._try_lockstep()

    def _leader_items(self, key: str, payload: bytes
                      ) -> tuple[tuple[Command, ...] | None, int, float]:
        """The leader's velocity items as it sent them (None: nothing for a follower), with
        the message's tick and t. With CAN on, the leader's wheel frames carry the (v, w)
        it applies in `sent`."""
        if not self.use_can:
            msg = decode_command(key, payload)
            return (None if msg.stop else msg.commands), msg.tick, msg.t
        can = decode_can(key, payload)
        if can.stop or can.lifecycle:
            return None, can.tick, can.t
        items = () if can.sent is None else (Command(can.tick, can.t, *can.sent),)
        return items, can.tick, can.t

    def _on_silence(self, world_gone: bool = False) -> None:
        """No message for max_reading_age of wall time (realtime), or the world's token
        gone (lockstep, which never depends on wall time): command a stop, once, say so."""
        if self.done or (self.config.clock == "lockstep" and not world_gone):
            return
        if self.last_tick >= 0 and not self.stopped_for_silence:
            log.warning("robot %d: %s: commanding a stop", self.id, "the world is gone"
                        if world_gone else f"no reading for {self.safety.max_reading_age:.3f} s"
                        " (wall)")
            # Straight to the wheels, past the link's faults and not to the follower: a
            # robot's own stop must not change what the fault draws or the follower see.
            stop = Command(self.last_tick, self.last_t, 0.0, 0.0)
            if self.use_can:
                frames = self.can.wheel_frames(0.0, 0.0, self.last_t)  # type: ignore[union-attr]
                payload = encode_can(CanMsg(self.last_tick, self.last_t, frames, (0.0, 0.0),
                                            stop=True))
            else:
                payload = encode_command(CommandMsg(self.last_tick, self.last_t, (stop,),
                                                    (0.0, 0.0), stop=True))
            self.cmd_out.send_unfaulted(payload)
            self.stopped_for_silence = True
            self.halted = True

    def _counters_with_faults(self) -> dict[str, dict[str, int]]:
        for name, n in self.lead_in.fault_stats().items():
            if name not in ("offered", "delivered"):
                self.counters.add(self.lead_in.name, f"fault_{name}", n)
        return self.counters.as_dict()
