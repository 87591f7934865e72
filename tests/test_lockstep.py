"""Unit tests of `robots.lockstep`: which tick a follower may answer, without Zenoh. The real
column (tests/test_fleet_run.py, tests/test_process_faults_run.py) checks the same rules
end to end."""

from __future__ import annotations

import logging
from typing import Any

import pytest

from fleet.node.freshness import ReceiveGuard
from fleet.scenario.config import ScenarioConfig
from fleet.wire.contract import (
    Command,
    CommandMsg,
    MessageError,
    Reading,
    SensorMsg,
    encode_command,
    encode_sensor,
)
from fleet.wire.keys import Keys
from robots.lockstep import LockstepQueue
from robots.logic import RobotLogic


def _reading(tick: int, lead_expected: bool = True) -> SensorMsg:
    return SensorMsg(tick, tick * 0.01, (), lead_expected)


def _ticks(queue: LockstepQueue, leader_gone: bool = False) -> list[int]:
    return [msg.tick for msg in queue.ready(leader_gone)]


def test_a_reading_waits_for_the_lead_of_its_own_tick() -> None:
    queue = LockstepQueue(is_head=False)
    queue.add_reading(_reading(0))
    queue.add_reading(_reading(1))
    assert _ticks(queue) == []
    queue.add_lead(0)
    assert _ticks(queue) == [0]
    queue.add_lead(1)
    assert _ticks(queue) == [1]
    assert not queue.readings and not queue.lead_ticks


def test_the_head_and_ticks_without_a_lead_are_answered_at_once() -> None:
    head = LockstepQueue(is_head=True)
    head.add_reading(_reading(0))
    assert _ticks(head) == [0]
    follower = LockstepQueue(is_head=False)
    follower.add_reading(_reading(3, lead_expected=False))
    assert _ticks(follower) == [3]


def test_a_later_lead_means_the_earlier_one_never_comes() -> None:
    queue = LockstepQueue(is_head=False)
    queue.add_reading(_reading(4))
    queue.add_reading(_reading(5))
    queue.add_lead(5)  # tick 4's lead was lost: one publisher's messages come in order
    assert _ticks(queue) == [4, 5]


def test_a_gone_leader_gets_a_grace_period_then_its_ticks_are_abandoned() -> None:
    queue = LockstepQueue(is_head=False)
    queue.add_reading(_reading(7))
    assert _ticks(queue, leader_gone=True) == []
    assert queue.grace_until is not None
    assert not queue.grace_over(queue.grace_until - 0.1)
    assert queue.grace_over(queue.grace_until)
    assert queue.grace_until is None
    assert _ticks(queue, leader_gone=True) == [7]


def test_abandoning_answers_what_waits_but_not_what_comes_later() -> None:
    queue = LockstepQueue(is_head=False)
    queue.add_reading(_reading(2))
    queue.abandon_waiting()
    queue.add_reading(_reading(3))
    assert _ticks(queue) == [2]
    assert list(queue.readings) == [3]


# --- the follower's leader velocity per tick (robots.logic) --------------------------------

class _Sent:
    """The command publisher's stand-in: what the robot would put, in order."""

    def __init__(self) -> None:
        self.commands: list[tuple[int, float, float]] = []

    def send(self, item: Any, now: float, envelope: Any) -> None:
        self.commands.append((item.tick, item.v, item.w))


def _follower(paper: ScenarioConfig) -> tuple[RobotLogic, _Sent]:
    logic = RobotLogic(paper, 2)
    sent = _Sent()
    logic.cmd_out = sent  # type: ignore[assignment]
    return logic, sent


def _sensor_payload(tick: int) -> bytes:
    t = tick * 0.01
    return encode_sensor(SensorMsg(tick, t, (Reading(tick, t, 1.2, 0.3, 0.1),), True))


def _lead(tick: int, v: float, w: float) -> bytes:
    t = tick * 0.01
    return encode_command(CommandMsg(tick, t, (Command(tick, t, v, w),), (v, w)))


def test_a_tick_is_answered_with_its_own_leads_velocity_even_once_a_later_lead_is_in(
        paper_config: ScenarioConfig) -> None:
    """The world opens the head's next tick early (fleet.world.lockstep), so the head's
    follower can hear the lead of k + 1 before its reading of k: tick k must still be
    answered with the lead of k, as in the order the column usually sees."""
    keys = Keys("t")
    usual, early = _follower(paper_config), _follower(paper_config)
    # The usual order: reading, then lead, tick by tick.
    for k, (v, w) in enumerate([(0.5, 0.1), (0.9, -0.4)]):
        usual[0]._handle("sensor", keys.sensor(2), _sensor_payload(k))
        usual[0]._handle("lead", keys.command(1), _lead(k, v, w))
    # Both leads first, then the readings.
    early[0]._handle("lead", keys.command(1), _lead(0, 0.5, 0.1))
    early[0]._handle("lead", keys.command(1), _lead(1, 0.9, -0.4))
    early[0]._handle("sensor", keys.sensor(2), _sensor_payload(0))
    early[0]._handle("sensor", keys.sensor(2), _sensor_payload(1))
    assert [c[0] for c in usual[1].commands] == [0, 1]
    assert early[1].commands == usual[1].commands
    # Tick 0 answered with tick 1's lead would differ: the test can tell.
    wrong = _follower(paper_config)
    wrong[0]._handle("lead", keys.command(1), _lead(0, 0.9, -0.4))
    wrong[0]._handle("sensor", keys.sensor(2), _sensor_payload(0))
    assert wrong[1].commands[0] != usual[1].commands[0]


def test_a_leaders_velocity_may_be_two_ticks_ahead_a_reading_one(
        paper_config: ScenarioConfig) -> None:
    """The freshness bound in lockstep (fleet.node.freshness): the head's follower can hear
    the lead of k + 2 before its reading of k + 1; nothing else runs that far ahead."""
    guard = ReceiveGuard(paper_config, logging.getLogger("test"))
    keys = Keys("t")
    guard.check(keys.sensor(2), 10, 0.1, (), None, advance=True)

    def lead(tick: int) -> None:
        guard.check(keys.command(1), tick, tick * 0.01, (Command(tick, tick * 0.01, 1, 0),),
                    None, lead=True)

    lead(12)
    with pytest.raises(MessageError, match="ahead"):
        lead(13)
    guard.check(keys.sensor(2), 11, 0.11, (), None)
    with pytest.raises(MessageError, match="ahead"):
        guard.check(keys.sensor(2), 12, 0.12, (), None)
