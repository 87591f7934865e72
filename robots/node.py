"""One robot's process: reads its sensor, computes its command, publishes it.

The robot depends only on the topic contract (`fleet.wire.contract`): its leader's reading from
``world/sensor/<id>``, its leader's velocity v_i from the leader's ``robot/<i>/cmd``; it
publishes its command once per tick on ``robot/<id>/cmd``, which the world and its follower
both hear (issue 14), each through the faults of its own link (`cmd/<id>` at the world,
`lead/<id>-><id+1>` here at the follower, `fleet.node.links.InLink`).

In lockstep the robot answers tick k with its leader's command of tick k (the tick resolves
down the column, head first), which keeps the paper's zero-delay assumption. In realtime it
answers every reading with the latest leader velocity it has.

Safe behaviour (docs/contract.md): the robot holds its last reading up to
`safety.max_reading_age`, then commands a stop; it uses a stale leader velocity up to
`safety.max_leader_age`, then assumes the leader stopped (v_i = 0). With no message at all
for `max_reading_age` of wall time (the world is gone) it commands a stop and says so.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import zenoh

from fleet.faults import ProcessSchedule, build_link
from fleet.node.freshness import ReceiveGuard
from fleet.node.inbox import Inbox
from fleet.node.links import InLink, LinkCounters, OutLink
from fleet.node.session import MSGPACK, SessionOptions, make_config
from fleet.scenario.config import SafetySpec, ScenarioConfig
from fleet.wire.contract import (
    CanMsg,
    Command,
    CommandMsg,
    Keys,
    MessageError,
    Reading,
    SensorMsg,
    can_tx_link,
    command_link,
    control_link,
    decode_can,
    decode_command,
    decode_control,
    decode_sensor,
    encode_can,
    encode_command,
    encode_stats,
    lead_link,
    newest,
    sensor_link,
)
from robots.registry import follower_spec, make_law, make_trajectory

if TYPE_CHECKING:
    from robots.can_side import RobotCanSide

log = logging.getLogger("fleet.robot")

LEAD_GRACE_S = 0.5  # s of wall time to wait for the lead of a leader seen to go
WORLD_EXIT_GRACE_S = 10.0  # s of wall time a robot ended by the world waits for it to go


class RobotNode:
    """The state of one robot process; `run()` serves until the run ends or a signal."""

    def __init__(self, config: ScenarioConfig, robot_id: int, keys: Keys) -> None:
        if not 1 <= robot_id <= len(config.robots):
            raise ValueError(f"--id {robot_id}: the scenario has robots 1..{len(config.robots)}")
        self.config = config
        self.spec = config.robot(robot_id)
        self.id = robot_id
        self.keys = keys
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
        self.inbox = Inbox()
        self.counters = LinkCounters()
        self.sensor_buffer: dict[int, SensorMsg] = {}
        self.lead_ticks: set[int] = set()
        self.abandoned_ticks: set[int] = set()  # the leader died before its lead came
        self.reading: Reading | None = None  # newest reading so far
        self.leader_cmd: Command | None = None  # newest leader velocity so far
        self.last_tick = -1
        self.last_t = 0.0
        self.last_error = ""
        self.stopped_for_silence = False
        self.done = False
        self.ended_by_world = False
        self.use_can = config.can.enabled
        self.lock = threading.Lock()  # the state, shared by Zenoh's callback threads
        self.leader_gone = False
        self.lead_grace_until: float | None = None
        self.serving = False  # alive: data is handled as it arrives
        self.last_heard = time.monotonic()
        self.guard = ReceiveGuard(config, log)  # issue 15: tick/t against our clock
        # What this robot hears of its leader goes through the faults of `lead/<i>-><id>`.
        lead_name = lead_link(self.leader, robot_id)
        self.lead_in = InLink(lead_name, None if self.is_head else
                              build_link(config.faults, lead_name, config.seed))
        self.session: zenoh.Session | None = None
        self.can: RobotCanSide | None = None  # the wheels' frames and the axes' lifecycle
        if self.use_can:
            from robots.can_side import RobotCanSide

            self.can = RobotCanSide(self)

    # --- computing -----------------------------------------------------------------------

    def command_at(self, tick: int, t: float) -> tuple[float, float]:
        """The pure step: the newest reading and leader velocity in, (v_j, w_j) out."""
        if self.is_head:
            return self.trajectory(t)
        reading = self.reading
        if reading is None or t - reading.t > self.safety.max_reading_age + 1e-9:
            self.halted = True
            return 0.0, 0.0  # no fresh sight of the leader: stop rather than guess
        leader = self.leader_cmd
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
        """Answer the oldest buffered tick once its leader's lead is in (if expected)."""
        while self.sensor_buffer:
            tick = min(self.sensor_buffer)
            msg = self.sensor_buffer[tick]
            # A lead of a later tick means this tick's lead will never come (one publisher's
            # messages arrive in order): answer with what we have rather than stall.
            lead_passed = any(k > tick for k in self.lead_ticks)
            if (msg.lead_expected and not self.is_head and tick not in self.lead_ticks
                    and tick not in self.abandoned_ticks and not lead_passed):
                if self.leader_gone and self.lead_grace_until is None:
                    # The world expects the lead but we saw the leader go: either it died
                    # after the world sent this tick (the lead never comes) or it came back
                    # and its token has not reached us yet (the lead comes). Wait a grace
                    # period for the lead: both cases then end the same way in every run.
                    self.lead_grace_until = time.monotonic() + LEAD_GRACE_S
                return
            self.lead_grace_until = None
            del self.sensor_buffer[tick]
            self.lead_ticks = {k for k in self.lead_ticks if k > tick}
            self.abandoned_ticks = {k for k in self.abandoned_ticks if k > tick}
            self._answer(tick, msg.t)

    def _maybe_die(self, t: float) -> None:
        """A scheduled process fault: this robot SIGKILLs itself at its tick, so the kill
        falls on the same simulated instant in every run."""
        if self.schedule.robot_down(self.id, t):
            log.warning("robot %d: scheduled kill at t=%.3f s", self.id, t)
            logging.shutdown()
            os.kill(os.getpid(), signal.SIGKILL)

    # --- inbox ---------------------------------------------------------------------------

    def _on_data(self, kind: str) -> Callable[[zenoh.Sample], None]:
        """Readings, leader velocities and driver frames are handled in Zenoh's callback
        thread, under the lock: each hop down the column costs no thread hand-off. Before
        the robot is alive they wait in the inbox."""
        def callback(sample: zenoh.Sample) -> None:
            item = (kind, str(sample.key_expr), sample.payload.to_bytes())
            with self.lock:
                if not self.serving:
                    self.inbox.queue.put(item)
                    return
                self.last_heard = time.monotonic()
                self._handle(*item)
                if self.done:
                    self.inbox.put("done")
        return callback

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
                self.abandoned_ticks |= set(self.sensor_buffer)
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

    def _on_leader_token(self, sample: zenoh.Sample) -> None:
        kind = "leader_joined" if sample.kind == zenoh.SampleKind.PUT else "leader_left"
        with self.lock:
            if not self.serving:
                self.inbox.put(kind)
                return
            self._handle(kind, str(sample.key_expr), b"")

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
            self.sensor_buffer[msg.tick] = msg
            self._try_lockstep()
        else:
            self._answer(msg.tick, msg.t)

    def _handle_lead(self, key: str, payload: bytes) -> None:
        link = self.lead_in.name
        try:
            items, tick, t = self._leader_items(key, payload)
            if items is None:
                return  # the leader's own stop, or its drives' lifecycle: not a velocity
            self.guard.check(key, tick, t, items, self.leader_cmd)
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
            self.lead_ticks.add(tick)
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

    def _report_error(self) -> None:
        """Mid-run stats carrying last_error: the world shows it in `fleet status`."""
        if self.session is not None:
            self.session.put(self.keys.stats(self.id),
                             encode_stats(self.id, self.counters.as_dict(), self.last_error),
                             encoding=MSGPACK)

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

    # --- the run -------------------------------------------------------------------------

    def run(self, session: zenoh.Session, startup_timeout: float) -> None:
        keys = self.keys
        inbox = self.inbox
        with contextlib.ExitStack() as stack:
            enter = stack.enter_context
            enter(session.declare_subscriber(keys.sensor(self.id), self._on_data("sensor")))
            enter(session.declare_subscriber(keys.control(), self._on_data("control")))
            if not self.is_head:
                enter(session.declare_subscriber(keys.leader_velocity(self.leader, self.use_can),
                                                 self._on_data("lead")))
                enter(session.liveliness().declare_subscriber(
                    keys.alive_robot(self.leader), self._on_leader_token))
            wanted = {"cmd"}
            if self.use_can:
                enter(session.declare_subscriber(keys.can_rx(self.id), self._on_data("can_rx")))
            cmd_pub = enter(session.declare_publisher(
                keys.can_tx(self.id) if self.use_can else keys.command(self.id), encoding=MSGPACK))
            self.cmd_pub, self.session = cmd_pub, session
            enter(cmd_pub.declare_matching_listener(inbox.matching("cmd")))
            name = can_tx_link(self.id) if self.use_can else command_link(self.id)
            # The link's faults act at the world (issue 14); this end only counts.
            self.cmd_out = OutLink(name, cmd_pub, self.counters)
            self.lead_name = lead_link(self.id, self.id + 1)
            # A match alone proves little (a recorder's `**` matches every key); a process
            # declares its token after its subscriptions, so its token proves them.
            enter(session.liveliness().declare_subscriber(
                keys.alive_world(), inbox.tokens("matched", "unmatched", "world"), history=True))
            wanted.add("world")
            if self.has_follower:
                enter(session.liveliness().declare_subscriber(
                    keys.alive_robot(self.id + 1),
                    inbox.tokens("matched", "unmatched", "follower"), history=True))
                wanted.add("follower")
            self.inbox.await_matches(wanted, startup_timeout, f"robot {self.id}")
            if self.can is not None:
                self.can.arm()  # a robot whose drives are not armed does not join
            # Alive only once the world and the follower hear us: nothing sent is lost.
            enter(session.liveliness().declare_token(keys.alive_robot(self.id)))
            log.info("robot %d alive", self.id)
            # Left first: the stop begins (under the lock) before any publisher goes.
            stack.callback(self._halt)
            with self.lock:
                self.serving = True
                self.last_heard = time.monotonic()
            self._serve()
            if self.can is not None:
                self.can.disarm()
            self.guard.log.close()
            session.put(keys.stats(self.id), encode_stats(
                self.id, self._counters_with_faults(), self.last_error,
                controller_errors=0 if self.is_head else self.controller.errors),
                encoding=MSGPACK)
            if self.ended_by_world:
                self._wait_for_world_to_go()

    def _wait_for_world_to_go(self) -> None:
        """The world exits last: compose's `up --exit-code-from world` stops every container
        when the first one exits, so the world's status is the run's only if it goes first."""
        if not self.inbox.await_item(lambda item: item[:2] == ("unmatched", "world")
                                     or item[0] == "stop", WORLD_EXIT_GRACE_S):
            log.warning("robot %d: the world still there %g s after the end", self.id,
                        WORLD_EXIT_GRACE_S)

    def _serve(self) -> None:
        """The main thread keeps the control plane: signals, the end, and the silence
        watchdog; the data arrives in the callback threads."""
        limit = self.safety.max_reading_age
        while True:
            with self.lock:
                if self.done:
                    return
                now = time.monotonic()
                if self.lead_grace_until is not None and now >= self.lead_grace_until:
                    self.abandoned_ticks |= set(self.sensor_buffer)
                    self.lead_grace_until = None
                    self._try_lockstep()
                quiet = now - self.last_heard
                if quiet >= limit:
                    self._on_silence()
                    self.last_heard = now
                    quiet = 0.0
                wait = limit - quiet
                if self.lead_grace_until is not None:
                    wait = min(wait, max(0.0, self.lead_grace_until - now))
            try:
                item = self.inbox.get(timeout=wait)
            except queue.Empty:
                continue
            with self.lock:
                if item[0] in ("sensor", "lead", "can_rx", "control", "leader_joined",
                               "leader_left"):
                    self.last_heard = time.monotonic()
                self._handle(*item)

    def _halt(self) -> None:
        """No callback publishes once this has run (issue 10: undeclared publisher)."""
        with self.lock:
            self.done = True

    def _counters_with_faults(self) -> dict[str, dict[str, int]]:
        for name, n in self.lead_in.fault_stats().items():
            if name not in ("offered", "delivered"):
                self.counters.add(self.lead_in.name, f"fault_{name}", n)
        return self.counters.as_dict()


def main(config: ScenarioConfig, robot_id: int, *, run_id: str, options: SessionOptions,
         startup_timeout: float = 60.0, handle_signals: bool = True) -> None:
    """Serve one robot until the world ends the run or a signal stops it."""
    node = RobotNode(config, robot_id, Keys(run_id))
    if handle_signals:
        node.inbox.stop_on_signals()
    with zenoh.open(make_config(options)) as session:
        node.run(session, startup_timeout)
