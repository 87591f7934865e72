"""The world shell and the robot nodes driven in one process over `fleet.node.local`
(no Zenoh session): node logic tested alone, and checked against the real fleet."""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from fleet_helpers import PAPER, run_fleet, wait_until

from fleet.node.local import LocalBus, key_matches
from fleet.scenario.config import load_config
from fleet.wire.contract import Reading, SensorMsg, decode_command, encode_sensor
from fleet.wire.keys import Keys
from fleet.world.shell import WorldNode
from robots.node import RobotNode
from sim_world.backend import SimWorld


@pytest.mark.parametrize(("pattern", "key", "expected"), [
    ("fleet/r/robot/*/cmd", "fleet/r/robot/2/cmd", True),
    ("fleet/r/robot/*/cmd", "fleet/r/robot/2/lead", False),
    ("fleet/r/**", "fleet/r/robot/2/cmd", True),
    ("fleet/r/**", "fleet/r", True),
    ("fleet/**/cmd", "fleet/r/robot/2/cmd", True),
    ("fleet/*", "fleet/r/robot", False),
])
def test_key_expressions_match_as_zenoh_defines_them(pattern: str, key: str,
                                                      expected: bool) -> None:
    assert key_matches(pattern, key) is expected


class _StopsAt(RobotNode):
    """A robot that stops as SIGTERM stops it (`_handle("stop")`), once it has answered its
    reading of tick `tick`, in the callback itself: so at that tick whatever the machine's
    speed (in one process the 200 ticks can take 45 ms, less than a poll of the world's
    clock, and less than the main thread may take to wake for an inbox item)."""

    def __init__(self, *args: Any, tick: int, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.stop_tick = tick

    def _handle(self, kind: str, key: str, payload: bytes) -> None:
        super()._handle(kind, key, payload)
        if kind == "sensor" and self.last_tick >= self.stop_tick and not self.done:
            super()._handle("stop", "SIGTERM", b"")


def _run_in_process(config_path: Path, out: Path, duration: float,
                    stop_robot: int | None = None, stop_tick: int = 50) -> dict:
    config = load_config(config_path, {"duration": duration})
    keys = Keys("local")
    bus = LocalBus()
    world = WorldNode(config, SimWorld(config), keys, out, progress=None)
    robots = [_StopsAt(config, r.id, keys, tick=stop_tick) if r.id == stop_robot
              else RobotNode(config, r.id, keys) for r in config.robots]
    summary: dict = {}
    threads = [threading.Thread(target=lambda: summary.update(
        world.run(bus.session(), startup_timeout=10.0)), daemon=True)]
    threads += [threading.Thread(target=node.run, args=(bus.session(), 10.0), daemon=True)
                for node in robots]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60.0)
    bus.close()
    assert not any(t.is_alive() for t in threads), "a node did not finish"
    return summary


def test_an_in_process_run_equals_the_distributed_run(tmp_path: Path) -> None:
    local = _run_in_process(PAPER, tmp_path / "local", 3.0)
    assert local["outcome"] == "completed" and local["ticks_completed"] == 300
    result = run_fleet("run", str(PAPER), "--out", str(tmp_path / "real"), "--duration", "3",
                       "--no-figures", "--quiet")
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "local" / "errors.csv").read_text() == \
        (tmp_path / "real" / "errors.csv").read_text()
    assert (tmp_path / "local" / "states.csv").read_text() == \
        (tmp_path / "real" / "states.csv").read_text()


def test_a_robot_that_stops_is_lost_and_the_world_goes_on(tmp_path: Path) -> None:
    summary = _run_in_process(PAPER, tmp_path / "local", 2.0, stop_robot=3)
    assert summary["outcome"] == "robot_lost"
    assert summary["error"].startswith("robot 3 left at t=0.510 s (tick 51)"), summary["error"]
    assert summary["ticks_completed"] == 200


class _ServesLate(RobotNode):
    """A robot that, as it begins to serve, gets one more reading and has it delivered
    before its main thread goes on: as a restarted robot is streamed readings while it
    starts (the world does not wait for a robot out of its barrier)."""

    def __init__(self, *args: Any, just_before: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.just_before = just_before

    def _serve(self) -> None:
        self.just_before()
        super()._serve()


def test_a_robot_answers_the_readings_of_its_start_up_in_order_with_the_next(
        tmp_path: Path) -> None:
    config = load_config(PAPER, {"duration": 5.0})
    keys = Keys("local")
    bus = LocalBus()
    us = bus.session()
    answered: queue.SimpleQueue[int] = queue.SimpleQueue()
    world = us.liveliness().declare_token(keys.alive_world())

    def reading(tick: int) -> None:
        t = tick * config.dt
        us.put(keys.sensor(3), encode_sensor(
            SensorMsg(tick, t, (Reading(tick, t, 1.0, 0.1, 0.1),), False)))

    def one_more() -> None:
        reading(103)
        time.sleep(0.3)  # delivered by the bus's thread meanwhile

    robot = _ServesLate(config, 3, keys, just_before=one_more)
    thread = threading.Thread(target=robot.run, args=(bus.session(), 10.0), daemon=True)
    thread.start()
    try:
        wait_until(lambda: bus._has_subscriber(keys.sensor(3)), 10.0, "its subscription")
        for tick in (100, 101, 102):  # before it can serve: the world does not hear it yet
            reading(tick)
        cmd = us.declare_subscriber(keys.command(3), lambda sample: answered.put(
            decode_command(str(sample.key_expr), sample.payload.to_bytes()).tick))
        ticks = [answered.get(timeout=10.0) for _ in range(4)]
        assert ticks == [100, 101, 102, 103]
        reading(104)  # and it goes on: its clock followed every one
        assert answered.get(timeout=10.0) == 104
        assert robot.counters.as_dict().get("sensor/3", {}).get("invalid", 0) == 0
    finally:
        robot.inbox.put("stop", "SIGTERM")
        thread.join(timeout=10.0)
        bus.close()
    assert not thread.is_alive()
    cmd.undeclare()
    world.undeclare()
