"""The world's part of the process-fault schedule, tick by tick: it kills itself when its
scheduled kill falls (the launcher restarts it, and it resumes from the run folder), asks
the launcher for the robots' scheduled restarts and waits for them to be back; lost robots
that came back on their own rejoin (`fleet.world.roster`).

The robots carry out their own kills (`robots.node`), the launcher its restarts; all of them
read one `fleet.faults.ProcessSchedule`, so that the schedule has one meaning."""

from __future__ import annotations

import functools
import logging
import os
import signal
from collections.abc import Callable
from typing import Any

from fleet.faults import ProcessSchedule
from fleet.world.roster import Events, Roster

log = logging.getLogger("fleet.world")


class RobotLost(Exception):
    """A robot did not come back from its scheduled restart in time."""


def kill_self() -> None:
    """The scheduled world fault is a SIGKILL, as an operator's would be: no clean-up."""
    logging.shutdown()
    os.kill(os.getpid(), signal.SIGKILL)


class ProcessFaults:
    """`at(t, timeout)` once per tick, before the readings go out."""

    def __init__(self, schedule: ProcessSchedule, roster: Roster, events: Events, *,
                 resume: bool, tell_launcher: Callable[[dict[str, Any]], None],
                 wait: Callable[[Callable[[], bool], float], bool],
                 flush: Callable[[], None], kill: Callable[[], None] = kill_self) -> None:
        self.schedule, self.roster, self.events = schedule, roster, events
        # A resumed world is the one that was killed: its kill is behind it.
        self.resume = resume
        self.tell_launcher, self.wait, self.flush, self.kill = tell_launcher, wait, flush, kill

    def quiet_at(self, t: float) -> bool:
        """Whether `at(t)` neither kills the world nor waits for a restart (it may still
        readmit a returned robot): the tick starting at t can begin in any thread."""
        return (self.resume or self.schedule.world_kill_at(t) is None) \
            and not self.schedule.restart_due(t)

    def at(self, t: float, timeout: float) -> None:
        """Lost robots that are back rejoin; the world kill and the robot restarts that fall
        on the tick starting at t. Raises `RobotLost` if a restarted robot is not alive and
        subscribed within `timeout` s."""
        self.roster.readmit_returned(t)
        fault = None if self.resume else self.schedule.world_kill_at(t)
        if fault is not None:
            self.events.event(t, "world_killed", "world", downtime_s=fault.down_until - t)
            log.warning("scheduled world kill at t=%.3f s", t)
            self.flush()  # the fault is the kill, not the loss of 50 ms of rows
            self.kill()
        for robot in self.schedule.restarts_due(t):
            if robot in self.roster.active:
                continue
            self.tell_launcher({"request": "start", "robot": robot, "t": t})
            self.events.event(t, "robot_restart_requested", f"robot:{robot}")
            if not self.wait(functools.partial(self.roster.ready, robot), timeout):
                raise RobotLost(f"robot {robot} did not come back by t={t:.3f} s")
            self.roster.restarted(robot, t)
