"""Stop on SIGINT/SIGTERM: the one way a fleet process hears that it should end. And
SIGUSR1: every thread's stack to stderr, the process going on (what a stuck world or robot
is doing, for a bug report: `kill -USR1 <pid>`, `podman kill --signal USR1 <container>`)."""

from __future__ import annotations

import faulthandler
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import NoReturn

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def install_stop_handlers(callback: Callable[[str], object],
                          signals: Sequence[signal.Signals] = STOP_SIGNALS
                          ) -> Callable[[], None]:
    """Call `callback(signal name)` on each of `signals` (both by default, explicitly: a
    shell starting us in the background leaves SIGINT ignored). Returns a function that
    puts the previous handlers back. Only the main thread can handle signals: from another
    thread this does nothing (and so does the function returned)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    _dump_stacks_on(signal.SIGUSR1)

    def handler(signum: int, _frame: object) -> None:
        callback(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in signals}

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore


def _dump_stacks_on(sig: signal.Signals) -> None:
    """faulthandler writes to a file descriptor: stderr's, or the process's own when stderr
    is replaced by an object without one (a test's capture); none, nothing registered."""
    for stream in (sys.stderr, sys.__stderr__):
        if stream is None:  # an interpreter started without a stderr at all
            continue
        try:
            faulthandler.register(sig, file=stream, all_threads=True)
            return
        except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation: no fileno
            continue


def interrupt(_signal_name: str = "") -> NoReturn:
    """A stop callback for a main loop that unwinds on KeyboardInterrupt, as on Ctrl+C."""
    raise KeyboardInterrupt


def end_process(code: int) -> NoReturn:
    """End the process now, without the interpreter's shutdown: the logs and stdout/stderr
    flushed, then `os._exit`. For a forked child, which must never return into its parent's
    code, and for a process that left a Zenoh call waiting in a thread of its own, which the
    shutdown aborts if the call returns meanwhile (`fleet.node.inbox`)."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):  # closed, or None (no stream at all)
            pass
    os._exit(code)
