"""The one reader of a run folder: its CSVs, summary, events and config.

A run's CSVs are written row by row while it runs, so a crash (or a SIGKILL in a fault
scenario) can cut the last line anywhere. Every reader here treats that line alike: a last
line without its newline is not a row ("1.2" may be the start of "1.2e-05" and would
silently lie), nor is a malformed last row; a malformed row anywhere else is an error
naming the file and the line.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

if TYPE_CHECKING:  # imported where a table is read: `fleet robot` builds the whole CLI,
    import numpy as np  # whose `sweep` imports this module, and needs no numpy (issue 14)

from fleet.runfolder import layout
from fleet.scenario.config import ScenarioConfig, load_config

Row = TypeVar("Row")


def _lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of the complete non-blank lines of a CSV, header first."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: required file is missing")
    pieces = path.read_bytes().decode("utf-8", errors="replace").split("\n")
    # One piece is a header without its newline: a run stopped before its first tick.
    lines = pieces if len(pieces) == 1 else pieces[:-1]
    numbered = [(n, line.rstrip("\r")) for n, line in enumerate(lines, start=1)]
    return [(n, line) for n, line in numbered if line.strip()]


def _records(path: Path, columns: Sequence[str], convert: Callable[[list[str]], Row],
             empty_ok: bool = False) -> list[Row]:
    """`convert` of the fields of `columns` (in that order) of every complete row. With
    `empty_ok` an empty file has no rows (a writer killed before its first flush)."""
    path = Path(path)
    numbered = _lines(path)
    if not numbered and empty_ok:
        return []
    if not numbered:
        raise ValueError(f"{path}: empty file, expected a header line {','.join(columns)}")
    parsed = list(csv.reader(line for _, line in numbered))
    header = [name.strip() for name in parsed[0]]
    missing = [c for c in columns if c not in header]
    if missing:
        raise ValueError(
            f"{path}: missing column(s) {', '.join(repr(c) for c in missing)} "
            f"(header is {','.join(header)!r}, expected {','.join(columns)!r})")
    index = [header.index(c) for c in columns]
    out: list[Row] = []
    body = list(zip(numbered[1:], parsed[1:]))
    for position, ((line_no, line), fields) in enumerate(body):
        try:
            if len(fields) != len(header):
                raise ValueError(f"{len(fields)} fields, header has {len(header)}")
            out.append(convert([fields[i] for i in index]))
        except ValueError as exc:
            if position == len(body) - 1:
                break  # the row a crash cut short
            raise ValueError(f"{path}: line {line_no} is malformed ({exc}): {line!r}") from None
    return out


def read_rows(path: Path, columns: Sequence[str], *, empty_ok: bool = False
              ) -> list[list[str]]:
    """The fields of `columns` of every complete row, as text."""
    return _records(path, columns, lambda fields: fields, empty_ok)


def read_dicts(path: Path, columns: Sequence[str]) -> list[dict[str, str]]:
    """Every complete row as a mapping of `columns` to text."""
    return _records(path, columns, lambda fields: dict(zip(columns, fields)))


def read_table(path: Path, columns: Sequence[str]) -> dict[str, np.ndarray]:
    """The named numeric columns of a run's CSV, one float array each."""
    import numpy as np

    fast = _whole_table(Path(path), columns)
    if fast is not None:
        return fast
    rows = _records(path, columns, lambda fields: [float(f) for f in fields])
    data = np.asarray(rows, dtype=float).reshape(len(rows), len(columns))
    return {c: data[:, k] for k, c in enumerate(columns)}


def _whole_table(path: Path, columns: Sequence[str]) -> dict[str, np.ndarray] | None:
    """`read_table` at numpy's speed (issue 14: a third of the time to load a run for its
    figures) when every row is complete and numeric; None when one is not, or the file is
    no table of `columns`, and the careful reader decides what that means."""
    import numpy as np

    numbered = _lines(path)
    if len(numbered) < 2:
        return None
    header = [name.strip() for name in next(csv.reader([numbered[0][1]]))]
    if not set(columns) <= set(header):
        return None
    try:
        data = np.loadtxt([line for _, line in numbered[1:]], delimiter=",", dtype=float,
                          ndmin=2, comments=None)
    except ValueError:
        return None
    if data.shape != (len(numbered) - 1, len(header)):
        return None
    return {c: data[:, header.index(c)] for c in columns}


def csv_lines(path: Path) -> tuple[str, list[str], str]:
    """(header line, data lines, unterminated tail) of a CSV, every line with its own
    terminator, so that joining them gives the file back exactly (the MCAP copy)."""
    lines = Path(path).read_bytes().decode("utf-8").splitlines(keepends=True)
    tail = lines.pop() if lines and not lines[-1].endswith(("\n", "\r")) else ""
    header = lines.pop(0) if lines else ""
    return header, lines, tail


def header_names(header_line: str) -> list[str]:
    return next(csv.reader([header_line.rstrip("\r\n")]), [])


