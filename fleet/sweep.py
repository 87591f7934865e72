"""`fleet sweep`: run one scenario over a grid of config overrides x seeds, in parallel, and
tabulate and plot where the column formation still converges.

The sweep file's model is `fleet.scenario.sweepfile` (a msgspec Struct); this module loads it
with `fleet run`'s loading step (`load_sweep`, `check_point`). The command is split by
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

from pathlib import Path

from fleet.preflight import load_scenario
from fleet.scenario import sweepfile
from fleet.scenario.config import ConfigError
from fleet.scenario.sweepfile import DEFAULT_CONVERGED_BELOW as DEFAULT_CONVERGED_BELOW
from fleet.scenario.sweepfile import FIXED_COLUMNS as FIXED_COLUMNS
from fleet.scenario.sweepfile import Job as Job
from fleet.scenario.sweepfile import SweepSpec as SweepSpec
from fleet.scenario.sweepfile import _safe as _safe
from fleet.scenario.sweepfile import default_workers as default_workers
from fleet.scenario.sweepfile import expand as expand
from fleet.scenario.sweepfile import format_value as format_value
from fleet.scenario.sweepfile import short_key as _short_key  # noqa: F401


def load_sweep(path: str | Path, workers: int | None = None) -> SweepSpec:
    """The sweep file, its base and every grid point judged by `fleet run`'s loading step
    (Theorem 1 and the controller registry included)."""
    return sweepfile.load_sweep(path, workers, loader=load_scenario)


def check_point(spec: SweepSpec, job: Job) -> ConfigError | None:
    """The verdict of `fleet run`'s loading step on one run's overrides."""
    return sweepfile.check_point(spec, job, loader=load_scenario)
