"""Unit tests of `robots.lockstep`: which tick a follower may answer, without Zenoh. The real
column (tests/test_fleet_run.py, tests/test_process_faults_run.py) checks the same rules
end to end."""

from __future__ import annotations

from fleet.wire.contract import SensorMsg
from robots.lockstep import LockstepQueue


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
