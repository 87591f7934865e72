"""`fleet sweep`: run one scenario over a grid of config overrides x seeds, in parallel, and
tabulate and plot where the column formation still converges.

This module is the sweep file's model (`load_sweep`, `expand`); the command is split by
job: `fleet.sweep_runner` (the runs and the command), `fleet.sweep_results` (results.csv
and resume), `fleet.sweep_tables` (results.md), `fleet.sweep_plots` (the figures).

A sweep file (YAML)::

    name: loss-delay              # optional; default the file's stem
    description: ...              # optional free text
    base: ../paper.yaml           # the scenario, relative to this file
    duration: 30.0                # optional, s; overrides the scenario's duration
    set:                          # optional fixed overrides, applied before the grid
      faults: {links: [{match: "*"}]}   # creates faults.links[0] so the grid can set its keys
    grid:                         # dotted config key -> list of values; cartesian product
      faults.links[0].loss: [0.0, 0.3, 0.6, 0.9]
      faults.links[0].delay: [0.0, 0.1, 0.25, 0.5]
    seeds: 1                      # a count n (seeds 0..n-1) or a list [0, 7, 42]; default 1
    converged_below: 0.01         # a run converged if max over the pairs of final E < this
    workers: 2                    # parallel runs; default min(cores, 2); --workers overrides
    run_timeout: 270              # optional, s of wall time per run; default 120 + 5 x duration

Keys are the ones ``fleet run --set`` takes (``robots[1].noise.l``, ``faults.links[0].loss``)
and values are YAML, so a value may be a whole mapping. The order of the overrides is: ``set``,
then ``duration``, then the grid point; the seed is passed as ``--seed``.

Every (grid point, seed) is one ``fleet run BASE --out OUT/<run> --quiet --no-figures`` process
(its output in ``OUT/logs/<run>.log``). The sweep writes into OUT (default
``runs/sweep-<name>-<time>``):

- ``results.csv``: one row per run, appended and flushed as each run finishes: ``run``, one
  column per swept key, ``seed``, ``final_E``, ``rms_E``, ``settling_time`` and ``max_ellipse``
  (each the max over the pairs; ``settling_time`` is empty if any pair never settled),
  ``messages_dropped``, ``converged``, ``exit_code``, ``error``, ``wall_s``. A run that fails
  (non-zero exit, no summary, a grid point the config rejects) is a row with its error; a
  rejected point is checked in-process and never launched (``exit_code`` 2, as `fleet run`).
  ``converged`` also needs exit 0 and outcome "completed".
- ``results.md``: per grid point, mean final E and the fraction of seeds converged (also
  printed); for two swept keys also as key-by-key tables.
- ``figures/final_E_vs_<key>.png`` for each swept key (named by its last part, ``loss``), log
  y, a line per combination of the other keys (mean over seeds, each seed a dot) and the
  threshold; and ``figures/heatmap.png`` for exactly two swept keys (fraction of seeds
  converged, and log10 median final E, each cell annotated).
- ``sweep.yaml``: the sweep as resolved (for the record).

Ctrl+C (or SIGTERM) stops the running runs, keeps the rows already written and exits 130;
``--resume`` then skips every (grid point, seed) already in ``results.csv`` (matched on the
swept values and the seed; delete a row to rerun it); without ``--out`` it continues the
latest ``runs/sweep-<name>-*``. Without ``--resume`` an OUT holding results.csv is refused.
Exit code: 0 if every run exited 0,
1 if any run failed (see its row), 2 on a sweep config error, 130 when interrupted.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from fleet.scenario.config import ConfigError, load_config, parse_number

FIXED_COLUMNS = ("final_E", "rms_E", "settling_time", "max_ellipse", "messages_dropped",
                 "converged", "exit_code", "error", "wall_s")
SWEEP_KEYS = {"name", "description", "base", "duration", "set", "grid", "seeds",
              "converged_below", "workers", "run_timeout"}
DEFAULT_CONVERGED_BELOW = 0.01
# One step of a dotted key, as fleet.scenario.config.set_dotted reads it.
_KEY_PART = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])*")


# --- the sweep file ----------------------------------------------------------------------


@dataclass(frozen=True)
class SweepSpec:
    source: str
    name: str
    base: str  # path of the scenario, as the subprocesses (same cwd) open it
    duration: float | None
    fixed: dict[str, Any]
    grid: dict[str, list[Any]]
    seeds: tuple[int, ...]
    converged_below: float
    workers: int
    run_timeout: float

    @property
    def keys(self) -> list[str]:
        return list(self.grid)

    @property
    def columns(self) -> list[str]:
        return ["run", *self.keys, "seed", *FIXED_COLUMNS]


@dataclass(frozen=True)
class Job:
    """One run: a grid point with one seed."""

    index: int  # of the grid point, in grid order
    name: str
    values: tuple[Any, ...]
    seed: int
    overrides: dict[str, Any]

    @property
    def identity(self) -> tuple[str, ...]:
        return (*(format_value(v) for v in self.values), str(self.seed))


def default_workers() -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, 2))


def format_value(value: Any) -> str:
    """A swept value as written in results.csv, and as resume matches it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float, str)):
        return str(value)
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _positive(source: str, key: str, value: Any) -> float:
    try:
        number = parse_number(value)
    except ValueError as exc:
        raise ConfigError(source, key, str(exc)) from exc
    if not math.isfinite(number) or number <= 0:
        raise ConfigError(source, key, f"must be a number > 0, got {value!r}")
    return number


