"""The scenario `fleet run` hands to its robots (fleet.scenario.handoff, issue 14): the
config a robot decodes is the one the launcher loaded, field for field; the robot reads it
instead of its CONFIG; a bad hand-over is one clear line, not a traceback."""

from __future__ import annotations

import dataclasses
import os
import subprocess
from pathlib import Path

import pytest
import yaml
from fleet_helpers import PAPER, ROOT, fleet_cmd

from fleet.node.session import free_loopback_port
from fleet.preflight import load_scenario
from fleet.scenario.handoff import decode, encode, handoff_fd
from fleet.scenario.runtime import ScenarioConfig

SHIPPED = sorted(p for p in (ROOT / "configs").rglob("*.yaml") if "sweeps" not in p.parts)
EXIT_CONFIG = 2

# Every kind of fault, with the values JSON could not carry (inf) and tuples in lists.
FAULTS = {
    "links": [{"match": "cmd/2", "delay": 0.02, "jitter": 0.01, "loss": 0.1,
               "partitions": [[5.0, ".inf"]]},
              {"match": "*", "burst": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.5}}],
    "sensors": [{"robot": 2, "bias": {"l": 0.1}, "dropout": 0.2, "outages": [[1.0, 2.0]]},
                {"robot": "*", "noise_std": [0.01, 0.0, 0.02], "frozen": [[3.0, ".inf"]]}],
    "processes": [{"target": "robot:3", "kill_at": 3.0, "restart_at": 4.0}],
}


def _same(config: ScenarioConfig) -> None:
    back = decode(encode(config))
    assert back == dataclasses.replace(config, feasibility=())
    assert repr(back) == repr(dataclasses.replace(config, feasibility=()))  # types too


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_shipped_scenario_comes_back_field_for_field(path: Path) -> None:
    _same(load_scenario(path, {}, allow_infeasible=True))


def test_faults_and_overrides_come_back_exactly(tmp_path: Path) -> None:
    raw = yaml.safe_load(PAPER.read_text())
    raw["faults"] = FAULTS
    path = tmp_path / "faults.yaml"
    path.write_text(yaml.safe_dump(raw).replace("'.inf'", ".inf"))
    config = load_scenario(path, {"robots[2].d": 1.25, "seed": 7, "clock": "realtime"})
    assert config.faults.links[0][1].partitions == ((5.0, float("inf")),)
    _same(config)


def _robot(config_arg: str, fd: int, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(fleet_cmd("robot", config_arg, "--run-id", "handoff", "--resolved-fd",
                                    str(fd), "--startup-timeout", "0.5", *args),
                          cwd=ROOT, capture_output=True, text=True, timeout=60,
                          pass_fds=(fd,))


def test_a_robot_reads_the_handed_scenario_not_its_config_file() -> None:
    """Handed paper (3 robots) with column10.yaml (10 robots) as CONFIG: robot 5 is out of
    range, so the robot did not read the file."""
    fd = handoff_fd(load_scenario(PAPER, {}))
    assert fd is not None
    try:
        result = _robot(str(ROOT / "configs" / "column10.yaml"), fd, "--id", "5")
    finally:
        os.close(fd)
    assert result.returncode == EXIT_CONFIG, result.stderr
    assert result.stderr.strip().splitlines() == [
        f"config error: {ROOT / 'configs' / 'column10.yaml'}: --id: the scenario has robots "
        f"1..3, got 5"]


@pytest.mark.parametrize("content,extra,message", [
    (b"not msgpack at all", (), "not a scenario handed over by fleet run"),
    (None, ("--set", "seed=3"), "the scenario handed over is final"),
], ids=["garbage", "with --set"])
def test_a_bad_hand_over_is_one_line_and_exit_2(content: bytes | None, extra: tuple[str, ...],
                                                message: str) -> None:
    if content is None:
        fd = handoff_fd(load_scenario(PAPER, {}))
        assert fd is not None
    else:
        fd = os.memfd_create("garbage")
        os.write(fd, content)
    try:
        result = _robot(str(PAPER), fd, "--id", "2", *extra)
    finally:
        os.close(fd)
    assert result.returncode == EXIT_CONFIG, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


def test_the_world_reads_the_handed_scenario_not_its_config_file(tmp_path: Path) -> None:
    """`fleet run` hands its world the scenario too: handed paper (3 robots) with
    column10.yaml (10 robots) as CONFIG, the world waits for robots 1..3."""
    fd = handoff_fd(load_scenario(PAPER, {}))
    assert fd is not None
    try:
        result = subprocess.run(fleet_cmd(
            "world", str(ROOT / "configs" / "column10.yaml"), "--run-id", "handoff",
            "--resolved-fd", str(fd), "--out", str(tmp_path / "run"), "--listen",
            f"tcp/127.0.0.1:{free_loopback_port()}", "--startup-timeout", "0.5"),
            capture_output=True, text=True, timeout=60, pass_fds=(fd,))
    finally:
        os.close(fd)
    assert result.returncode != 0  # no robot came
    assert "waiting for robots [1, 2, 3]" in result.stderr, result.stderr
