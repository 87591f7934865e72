"""A robot process SIGKILLed mid-run and started again, as a container restart does
(tests/test_compose_run.py), without containers: the world and each robot started by hand
as its own process, peers on loopback. The world goes on without the lost robot, readmits it
when it is back (draining the pipelined column, `fleet.world.skew`, for that), and the run
ends completed; no tick waits out its time-out on the way."""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest
from fleet_helpers import (
    PAPER,
    ROOT,
    fleet_cmd,
    kill_all,
    last_recorded_t,
    read_jsonl,
    wait_until,
)

from fleet.node.session import free_loopback_port

DURATION_S = "120"  # sim s: long enough, at full lockstep speed, for a robot to start again


@pytest.mark.parametrize("victim", [2, 3], ids=["middle", "tail"])
def test_a_killed_robot_started_again_rejoins_and_the_run_completes(
        tmp_path: Path, victim: int) -> None:
    port = free_loopback_port()
    run = ["--run-id", f"rejoin{port}"]
    out = tmp_path / "run"
    logs = {name: open(tmp_path / f"{name}.log", "w")
            for name in ("world", "robot-1", "robot-2", "robot-3", "again")}

    def start(name: str, *args: str) -> subprocess.Popen:
        return subprocess.Popen(fleet_cmd(*args), cwd=ROOT, stdout=logs[name],
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    world = start("world", "world", str(PAPER), "--out", str(out), "--duration", DURATION_S,
                  "--listen", f"tcp/127.0.0.1:{port}", *run)
    robot = ["--connect", f"tcp/127.0.0.1:{port}", *run]
    procs = [world] + [start(f"robot-{k}", "robot", str(PAPER), "--id", str(k), *robot)
                       for k in (1, 2, 3)]
    try:
        wait_until(lambda: last_recorded_t(out / "states.csv") >= 5.0, 60,
                   "the run to reach t = 5 s")
        procs[victim].send_signal(signal.SIGKILL)
        procs[victim].wait(timeout=10)
        killed_at = last_recorded_t(out / "states.csv")
        procs.append(start("again", "robot", str(PAPER), "--id", str(victim), *robot))
        assert world.wait(timeout=180) == 0, (tmp_path / "world.log").read_text()[-3000:]
        for proc in procs[1:]:
            proc.wait(timeout=30)  # the world ended the run: every robot exits
    finally:
        kill_all([p.pid for p in procs])
        for f in logs.values():
            f.close()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed", summary["error"]
    assert summary["ticks_completed"] == int(float(DURATION_S) / 0.01)
    assert [r["robot"] for r in summary["robots_rejoined"]] == [victim]
    assert killed_at < summary["robots_rejoined"][0]["rejoined_t"]
    mine = [e["kind"] for e in read_jsonl(out / "events.jsonl")
            if e["target"] == f"robot:{victim}"]
    assert mine[-4:] == ["robot_left", "robot_lost", "robot_joined", "robot_rejoined"], mine
    # Pipelined before the kill, while it was lost and after its readmission: the window
    # drains to the readmission's tick and the next opens there.
    assert summary["ticks_completed"] - summary["ticks_pipelined"] <= 1, summary
    world_log = (tmp_path / "world.log").read_text()
    assert "no answer from" not in world_log, world_log[-3000:]
    final = {name: pair["final_E"] for name, pair in summary["pairs"].items()}
    assert sorted(final) == ["1->2", "2->3"] and all(e < 0.05 for e in final.values()), final
