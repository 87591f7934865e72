"""Child processes that die with their parent, and their stop with a grace period.

A child started here runs under `fleet.node.orphan_guard`, which asks the kernel for a
SIGTERM when the parent dies (PR_SET_PDEATHSIG, Linux; it survives the exec) and then
execs the real command: an abandoned run cleans up after itself even when its parent was
SIGKILLed. A wrapper process rather than `preexec_fn`, because the sweep starts its runs
from worker threads, where `preexec_fn` may deadlock between fork and exec.

A `fleet` subcommand that asks for the death signal itself, first thing in its command
(``FLEET_PARENT_PID``, `die_with_parent`: the world, a robot, the router, the recorder, the
viewer), is started without the guard (`start_fleet_child`): the guard costs a second
interpreter start, ~30 ms of CPU per process, 3 s of a 100-robot start-up on 2 cores
(issue 14). Its parent's death before that point is seen by the check there: the child
exits instead of starting.

The death signal is tied to the parent *thread* that started the child: start a child
from a thread that lives as long as the child should.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Any

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
GUARD_MODULE = "fleet.node.orphan_guard"
PARENT_ENV = "FLEET_PARENT_PID"  # read by a `fleet` subcommand that dies with its parent


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM) -> bool:
    """Ask for `sig` when the parent dies. False if the parent `parent_pid` is already
    gone (the caller should exit); True elsewhere than Linux, where it does nothing."""
    if not sys.platform.startswith("linux"):
        return True
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, sig)
    # A parent that died before prctl took effect sent nothing: check it is still ours.
    return os.getppid() == parent_pid


def die_with_launcher(sig: int = signal.SIGTERM) -> bool:
    """`die_with_parent` for a child started by `start_fleet_child` (its parent's pid in
    FLEET_PARENT_PID); False if that parent is gone already (the caller should exit). A
    process started otherwise (by hand) has no such parent: True."""
    parent = os.environ.get(PARENT_ENV)
    return not parent or die_with_parent(int(parent), sig)


def guarded(argv: Sequence[str]) -> list[str]:
    """`argv` run under the orphan guard of this process (as is elsewhere than Linux)."""
    if not sys.platform.startswith("linux"):
        return list(argv)
    return [sys.executable, "-m", GUARD_MODULE, str(os.getpid()), "--", *argv]


def fleet_argv(*args: str) -> list[str]:
    """The command line of a `fleet` subcommand, run by this interpreter."""
    return [sys.executable, "-m", "fleet", *args]


def start_child(argv: Sequence[str], **popen: Any) -> subprocess.Popen:
    """Start `argv` as a child that gets SIGTERM if this process dies; `popen` goes to
    subprocess.Popen (stdin, stdout, stderr, env, start_new_session, ...)."""
    return subprocess.Popen(guarded(argv), **popen)


def start_fleet_child(args: Sequence[str], env: dict[str, str], module: str = "fleet",
                      **popen: Any) -> subprocess.Popen:
    """Start ``python -m MODULE ARGS`` (a `fleet` subcommand), one that calls
    `die_with_parent` itself, with `env` and ``FLEET_PARENT_PID`` (this process); `popen`
    goes to subprocess.Popen."""
    return subprocess.Popen([sys.executable, "-m", module, *args],
                            env={**env, PARENT_ENV: str(os.getpid())}, **popen)


def stop_children(processes: Iterable[subprocess.Popen], grace: float) -> None:
    """SIGTERM every process still running, then SIGKILL what outlives `grace` s."""
    processes = list(processes)
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace
    for process in processes:
        try:
            process.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=grace)
