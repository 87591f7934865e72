"""The world shell and the robot nodes driven in one process over `fleet.node.local`
(no Zenoh session): node logic tested alone, and checked against the real fleet."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from fleet_helpers import PAPER, run_fleet, wait_until

from fleet.node.local import LocalBus, key_matches
from fleet.scenario.config import load_config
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


def _run_in_process(config_path: Path, out: Path, duration: float,
                    stop_robot: int | None = None) -> dict:
    config = load_config(config_path, {"duration": duration})
    keys = Keys("local")
    bus = LocalBus()
    world = WorldNode(config, SimWorld(config), keys, out, progress=None)
    robots = [RobotNode(config, r.id, keys) for r in config.robots]
    summary: dict = {}
    threads = [threading.Thread(target=lambda: summary.update(
        world.run(bus.session(), startup_timeout=10.0)), daemon=True)]
    threads += [threading.Thread(target=node.run, args=(bus.session(), 10.0), daemon=True)
                for node in robots]
    for thread in threads:
        thread.start()
    if stop_robot is not None:
        wait_until(lambda: world.answers.running, 20.0, "the world clock to start")
        robots[stop_robot - 1].inbox.put("stop", "SIGTERM")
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
    assert "robot 3" in summary["error"]
    assert summary["ticks_completed"] == 200
