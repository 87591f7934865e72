"""The run folder: states.csv, errors.csv, summary.json, config.yaml.

Rows are flushed every tick, so a crash of any process leaves readable CSVs up to the last
tick; the summary is rewritten at the end (and on a clean stop).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fleet.config import ScenarioConfig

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
    pairs: list[PairStats] = field(init=False)

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)
        self.pairs = [PairStats(r.id - 1, r.id) for r in self.config.robots[1:]]
        self._files: list[Any] = []

    def open(self) -> RunRecorder:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "config.yaml").write_text(
            yaml.safe_dump(self.config.to_mapping(), sort_keys=False))
        self._states_file = open(self.out_dir / "states.csv", "w", newline="")
        self._errors_file = open(self.out_dir / "errors.csv", "w", newline="")
        self._files = [self._states_file, self._errors_file]
        self._states = csv.writer(self._states_file)
        self._errors = csv.writer(self._errors_file)
        self._states.writerow(["t", "robot", "x", "y", "theta", "v", "w"])
        self._errors.writerow(["t", "leader", "follower", "x_err", "y_err", "E", "ellipse"])
        return self

    def __enter__(self) -> RunRecorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def record_tick(self, t: float, poses: np.ndarray, applied: Mapping[int, tuple[float, float]],
                    errors: tuple[np.ndarray, np.ndarray], ellipses: Mapping[int, float]) -> None:
        """One tick: poses (N, 3) at t, the applied commands, the pairs' errors and the
        ellipse value of each follower's command as sent."""
        t = round(t, 9)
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
        for f in self._files:
            f.flush()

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
