"""`fleet run`'s robot fork server (issue 14): one process that imports what a robot imports,
once, and forks every robot of the run from there.

A robot started as ``python -m fleet robot`` spends ~150 ms of CPU before it opens its
session (an interpreter, ~90 modules, the parser): 15 s of CPU for 100 robots, ~8 s of a
2-core machine before the last one is alive. A fork of this server costs ~25 ms, Zenoh
session included. The server never opens a Zenoh session (a process forked after
`zenoh.open` hangs; before it, each child opens its own, as a new process would).

Each robot is still the launcher's own child, as one it started itself would be: the
launcher is a child subreaper (PR_SET_CHILD_SUBREAPER), the server forks twice, and the
middle process exits at once, so the robot is reparented to the launcher, which waits for
it (`ForkedProcess`, a `subprocess.Popen` look-alike: exit codes, signals, SIGKILLs and
restarts of process faults as before). The robot writes its log to logs/robot-N.log, asks
for its own death signal (FLEET_PARENT_PID, the launcher) and shows its command line in
/proc/PID/cmdline (`ps`, `fleet status` users, the tests find it by its ``--id``), written
over the server's, which reserves the room for it.

Protocol: requests on stdin, one JSON line each, ``{"argv": [...], "log": PATH}`` (the
arguments after ``python -m fleet``); answers on stdout: ``{"ready": true}`` once imported,
then ``{"pid": N}`` per request once the robot is the launcher's child. EOF ends it.
Linux only: elsewhere, and whenever the server fails, the launcher starts robots as
processes of their own.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import runpy
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import IO, Any

from fleet.node.stop import end_process

PR_SET_CHILD_SUBREAPER = 36  # <linux/prctl.h>
MODULE = "fleet.forkserver"
RESERVE = 4096  # bytes of command line the server holds for each robot's own
PRELOAD = ("zenoh", "fleet.cli", "fleet.commands", "robots.node", "fleet.scenario.handoff")
DISABLE_ENV = "FLEET_FORKSERVER"  # "0": every robot its own interpreter (A/B, debugging)
POLL_S = 0.05
CLOSE_WAIT_S = 5.0  # s for the server to exit once told to (it does at once)
_MASKED = {signal.SIGINT, signal.SIGTERM}


def available() -> bool:
    return (sys.platform.startswith("linux") and hasattr(os, "fork")
            and os.environ.get(DISABLE_ENV, "1") != "0")


def become_subreaper() -> bool:
    """Adopt this process's orphaned descendants (the robots the server forks)."""
    libc = ctypes.CDLL(None, use_errno=True)
    return bool(libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0)


def server_args() -> list[str]:
    """The server's arguments after ``python -m fleet.forkserver``: the room it reserves."""
    return ["--reserve", "-" * RESERVE]


# --- the launcher's side ------------------------------------------------------------------


class ForkedProcess:
    """A robot the server forked, now this process's child: what the launcher uses of
    `subprocess.Popen` (pid, returncode, poll, wait, send_signal, terminate, kill)."""

    stdout: IO[bytes] | None = None

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: it is gone, its code unknown
                self.returncode = 255
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(POLL_S)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The launcher's handle on a running server (its `subprocess.Popen`, piped)."""

    def __init__(self, process: subprocess.Popen, timeout: float) -> None:
        self.process = process
        self.timeout = timeout
        self.ready = False
        self.broken = False
        self._buffer = b""

    def _line(self, deadline: float, watch: Callable[[], None]) -> dict[str, Any] | None:
        out = self.process.stdout
        assert out is not None
        while b"\n" not in self._buffer:
            watch()
            left = deadline - time.monotonic()
            if left <= 0 or self.process.poll() is not None:
                return None
            if select.select([out], [], [], min(POLL_S, left))[0]:
                chunk = os.read(out.fileno(), 65536)
                if not chunk:
                    return None
                self._buffer += chunk
        line, _, self._buffer = self._buffer.partition(b"\n")
        try:
            answer = json.loads(line)
        except ValueError:
            return None
        return answer if isinstance(answer, dict) else None

    def spawn(self, args: Sequence[str], log_path: str, watch: Callable[[], None]
              ) -> ForkedProcess | None:
        """Fork the robot `python -m fleet ARGS`; None if the server cannot (the caller
        then starts it as a process of its own). `watch` runs while it waits."""
        if self.broken or self.process.stdin is None:
            return None
        deadline = time.monotonic() + self.timeout
        try:
            if not self.ready:
                self.ready = bool((self._line(deadline, watch) or {}).get("ready"))
                if not self.ready:
                    raise OSError("the fork server did not get ready")
            self.process.stdin.write(json.dumps({"argv": list(args), "log": log_path})
                                     .encode() + b"\n")
            self.process.stdin.flush()
            answer = self._line(deadline, watch)
            if not answer or not isinstance(answer.get("pid"), int):
                raise OSError(f"the fork server answered {answer!r}")
        except OSError:
            self.broken = True
            return None
        return ForkedProcess(answer["pid"])

    def close(self) -> None:
        """No more robots: the server ends (EOF), reaped here, so that from now on the run's
        processes are its usual ones (a test or `ps` counting them sees no server)."""
        if self.process.stdin is not None:
            try:
                self.process.stdin.close()
            except OSError:
                pass
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=CLOSE_WAIT_S)  # it exits at once (os._exit)


