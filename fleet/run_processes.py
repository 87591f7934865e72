"""The child processes of one `fleet run`: each started with its log, watched, stopped with
a grace period, and how each ended; the launcher's stop flag (a signal as a flag its loops
poll); and the wait for a child's ready line. `fleet/launcher.py` runs the sequence."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from fleet import forkserver
from fleet.node.children import start_fleet_child
from fleet.node.stop import install_stop_handlers
from fleet.runfolder.outdir import describe_exit, last_words

STOP_GRACE_S = 3.0  # SIGTERM, then this long, then SIGKILL
POLL_S = 0.05  # how often the launcher looks at its children and at the signal flag
READY_TIMEOUT_S = 20.0


@dataclass
class Child:
    name: str
    process: subprocess.Popen | forkserver.ForkedProcess
    log_path: Path
    log_file: IO[bytes] = field(repr=False)


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


class Fleet:
    """The child processes of one run."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self.children: list[Child] = []
        self.terminated: set[int] = set()  # ids of the children `stop` had to end
        self.forks: forkserver.ForkServer | None = None
        (out_dir / "logs").mkdir(parents=True, exist_ok=True)

    def start(self, name: str, args: Sequence[str], stdout: int | None = None,
              pass_fds: Sequence[int] = (), module: str = "fleet",
              stdin: int = subprocess.DEVNULL) -> Child:
        """Start `fleet ARGS` as the child `name`, logging to logs/<name>.log. Every child
        of a run is a subcommand that dies with its parent by itself: no guard process
        (fleet.node.children.start_fleet_child)."""
        log_path = self.out_dir / "logs" / f"{name}.log"
        log_file = open(log_path, "ab")  # a restarted process continues its log
        process = start_fleet_child(
            args, _child_env(), module=module, stdin=stdin,
            stdout=stdout if stdout is not None else log_file, stderr=log_file,
            pass_fds=tuple(pass_fds))
        child = Child(name, process, log_path, log_file)
        self.children.append(child)
        return child

    def start_forkserver(self, pass_fds: Sequence[int]) -> None:
        """Start the robots' fork server (fleet.forkserver) where there can be one; the
        robots it forks inherit `pass_fds` from it."""
        if not forkserver.available() or not forkserver.become_subreaper():
            return
        child = self.start("forkserver", forkserver.server_args(), stdout=subprocess.PIPE,
                           pass_fds=pass_fds, module=forkserver.MODULE, stdin=subprocess.PIPE)
        assert isinstance(child.process, subprocess.Popen)
        self.forks = forkserver.ForkServer(child.process, READY_TIMEOUT_S)

    def close_forkserver(self) -> None:
        """No more robots through the fork server: it ends (a robot started later is its
        own interpreter)."""
        if self.forks is not None:
            self.forks.close()
            self.forks = None

    def start_robot(self, name: str, args: Sequence[str], pass_fds: Sequence[int],
                    watch: Callable[[], None]) -> Child:
        """A robot, forked by the fork server if there is one, else its own interpreter."""
        watch()  # a signal: no robot more
        log_path = self.out_dir / "logs" / f"{name}.log"
        process = (self.forks.spawn(args, str(log_path), watch)
                   if self.forks is not None else None)
        if process is None:
            return self.start(name, args, pass_fds=pass_fds)
        child = Child(name, process, log_path, open(log_path, "ab"))
        self.children.append(child)
        return child

    def running(self) -> list[Child]:
        return [c for c in self.children if c.process.poll() is None]

    def stop(self, grace: float = STOP_GRACE_S) -> None:
        """SIGTERM every child still running, SIGKILL what is left after `grace`."""
        self.close_forkserver()  # it ends on its own at that
        for child in self.running():
            if child.name == "forkserver":
                continue
            self.terminated.add(id(child))
            child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for child in self.children:
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.process.kill()
                child.process.wait()
        for child in self.children:
            child.log_file.close()

    def failures(self, scheduled_kills: set[str], stopped: bool = False) -> list[str]:
        """Children that ended badly, except the SIGKILLs the scenario scheduled, and a
        SIGTERM or SIGINT (or its 130) that `stop` or the user's signal gave."""
        out = []
        for child in self.children:
            code = child.process.returncode
            if code == -signal.SIGKILL and child.name in scheduled_kills:
                continue
            # 130 or death by the signal itself: a child of ours at the end of its life (its
            # handlers gone) dies of the user's SIGINT rather than catching it.
            if code in (130, -signal.SIGTERM, -signal.SIGINT) and (
                    stopped or id(child) in self.terminated):
                continue
            if code not in (0, None):
                out.append(f"{child.name} exited with {describe_exit(code)}"
                           f"{last_words(code, child.log_path)} (log: {child.log_path})")
        return out

    def exits(self) -> dict[str, str]:
        """Every process of the run and how it ended; a restarted one as name#2, ..."""
        out: dict[str, str] = {}
        for child in self.children:
            name, n = child.name, 1
            while name in out:
                n += 1
                name = f"{child.name}#{n}"
            out[name] = describe_exit(child.process.returncode)
        return out

    def latest(self, name: str) -> Child | None:
        matching = [c for c in self.children if c.name == name]
        return matching[-1] if matching else None


