"""results.csv of a sweep: one row per run, appended and flushed as each run finishes, and
read back to resume (`fleet.sweep` documents the columns)."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from fleet.runfolder import layout
from fleet.runfolder.metrics import max_over_pairs
from fleet.scenario.config import ConfigError
from fleet.sweep import Job, SweepSpec, format_value

RESULTS_FILE = "results.csv"
MAX_ERROR_CHARS = 400
# results.csv column <- the summary's per-pair key, each the max over the pairs
PAIR_COLUMNS = {"final_E": layout.FINAL_E, "rms_E": layout.RMS_E,
                "settling_time": layout.SETTLING_TIME, "max_ellipse": layout.MAX_ELLIPSE}


def _fmt(value: float | None, spec: str = ".6g") -> str:
    return "" if value is None or not math.isfinite(value) else format(value, spec)


def make_row(spec: SweepSpec, job: Job, exit_code: int, summary: Mapping[str, Any] | None,
             errors: Sequence[str], wall_s: float) -> dict[str, str]:
    """One results.csv row from a run's exit code and summary.json (if any)."""
    errors = list(errors)
    pairs = summary.get(layout.PAIRS, {}) if summary else {}
    final_e = max_over_pairs(pairs, layout.FINAL_E)
    if summary is None and not errors:
        errors.append("no summary.json")
    if summary is not None and summary.get(layout.ERROR):
        errors.append(f"world: {summary[layout.ERROR]}")
    if exit_code != 0 and not errors:
        errors.append(f"fleet run exited with {exit_code}")
    converged = (exit_code == 0 and summary is not None
                 and summary.get(layout.OUTCOME) == layout.OUTCOME_COMPLETED
                 and final_e is not None and final_e < spec.converged_below)
    error = "; ".join(dict.fromkeys(errors)).replace("\n", " ")
    if len(error) > MAX_ERROR_CHARS:
        error = error[:MAX_ERROR_CHARS - 3] + "..."
    row = {"run": job.name, **{k: format_value(v) for k, v in zip(spec.keys, job.values)},
           "seed": str(job.seed),
           **{column: _fmt(max_over_pairs(pairs, key)) for column, key in PAIR_COLUMNS.items()},
           "messages_dropped": str(summary[layout.MESSAGES_DROPPED])
           if summary and layout.MESSAGES_DROPPED in summary else "",
           "converged": "true" if converged else "false",
           "exit_code": str(exit_code),
           "error": error,
           "wall_s": f"{wall_s:.2f}"}
    return row



class ResultsFile:
    """results.csv open for appending, one flushed row per finished run."""

    def __init__(self, path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, str]]
                 ) -> None:
        # Rewritten whole on open so that a line cut short by a killed sweep is dropped.
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(columns), lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, path)
        self.file: IO[str] = open(path, "a", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=list(columns),
                                     lineterminator="\n")

    def write(self, row: Mapping[str, str]) -> None:
        self.writer.writerow(row)
        self.file.flush()

    def close(self) -> None:
        self.file.close()


def read_results(path: Path, columns: Sequence[str]) -> list[dict[str, str]]:
    """The complete rows of an existing results.csv; ConfigError if its columns differ."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != list(columns):
            raise ConfigError(str(path), "<header>",
                              f"columns {reader.fieldnames} differ from this sweep's "
                              f"{list(columns)}; resume with the same sweep or use another --out")
        return [row for row in reader
                if None not in row and all(row.get(c) is not None for c in columns)]


def row_identity(row: Mapping[str, str], keys: Sequence[str]) -> tuple[str, ...]:
    return (*(row[k] for k in keys), row["seed"])
