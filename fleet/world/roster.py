"""Who is in the run: the robots alive (liveliness token), subscribed to their readings
(matched), in the lockstep barrier (active), lost mid-run and back again (rejoined).

Pure of Zenoh: the shell hands it what the inbox says, so that the rules (a scheduled kill
is no lost robot, an unscheduled death is, a lost robot alive and subscribed again rejoins)
are tested alone (tests/test_roster.py)."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Protocol

from fleet.faults import ProcessSchedule
from fleet.world.guard import RouterLost

log = logging.getLogger("fleet.world")


class Events(Protocol):
    """Where the roster writes what happened (`fleet.world.events.EventLog`)."""

    def event(self, t: float, kind: str, target: str, **params: Any) -> None: ...


class Roster:
    """`active` is shared with `fleet.world.answers.Answers`, which reads it in Zenoh's
    thread: it changes under `lock` (the answers' lock), where Zenoh's thread can see it."""

    def __init__(self, robot_ids: tuple[int, ...], schedule: ProcessSchedule, events: Events,
                 router_lost: Callable[[], bool] = lambda: False,
                 lock: threading.RLock | None = None) -> None:
        self.robot_ids, self.schedule, self.events = robot_ids, schedule, events
        self.router_lost = router_lost
        self.lock = threading.RLock() if lock is None else lock
        self.alive: set[int] = set()
        self.matched: set[int] = set()
        self.active: set[int] = set(robot_ids)  # robots in the lockstep barrier
        self.lost: dict[int, str] = {}  # unscheduled robot deaths, until they rejoin
        self.rejoined: list[dict[str, Any]] = []  # lost robots that came back

    def ready(self, robot: int) -> bool:
        """Alive and subscribed to its readings: it can take part in a tick."""
        return robot in self.alive and robot in self.matched

    def everyone_ready(self) -> bool:
        return self.alive >= set(self.robot_ids) and self.matched >= set(self.robot_ids)

    def not_ready(self) -> str:
        everyone = set(self.robot_ids)
        return (f"missing {sorted(everyone - self.alive)}, "
                f"not subscribed {sorted(everyone - self.matched)}")

    def matching(self, robot: int, matched: bool) -> None:
        """Its reading publisher gained or lost its subscriber."""
        (self.matched.add if matched else self.matched.discard)(robot)

    def joined(self, robot: int, t: float) -> None:
        self.events.event(t, "robot_joined", f"robot:{robot}")
        log.info("robot %d joined at t=%.3f s", robot, t)
        self.alive.add(robot)

    def left(self, robot: int, t: float, tick: int, running: bool) -> bool:
        """A robot's token vanished. True if it leaves the barrier mid-run (its wheels then
        stand where it died); unscheduled, it is lost until it comes back, and the run goes
        on without it, as a real column would, and ends in error. A lost router (every
        token vanishing at once) raises `RouterLost` instead."""
        self.events.event(t, "robot_left", f"robot:{robot}")
        log.info("robot %d left at t=%.3f s", robot, t)
        self.alive.discard(robot)
        self.matched.discard(robot)
        if not running or robot not in self.robot_ids:
            return False
        scheduled = self.schedule.robot_down(robot, t)
        self.active.discard(robot)
        if not scheduled and self.router_lost():
            raise RouterLost(f"the world lost its router at t={t:.3f} s (tick {tick})")
        self.events.event(t, "robot_killed" if scheduled else "robot_lost", f"robot:{robot}")
        if not scheduled:
            self.lost[robot] = f"robot {robot} left at t={t:.3f} s (tick {tick})"
            log.error("robot %d lost at t=%.3f s: going on without it", robot, t)
        return True

    def readmit_returned(self, t: float) -> list[int]:
        """Lost robots alive and subscribed again (a container killed and started again,
        its id claimed back) rejoin the barrier at this tick, as restarted ones do."""
        with self.lock:
            back = sorted(r for r in self.lost if self.ready(r))
            self.active.update(back)
        for robot in back:
            left = self.lost.pop(robot)
            self.rejoined.append({"robot": robot, "lost": left, "rejoined_t": round(t, 9)})
            self.events.event(t, "robot_rejoined", f"robot:{robot}")
            log.warning("robot %d rejoined at t=%.3f s", robot, t)
        return back

    def restarted(self, robot: int, t: float) -> None:
        """A scheduled restart is back: it takes part in the barrier again."""
        self.active.add(robot)
        self.events.event(t, "robot_restarted", f"robot:{robot}")
