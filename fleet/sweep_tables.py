"""results.md of a sweep: per grid point, mean final E and the fraction of seeds converged;
for two swept keys also as key-by-key tables."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from fleet.sweep import SweepSpec, format_value
from fleet.sweep_results import row_identity

SUMMARY_MD = "results.md"


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


@dataclass
class PointStats:
    values: tuple[Any, ...]
    runs: int
    failed: int
    final_e: list[float]  # of the runs that produced one, in seed order
    converged: int

    @property
    def mean_e(self) -> float:
        return sum(self.final_e) / len(self.final_e) if self.final_e else math.nan

    @property
    def median_e(self) -> float:
        if not self.final_e:
            return math.nan
        s = sorted(self.final_e)
        mid = len(s) // 2
        return s[mid] if len(s) % 2 else 0.5 * (s[mid - 1] + s[mid])

    @property
    def converged_fraction(self) -> float:
        return self.converged / self.runs if self.runs else math.nan


def point_stats(spec: SweepSpec, rows: Sequence[Mapping[str, str]]) -> list[PointStats]:
    """Per grid point (in grid order) the rows of its seeds; points without rows left out."""
    by_identity = {row_identity(r, spec.keys): r for r in rows}
    out = []
    for values in itertools.product(*spec.grid.values()):
        shown = tuple(format_value(v) for v in values)
        point_rows = [by_identity[(*shown, str(s))] for s in spec.seeds
                      if (*shown, str(s)) in by_identity]
        if not point_rows:
            continue
        finals = [_float(r["final_E"]) for r in point_rows]
        out.append(PointStats(
            values=tuple(values), runs=len(point_rows),
            failed=sum(r["exit_code"] != "0" for r in point_rows),
            final_e=[e for e in finals if math.isfinite(e)],
            converged=sum(r["converged"] == "true" for r in point_rows)))
    return out


def _e(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{value:.2e}"


def summary_markdown(spec: SweepSpec, stats: Sequence[PointStats]) -> str:
    lines = [f"# Sweep {spec.name}", "",
             f"Base `{spec.base}`, seeds {list(spec.seeds)}, converged = max over the pairs of "
             f"final E < {spec.converged_below:g} (and the run completed).", ""]
    head = [*spec.keys, "runs", "failed", "mean final E", "median final E", "converged"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for st in stats:
        cells = [*(format_value(v) for v in st.values), str(st.runs), str(st.failed),
                 _e(st.mean_e), _e(st.median_e), f"{st.converged}/{st.runs}"]
        lines.append("| " + " | ".join(cells) + " |")
    if len(spec.keys) == 2:
        k0, k1 = spec.keys
        by_values = {tuple(format_value(v) for v in st.values): st for st in stats}
        for title, cell in (("converged fraction", lambda s: f"{s.converged_fraction:.2f}"),
                            ("mean final E", lambda s: _e(s.mean_e))):
            lines += ["", f"{title} ({k0} down, {k1} across):", ""]
            lines.append(f"| {k0} \\ {k1} | "
                         + " | ".join(format_value(v) for v in spec.grid[k1]) + " |")
            lines.append("|" + "---|" * (len(spec.grid[k1]) + 1))
            for v0 in spec.grid[k0]:
                cells = []
                for v1 in spec.grid[k1]:
                    point = by_values.get((format_value(v0), format_value(v1)))
                    cells.append(cell(point) if point else "-")
                lines.append(f"| {format_value(v0)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
