"""`fleet sweep`: run one scenario over a grid of config overrides x seeds, in parallel, and
tabulate and plot where the column formation still converges.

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
(its output in ``OUT/<run>/fleet-run.log``). The sweep writes into OUT (default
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

import argparse
import csv
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import yaml

from fleet.preflight import load_scenario
from fleet.scenario import sweepfile
from fleet.scenario.config import ConfigError
from fleet.scenario.sweepfile import FIXED_COLUMNS as FIXED_COLUMNS
from fleet.scenario.sweepfile import Job, SweepSpec, expand, format_value
from fleet.scenario.sweepfile import default_workers as default_workers
from fleet.scenario.sweepfile import short_key as _short_key

EXIT_OK, EXIT_FAILED_RUNS, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130
RESULTS_FILE = "results.csv"
SUMMARY_MD = "results.md"
# `fleet run` stops its own children within its 3 s grace; beyond this it is stuck.
STOP_GRACE_S = 10.0
POLL_S = 0.5
MAX_ERROR_CHARS = 400
# More lines than this in one plot are unreadable; the other keys are then pooled.
MAX_LINES_PER_PLOT = 8

# Runs `fleet run` in a process that gets SIGTERM if the sweep dies (even by SIGKILL), so an
# abandoned run cleans up after itself instead of running on. PR_SET_PDEATHSIG survives exec.
_EXEC_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    "ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)\n"
    "if os.getppid() != int(os.environ['FLEET_SWEEP_PID']):\n"
    "    sys.exit(1)\n"
    "os.execv(sys.executable, [sys.executable, '-m', 'fleet', *sys.argv[1:]])\n"
)


# --- the sweep file: its model is the scenario layer's (fleet.scenario.sweepfile) ----------


def load_sweep(path: str | Path, workers: int | None = None) -> SweepSpec:
    """The sweep file, its base and grid points judged by `fleet run`'s loading step."""
    return sweepfile.load_sweep(path, workers, loader=load_scenario)


def check_point(spec: SweepSpec, job: Job) -> ConfigError | None:
    return sweepfile.check_point(spec, job, loader=load_scenario)


# --- running -----------------------------------------------------------------------------


def _command(spec: SweepSpec, job: Job, run_dir: Path) -> list[str]:
    args = ["run", spec.base, "--out", str(run_dir), "--quiet", "--no-figures",
            "--seed", str(job.seed)]
    for key, value in job.overrides.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    if sys.platform.startswith("linux"):
        return [sys.executable, "-c", _EXEC_WITH_PARENT, *args]
    return [sys.executable, "-m", "fleet", *args]


def _max_over_pairs(pairs: Mapping[str, Any], field_name: str) -> float | None:
    values = [p.get(field_name) for p in pairs.values()]
    if not values or any(v is None for v in values):
        return None
    return max(float(v) for v in values)


def _fmt(value: float | None, spec: str = ".6g") -> str:
    return "" if value is None or not math.isfinite(value) else format(value, spec)


def _errors_from_log(log_path: Path) -> list[str]:
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return []
    found = [line.strip() for line in lines if line.startswith(("error:", "config error:"))]
    if not found:  # e.g. a traceback, whose last line names the exception
        found = [line.strip() for line in lines if line.strip()][-1:]
    return found


def make_row(spec: SweepSpec, job: Job, exit_code: int, summary: Mapping[str, Any] | None,
             errors: Sequence[str], wall_s: float) -> dict[str, str]:
    """One results.csv row from a run's exit code and summary.json (if any)."""
    errors = list(errors)
    pairs = summary.get("pairs", {}) if summary else {}
    final_e = _max_over_pairs(pairs, "final_E") if pairs else None
    if summary is None and not errors:
        errors.append("no summary.json")
    if summary is not None and summary.get("error"):
        errors.append(f"world: {summary['error']}")
    if exit_code != 0 and not errors:
        errors.append(f"fleet run exited with {exit_code}")
    converged = (exit_code == 0 and summary is not None
                 and summary.get("outcome") == "completed"
                 and final_e is not None and final_e < spec.converged_below)
    error = "; ".join(dict.fromkeys(errors)).replace("\n", " ")
    if len(error) > MAX_ERROR_CHARS:
        error = error[:MAX_ERROR_CHARS - 3] + "..."
    row = {"run": job.name, **{k: format_value(v) for k, v in zip(spec.keys, job.values)},
           "seed": str(job.seed),
           "final_E": _fmt(final_e),
           "rms_E": _fmt(_max_over_pairs(pairs, "rms_E") if pairs else None),
           "settling_time": _fmt(_max_over_pairs(pairs, "settling_time_E_below_0.05")
                                 if pairs else None),
           "max_ellipse": _fmt(_max_over_pairs(pairs, "max_ellipse") if pairs else None),
           "messages_dropped": str(summary["messages_dropped"])
           if summary and "messages_dropped" in summary else "",
           "converged": "true" if converged else "false",
           "exit_code": str(exit_code),
           "error": error,
           "wall_s": f"{wall_s:.2f}"}
    return row