# --- the server ---------------------------------------------------------------------------


def _arg_area() -> tuple[int, int]:
    """Where this process's command line lives (fields arg_start, arg_end of stat(5))."""
    with open("/proc/self/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return int(fields[45]), int(fields[46])


def _set_cmdline(argv: Sequence[str], area: tuple[int, int]) -> None:
    """/proc/PID/cmdline becomes `argv` (cut to the room there is), NULs after it."""
    start, end = area
    size = end - start
    data = b"\0".join(a.encode() for a in argv)[:size - 1]
    ctypes.memmove(start, data.ljust(size, b"\0"), size)


def _robot(go: int, argv: list[str], log: str, area: tuple[int, int]) -> None:
    """In the grandchild: wait to be the launcher's, become `python -m fleet ARGV`."""
    code = 1
    try:
        os.read(go, 1)  # the server says go once the middle process is reaped
        os.close(go)
        # A new interpreter's dispositions, then the signals that waited.
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _MASKED)
        fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        os.close(null)
        _set_cmdline([sys.executable, "-m", "fleet", *argv], area)
        sys.argv = ["fleet", *argv]
        # What `python -m fleet ARGV` runs, in this process (its modules are loaded).
        runpy.run_module("fleet", run_name="__main__", alter_sys=True)
        code = 0
    except KeyboardInterrupt:
        code = 130
    except SystemExit as exc:  # (how fleet/__main__.py always ends)
        code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - the child must never return into the server
        import traceback

        traceback.print_exc()
    finally:
        end_process(code)


def _fork(argv: list[str], log: str, area: tuple[int, int]) -> int:
    """Fork the robot twice over; its pid, once it is the launcher's child. SIGINT and
    SIGTERM wait meanwhile (a half-made robot the launcher never heard of would be an
    orphan); the robot takes them once it is set up."""
    go_r, go_w = os.pipe()
    pid_r, pid_w = os.pipe()
    signal.pthread_sigmask(signal.SIG_BLOCK, _MASKED)
    try:
        middle = os.fork()
        if middle == 0:  # never returns into the server's loop, whatever happens
            try:
                os.close(go_w)
                os.close(pid_r)
                robot = os.fork()
                if robot == 0:
                    os.close(pid_w)
                    _robot(go_r, argv, log, area)
                os.write(pid_w, str(robot).encode())
            finally:
                os._exit(0)
        os.close(go_r)
        os.close(pid_w)
        pid = int(os.read(pid_r, 32) or b"0")
        os.close(pid_r)
        os.waitpid(middle, 0)  # the middle is gone: the robot is the launcher's now
        os.write(go_w, b"g")
        os.close(go_w)
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _MASKED)
    if pid <= 0:
        raise OSError("the middle process gave no pid")
    return pid


def main(argv: list[str]) -> int:
    from fleet.node.children import die_with_launcher

    if not die_with_launcher(signal.SIGKILL):
        return 1  # (SIGKILL: its robots are the launcher's, they have their own signal)
    area = _arg_area()
    _set_cmdline([sys.executable, "-m", MODULE], area)
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    out = sys.stdout
    out.write(json.dumps({"ready": True}) + "\n")
    out.flush()
    for line in sys.stdin:
        try:
            request = json.loads(line)
            pid = _fork([str(a) for a in request["argv"]], str(request["log"]), area)
            out.write(json.dumps({"pid": pid}) + "\n")
        except (ValueError, KeyError, TypeError, OSError) as exc:
            out.write(json.dumps({"error": str(exc)}) + "\n")
        out.flush()
    # Nothing to finalise (its robots are the launcher's): no interpreter shutdown of the
    # modules it preloaded, which would keep it among the run's processes for 0.1-0.2 s.
    end_process(0)


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except KeyboardInterrupt:  # Ctrl+C to the run's process group: the launcher stops us
        sys.exit(130)