def wait_briefly(process: subprocess.Popen | forkserver.ForkedProcess,
                 seconds: float = POLL_S) -> None:
    """Up to `seconds` for `process` to exit, returning as soon as it has: a loop polling
    with this instead of a sleep sees an exit at once, not up to POLL_S later."""
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(seconds)


def pump_lines(stream: IO[bytes], into: queue.SimpleQueue) -> None:
    for line in stream:
        into.put(line)
    into.put(None)


class Abort(Exception):
    """The run ends before its time: interrupted, or a child died during start-up."""

    def __init__(self, outcome: str, error: str) -> None:
        super().__init__(error)
        self.outcome = outcome
        self.error = error


class StopFlag:
    """SIGINT/SIGTERM as a flag that the launcher's loops poll (every POLL_S): a signal
    never lands as an exception in the middle of starting or stopping a child, so whatever
    the moment, the children are stopped and the summary is written (issue 15)."""

    def __init__(self) -> None:
        self.signal: str | None = None
        install_stop_handlers(self._on_signal)

    def _on_signal(self, name: str) -> None:
        self.signal = self.signal or name

    def check(self) -> None:
        if self.signal is not None:
            raise Abort("stopped", f"stopped by {self.signal}")

    def sleep(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.check()
            time.sleep(min(POLL_S, left))


def start_and_wait_ready(fleet: Fleet, name: str, args: list[str],
                         watch: Callable[[], None]) -> Child:
    """Start a child that prints one JSON ready line, and wait for that line: the router
    before any client connects, the recorder before any robot sends."""
    child = fleet.start(name, args, stdout=subprocess.PIPE)
    lines: queue.SimpleQueue = queue.SimpleQueue()
    threading.Thread(target=pump_lines, args=(child.process.stdout, lines),
                     daemon=True).start()
    deadline = time.monotonic() + READY_TIMEOUT_S
    line: bytes | None = None
    ended = False  # its stdout closed: the child is ending
    while line is None and not ended and time.monotonic() < deadline:
        watch()  # a signal, or this child's death, ends the wait at once
        try:
            line = lines.get(timeout=POLL_S)
        except queue.Empty:
            continue
        ended = line is None
    try:
        ready = line is not None and bool(json.loads(line).get("ready"))
    except ValueError:
        ready = False
    if not ready:
        if ended:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.process.wait(STOP_GRACE_S)
        code = child.process.poll()
        raise Abort("startup_failed", (
            f"the {name} did not start within {READY_TIMEOUT_S:g} s" if code is None else
            f"the {name} exited with {describe_exit(code)} before it was ready"
            f"{last_words(code, child.log_path)}") + f" (log: {child.log_path})")
    return child
