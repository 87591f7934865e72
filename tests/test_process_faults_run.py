"""Processes that die, start badly or are interrupted (issue 15), with real `fleet run`
processes: a robot SIGKILLed during start-up, Ctrl+C at random moments, a killed router, a
reused or impossible `--out`, a cut recording, and lockstep with CAN run twice.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest
from fleet_helpers import (
    PAPER,
    ROOT,
    children_of,
    fleet_cmd,
    is_running,
    kill_all,
    run_fleet,
    start_run,
    wait_for_ticks,
    wait_until,
)

SECURE = ROOT / "configs" / "security" / "paper_secure.yaml"
RESTART = ROOT / "configs" / "faults" / "robot2_restart.yaml"
PAPER_CAN = ROOT / "configs" / "paper_can.yaml"
CTRL_C_REPEATS = 5  # by hand: 20 (see the closing note of issue 15)


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        for child in children_of(todo.pop()):
            out.append(child)
            todo.append(child)
    return out


def test_a_robot_killed_during_start_up_fails_the_run_at_once(tmp_path: Path) -> None:
    out = tmp_path / "startup"
    parent = start_run(PAPER, out, "--duration", "5")
    pids: list[int] = []
    try:
        def robot2() -> int | None:
            pids[:] = children_of(parent.pid)
            found = [p for p in pids if is_running(p)
                     and "--id\x002\x00" in Path(f"/proc/{p}/cmdline").read_text()]
            return found[0] if found else None
        wait_until(lambda: robot2() is not None, 30, "robot 2's process")
        os.kill(robot2(), signal.SIGKILL)  # it is still importing: long before tick 0
        t0 = time.monotonic()
        _, stderr = parent.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        kill_all([parent.pid, *pids])
    assert parent.returncode == 1
    assert elapsed < 3.0, f"the launcher took {elapsed:.2f} s"
    assert "robot-2 exited with -9 (SIGKILL)" in stderr and "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "startup_failed"
    assert summary["error"].startswith("robot-2 exited with -9 (SIGKILL) during start-up")
    assert summary["processes"]["robot-2"] == "-9 (SIGKILL)"
    assert summary["exit_code"] == 1
    assert not any(is_running(p) for p in pids)


@pytest.mark.parametrize("moment", ["robots_starting", "ticking", "ticking_forkserver_up"])
def test_a_sigkilled_launcher_leaves_no_process_behind(tmp_path: Path, moment: str) -> None:
    """No guard process stands between the launcher and its children: each asks for its
    own death signal, and one whose parent died before it could exits instead of starting.
    With a robot restart scheduled the fork server stays up for it, and goes too."""
    out = tmp_path / moment
    config = RESTART if moment == "ticking_forkserver_up" else PAPER
    parent = start_run(config, out, "--duration", "600")
    pids: list[int] = []
    commands: dict[int, str] = {}
    try:
        def robots() -> list[int]:
            pids[:] = sorted(set(pids) | set(_descendants(parent.pid)))
            for p in pids:
                if is_running(p):
                    commands[p] = Path(f"/proc/{p}/cmdline").read_text()
            return [p for p in pids if is_running(p) and "\x00robot\x00" in commands[p]]
        wait_until(lambda: len(robots()) == 3, 30, "the three robot processes")
        if moment.startswith("ticking"):
            wait_for_ticks(out, 4096)
        robots()
        parent.kill()
        parent.wait(timeout=10)
        wait_until(lambda: not any(is_running(p) for p in pids), 30,
                   f"the children of a SIGKILLed launcher to go ({moment})")
    finally:
        kill_all([parent.pid, *pids])
    assert len(pids) >= 4  # the world and three robots
    if moment == "ticking_forkserver_up":
        assert any("fleet.forkserver" in c for c in commands.values()), commands


def test_ctrl_c_at_random_moments_always_leaves_a_summary_that_agrees(tmp_path: Path) -> None:
    """SIGINT to the process group, as a terminal sends it, at seeded random moments from
    the launcher's first imports to the end of the run. (Not in the interpreter's own
    start-up, the first ~50 ms: no code of ours runs yet that could catch it.)"""
    moments = random.Random(15).sample([i * 0.1 for i in range(3, 40)], CTRL_C_REPEATS)
    for n, moment in enumerate(moments):
        out = tmp_path / f"ctrl-c-{n}"
        proc = subprocess.Popen(fleet_cmd("run", str(PAPER), "--out", str(out), "--quiet",
                                          "--no-figures", "--duration", "3"),
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, start_new_session=True)
        pids: list[int] = []
        try:
            deadline = time.monotonic() + moment
            while time.monotonic() < deadline:
                pids = sorted(set(pids) | set(_descendants(proc.pid)))
                time.sleep(0.02)
            os.killpg(proc.pid, signal.SIGINT)
            _, stderr = proc.communicate(timeout=30)
            pids = sorted(set(pids) | set(_descendants(proc.pid)))
        finally:
            kill_all([proc.pid, *pids])
        where = f"SIGINT at {moment:.1f} s"
        assert "Traceback" not in stderr, f"{where}: {stderr[-1500:]}"
        assert not any(is_running(p) for p in pids), where
        if not out.exists():  # interrupted before the launcher claimed its folder
            # 130 from our handler, or -SIGINT when the signal came while the interpreter was
            # still starting (a loaded machine can take 0.3 s): nothing of ours ran either way.
            assert proc.returncode in (130, -signal.SIGINT), where
            continue
        summary = json.loads((out / "summary.json").read_text())
        assert summary["exit_code"] == proc.returncode, where
        expected = {"stopped": 130, "completed": 0}.get(summary["outcome"], 1)
        assert proc.returncode == expected, f"{where}: {summary['outcome']}"


def test_a_killed_router_stops_the_world_with_an_honest_outcome(tmp_path: Path) -> None:
    out = tmp_path / "router"
    parent = start_run(SECURE, out, "--router", "--duration", "600")
    pids: list[int] = []
    try:
        wait_for_ticks(out, 20_000)
        pids = children_of(parent.pid)
        router = [p for p in pids if "\x00router\x00" in Path(f"/proc/{p}/cmdline").read_text()]
        assert len(router) == 1
        os.kill(router[0], signal.SIGKILL)
        t0 = time.monotonic()
        _, stderr = parent.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        kill_all([parent.pid, *pids])
    assert parent.returncode == 1, stderr[-1500:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "router_lost", summary["error"]
    assert "lost its router" in summary["error"]
    assert summary["ticks_completed"] < 60_000  # it stopped, not ticked on to the end
    assert summary["processes"]["router"] == "-9 (SIGKILL)"
    # The robots never heard the end, so nobody waits for their counters or for them to
    # leave on their own: it took 7.1 s of those two time-outs (2 + 5 s), now 0.1 s here.
    assert elapsed < 5.0
    assert summary["robots_reporting"] == []
    assert not any(is_running(p) for p in pids)


def _cut_recording(tmp_path: Path) -> Path:
    run = tmp_path / "recorded"
    result = run_fleet("run", str(PAPER), "--duration", "1", "--out", str(run), "--quiet",
                       "--no-figures", "--record")
    assert result.returncode == 0, result.stderr
    data = (run / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])  # what a SIGKILL of the recorder leaves
    return cut


@pytest.mark.parametrize("case", ["out_is_a_file", "out_under_a_file", "out_holds_a_run",
                                  "report_of_a_cut_recording"])
def test_bad_run_inputs_get_one_line_and_exit_2(case: str, tmp_path: Path) -> None:
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / "summary.json").write_text('{"outcome": "completed"}')
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    if case == "report_of_a_cut_recording":
        args = ["report", str(_cut_recording(tmp_path))]
    else:
        out = {"out_is_a_file": a_file, "out_under_a_file": a_file / "run",
               "out_holds_a_run": earlier}[case]
        args = ["run", str(PAPER), "--out", str(out), "--quiet"]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    result = run_fleet(*args, timeout=60)
    errors = [line for line in result.stderr.splitlines() if " INFO " not in line]
    assert result.returncode == 2, result.stderr
    assert len(errors) == 1 and "Traceback" not in result.stderr, result.stderr
    assert ("--out" if args[0] == "run" else "cannot report") in errors[0]
    if args[0] == "run":  # refused before any process started: nothing written
        assert sorted(p.name for p in tmp_path.rglob("*")) == before
        assert json.loads((earlier / "summary.json").read_text()) == {"outcome": "completed"}


def test_force_clears_an_earlier_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"outcome": "completed", "stale": true}')
    (out / "logs").mkdir()
    (out / "logs" / "world.log").write_text("an earlier run's log\n")
    result = run_fleet("run", str(PAPER), "--duration", "0.5", "--out", str(out), "--quiet",
                       "--no-figures", "--force")
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert "stale" not in summary and summary["ticks_completed"] == 50
    assert "an earlier run" not in (out / "logs" / "world.log").read_text()


def test_paper_can_in_lockstep_repeats_exactly(tmp_path: Path) -> None:
    """Issue 15: the robots' wall-clock watchdog once fired during the slow first CAN tick
    and sent a stop frame. Two runs here; ten by hand (the closing note)."""
    tables = []
    for n in range(2):
        out = tmp_path / f"can-{n}"
        result = run_fleet("run", str(PAPER_CAN), "--duration", "8", "--out", str(out),
                           "--quiet", "--no-figures", timeout=180)
        assert result.returncode == 0, result.stderr
        tables.append([(out / name).read_bytes()
                       for name in ("states.csv", "errors.csv", "commands.csv")])
        logs = "".join(p.read_text() for p in (out / "logs").glob("robot-*.log"))
        assert "commanding a stop" not in logs
    assert tables[0] == tables[1]