def _check_key(source: str, where: str, key: Any) -> str:
    if not isinstance(key, str):
        raise ConfigError(source, where, f"keys must be dotted config keys, got {key!r}")
    if not all(_KEY_PART.fullmatch(part) for part in key.split(".")):
        raise ConfigError(source, f"{where}.{key}",
                          "keys look like robots[1].noise.l or faults.links[0].loss")
    if key == "seed":
        raise ConfigError(source, f"{where}.seed", "give the seeds with seeds: (a count or a list)")
    return key


def _read_seeds(source: str, value: Any) -> tuple[int, ...]:
    if value is None:
        return (0,)
    if type(value) is int:
        if value < 1:
            raise ConfigError(source, "seeds", f"a count must be >= 1, got {value}")
        return tuple(range(value))
    if not isinstance(value, list) or not value:
        raise ConfigError(source, "seeds", f"must be a count or a non-empty list, got {value!r}")
    for n, seed in enumerate(value):
        if type(seed) is not int or seed < 0:
            raise ConfigError(source, f"seeds[{n}]", f"must be an integer >= 0, got {seed!r}")
    if len(set(value)) != len(value):
        raise ConfigError(source, "seeds", f"has repeated seeds: {value!r}")
    return tuple(value)


def _read_grid(source: str, value: Any) -> dict[str, list[Any]]:
    if not isinstance(value, Mapping) or not value:
        raise ConfigError(source, "grid", "must be a non-empty mapping of dotted key -> list "
                                          "of values, e.g. faults.links[0].loss: [0, 0.3]")
    grid: dict[str, list[Any]] = {}
    for key, values in value.items():
        key = _check_key(source, "grid", key)
        if key in ("run", *FIXED_COLUMNS):
            raise ConfigError(source, f"grid.{key}", "clashes with a results.csv column")
        if not isinstance(values, list) or not values:
            raise ConfigError(source, f"grid.{key}",
                              f"must be a non-empty list of values, got {values!r}")
        shown = [format_value(v) for v in values]
        repeated = sorted({s for s in shown if shown.count(s) > 1})
        if repeated:
            raise ConfigError(source, f"grid.{key}", f"repeats the value {repeated[0]}")
        grid[key] = list(values)
    return grid