def typed_fields(names: Sequence[str], line: str) -> dict[str, int | float | None]:
    """One CSV line as typed values (ids int, the rest float, a non-finite or unreadable
    value None); {} if the line does not have one field per name."""
    try:
        fields = next(csv.reader([line]))
    except (csv.Error, StopIteration):
        return {}
    if len(fields) != len(names):
        return {}
    out: dict[str, int | float | None] = {}
    for name, text in zip(names, fields):
        value: int | float | None
        try:
            value = int(text) if name in layout.ID_COLUMNS else float(text)
        except ValueError:
            value = None
        out[name] = value if not isinstance(value, float) or math.isfinite(value) else None
    return out


def as_ids(path: Path, column: str, values: np.ndarray) -> np.ndarray:
    """A float column of robot ids as ints; ValueError naming the file if one is not."""
    import numpy as np

    ids = np.rint(values)
    if not np.all(np.isfinite(values)) or np.any(np.abs(ids - values) > 1e-9):
        raise ValueError(f"{path}: column {column!r} must hold integer robot ids")
    out: np.ndarray = ids.astype(int)
    return out


def read_summary(run_dir: Path, *, strict: bool = False) -> dict[str, Any] | None:
    """summary.json, or None if there is none. It is written at the end of a run, so an
    interrupted run may lack it or (before the atomic write) hold half of one: None, or
    with `strict` a ValueError saying why."""
    path = Path(run_dir) / layout.SUMMARY_FILE
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        if strict:
            raise ValueError(f"unreadable {layout.SUMMARY_FILE}: {exc}") from None
        return None
    if not isinstance(summary, dict):
        if strict:
            raise ValueError(f"unreadable {layout.SUMMARY_FILE}: not a JSON object")
        return None
    return summary


def read_events(run_dir: Path) -> list[dict[str, Any]]:
    """The run's events (faults and what they did); a cut last line is skipped."""
    path = Path(run_dir) / layout.EVENTS_FILE
    if not path.exists():
        return []
    events = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if isinstance(event, dict) and isinstance(event.get("t"), (int, float)):
            events.append(event)
    return events


@dataclass(frozen=True)
class RobotLimits:
    """The elliptic input constraint v^2/a^2 + w^2/b^2 <= 1 and, for followers, d."""

    id: int
    a: float
    b: float
    d: float | None = None


def read_config(run_dir: Path) -> tuple[dict[str, Any], dict[int, RobotLimits]]:
    """config.yaml as a plain mapping, and each robot's limits. Lenient by design: a run
    folder of an older version still draws, so only what the figures need is checked."""
    path = Path(run_dir) / layout.CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: required file is missing")
    try:
        config = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(config, dict):
        raise ValueError(f"{path}: expected a mapping at top level")
    robots = config.get("robots")
    if not isinstance(robots, list) or not robots:
        raise ValueError(f"{path}: 'robots' must be a non-empty list of mappings")
    limits: dict[int, RobotLimits] = {}
    for k, entry in enumerate(robots):
        if not isinstance(entry, dict):
            raise ValueError(f"{path}: robots[{k}] must be a mapping")
        for key in ("id", "a", "b"):
            if key not in entry:
                raise ValueError(f"{path}: robots[{k}] has no {key!r}")
        try:
            rid = int(entry["id"])
            a = float(entry["a"])
            b = float(entry["b"])
            d = float(entry["d"]) if entry.get("d") is not None else None
        except (TypeError, ValueError):
            raise ValueError(f"{path}: robots[{k}] has a non-numeric id, a, b or d") from None
        if not (a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f"{path}: robots[{k}] needs positive finite a and b")
        if rid in limits:
            raise ValueError(f"{path}: robot id {rid} appears twice in 'robots'")
        limits[rid] = RobotLimits(id=rid, a=a, b=b, d=d)
    return config, limits


def read_scenario(run_dir: Path) -> ScenarioConfig:
    """config.yaml as the full scenario model (strict: the run was made from it)."""
    return load_config(Path(run_dir) / layout.CONFIG_FILE)


def last_recorded_tick(out_dir: Path, config: ScenarioConfig
                       ) -> tuple[int, np.ndarray, dict[int, tuple[float, float]]] | None:
    """The last tick whose every robot row made it to states.csv: (k, poses, applied)."""
    import numpy as np

    path = Path(out_dir) / layout.STATES_FILE
    if not path.exists():
        return None
    n = len(config.robots)
    by_t: dict[float, dict[int, list[float]]] = {}
    for row in _records(path, layout.STATES_COLUMNS, lambda f: [float(x) for x in f],
                        empty_ok=True):
        by_t.setdefault(row[0], {})[int(row[1])] = row
    complete = [t for t, rows in by_t.items() if len(rows) == n]
    if not complete:
        return None
    t = max(complete)
    rows = by_t[t]
    poses = np.array([rows[r.id][2:5] for r in config.robots])
    applied = {r.id: (rows[r.id][5], rows[r.id][6]) for r in config.robots}
    return int(round(t / config.dt)), poses, applied
