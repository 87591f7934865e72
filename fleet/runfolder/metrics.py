"""The run's summary figures, each computed in one place: the settling time, the statistics
of a pair's E, and the ellipse value of a command (from `fleet.scenario.constraints`, its one
definition, re-exported for the layers that read the run folder).

The world writes them tick by tick (`PairStats`, fed by `fleet.runfolder.writer`); the
report, `fleet check` and the tools get the same numbers from whole arrays
(`settling_time`, `pair_figures`), through the same `Settling` rule.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fleet.runfolder import layout
from fleet.runfolder.layout import LATE_WINDOW_START, SETTLE_THRESHOLD
from fleet.scenario.constraints import ellipse_value

__all__ = ["PairStats", "Settling", "ellipse_value", "finite_max", "max_over_pairs",
           "pair_figures", "settling_time"]


@dataclass
class Settling:
    """The settling time, fed one sample at a time: the first t from which E stays below
    `threshold` up to the last sample (None while the last sample is not below; a NaN is
    not below)."""

    threshold: float = SETTLE_THRESHOLD
    since: float | None = None

    def update(self, t: float, e: float) -> None:
        if not e < self.threshold:
            self.since = None
        elif self.since is None:
            self.since = t

    @property
    def value(self) -> float | None:
        return self.since


def settling_time(t: Iterable[float], e: Iterable[float],
                  threshold: float = SETTLE_THRESHOLD) -> float | None:
    """First t from which E stays below `threshold` to the end of the data (None if it
    does not end below)."""
    rule = Settling(threshold)
    for tk, ek in zip(t, e):
        rule.update(float(tk), float(ek))
    return rule.value


@dataclass
class PairStats:
    """One pair's summary.json figures, fed tick by tick (a resumed run replays its rows)."""

    leader: int
    follower: int
    final_e: float = math.nan
    max_e_late: float = 0.0  # largest E from LATE_WINDOW_START on
    max_ellipse: float = 0.0
    sum_sq_e: float = 0.0
    samples: int = 0
    settling: Settling = field(default_factory=Settling)

    def update(self, t: float, e: float, ellipse: float) -> None:
        self.final_e = e
        self.sum_sq_e += e * e
        self.samples += 1
        if t >= LATE_WINDOW_START:
            self.max_e_late = max(self.max_e_late, e)
        self.max_ellipse = max(self.max_ellipse, ellipse)
        self.settling.update(t, e)

    def as_dict(self) -> dict[str, Any]:
        return {
            "leader": self.leader, "follower": self.follower,
            layout.FINAL_E: self.final_e,
            layout.MAX_E_LATE: self.max_e_late,
            layout.RMS_E: math.sqrt(self.sum_sq_e / self.samples) if self.samples else math.nan,
            layout.MAX_ELLIPSE: self.max_ellipse,
            layout.SETTLING_TIME: self.settling.value,
        }


def finite_max(values: np.ndarray) -> float | None:
    """The largest finite value, None if there is none."""
    finite = values[np.isfinite(values)]
    return float(finite.max()) if len(finite) else None


def pair_figures(t: np.ndarray, e: np.ndarray, ellipse: np.ndarray) -> dict[str, Any]:
    """A pair's figures from its whole recorded arrays (sorted by t), as plain floats:
    samples, t_end, final_E, max_E_after_20s (None when the data ends before 20 s),
    max_ellipse (None without a finite value) and settling_time."""
    return {
        "samples": len(t),
        "t_end": float(t[-1]) if len(t) else None,
        "final_E": float(e[-1]) if len(e) else None,
        "max_E_after_20s": finite_max(e[t >= LATE_WINDOW_START]),
        "max_ellipse": finite_max(ellipse),
        "settling_time": settling_time(t, e),
    }


def max_over_pairs(pairs: Mapping[str, Mapping[str, Any]], key: str) -> float | None:
    """The largest value of `key` over the summary's pairs; None if there are no pairs or
    any pair has none (a pair that never settled makes the run unsettled)."""
    values = [p.get(key) for p in pairs.values()]
    if not values or any(v is None for v in values):
        return None
    return max(float(v) for v in values)  # type: ignore[arg-type]
