"""What a robot process loads (issue 14: memory per robot). Every robot of a run is its own
interpreter, so a module it imports for nothing costs N times: the `fleet` parser is built
by every process, and it must not pull in the viewer, the recorder, the sweep or CAN."""

from __future__ import annotations

import json
import subprocess
import sys

from fleet_helpers import PAPER, ROOT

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
