"""The sweep file of `fleet sweep` (format: fleet/sweep.py), as a msgspec Struct, and its
expansion into runs: every (grid point, seed), each with its overrides.

Errors name the sweep file and its key, in the scenario's one style. A grid point that the
scenario rejects is not a sweep error (it becomes a row of results.csv) unless every point is.
"""

from __future__ import annotations

import copy
import itertools
import json
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from msgspec import Meta, Struct, field

from fleet.scenario import typed
from fleet.scenario.errors import ConfigError, got
from fleet.scenario.load import load_config, read_document
from fleet.scenario.runtime import ScenarioConfig

FIXED_COLUMNS = ("final_E", "rms_E", "settling_time", "max_ellipse", "messages_dropped",
                 "converged", "exit_code", "error", "wall_s")
DEFAULT_CONVERGED_BELOW = 0.01
# One step of a dotted key, as fleet.scenario.load.set_dotted reads it.
_KEY_PART = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\[\d+\])*")
_GRID_RULE = ("must be a non-empty mapping of dotted key -> list of values, e.g. "
              "faults.links[0].loss: [0, 0.3]")

Loader = Callable[..., ScenarioConfig]
Positive = Annotated[float, Meta(gt=0, extra={"rule": "must be a number > 0"})]


class SweepFile(Struct, forbid_unknown_fields=True):
    """A sweep: one scenario (`base`) over a grid of overrides x seeds."""

    base: Annotated[str, Meta(min_length=1, extra={
        "rule": "must be the scenario to sweep, relative to this file",
        "missing": "the scenario to sweep, relative to this file, e.g. base: ../paper.yaml"})]
    grid: Annotated[dict[str, Any], Meta(extra={"rule": _GRID_RULE})]
    name: Annotated[str, Meta(min_length=1, extra={"rule": "must be a non-empty string"})] \
        | None = None
    description: str | None = None
    duration: Positive | None = None
    fixed: Annotated[dict[str, Any], Meta(extra={
        "rule": "must be a mapping of dotted key -> value"})] = field(default_factory=dict,
                                                                       name="set")
    seeds: Annotated[int, Meta(ge=1, extra={"rule": "a count must be >= 1"})] | list[
        Annotated[int, Meta(ge=0, extra={"rule": "must be an integer >= 0"})]] | None = None
    converged_below: Positive = DEFAULT_CONVERGED_BELOW
    workers: Annotated[int, Meta(ge=1, extra={"rule": "must be an integer >= 1"})] \
        | None = None
    run_timeout: Positive | None = None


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


def _check_key(source: str, where: str, key: Any) -> str:
    if not isinstance(key, str):
        raise ConfigError(source, where, f"keys must be dotted config keys, {got(key)}")
    if not all(_KEY_PART.fullmatch(part) for part in key.split(".")):
        raise ConfigError(source, f"{where}.{key}",
                          "keys look like robots[1].noise.l or faults.links[0].loss")
    if key == "seed":
        raise ConfigError(source, f"{where}.seed", "give the seeds with seeds: (a count or a list)")
    return key


def _seeds(source: str, value: int | list[int] | None) -> tuple[int, ...]:
    if value is None:
        return (0,)
    if isinstance(value, int):
        return tuple(range(value))
    if not value:
        raise ConfigError(source, "seeds", "must be a count or a non-empty list, got []")
    if len(set(value)) != len(value):
        raise ConfigError(source, "seeds", f"has repeated seeds, {got(value)}")
    return tuple(value)


