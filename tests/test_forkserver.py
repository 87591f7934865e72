"""The robots' fork server (fleet.forkserver, issue 14): robots forked from it are the
launcher's own children, each with its own command line and log, and a run is the same
run with or without it (FLEET_FORKSERVER=0: every robot its own interpreter)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

from fleet_helpers import PAPER, ROOT, fleet_cmd, ticking_run

TABLES = ("states.csv", "errors.csv", "commands.csv")


def _run(out: Path, *, forkserver: bool) -> subprocess.CompletedProcess:
    env = {**os.environ, "FLEET_FORKSERVER": "1" if forkserver else "0"}
    return subprocess.run(fleet_cmd("run", str(PAPER), "--out", str(out), "--quiet",
                                    "--no-figures", "--duration", "3"),
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)


def test_a_run_is_the_same_with_and_without_the_fork_server(tmp_path: Path) -> None:
    runs = {}
    for forkserver in (True, False):
        out = tmp_path / f"forkserver-{forkserver}"
        result = _run(out, forkserver=forkserver)
        assert result.returncode == 0, result.stderr
        summary = json.loads((out / "summary.json").read_text())
        processes = summary["processes"]
        assert ("forkserver" in processes) == forkserver, processes
        assert all(processes[name] == "0" for name in processes), processes
        runs[forkserver] = [(out / name).read_bytes() for name in TABLES]
        for robot in (1, 2, 3):
            assert (out / "logs" / f"robot-{robot}.log").exists()
    assert runs[True] == runs[False]


def test_forked_robots_are_the_launchers_children_with_their_own_command_lines(
        tmp_path: Path) -> None:
    out = tmp_path / "run"
    with ticking_run(PAPER, out) as pids:
        argv = {p: Path(f"/proc/{p}/cmdline").read_text().rstrip("\x00").split("\x00")
                for p in pids}
        robots = {int(a[a.index("--id") + 1]): p for p, a in argv.items() if "robot" in a}
        assert sorted(robots) == [1, 2, 3], argv
        for robot, pid in robots.items():
            assert argv[pid][1:4] == ["-m", "fleet", "robot"], argv[pid]
            # Its log is its own: stderr is logs/robot-N.log, as for a process of its own.
            assert os.readlink(f"/proc/{pid}/fd/2") == str(out / "logs" / f"robot-{robot}.log")
        # With no robot restart scheduled the server is gone once the robots are started.
        assert not any("fleet.forkserver" in a for args in argv.values() for a in args)
