"""One logging set-up for every process: the level from `-v/-q/--log-level` (inherited by the
children through FLEET_LOG_LEVEL) and each line naming the process that wrote it."""

from __future__ import annotations

import logging
import os

LEVEL_ENV = "FLEET_LOG_LEVEL"
PROCESS_ENV = "FLEET_PROCESS"
LEVELS = ("debug", "info", "warning", "error")


def level_from(verbose: int = 0, quiet: int = 0, log_level: str | None = None) -> str:
    """--log-level wins; else -v (debug) / -q (warning); else the parent's; else info."""
    if log_level:
        return log_level.lower()
    if verbose:
        return "debug"
    if quiet:
        return "warning"
    inherited = os.environ.get(LEVEL_ENV, "").lower()
    return inherited if inherited in LEVELS else "info"


ROUTINE_LEVELS = frozenset({"INFO", "DEBUG"})  # the records that tell of no trouble


def is_routine(line: str) -> bool:
    """Whether a line of a process's log is an INFO or DEBUG record of `configure`'s format
    (its fifth field the level, after the date, time, process and logger); a program's own
    words (an error printed to stderr, a traceback) are not."""
    fields = line.split(maxsplit=5)
    return len(fields) > 4 and fields[4] in ROUTINE_LEVELS


def configure(level: str, process: str) -> None:
    """Root logging at `level`, each line `time process logger LEVEL message`; the level is
    exported so that every child process started from here logs at the same level."""
    os.environ[LEVEL_ENV] = level
    name = os.environ.get(PROCESS_ENV) or process
    logging.basicConfig(level=getattr(logging, level.upper()), force=True,
                        format=f"%(asctime)s {name} %(name)s %(levelname)s %(message)s")