def _grid(source: str, value: Mapping[str, Any]) -> dict[str, list[Any]]:
    if not value:
        raise ConfigError(source, "grid", _GRID_RULE)
    grid: dict[str, list[Any]] = {}
    for key, values in value.items():
        key = _check_key(source, "grid", key)
        if key in ("run", *FIXED_COLUMNS):
            raise ConfigError(source, f"grid.{key}", "clashes with a results.csv column")
        if not isinstance(values, list) or not values:
            raise ConfigError(source, f"grid.{key}",
                              f"must be a non-empty list of values, {got(values)}")
        shown = [format_value(v) for v in values]
        repeated = sorted({s for s in shown if shown.count(s) > 1})
        if repeated:
            raise ConfigError(source, f"grid.{key}", f"repeats the value {repeated[0]}")
        grid[key] = list(values)
    return grid


def load_sweep(path: str | Path, workers: int | None = None, *,
               loader: Loader = load_config) -> SweepSpec:
    """Read and validate a sweep file, and check its base scenario and every grid point with
    `loader` (the CLI passes its loading step, so a point is judged as `fleet run` would).

    Raises ConfigError naming the sweep file and the key.
    """
    path = Path(path)
    source = str(path)
    raw = read_document(path)
    if not isinstance(raw, dict):
        raise ConfigError(source, "<top level>", f"must be a mapping, {got(raw)}")
    sweep = typed.convert(raw, SweepFile, source)
    base = os.path.normpath(os.path.join(path.parent, sweep.base))
    if not Path(base).is_file():
        raise ConfigError(source, "base", f"no such scenario file: {base}")
    fixed = {_check_key(source, "set", k): v for k, v in sweep.fixed.items()}
    grid = _grid(source, sweep.grid)
    seeds = _seeds(source, sweep.seeds)
    n_workers = workers if workers is not None else sweep.workers or default_workers()
    if type(n_workers) is not int or n_workers < 1:
        raise ConfigError(source, "workers", f"must be an integer >= 1, {got(n_workers)}")

    # The base and the fixed overrides must hold on their own: otherwise every run would fail.
    try:
        loader(base, _fixed_overrides({}, sweep.duration))
    except ConfigError as exc:
        raise ConfigError(source, "duration" if exc.key == "duration" else "base",
                          str(exc)) from None
    try:
        scenario = loader(base, _fixed_overrides(fixed, sweep.duration))
    except ConfigError as exc:
        # The base alone is fine, so the culprit is in `set`: name the key it came from.
        culprit = _owning_key(exc.key, fixed)
        raise ConfigError(source, f"set.{culprit}" if culprit else "set", str(exc)) from None
    run_timeout = (sweep.run_timeout if sweep.run_timeout is not None
                   else 120.0 + 5.0 * scenario.duration)
    spec = SweepSpec(source=source, name=sweep.name or path.stem, base=base,
                     duration=sweep.duration, fixed=fixed, grid=grid, seeds=seeds,
                     converged_below=sweep.converged_below, workers=n_workers,
                     run_timeout=run_timeout)
    errors = [check_point(spec, job, loader=loader) for job in expand(spec)
              if job.seed == seeds[0]]
    first = errors[0] if errors and all(e is not None for e in errors) else None
    if first is not None:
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


def short_key(key: str, keys: Sequence[str]) -> str:
    """The last part of a swept key (``loss``), or the whole key where that is ambiguous."""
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
        label = "_".join(f"{short_key(k, spec.keys)}{_safe(format_value(v))}"
                         for k, v in zip(spec.keys, values))
        for seed in spec.seeds:
            overrides = _fixed_overrides(spec.fixed, spec.duration)
            for key, value in zip(spec.keys, values):
                overrides[key] = copy.deepcopy(value)
            jobs.append(Job(index=index, name=f"{index:03d}-{label[:80]}-s{seed}",
                            values=tuple(values), seed=seed, overrides=overrides))
    return jobs


def check_point(spec: SweepSpec, job: Job, *, loader: Loader = load_config
                ) -> ConfigError | None:
    """The scenario's verdict on one run's overrides, as `loader` (the CLI's) gives it."""
    try:
        loader(spec.base, {**job.overrides, "seed": job.seed})
    except ConfigError as exc:
        return exc
    return None
