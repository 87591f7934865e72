"""The robots' answers to the open tick: validated, put through the faults of their link
(`cmd/<j>`, `can/<j>`: faults act where a message is received, issue 14) and counted in
Zenoh's callback thread, so that the world's main thread is woken once per tick, when the
barrier is complete."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Set
from typing import TYPE_CHECKING

import msgspec
import zenoh

from fleet.faults import FaultyLink
from fleet.node.inbox import Inbox
from fleet.node.links import InLink, LinkCounters
from fleet.wire.contract import CanMsg, CommandMsg, MessageError, decode_can, decode_command
from fleet.wire.keys import Keys, can_tx_link, command_link
from fleet.world.summary import WorldStats

if TYPE_CHECKING:
    from fleet.world.guard import WorldGuard

log = logging.getLogger("fleet.world")

Answer = CommandMsg | CanMsg


class Answers:
    """`lock` guards everything Zenoh's thread touches, the shell's `active` set included."""

    def __init__(self, keys: Keys, robot_ids: tuple[int, ...], realtime: bool,
                 counters: LinkCounters, stats: WorldStats, inbox: Inbox,
                 active: Set[int], faults: Callable[[str], FaultyLink | None],
                 lock: threading.RLock | None = None) -> None:
        self.keys, self.robot_ids, self.realtime = keys, robot_ids, realtime
        self._faults = faults
        self.in_links: dict[str, InLink] = {}  # by link name, made on a robot's first answer
        # Each robot's own keys, and its links' names, known up front: no key is parsed and
        # no name formatted per answer (issue 14). Any other key is parsed, as before.
        self.known_keys: dict[str, tuple[int, str]] = {
            **{keys.command(r): (r, command_link(r)) for r in robot_ids},
            **{keys.can_tx(r): (r, can_tx_link(r)) for r in robot_ids}}
        self.counters, self.stats, self.inbox, self.active = counters, stats, inbox, active
        self.lock = threading.RLock() if lock is None else lock  # shared with the roster
        self.tick = 0
        self.running = False
        # The answers to the open tick (None between ticks).
        self.pending: dict[int, Answer] | None = None
        self.frames_in: dict[int, list[CanMsg]] = {}  # CAN envelopes for the next step
        # Issue 15: the freshness rules, and the tick of the command each robot's would replace.
        self.guard: WorldGuard | None = None
        self.held_tick: Callable[[int], int] = lambda robot: -1
        # The lockstep clock's (fleet.world.lockstep): called under `lock` when the open
        # tick's barrier completes; None: the main thread is woken instead.
        self.on_complete: Callable[[], None] | None = None
        # ... and with the robot whose answer to the open tick came in, when that answer
        # did not complete the barrier.
        self.on_answer: Callable[[int], None] | None = None
        # Lockstep: the robot whose next tick the clock opened before the others' (the
        # head), that tick, and the robot's answer to it, held until the tick opens.
        self.ahead: dict[int, int] = {}
        self.early: dict[int, Answer] = {}
        # A step of the pipelined column (`fleet.world.skew`): the tick each robot in it
        # answers (None in a barrier tick, where every robot answers `tick`).
        self.expect: dict[int, int] | None = None
        # In a window of the pipelined column: each robot's own tick (`Pipeline.tick_of`).
        self.pipelined: Callable[[int], int] | None = None

    def callback(self, kind: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            with self.lock:
                robot = self.handle(kind, str(sample.key_expr), sample.payload.to_bytes())
                if self.complete():
                    if self.on_complete is not None:
                        self.on_complete()
                    else:
                        self.inbox.put("barrier")
                elif robot is not None and self.on_answer is not None:
                    self.on_answer(robot)
        return on_sample

    def tick_of(self, robot: int) -> int:
        """The tick a robot is at: the open tick, or in a pipelined window its own."""
        return self.tick if self.pipelined is None else self.pipelined(robot)

    def complete(self) -> bool:
        """Whether every robot in the barrier answered the open tick (call under `lock`)."""
        return self.pending is not None and self.pending.keys() >= self._barrier()

    def _barrier(self) -> Set[int]:
        return self.active if self.expect is None else self.active & self.expect.keys()

    def missing(self) -> list[int]:
        with self.lock:
            return sorted(self._barrier() - (self.pending or {}).keys())

    def open(self, k: int) -> None:
        """Tick k opens, with the answers to it that came while it was open for one robot
        only (`ahead`)."""
        with self.lock:
            self.tick, self.expect = k, None
            self.pending = {r: a for r, a in self.early.items() if a.tick == k}
            self.early.clear()
            self.ahead = {r: tick for r, tick in self.ahead.items() if tick > k}

    def open_step(self, expect: dict[int, int]) -> None:
        """A step of the pipelined column opens: robot r answers its tick `expect[r]`; `tick`
        is the column's tail (what the status and the events name)."""
        with self.lock:
            self.expect, self.pending = expect, {}
            self.tick = min(expect.values())
            self.early.clear()
            self.ahead.clear()

    def close(self) -> dict[int, Answer]:
        """The answers of the tick; what arrives from now on is late."""
        with self.lock:
            pending, self.pending = self.pending or {}, None
            return pending

    def take_frames(self) -> dict[int, list[CanMsg]]:
        with self.lock:
            frames, self.frames_in = self.frames_in, {}
            return dict(sorted(frames.items()))  # robot order: arrival order is not the run's

    def handle(self, kind: str, key: str, payload: bytes) -> int | None:
        """A robot's answer to a tick: (v, w) commands, or CAN frames for its drivers.
        Returns the robot if its answer to the open tick was taken (None otherwise)."""
        robot = 0  # a key without a robot id is counted on link cmd/0
        link_of = can_tx_link if kind == "can" else command_link
        try:
            known = self.known_keys.get(key)
            if known is None:
                robot = self.keys.robot_of(key)
                if robot not in self.robot_ids:
                    raise MessageError(key, "key", f"robot {robot} is not in this run")
                link = link_of(robot)
            else:
                robot, link = known
            msg: Answer = (decode_can if kind == "can" else decode_command)(key, payload)
            expect = self.expect
            # In a step, the tick asked of the robot; one outside the step is at its own.
            at = self.tick if expect is None else expect.get(robot)
            if at is None:
                at = self.tick_of(robot)
            rule = None if self.guard is None else self.guard.answer_rule(
                msg, self.ahead.get(robot, at), self.held_tick(robot))
            if rule is not None:  # issue 15: tick and t against the world's clock
                raise MessageError(key, "tick/t", rule)
        except MessageError as exc:
            self.counters.add(link_of(robot), "invalid")
            self.stats.last_error[robot] = str(exc)
            if self.guard is None:
                log.warning("dropped invalid command: %s", exc)
            else:
                self.guard.refused(f"invalid command {link_of(robot)}", exc)
            return None
        if isinstance(msg, CanMsg) and msg.lifecycle:
            # Outside the tick clock: the main thread serves it, even while no tick is open.
            self.inbox.put("lifecycle", key, payload)
            return None
        msg = self._through_link(link, msg)
        self.counters.add(link, "received",
                          len(msg.frames if isinstance(msg, CanMsg) else msg.commands))
        self.stats.last_command_tick[robot] = msg.tick
        if isinstance(msg, CanMsg) and msg.tick <= self.tick and self.running:
            # A bus has no ticks: every frame reaches the drivers, even a late one.
            self.frames_in.setdefault(robot, []).append(msg)
        if msg.tick > self.tick and self.ahead.get(robot) == msg.tick:
            self.early[robot] = msg  # its tick opened for this robot alone, so far
        elif self.pending is None or msg.tick < at:
            self.counters.add(link, "late")
            self.stats.bump(self.stats.late_commands, robot)
        elif (msg.tick == at and (self.expect is None or robot in self.expect)) \
                or self.realtime:
            self.pending[robot] = msg
            return robot
        else:
            self.counters.add(link, "invalid")
            self.stats.last_error[robot] = f"{key}: answer to future tick {msg.tick}"
        return None

    def _through_link(self, link: str, msg: Answer) -> Answer:
        """The message with its data as delivered through the link's faults; a robot's own
        stop passes them, as it would on its own wiring."""
        if msg.stop:
            return msg
        into = self.in_links.get(link)
        if into is None:
            into = self.in_links[link] = InLink(link, self._faults(link))
        if isinstance(msg, CanMsg):
            frames = into.receive(msg.frames, msg.t)
            return msg if frames is msg.frames else msgspec.structs.replace(msg, frames=frames)
        commands = into.receive(msg.commands, msg.t)
        # A link without faults hands the tuple back: no copy of the message then.
        return msg if commands is msg.commands else msgspec.structs.replace(
            msg, commands=commands)
