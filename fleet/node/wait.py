"""Waits with a deadline: every wait in a fleet process is bounded in time."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from typing import Any


def get_until(inbox: queue.SimpleQueue, deadline: float) -> Any | None:
    """The next inbox item, or None once `deadline` (time.monotonic) has passed."""
    try:
        return inbox.get(timeout=max(0.0, deadline - time.monotonic()))
    except queue.Empty:
        return None


def wait_until(predicate: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll `predicate` every `poll` s until it holds (True) or `timeout` s pass (False):
    for a condition nothing can notify us of (a file appearing, a process ending)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        time.sleep(min(poll, remaining))
    return True