def load_sweep(path: str | Path, workers: int | None = None) -> SweepSpec:
    """Read and validate a sweep file, and check its base scenario and every grid point.

    Raises ConfigError naming the sweep file and the key. A grid point that the scenario
    rejects is not an error here (it becomes a row of results.csv) unless every point is.
    """
    path = Path(path)
    source = str(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(source, "<file>", f"cannot read: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(source, "<file>", f"not valid YAML: {exc}") from exc
    if not isinstance(raw, Mapping):
        raise ConfigError(source, "<top level>", f"must be a mapping, got {raw!r}")
    unknown = sorted(set(raw) - SWEEP_KEYS)
    if unknown:
        raise ConfigError(source, str(unknown[0]),
                          f"unknown key; expected one of {', '.join(sorted(SWEEP_KEYS))}")
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ConfigError(source, "name", f"must be a non-empty string, got {name!r}")
    base_raw = raw.get("base")
    if not isinstance(base_raw, str) or not base_raw:
        raise ConfigError(source, "base", "missing: the scenario to sweep, relative to this "
                                          "file, e.g. base: ../paper.yaml")
    base = os.path.normpath(os.path.join(path.parent, base_raw))
    if not Path(base).is_file():
        raise ConfigError(source, "base", f"no such scenario file: {base}")
    duration = (None if raw.get("duration") is None
                else _positive(source, "duration", raw["duration"]))
    fixed_raw = raw.get("set") or {}
    if not isinstance(fixed_raw, Mapping):
        raise ConfigError(source, "set", f"must be a mapping of dotted key -> value, "
                                         f"got {fixed_raw!r}")
    fixed = {_check_key(source, "set", k): v for k, v in fixed_raw.items()}
    grid = _read_grid(source, raw.get("grid"))
    seeds = _read_seeds(source, raw.get("seeds"))
    converged_below = _positive(source, "converged_below",
                                raw.get("converged_below", DEFAULT_CONVERGED_BELOW))
    n_workers = raw.get("workers") if workers is None else workers
    if n_workers is None:
        n_workers = default_workers()
    if type(n_workers) is not int or n_workers < 1:
        raise ConfigError(source, "workers", f"must be an integer >= 1, got {n_workers!r}")

    # The base and the fixed overrides must hold on their own: otherwise every run would fail.
    try:
        load_config(base, _fixed_overrides({}, duration))
    except ConfigError as exc:
        raise ConfigError(source, "duration" if exc.key == "duration" else "base",
                          str(exc)) from exc
    try:
        scenario = load_config(base, _fixed_overrides(fixed, duration))
    except ConfigError as exc:
        # The base alone is fine, so the culprit is in `set`: name the key it came from.
        culprit = _owning_key(exc.key, fixed)
        raise ConfigError(source, f"set.{culprit}" if culprit else "set", str(exc)) from exc
    run_timeout = (_positive(source, "run_timeout", raw["run_timeout"])
                   if raw.get("run_timeout") is not None else 120.0 + 5.0 * scenario.duration)
    spec = SweepSpec(source=source, name=name, base=base, duration=duration, fixed=fixed,
                     grid=grid, seeds=seeds, converged_below=converged_below,
                     workers=n_workers, run_timeout=run_timeout)
    errors = [check_point(spec, job) for job in expand(spec) if job.seed == seeds[0]]
    if all(e is not None for e in errors):
        first: ConfigError = errors[0]  # type: ignore[assignment]
        culprit = _owning_key(first.key, grid)
        hint = (" (a list entry must exist before the grid sets its keys: create it with set:, "
                "e.g. set: {faults: {links: [{match: '*'}]}})"
                if "no such key" in first.rule else "")
        raise ConfigError(source, f"grid.{culprit}" if culprit else "grid",
                          f"every grid point fails: {first}{hint}")
    return spec


def _owning_key(key: str, keys: Mapping[str, Any]) -> str | None:
    """The override among `keys` that `key` (from a scenario error) lies in, if any."""
    for candidate in keys:
        if key == candidate or key.startswith((f"{candidate}.", f"{candidate}[")):
            return candidate
    return None


def _fixed_overrides(fixed: Mapping[str, Any], duration: float | None) -> dict[str, Any]:
    overrides = copy.deepcopy(dict(fixed))
    if duration is not None:
        overrides["duration"] = duration
    return overrides


def _short_key(key: str, keys: Sequence[str]) -> str:
    last = re.sub(r"\[\d+\]", "", key.rsplit(".", 1)[-1])
    if sum(re.sub(r"\[\d+\]", "", k.rsplit(".", 1)[-1]) == last for k in keys) > 1:
        last = key
    return re.sub(r"[^A-Za-z0-9]+", "-", last).strip("-") or "key"


def _safe(text: str) -> str:
    # A leading minus is kept: a delay of -0.1 must not look like 0.1 in the folder name.
    return re.sub(r"[^A-Za-z0-9.+-]+", "~", text)[:24]


def expand(spec: SweepSpec) -> list[Job]:
    """Every (grid point, seed), grid point major, in the grid's order."""
    jobs = []
    for index, values in enumerate(itertools.product(*spec.grid.values())):
        label = "_".join(f"{_short_key(k, spec.keys)}{_safe(format_value(v))}"
                         for k, v in zip(spec.keys, values))
        for seed in spec.seeds:
            overrides = _fixed_overrides(spec.fixed, spec.duration)
            for key, value in zip(spec.keys, values):
                overrides[key] = copy.deepcopy(value)
            jobs.append(Job(index=index, name=f"{index:03d}-{label[:80]}-s{seed}",
                            values=tuple(values), seed=seed, overrides=overrides))
    return jobs


def check_point(spec: SweepSpec, job: Job) -> ConfigError | None:
    """The scenario's verdict on one run's overrides, as `fleet run` would give it."""
    try:
        load_config(spec.base, {**job.overrides, "seed": job.seed})
    except ConfigError as exc:
        return exc
    return None