class _Runner:
    """Launches the runs from worker threads; the main thread stops them on an interrupt."""

    def __init__(self, spec: SweepSpec, out_dir: Path) -> None:
        self.spec = spec
        self.out_dir = out_dir
        self.lock = threading.Lock()
        self.stopping = threading.Event()
        self.running: dict[str, subprocess.Popen] = {}
        self.launched = 0

    def run(self, job: Job) -> dict[str, str] | None:
        """Run one job; None if the sweep was interrupted before it finished."""
        run_dir = self.out_dir / job.name
        if self.stopping.is_set():
            return None
        # A folder without a row is a run that never finished: start it afresh, so a stale
        # summary.json cannot be mistaken for this run's.
        if run_dir.exists():
            shutil.rmtree(run_dir)
        run_dir.mkdir(parents=True)
        log_path = run_dir / "fleet-run.log"
        env = dict(os.environ, FLEET_SWEEP_PID=str(os.getpid()), PYTHONUNBUFFERED="1")
        start = time.monotonic()
        with open(log_path, "wb") as log:
            with self.lock:
                if self.stopping.is_set():
                    return None
                # Its own session: a terminal's Ctrl+C reaches the sweep only, which then
                # stops each run exactly once (a second signal would cut its cleanup short).
                process = subprocess.Popen(
                    _command(self.spec, job, run_dir), stdin=subprocess.DEVNULL, stdout=log,
                    stderr=subprocess.STDOUT, env=env, start_new_session=True)
                self.running[job.name] = process
                self.launched += 1
            timed_out = False
            try:
                process.wait(timeout=self.spec.run_timeout)
            except subprocess.TimeoutExpired:
                timed_out = True
                _stop(process)
            finally:
                with self.lock:
                    self.running.pop(job.name, None)
        wall = time.monotonic() - start
        code = process.returncode
        if self.stopping.is_set() and code != 0:
            return None
        summary_path = run_dir / "summary.json"
        summary = None
        errors: list[str] = []
        if summary_path.exists():
            try:
                summary = json.loads(summary_path.read_text())
            except ValueError as exc:
                errors.append(f"unreadable summary.json: {exc}")
        if timed_out:
            errors.insert(0, f"timed out after {self.spec.run_timeout:g} s (run_timeout)")
        elif code != 0:
            errors = _errors_from_log(log_path) + errors
        return make_row(self.spec, job, code, summary, errors, wall)

    def stop_all(self) -> None:
        """SIGTERM every running run once (each stops its own children)."""
        with self.lock:
            self.stopping.set()
            processes = list(self.running.values())
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)

    def kill_all(self) -> None:
        with self.lock:
            processes = list(self.running.values())
        for process in processes:
            if process.poll() is None:
                process.kill()


def _stop(process: subprocess.Popen, grace: float = STOP_GRACE_S) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    try:
        process.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=grace)


# --- results.csv -------------------------------------------------------------------------


class _ResultsFile:
    def __init__(self, path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, str]]
                 ) -> None:
        # Rewritten whole on open so that a line cut short by a killed sweep is dropped.
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(columns))
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, path)
        self.file: IO[str] = open(path, "a", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=list(columns))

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


def _row_identity(row: Mapping[str, str], keys: Sequence[str]) -> tuple[str, ...]:
    return (*(row[k] for k in keys), row["seed"])


