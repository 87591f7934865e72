"""What the robots report of themselves (their stats messages): each one's link counters,
last error and controller errors, taken only from the key the robot may publish on."""

from __future__ import annotations

import contextlib
from collections.abc import Callable

from fleet.wire.contract import MessageError, decode_controller_errors
from fleet.world.guard import WorldGuard


class RobotReports:
    def __init__(self, guard: WorldGuard) -> None:
        self.guard = guard
        self.links: dict[int, dict[str, dict[str, int]]] = {}
        self.errors: dict[int, str] = {}
        self.controller_errors: dict[int, int] = {}  # ticks each robot's controller failed
        self.refused: dict[int, str] = {}  # robots that gave up before joining (their error)

    def take(self, key: str, payload: bytes, not_joined: Callable[[int], bool]) -> None:
        """One stats message; a robot that reports an error before it joined gave up
        (e.g. its axes never reached closed loop), and the run will not start."""
        got = self.guard.stats(key, payload)  # identity from the key, else refused
        if got is None:
            return
        robot, links, last_error = got
        self.links[robot], self.errors[robot] = links, last_error
        with contextlib.suppress(MessageError):
            self.controller_errors[robot] = decode_controller_errors(key, payload)
        if last_error and not_joined(robot):
            self.refused[robot] = last_error

    def refusal(self) -> str | None:
        """Why the run does not start (every robot that gave up), or None."""
        if not self.refused:
            return None
        return "; ".join(self.refused[r] for r in sorted(self.refused))
