"""Helpers for the tests that run real fleets: CLI subprocesses, CSV reading, process checks."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.yaml"
PAPER_CAN = ROOT / "configs" / "paper_can.yaml"


def fleet_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet", *args]


def run_fleet(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(fleet_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def errors_by_tick(path: Path) -> dict[tuple[float, int], float]:
    return {(round(float(r["t"]), 6), int(r["follower"])): float(r["E"]) for r in read_rows(path)}


def children_of(pid: int) -> list[int]:
    """Direct children of `pid`, from /proc."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(entry.name))
    return out


def is_running(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_until(predicate, timeout: float, what: str) -> None:
    """Bounded wait for a condition the test cannot be notified of (a file, a process)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def kill_all(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def start_run(config: Path, out: Path, *args: str) -> subprocess.Popen:
    """`fleet run` in the background, for tests that act on it while it runs."""
    return subprocess.Popen(fleet_cmd("run", str(config), "--out", str(out), "--quiet",
                                      "--no-figures", *args),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@contextlib.contextmanager
def ticking_run(config: Path, out: Path, *args: str) -> Iterator[list[int]]:
    """A `fleet run` that records ticks; yields its children's pids (their cmdlines are
    in /proc); every process is killed on the way out."""
    parent = start_run(config, out, "--duration", "600", *args)
    pids: list[int] = []
    try:
        wait_for_ticks(out, 4096)
        pids = [p for p in children_of(parent.pid) if is_running(p)]
        yield pids
    finally:
        kill_all([parent.pid, *pids])
        parent.communicate(timeout=30)


def last_recorded_t(states: Path) -> float:
    """The t of the last complete row of a run's states.csv (-1 before any): read from its
    tail, so that a long run costs nothing to poll."""
    if not states.exists():
        return -1.0
    with open(states, "rb") as f:
        f.seek(max(0, states.stat().st_size - 4096))
        lines = [line for line in f.read().splitlines() if line and line[:1].isdigit()]
    try:
        return float(lines[-2].split(b",")[0]) if len(lines) >= 2 else -1.0
    except ValueError:
        return -1.0


def wait_for_ticks(out: Path, min_bytes: int, timeout: float = 60.0) -> None:
    """Until the run's states.csv holds `min_bytes`: it is ticking and recording."""
    states = out / "states.csv"
    wait_until(lambda: states.exists() and states.stat().st_size > min_bytes, timeout,
               "the run to record some ticks")


def robot_pid(pids: list[int], robot: int) -> int:
    """The pid of robot `robot` among a fleet's processes (from its command line)."""
    matching = [p for p in pids
                if f"--id\x00{robot}\x00" in Path(f"/proc/{p}/cmdline").read_text()]
    if len(matching) != 1:
        raise AssertionError(f"expected one process of robot {robot}, got {matching}")
    return matching[0]


def stop_processes(procs: list[subprocess.Popen], grace: float = 10.0) -> None:
    """SIGTERM every process still running, then SIGKILL what outlives `grace` seconds."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def read_jsonl(path: Path) -> list[dict]:
    """One JSON object a line (events.jsonl)."""
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
