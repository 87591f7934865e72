"""The run folder as `fleet run` claims it before a run and closes it after one.

A folder that already holds files is refused (issue 15: a reused `--out` reported the
previous run's summary as this run's and appended to its logs), unless `force` is given and
the folder is recognisably a run folder, which is then cleared. At the end the launcher adds
what only it knows to the summary (every process and how it ended, the exit code), and writes
the summary itself when the world could not.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path
from typing import Any

from fleet.node.logs import is_routine
from fleet.scenario.config import ConfigError

RUN_MARKERS = ("run.json", "summary.json", "logs", "states.csv")


def claim(out_dir: Path, force: bool) -> None:
    """Make `out_dir` an empty, writable folder, or raise ConfigError naming why not."""
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("--out", str(out_dir), "is a file, not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not force:
            raise ConfigError("--out", str(out_dir), "the folder is not empty (an earlier "
                                                     "run?): choose another or pass --force "
                                                     "to clear it")
        if not any((out_dir / m).exists() for m in RUN_MARKERS):
            raise ConfigError("--out", str(out_dir), "--force clears run folders only, and "
                                                     "this one holds no run.json or logs/")
        for entry in out_dir.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".writable"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError("--out", str(out_dir),
                          f"cannot write there ({exc.strerror or type(exc).__name__})") from exc


def describe_exit(code: int | None) -> str:
    """An exit status as a person reads it: "0", "1", "-9 (SIGKILL)", "still running"."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"{code} ({signal.Signals(-code).name})"
        except ValueError:
            return str(code)
    return str(code)


def last_log_line(path: Path, limit: int = 4096) -> str | None:
    """The last line of a process's log (from its last `limit` bytes) that is no routine
    record: what a process that failed said last, e.g. its one-line error or a warning.
    (At `--log-level info` the last line of a killed world is whatever it was doing.)"""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, 2) - limit))
            tail = f.read().decode(errors="replace")
    except OSError:
        return None
    lines = [line.strip() for line in tail.splitlines() if line.strip()
             and not is_routine(line)]
    return lines[-1] if lines else None


def last_words(code: int | None, log_path: Path) -> str:
    """What the launcher adds to a child's exit status: for a process that exited with an
    error of its own (a code above 0), ": " and the last thing it said, e.g. ": <date> view
    fleet.mcap.live ERROR cannot serve on 127.0.0.1:8765: the port is taken"; else "". A
    death by a signal is no choice of the process: what it logged last is no cause."""
    said = last_log_line(log_path) if code is not None and code > 0 else None
    return f": {said}" if said else ""


def read_summary(out_dir: Path) -> dict[str, Any] | None:
    path = out_dir / "summary.json"
    try:
        return json.loads(path.read_text()) if path.exists() else None
    except (OSError, ValueError):
        return None


def close_summary(out_dir: Path, summary: dict[str, Any] | None, *, outcome: str, error: str,
                  ticks_planned: int, processes: dict[str, str], failures: list[str],
                  exit_code: int) -> dict[str, Any]:
    """The world's summary with the launcher's part added, or the launcher's own summary
    when the world wrote none; written atomically, returned."""
    if summary is None:
        summary = {"outcome": outcome, "error": error, "ticks_completed": None,
                   "ticks_planned": ticks_planned, "pairs": {}, "written_by": "launcher"}
    summary["processes"] = processes
    summary["process_failures"] = failures
    summary["exit_code"] = exit_code
    path = out_dir / "summary.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=True))
    os.replace(tmp, path)
    return summary
