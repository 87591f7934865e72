"""Writes the run folder (names and columns in `fleet.runfolder.layout`): states.csv,
errors.csv, commands.csv with ``\n`` line ends, summary.json, config.yaml.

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
from typing import IO, Any, NamedTuple

import msgspec
import numpy as np
import yaml

from fleet.runfolder import layout
from fleet.runfolder.metrics import PairStats
from fleet.runfolder.reader import last_recorded_tick, read_rows
from fleet.scenario.config import ScenarioConfig

STATES_HEADER = list(layout.STATES_COLUMNS)
COMMANDS_HEADER = list(layout.COMMANDS_COLUMNS)
ERRORS_HEADER = list(layout.ERRORS_COLUMNS)
FLUSH_PERIOD_S = 0.05  # wall time between flushes of the CSVs

__all__ = ["RunRecorder", "TickRows", "last_recorded_tick"]


class TickRows(NamedTuple):
    """One tick's ground truth as rows of Python floats, in column order: converted from the
    arrays once (`of`), for the run folder's rows and the truth message alike."""

    poses: list[list[float]]  # (x, y, theta) per robot
    v: list[float]  # the applied commands
    w: list[float]
    x_err: list[float]  # the pairs' ground-truth errors, per follower
    y_err: list[float]

    @classmethod
    def of(cls, poses: np.ndarray, applied: tuple[np.ndarray, np.ndarray],
           errors: tuple[np.ndarray, np.ndarray]) -> TickRows:
        """Poses (N, 3), the applied (v, w) arrays and the (x_ij, y_ij) arrays."""
        return cls(poses.tolist(), applied[0].tolist(), applied[1].tolist(),
                   errors[0].tolist(), errors[1].tolist())


def _csv_writer(f: IO[str]) -> Any:
    return csv.writer(f, lineterminator=layout.CSV_LINE_END)


_NUMBERS = msgspec.json.Encoder()
_ROW_END = layout.CSV_LINE_END.encode()


def _write_rows(f: IO[str], writer: Any, rows: list[list[Any]]) -> None:
    """Rows of numbers as CSV lines, each number in its shortest round-trip form. msgspec's
    JSON writer formats a float in C about 20x faster than `repr` (issue 14: 1.1 us a float
    here, ~270 of them a tick at N = 20), with the same digits; only the exponent is spelt
    otherwise (``1e-8`` for ``1e-08``, ``0.00001`` for ``1e-05``), which every float parser
    reads as the same number. JSON has no NaN or infinity (they come out as ``null``):
    rows with one are written by the csv module, as ``nan`` / ``inf``."""
    if not rows:
        return
    try:
        text = _NUMBERS.encode(rows)
    except TypeError:  # a number msgspec does not know (a numpy scalar: the rows are lists)
        text = b"null"
    if b"null" in text:
        writer.writerows(rows)
        return
    # [[a,b],[c,d]]: numbers only, so "],[" is always a row's end.
    f.write((text[2:-2].replace(b"],[", _ROW_END) + _ROW_END).decode())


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
        resuming = self.append and (self.out_dir / layout.ERRORS_FILE).exists()
        if resuming:
            last = last_recorded_tick(self.out_dir, self.config)
            t_last = None if last is None else last[0] * self.config.dt
            for name, header in ((layout.STATES_FILE, STATES_HEADER),
                                 (layout.ERRORS_FILE, ERRORS_HEADER),
                                 (layout.COMMANDS_FILE, COMMANDS_HEADER)):
                _truncate_after(self.out_dir / name, header, t_last)
            self._replay_errors()
        else:
            (self.out_dir / layout.CONFIG_FILE).write_text(
                yaml.safe_dump(self.config.to_mapping(), sort_keys=False))
        mode = "a" if resuming else "w"
        self._states_file = open(self.out_dir / layout.STATES_FILE, mode, newline="")
        self._errors_file = open(self.out_dir / layout.ERRORS_FILE, mode, newline="")
        self._commands_file = open(self.out_dir / layout.COMMANDS_FILE, mode, newline="")
        self._files = [self._states_file, self._errors_file, self._commands_file]
        self._states = _csv_writer(self._states_file)
        self._errors = _csv_writer(self._errors_file)
        self._commands = _csv_writer(self._commands_file)
        if not resuming:
            self._states.writerow(STATES_HEADER)
            self._errors.writerow(ERRORS_HEADER)
            self._commands.writerow(COMMANDS_HEADER)
        return self

    def _replay_errors(self) -> None:
        """Feed the recorded errors back into the summary statistics (a resumed run)."""
        by_follower = {p.follower: p for p in self.pairs}
        for row in read_rows(self.out_dir / layout.ERRORS_FILE, ERRORS_HEADER, empty_ok=True):
            pair = by_follower.get(int(row[2]))
            if pair is not None:
                pair.update(float(row[0]), float(row[5]), float(row[6]))

    def __enter__(self) -> RunRecorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def record_tick(self, t: float, rows: TickRows, ellipses: Mapping[int, float],
                    sent: Mapping[int, tuple[float, float]] | None = None) -> None:
        """One tick: the poses at t, the applied commands and the pairs' errors (`TickRows`),
        the ellipse value of each follower's command as sent (NaN for a follower that sent
        none), and the commands as sent."""
        t = round(t, 9)
        self.record_commands(t, sent or {}, flush=False)
        _write_rows(self._states_file, self._states, [
            [t, robot.id, *pose, v_n, w_n] for robot, pose, v_n, w_n in zip(
                self.config.robots, rows.poses, rows.v, rows.w)])
        errors = []
        for pair, x_n, y_n in zip(self.pairs, rows.x_err, rows.y_err):
            e = math.hypot(x_n, y_n)
            ellipse = ellipses.get(pair.follower, math.nan)
            pair.update(t, e, ellipse)
            errors.append([t, pair.leader, pair.follower, x_n, y_n, e, ellipse])
        _write_rows(self._errors_file, self._errors, errors)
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
        _write_rows(self._commands_file, self._commands,
                    [[t, robot, v, w] for robot, (v, w) in sorted(sent.items())])
        if flush:
            self._maybe_flush()

    def write_summary(self, extra: Mapping[str, Any]) -> Path:
        summary = {
            "scenario": self.config.name,
            "seed": self.config.seed,
            "clock": self.config.clock,
            "dt": self.config.dt,
            layout.PAIRS: {layout.pair_name(p.leader, p.follower): p.as_dict()
                           for p in self.pairs},
            **extra,
        }
        path = self.out_dir / layout.SUMMARY_FILE
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(summary, indent=2, allow_nan=True))
        os.replace(tmp, path)  # never leave a half-written summary behind
        return path

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = []


def _truncate_after(path: Path, header: list[str], t_last: float | None) -> None:
    """Keep the header and the rows up to t_last: what a resumed world continues from."""
    rows = [] if t_last is None else [
        r for r in read_rows(path, header, empty_ok=True) if float(r[0]) <= t_last + 1e-9]
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = _csv_writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    os.replace(tmp, path)