# --- summary and figures -----------------------------------------------------------------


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
    by_identity = {_row_identity(r, spec.keys): r for r in rows}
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
                    st = by_values.get((format_value(v0), format_value(v1)))
                    cells.append(cell(st) if st else "-")
                lines.append(f"| {format_value(v0)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _positions(values: Sequence[Any]) -> list[float]:
    return [float(v) for v in values] if _numeric(values) else list(range(len(values)))


def write_figures(spec: SweepSpec, stats: Sequence[PointStats], fig_dir: Path) -> list[Path]:
    """final E against each swept value, and a heatmap for exactly two swept keys."""
    import matplotlib

    matplotlib.use("Agg")  # headless: CI, ssh, a sweep left running overnight
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    finite = [e for st in stats for e in st.final_e]
    if not finite:
        return []
    floor = max(min((e for e in finite if e > 0), default=1e-12) / 10.0, 1e-300)
    paths = []
    for i, key in enumerate(spec.keys):
        grid_values = spec.grid[key]
        xs = _positions(grid_values)
        x_of = {format_value(v): x for v, x in zip(grid_values, xs)}
        others = [k for k in spec.keys if k != key]
        groups: dict[tuple[str, ...], list[PointStats]] = {}
        for st in stats:
            rest = tuple(format_value(v) for n, v in enumerate(st.values) if n != i)
            groups.setdefault(rest, []).append(st)
        if len(groups) > MAX_LINES_PER_PLOT:
            groups = {("pooled",): list(stats)}
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for rest, members in groups.items():
            by_x: dict[float, list[float]] = {}
            for st in members:
                by_x.setdefault(x_of[format_value(st.values[i])], []).extend(st.final_e)
            pts = sorted((x, es) for x, es in by_x.items() if es)
            if not pts:
                continue
            if rest == ("pooled",):
                label = f"mean over seeds and {', '.join(others)}"
            elif others:
                label = ", ".join(f"{k}={v}" for k, v in zip(others, rest))
            else:
                label = f"mean over {len(spec.seeds)} seed(s)"
            (line,) = ax.plot([x for x, _ in pts],
                              [max(sum(es) / len(es), floor) for _, es in pts],
                              marker="o", label=label)
            ax.scatter([x for x, es in pts for _ in es],
                       [max(e, floor) for _, es in pts for e in es],
                       s=14, alpha=0.5, color=line.get_color())
        ax.axhline(spec.converged_below, color="red", linestyle="--", linewidth=1,
                   label=f"converged below {spec.converged_below:g}")
        ax.set_yscale("log")
        ax.set_xlabel(key)
        if not _numeric(grid_values):
            ax.set_xticks(xs, [format_value(v) for v in grid_values], rotation=20)
        ax.set_ylabel("final E (max over the pairs)")
        ax.set_title(f"{spec.name}: final E vs {key}\n(lines: mean over seeds; dots: each seed)",
                     fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = fig_dir / f"final_E_vs_{_short_key(key, spec.keys)}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    if len(spec.keys) == 2:
        paths.append(_heatmap(spec, stats, fig_dir / "heatmap.png", plt))
    return paths


def _heatmap(spec: SweepSpec, stats: Sequence[PointStats], path: Path, plt: Any) -> Path:
    import numpy as np

    k0, k1 = spec.keys
    rows_v, cols_v = spec.grid[k0], spec.grid[k1]
    by_values = {tuple(format_value(v) for v in st.values): st for st in stats}
    frac = np.full((len(rows_v), len(cols_v)), np.nan)
    log_e = np.full_like(frac, np.nan)
    cells: dict[tuple[int, int], PointStats] = {}
    for r, v0 in enumerate(rows_v):
        for c, v1 in enumerate(cols_v):
            st = by_values.get((format_value(v0), format_value(v1)))
            if st is None:
                continue
            cells[(r, c)] = st
            frac[r, c] = st.converged_fraction
            if st.final_e and st.median_e > 0:
                log_e[r, c] = math.log10(st.median_e)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    panels = ((frac, "fraction of seeds converged", "RdYlGn", 0.0, 1.0),
              (log_e, "log10 median final E", "viridis_r", None, None))
    for ax, (data, title, cmap, vmin, vmax) in zip(axes, panels):
        image = ax.imshow(np.ma.masked_invalid(data), origin="lower", aspect="auto", cmap=cmap,
                          vmin=vmin, vmax=vmax)
        fig.colorbar(image, ax=ax)
        ax.set_xticks(range(len(cols_v)), [format_value(v) for v in cols_v])
        ax.set_yticks(range(len(rows_v)), [format_value(v) for v in rows_v])
        ax.set_xlabel(k1)
        ax.set_ylabel(k0)
        ax.set_title(title, fontsize=10)
        for (r, c), st in cells.items():
            text = (f"{st.converged}/{st.runs}" if data is frac
                    else (f"{st.median_e:.1e}" if st.final_e else "failed"))
            ax.text(c, r, text, ha="center", va="center", fontsize=8,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "alpha": 0.6, "lw": 0})
    fig.suptitle(f"{spec.name}: converged = final E < {spec.converged_below:g}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# --- the command -------------------------------------------------------------------------


def _latest_out_dir(name: str) -> Path | None:
    candidates = sorted(p for p in Path("runs").glob(f"sweep-{_safe_name(name)}-*")
                        if (p / RESULTS_FILE).exists())
    return candidates[-1] if candidates else None


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-")[:40] or "sweep"


def _write_spec(spec: SweepSpec, out_dir: Path) -> None:
    record = {"name": spec.name, "source": spec.source, "base": spec.base,
              "duration": spec.duration, "set": spec.fixed, "grid": spec.grid,
              "seeds": list(spec.seeds), "converged_below": spec.converged_below,
              "workers": spec.workers, "run_timeout": spec.run_timeout}
    (out_dir / "sweep.yaml").write_text(yaml.safe_dump(record, sort_keys=False))


def _wait_bounded(futures: set[Future], deadline: float,
                  on_poll: Callable[[], object] | None = None) -> Iterator[Future]:
    """Yield futures as they finish, until all have or `deadline` (monotonic) passes."""
    while futures and time.monotonic() < deadline:
        done, not_done = wait(futures, timeout=POLL_S, return_when=FIRST_COMPLETED)
        yield from done
        futures = set(not_done)
        if on_poll is not None:
            on_poll()  # keeps the bar's elapsed time and ETA moving between finishes


def run_sweep(spec: SweepSpec, out_dir: Path, *, resume: bool = False,
              show_progress: bool = True) -> int:
    """Run every job not yet in out_dir/results.csv; write the table and figures."""
    from tqdm import tqdm

    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / RESULTS_FILE
    previous: list[dict[str, str]] = []
    if results_path.exists():
        if not resume:
            raise ConfigError(str(results_path), "<file>",
                              "already exists: pass --resume to continue this sweep, or give "
                              "another --out")
        previous = read_results(results_path, spec.columns)
    done_ids = {_row_identity(r, spec.keys) for r in previous}
    jobs = [job for job in expand(spec) if job.identity not in done_ids]
    _write_spec(spec, out_dir)
    results = _ResultsFile(results_path, spec.columns, previous)
    rows = list(previous)
    runner = _Runner(spec, out_dir)
    interrupted = False

    def on_term(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    failed = 0
    bar: Any = None

    def record(row: dict[str, str]) -> None:
        nonlocal failed
        results.write(row)
        rows.append(row)
        failed += row["exit_code"] != "0"
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"failed {failed}")

    if previous and show_progress:
        print(f"resuming {out_dir}: {len(previous)} run(s) done, {len(jobs)} to go",
              file=sys.stderr)
    pool = ThreadPoolExecutor(max_workers=max(1, min(spec.workers, len(jobs) or 1)),
                              thread_name_prefix="sweep")
    futures: set[Future] = set()
    in_main = threading.current_thread() is threading.main_thread()
    previous_handler = signal.signal(signal.SIGTERM, on_term) if in_main else None
    try:
        to_launch = []
        for job in jobs:
            error = check_point(spec, job)
            if error is None:
                to_launch.append(job)
            else:  # what `fleet run` would answer, without starting it
                record(make_row(spec, job, EXIT_CONFIG, None, [f"config error: {error}"], 0.0))
                print(f"{job.name}: config error: {error}", file=sys.stderr)
        # Made after the instant rows above, so that its rate and ETA are those of real runs.
        bar = tqdm(total=len(to_launch), unit="run", desc=f"sweep {spec.name}",
                   file=sys.stderr, disable=not show_progress, dynamic_ncols=True)
        futures = {pool.submit(runner.run, job) for job in to_launch}
        # Each run is bounded by run_timeout plus its stop grace, so this deadline is slack.
        per_wave = spec.run_timeout + 2 * STOP_GRACE_S + 5.0
        deadline = time.monotonic() + per_wave * (len(to_launch) / spec.workers + 1)
        for future in _wait_bounded(set(futures), deadline, on_poll=bar.refresh):
            row = future.result()
            if row is not None:
                record(row)
    except KeyboardInterrupt:
        interrupted = True
        try:
            runner.stop_all()
            for _future in _wait_bounded({f for f in futures if not f.done()},
                                         time.monotonic() + STOP_GRACE_S):
                pass
        except KeyboardInterrupt:  # a second Ctrl+C: no more grace
            pass
        runner.kill_all()
        recorded = {_row_identity(r, spec.keys) for r in rows}
        for future in futures:
            if future.done() and not future.cancelled() and future.exception() is None:
                row = future.result()
                if row is not None and _row_identity(row, spec.keys) not in recorded:
                    record(row)
    finally:
        runner.stop_all()  # a no-op unless the deadline passed with runs still going
        pool.shutdown(wait=True, cancel_futures=True)
        if bar is not None:
            bar.close()
        results.close()
        if in_main:
            signal.signal(signal.SIGTERM, previous_handler)

    stats = point_stats(spec, rows)
    markdown = summary_markdown(spec, stats)
    (out_dir / SUMMARY_MD).write_text(markdown)
    figures = write_figures(spec, stats, out_dir / "figures")
    print(markdown)
    print(f"sweep folder: {out_dir} ({len(rows)} run(s) in {RESULTS_FILE}, "
          f"{runner.launched} launched now)")
    if figures:
        print(f"figures:      {out_dir / 'figures'}/ ({', '.join(f.name for f in figures)})")
    if interrupted:
        print(f"interrupted: rerun with --resume --out {out_dir} to finish", file=sys.stderr)
        return EXIT_INTERRUPTED
    expected = {job.identity for job in expand(spec)}
    current = [r for r in rows if _row_identity(r, spec.keys) in expected]
    if len(current) < len(expected):
        print(f"error: {len(expected) - len(current)} run(s) did not finish in time",
              file=sys.stderr)
        return EXIT_FAILED_RUNS
    return EXIT_FAILED_RUNS if any(r["exit_code"] != "0" for r in current) else EXIT_OK


def main(sweep_path: str, out_dir: str | None = None, workers: int | None = None,
         resume: bool = False, show_progress: bool = True) -> int:
    """`fleet sweep SWEEP.yaml`: returns 0, 1 (some run failed), 2 (config error) or 130."""
    try:
        spec = load_sweep(sweep_path, workers=workers)
        if out_dir is not None:
            out = Path(out_dir)
        else:
            latest = _latest_out_dir(spec.name) if resume else None
            out = latest or Path("runs") / (f"sweep-{_safe_name(spec.name)}-"
                                            f"{time.strftime('%Y%m%d-%H%M%S')}")
        return run_sweep(spec, out, resume=resume, show_progress=show_progress)
    except ConfigError as exc:
        print(f"config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `fleet sweep`, on its subparser."""
    parser.add_argument("sweep", help="sweep YAML, e.g. configs/sweeps/loss_delay.yaml")
    parser.add_argument("--out", help="sweep folder (default runs/sweep-<name>-<time>; with "
                                      "--resume, the latest such folder)")
    parser.add_argument("--workers", type=int, help="runs in parallel (default: the sweep's "
                                                    "workers, else min(cores, 2))")
    parser.add_argument("--resume", action="store_true",
                        help="skip the runs already in the folder's results.csv")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run_from_args(args: argparse.Namespace) -> int:
    return main(args.sweep, out_dir=args.out, workers=args.workers, resume=args.resume,
                show_progress=not getattr(args, "quiet", False))


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="fleet sweep", description=__doc__.split("\n")[0])
    add_arguments(_parser)
    sys.exit(run_from_args(_parser.parse_args()))
