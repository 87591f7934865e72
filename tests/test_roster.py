"""Who is in the run, and the world's part of the process-fault schedule, without Zenoh:
the rules a user reads in events.jsonl and the summary (a scheduled kill is no lost robot,
an unscheduled death is, a lost robot back rejoins, a restart is asked for once)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from fleet.faults import ProcessSchedule
from fleet.scenario.faultspec import ProcessFault
from fleet.world.guard import RouterLost
from fleet.world.process_faults import ProcessFaults, RobotLost
from fleet.world.roster import Roster

ROBOTS = (1, 2, 3)
DT = 0.01


class Recorded:
    """The events as events.jsonl would hold them: (t, kind, target)."""

    def __init__(self) -> None:
        self.lines: list[tuple[float, str, str]] = []

    def event(self, t: float, kind: str, target: str, **params: Any) -> None:
        self.lines.append((round(t, 9), kind, target))

    def kinds(self, target: str) -> list[str]:
        return [kind for _, kind, who in self.lines if who == target]


def _roster(*faults: ProcessFault, router_lost: Callable[[], bool] = lambda: False
            ) -> tuple[Roster, Recorded]:
    events = Recorded()
    roster = Roster(ROBOTS, ProcessSchedule(faults, DT), events, router_lost=router_lost)
    for robot in ROBOTS:
        roster.joined(robot, 0.0)
        roster.matching(robot, True)
    return roster, events


def test_everyone_is_ready_only_when_alive_and_subscribed() -> None:
    roster = Roster(ROBOTS, ProcessSchedule((), DT), Recorded())
    roster.joined(1, 0.0)
    roster.joined(2, 0.0)
    roster.matching(1, True)
    assert not roster.everyone_ready()
    assert roster.not_ready() == "missing [3], not subscribed [2, 3]"
    roster.joined(3, 0.0)
    roster.matching(2, True)
    roster.matching(3, True)
    assert roster.everyone_ready()


def test_a_scheduled_kill_is_not_a_lost_robot() -> None:
    roster, events = _roster(ProcessFault("robot:2", 10.0, 12.0))
    assert roster.left(2, 10.0, 1000, running=True)
    assert 2 not in roster.active and 2 not in roster.alive
    assert roster.lost == {}
    assert events.kinds("robot:2")[-2:] == ["robot_left", "robot_killed"]


def test_an_unscheduled_death_is_a_lost_robot_and_the_barrier_goes_on_without_it() -> None:
    roster, events = _roster(ProcessFault("robot:2", 10.0, 12.0))
    assert roster.left(3, 5.0, 500, running=True)
    assert roster.active == {1, 2}
    assert roster.lost == {3: "robot 3 left at t=5.000 s (tick 500)"}
    assert events.kinds("robot:3")[-1] == "robot_lost"
    # Robot 2 dying outside its scheduled window is lost too.
    roster.left(2, 13.0, 1300, running=True)
    assert set(roster.lost) == {2, 3}


def test_a_robot_leaving_before_the_clock_runs_is_not_lost() -> None:
    roster, events = _roster()
    assert not roster.left(2, 0.0, 0, running=False)
    assert roster.active == set(ROBOTS) and roster.lost == {}
    assert "robot_lost" not in events.kinds("robot:2")


def test_a_lost_router_is_not_a_lost_robot() -> None:
    roster, _ = _roster(router_lost=lambda: True)
    with pytest.raises(RouterLost, match="lost its router at t=5.000 s"):
        roster.left(2, 5.0, 500, running=True)
    assert roster.lost == {}


def test_a_lost_robot_alive_and_subscribed_again_rejoins() -> None:
    roster, events = _roster()
    roster.left(3, 5.0, 500, running=True)
    roster.joined(3, 6.0)
    assert roster.readmit_returned(6.0) == []  # alive, but not yet hearing its readings
    roster.matching(3, True)
    assert roster.readmit_returned(6.5) == [3]
    assert roster.active == set(ROBOTS) and roster.lost == {}
    assert roster.rejoined == [{"robot": 3, "lost": "robot 3 left at t=5.000 s (tick 500)",
                                "rejoined_t": 6.5}]
    assert events.kinds("robot:3")[-1] == "robot_rejoined"


class _Launcher:
    def __init__(self, roster: Roster, comes_back: bool) -> None:
        self.roster, self.comes_back = roster, comes_back
        self.requests: list[dict[str, Any]] = []

    def tell(self, message: dict[str, Any]) -> None:
        self.requests.append(message)

    def wait(self, until: Callable[[], bool], timeout: float) -> bool:
        if self.comes_back:  # the restarted process declares its token and subscribes
            robot = self.requests[-1]["robot"]
            self.roster.joined(robot, self.requests[-1]["t"])
            self.roster.matching(robot, True)
        return until()


def _faults(roster: Roster, events: Recorded, launcher: _Launcher, kills: list[str],
            resume: bool = False) -> ProcessFaults:
    return ProcessFaults(roster.schedule, roster, events, resume=resume,
                         tell_launcher=launcher.tell, wait=launcher.wait,
                         flush=lambda: kills.append("flushed"),
                         kill=lambda: kills.append("killed"))


def test_a_scheduled_restart_is_asked_for_once_and_the_robot_rejoins_the_barrier() -> None:
    roster, events = _roster(ProcessFault("robot:2", 10.0, 12.0))
    launcher, kills = _Launcher(roster, comes_back=True), []
    faults = _faults(roster, events, launcher, kills)
    roster.left(2, 10.0, 1000, running=True)
    for k in range(1000, 1300):
        faults.at(k * DT, 5.0)
    assert launcher.requests == [{"request": "start", "robot": 2, "t": 12.0}]
    assert 2 in roster.active and roster.lost == {}
    assert events.kinds("robot:2")[-3:] == ["robot_restart_requested", "robot_joined",
                                            "robot_restarted"]
    assert kills == []


def test_a_restarted_robot_that_does_not_come_back_ends_the_run() -> None:
    roster, events = _roster(ProcessFault("robot:2", 10.0, 12.0))
    faults = _faults(roster, events, _Launcher(roster, comes_back=False), [])
    roster.left(2, 10.0, 1000, running=True)
    with pytest.raises(RobotLost, match="robot 2 did not come back by t=12.000 s"):
        faults.at(12.0, 5.0)


def test_the_world_kills_itself_on_its_tick_after_flushing_and_not_once_resumed() -> None:
    roster, events = _roster(ProcessFault("world", 3.0, 4.0))
    kills: list[str] = []
    faults = _faults(roster, events, _Launcher(roster, True), kills)
    for k in range(0, 400):
        faults.at(k * DT, 5.0)
    assert kills == ["flushed", "killed"]
    assert [line for line in events.lines if line[2] == "world"] == [(3.0, "world_killed",
                                                                      "world")]
    resumed: list[str] = []
    faults = _faults(roster, Recorded(), _Launcher(roster, True), resumed, resume=True)
    for k in range(300, 400):
        faults.at(k * DT, 5.0)
    assert resumed == []
