"""Log lines that an attacker (or a broken peer) can repeat, counted instead of repeated.

The first `burst` lines of each kind are logged as they come; after that one line at every
power of ten of the count, and `close()` says how many there were in all. With the error
texts quoting at most a short prefix of a bad value (`fleet.wire.fields.quote`), a flood
of bad messages costs a few lines of log, not one per message (issue 15).
"""

from __future__ import annotations

import logging
from typing import Any

BURST = 5


class RateLimitedLog:
    def __init__(self, logger: logging.Logger, burst: int = BURST) -> None:
        self.logger = logger
        self.burst = burst
        self.counts: dict[str, int] = {}
        self._logged: dict[str, int] = {}

    def warning(self, kind: str, message: str, *args: Any) -> None:
        """Log `message % args` under `kind` (e.g. "invalid command cmd/2"), or count it."""
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        if n <= self.burst or _power_of_ten(n):
            suffix = f" [{kind}: {n} so far, repeats are counted]" if n > self.burst else ""
            self.logger.warning(message + suffix, *args)
            self._logged[kind] = n

    def close(self) -> None:
        """One line per kind whose last occurrences were counted, not logged."""
        for kind, n in sorted(self.counts.items()):
            if self._logged.get(kind) != n:
                self.logger.warning("%s: %d in all", kind, n)
                self._logged[kind] = n


def _power_of_ten(n: int) -> bool:
    while n % 10 == 0 and n > 1:
        n //= 10
    return n == 1
