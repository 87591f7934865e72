"""What a robot process loads (issue 14: memory per robot). Every robot of a run is its own
interpreter, so a module it imports for nothing costs N times: the `fleet` parser is built
by every process, and it must not pull in the viewer, the recorder, the sweep or CAN."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from fleet_helpers import PAPER, ROOT, ticking_run

from fleet.preflight import load_scenario
from fleet.scenario.handoff import handoff_fd

# Top-level packages a robot of a plain (no CAN, no faults) run has no use for.
NOT_IN_A_ROBOT = {"numpy", "matplotlib", "foxglove", "mcap", "can", "cantools", "mujoco",
                  "zstandard", "websockets", "sqlite3",
                  # `--print-completion`'s, with the hashlib (libcrypto) it loads: ~9 MiB
                  "shtab", "hashlib"}
# Modules, by full name: importlib.metadata (plugins, `--version`) is ~4.6 MiB with the
# zipfile, email and csv it loads; a robot of built-in names never looks a plugin up.
NOT_IN_A_ROBOT_MODULES = {"importlib.metadata", "zipfile", "email"}

ROBOT_PATH = f"""
import json, sys
from fleet.cli import build_parser
from fleet.commands import _load
args = build_parser().parse_args(["robot", {str(PAPER)!r}, "--id", "2", "--run-id", "x"])
config, _ = _load(args)
import robots.node
print(json.dumps(sorted(sys.modules)))
"""


def test_a_robot_loads_neither_the_viewer_nor_can_nor_numpy() -> None:
    result = subprocess.run([sys.executable, "-c", ROBOT_PATH], capture_output=True,
                            text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    modules = set(json.loads(result.stdout.splitlines()[-1]))
    loaded = {m.split(".")[0] for m in modules}
    assert {"zenoh", "robots", "fleet"} <= loaded  # it did load the robot
    assert not loaded & NOT_IN_A_ROBOT, sorted(loaded & NOT_IN_A_ROBOT)
    assert not modules & NOT_IN_A_ROBOT_MODULES, sorted(modules & NOT_IN_A_ROBOT_MODULES)


# What `fleet run` loads once for all its robots (fleet.scenario.handoff): a robot it
# started parses no YAML and validates nothing again (~1.7 MiB, and for 100 robots ~40 ms
# of CPU each).
NOT_IN_A_HANDED_ROBOT = {"yaml", "fleet.scenario.load", "fleet.scenario.model",
                         "fleet.scenario.typed", "fleet.preflight", "fleet.scenario.config"}

HANDED_ROBOT_PATH = f"""
import json, sys
from fleet.cli import build_parser
from fleet.commands import _load
args = build_parser().parse_args(["robot", {str(PAPER)!r}, "--id", "2", "--run-id", "x",
                                  "--resolved-fd", sys.argv[1]])
config, _ = _load(args)
import robots.node
assert config.robot(2).d == 1.0
print(json.dumps(sorted(sys.modules)))
"""


def test_a_robot_that_fleet_run_starts_loads_no_yaml() -> None:
    fd = handoff_fd(load_scenario(PAPER, {}))
    assert fd is not None
    try:
        result = subprocess.run([sys.executable, "-c", HANDED_ROBOT_PATH, str(fd)],
                                capture_output=True, text=True, cwd=ROOT, timeout=120,
                                pass_fds=(fd,))
    finally:
        os.close(fd)
    assert result.returncode == 0, result.stderr
    modules = set(json.loads(result.stdout.splitlines()[-1]))
    assert {"zenoh", "robots.node", "msgspec"} <= modules
    assert not modules & NOT_IN_A_HANDED_ROBOT, sorted(modules & NOT_IN_A_HANDED_ROBOT)
    assert not {m.split(".")[0] for m in modules} & NOT_IN_A_ROBOT


def _maps_libyaml(pid: int) -> bool:
    """Whether the process has PyYAML's C extension mapped (it imported yaml)."""
    return "/yaml/_yaml." in Path(f"/proc/{pid}/maps").read_text()


def test_the_robots_of_a_run_map_no_yaml_but_the_world_does(tmp_path: Path) -> None:
    import yaml

    if not yaml.__with_libyaml__:
        pytest.skip("PyYAML without its C extension: nothing to see in /proc/PID/maps")
    with ticking_run(PAPER, tmp_path / "run") as pids:
        cmdlines = {p: Path(f"/proc/{p}/cmdline").read_text().split("\x00") for p in pids}
        robots = [p for p, argv in cmdlines.items() if "robot" in argv]
        world = [p for p, argv in cmdlines.items() if "world" in argv]
        assert len(robots) == 3 and len(world) == 1, cmdlines
        assert _maps_libyaml(world[0])  # (the check can see yaml)
        assert not any(_maps_libyaml(p) for p in robots)
        assert all("--resolved-fd" in cmdlines[p] for p in robots)


# The world of a run without CAN wheels: python-can and cantools (~90 ms of the world's
# start-up, which every robot waits for) load only when the scenario has CAN on.
WORLD_PATH = """
import json, sys
from fleet.cli import build_parser
from fleet.commands import _load
from fleet.world import shell
from fleet.worlds import create_backend
args = build_parser().parse_args(["world", sys.argv[1], "--run-id", "x", "--out", "o"])
config, _ = _load(args)
backend = create_backend(config)
for k in range(3):
    backend.sense_arrays(k, k * config.dt)
    if backend.kind.can_wheels:
        backend.actuate_arrays(None, None, config.dt)
    else:
        backend.actuate_arrays(*(backend.truth()[:, 0] * 0 + [0.1, 0.0][i] for i in (0, 1)),
                               config.dt)
print(json.dumps(sorted(sys.modules)))
"""


@pytest.mark.parametrize(("scenario", "can_on"), [("paper.yaml", False),
                                                  ("paper_can.yaml", True)])
def test_the_world_loads_python_can_only_with_can_on(scenario: str, can_on: bool) -> None:
    result = subprocess.run([sys.executable, "-c", WORLD_PATH,
                             str(ROOT / "configs" / scenario)],
                            capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    loaded = {m.split(".")[0] for m in json.loads(result.stdout.splitlines()[-1])}
    assert "numpy" in loaded  # it did make the world
    if can_on:  # (the check can see them)
        assert {"can", "cantools"} <= loaded
    else:
        assert not loaded & {"can", "cantools"}, sorted(loaded & {"can", "cantools"})
