"""The run folder: states.csv, errors.csv, commands.csv, summary.json, config.yaml.

Rows are flushed every 50 ms of wall time and at the end, so a crash of any process leaves
readable CSVs up to a recent tick (a cut last line is never read as a row); the summary is
written at the end (and on a clean stop).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fleet.scenario.config import ScenarioConfig

STATES_HEADER = ["t", "robot", "x", "y", "theta", "v", "w"]
COMMANDS_HEADER = ["t", "robot", "v", "w"]
ERRORS_HEADER = ["t", "leader", "follower", "x_err", "y_err", "E", "ellipse"]
FLUSH_PERIOD_S = 0.05  # wall time between flushes of the CSVs
SETTLE_THRESHOLD = 0.05  # m: the summary's "time E first stays below" level
LATE_WINDOW_START = 20.0  # s: the summary's "largest E after" instant


@dataclass
class PairStats:
    leader: int
    follower: int
    final_e: float = math.nan
    max_e_after_20s: float = 0.0
    max_ellipse: float = 0.0
    last_above_threshold: float | None = None  # last t with E >= threshold
    first_t: float | None = None
    last_t: float | None = None
    sum_sq_e: float = 0.0
    samples: int = 0

    def update(self, t: float, e: float, ellipse: float) -> None:
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        self.final_e = e
        self.sum_sq_e += e * e
        self.samples += 1
        if t >= LATE_WINDOW_START:
            self.max_e_after_20s = max(self.max_e_after_20s, e)
        self.max_ellipse = max(self.max_ellipse, ellipse)
        if not e < SETTLE_THRESHOLD:
            self.last_above_threshold = t

    def as_dict(self, dt: float) -> dict[str, Any]:
        if self.last_above_threshold is None:
            settle = self.first_t
        elif self.last_t is not None and self.last_above_threshold < self.last_t:
            settle = round(self.last_above_threshold + dt, 9)
        else:
            settle = None  # still above the threshold at the last tick
        return {
            "leader": self.leader, "follower": self.follower,
            "final_E": self.final_e,
            "max_E_after_20s": self.max_e_after_20s,
            "rms_E": math.sqrt(self.sum_sq_e / self.samples) if self.samples else math.nan,
            "max_ellipse": self.max_ellipse,
            "settling_time_E_below_0.05": settle,
        }


@dataclass
class RunRecorder:
    """Writes one run's folder. Open with `open()`, one `record_tick` per tick, `close()`."""

    out_dir: Path
    config: ScenarioConfig
    append: bool = False  # a resumed world continues the CSVs it finds
    pairs: list[PairStats] = field(init=False)

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)
        self.pairs = [PairStats(r.id - 1, r.id) for r in self.config.robots[1:]]
        self._files: list[Any] = []
        self._last_flush = 0.0

    def open(self) -> RunRecorder:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        resuming = self.append and (self.out_dir / "errors.csv").exists()
        if resuming:
            last = last_recorded_tick(self.out_dir, self.config)
            t_last = None if last is None else last[0] * self.config.dt
            _truncate_after(self.out_dir / "states.csv", STATES_HEADER, t_last)
            _truncate_after(self.out_dir / "errors.csv", ERRORS_HEADER, t_last)
            _truncate_after(self.out_dir / "commands.csv", COMMANDS_HEADER, t_last)
            self._replay_errors()
        else:
            (self.out_dir / "config.yaml").write_text(
                yaml.safe_dump(self.config.to_mapping(), sort_keys=False))
        mode = "a" if resuming else "w"
        self._states_file = open(self.out_dir / "states.csv", mode, newline="")
        self._errors_file = open(self.out_dir / "errors.csv", mode, newline="")
        self._commands_file = open(self.out_dir / "commands.csv", mode, newline="")
        self._files = [self._states_file, self._errors_file, self._commands_file]
        self._states = csv.writer(self._states_file)
        self._errors = csv.writer(self._errors_file)
        self._commands = csv.writer(self._commands_file)
        if not resuming:
            self._states.writerow(STATES_HEADER)
            self._errors.writerow(ERRORS_HEADER)
            self._commands.writerow(COMMANDS_HEADER)
        return self

    def _replay_errors(self) -> None:
        """Feed the recorded errors back into the summary statistics (a resumed run)."""
        by_follower = {p.follower: p for p in self.pairs}
        for row in _complete_rows(self.out_dir / "errors.csv", len(ERRORS_HEADER)):
            pair = by_follower.get(int(row[2]))
            if pair is not None:
                pair.update(float(row[0]), float(row[5]), float(row[6]))

    def __enter__(self) -> RunRecorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def record_tick(self, t: float, poses: np.ndarray, applied: Mapping[int, tuple[float, float]],
                    errors: tuple[np.ndarray, np.ndarray], ellipses: Mapping[int, float],
                    sent: Mapping[int, tuple[float, float]] | None = None) -> None:
        """One tick: poses (N, 3) at t, the applied commands, the pairs' errors, the
        ellipse value of each follower's command as sent, and the commands as sent."""
        t = round(t, 9)
        self.record_commands(t, sent or {}, flush=False)
        for n, robot in enumerate(self.config.robots):
            v, w = applied[robot.id]
            self._states.writerow([t, robot.id, *poses[n].tolist(), v, w])
        x_err, y_err = errors
        for n, pair in enumerate(self.pairs):
            e = math.hypot(x_err[n], y_err[n])
            ellipse = ellipses.get(pair.follower, math.nan)
            pair.update(t, e, ellipse)
            self._errors.writerow([t, pair.leader, pair.follower, float(x_err[n]),
                                   float(y_err[n]), e, ellipse])
        self._maybe_flush()

    def _maybe_flush(self) -> None:
        """Flush at most every FLUSH_PERIOD_S of wall time: a crash loses no more than that,
        and a tick costs no syscalls."""
        if time.monotonic() - self._last_flush >= FLUSH_PERIOD_S:
            self.flush()

    def flush(self) -> None:
        for f in self._files:
            f.flush()
        self._last_flush = time.monotonic()

    def record_commands(self, t: float, sent: Mapping[int, tuple[float, float]],
                        flush: bool = True) -> None:
        """The commands as the robots sent them at tick time t."""
        t = round(t, 9)
        for robot, (v, w) in sorted(sent.items()):
            self._commands.writerow([t, robot, v, w])
        if flush:
            self._maybe_flush()

    def write_summary(self, extra: Mapping[str, Any]) -> Path:
        summary = {
            "scenario": self.config.name,
            "seed": self.config.seed,
            "clock": self.config.clock,
            "dt": self.config.dt,
            "pairs": {f"{p.leader}->{p.follower}": p.as_dict(self.config.dt) for p in self.pairs},
            **extra,
        }
        path = self.out_dir / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(summary, indent=2, allow_nan=True))
        os.replace(tmp, path)  # never leave a half-written summary behind
        return path

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = []


def _complete_rows(path: Path, width: int) -> list[list[str]]:
    """The data rows of a CSV that a crash may have cut: a last line without its newline,
    or with missing fields, is not a row."""
    text = path.read_text()
    lines = text.split("\n")
    if not text.endswith("\n"):
        lines = lines[:-1]
    rows = [r for r in csv.reader(line for line in lines[1:] if line)]
    return [r for r in rows if len(r) == width]


def _truncate_after(path: Path, header: list[str], t_last: float | None) -> None:
    """Keep the header and the rows up to t_last: what a resumed world continues from."""
    rows = [] if t_last is None else [
        r for r in _complete_rows(path, len(header)) if float(r[0]) <= t_last + 1e-9]
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    os.replace(tmp, path)


def last_recorded_tick(out_dir: Path, config: ScenarioConfig
                       ) -> tuple[int, np.ndarray, dict[int, tuple[float, float]]] | None:
    """The last tick whose every robot row made it to states.csv: (k, poses, applied)."""
    path = Path(out_dir) / "states.csv"
    if not path.exists():
        return None
    n = len(config.robots)
    by_t: dict[float, dict[int, list[str]]] = {}
    for row in _complete_rows(path, len(STATES_HEADER)):
        by_t.setdefault(float(row[0]), {})[int(row[1])] = row
    complete = [t for t, rows in by_t.items() if len(rows) == n]
    if not complete:
        return None
    t = max(complete)
    rows = by_t[t]
    poses = np.array([[float(rows[r.id][i]) for i in (2, 3, 4)] for r in config.robots])
    applied = {r.id: (float(rows[r.id][5]), float(rows[r.id][6])) for r in config.robots}
    return int(round(t / config.dt)), poses, applied
