"""`fleet sweep SWEEP.yaml`: the runs, each a `fleet run` process that dies with the sweep,
in parallel; Ctrl+C, resume and the exit code (`fleet.sweep` documents them)."""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import yaml

from fleet.node.children import fleet_argv, start_child, stop_children
from fleet.node.stop import install_stop_handlers, interrupt
from fleet.runfolder import layout
from fleet.runfolder.reader import read_summary
from fleet.scenario.config import ConfigError
from fleet.sweep import Job, SweepSpec, check_point, expand, load_sweep
from fleet.sweep_plots import write_figures
from fleet.sweep_results import RESULTS_FILE, ResultsFile, make_row, read_results, row_identity
from fleet.sweep_tables import SUMMARY_MD, point_stats, summary_markdown

EXIT_OK, EXIT_FAILED_RUNS, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130
# `fleet run` stops its own children within its 3 s grace; beyond this it is stuck.
STOP_GRACE_S = 10.0
POLL_S = 0.5
RUN_LOGS = "logs"  # OUT/logs/<run>.log: beside the run folder, which `fleet run` claims empty


def _command(spec: SweepSpec, job: Job, run_dir: Path) -> list[str]:
    args = ["run", spec.base, "--out", str(run_dir), "--quiet", "--no-figures",
            "--seed", str(job.seed)]
    for key, value in job.overrides.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    return fleet_argv(*args)


def _errors_from_log(log_path: Path) -> list[str]:
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        return []
    found = [line.strip() for line in lines if line.startswith(("error:", "config error:"))]
    if not found:  # e.g. a traceback, whose last line names the exception
        found = [line.strip() for line in lines if line.strip()][-1:]
    return found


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
        log_path = self.out_dir / RUN_LOGS / f"{job.name}.log"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        start = time.monotonic()
        with open(log_path, "wb") as log:
            with self.lock:
                if self.stopping.is_set():
                    return None
                # Its own session: a terminal's Ctrl+C reaches the sweep only, which then
                # stops each run exactly once (a second signal would cut its cleanup short).
                # It gets SIGTERM if the sweep dies, even by SIGKILL: an abandoned run
                # cleans up after itself instead of running on.
                process = start_child(
                    _command(self.spec, job, run_dir), stdin=subprocess.DEVNULL, stdout=log,
                    stderr=subprocess.STDOUT, env=env, start_new_session=True)
                self.running[job.name] = process
                self.launched += 1
            timed_out = False
            try:
                process.wait(timeout=self.spec.run_timeout)
            except subprocess.TimeoutExpired:
                timed_out = True
                stop_children([process], STOP_GRACE_S)
            finally:
                with self.lock:
                    self.running.pop(job.name, None)
        wall = time.monotonic() - start
        code = process.returncode
        if self.stopping.is_set() and code != 0:
            return None
        summary = None
        errors: list[str] = []
        try:
            summary = read_summary(run_dir, strict=True)
        except ValueError as exc:
            errors.append(str(exc))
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
                process.terminate()

    def kill_all(self) -> None:
        with self.lock:
            processes = list(self.running.values())
        for process in processes:
            if process.poll() is None:
                process.kill()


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
    done_ids = {row_identity(r, spec.keys) for r in previous}
    jobs = [job for job in expand(spec) if job.identity not in done_ids]
    _write_spec(spec, out_dir)
    results = ResultsFile(results_path, spec.columns, previous)
    rows = list(previous)
    runner = _Runner(spec, out_dir)
    interrupted = False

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
    # SIGTERM unwinds like Ctrl+C (which Python already turns into KeyboardInterrupt).
    restore_signals = install_stop_handlers(interrupt, signals=(signal.SIGTERM,))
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
                   file=sys.stderr, disable=not (show_progress and sys.stderr.isatty()),
                   dynamic_ncols=True)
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
        recorded = {row_identity(r, spec.keys) for r in rows}
        for future in futures:
            if future.done() and not future.cancelled() and future.exception() is None:
                row = future.result()
                if row is not None and row_identity(row, spec.keys) not in recorded:
                    record(row)
    finally:
        runner.stop_all()  # a no-op unless the deadline passed with runs still going
        pool.shutdown(wait=True, cancel_futures=True)
        if bar is not None:
            bar.close()
        results.close()
        restore_signals()

    stats = point_stats(spec, rows)
    markdown = summary_markdown(spec, stats)
    (out_dir / SUMMARY_MD).write_text(markdown)
    fig_dir = layout.figures_dir(out_dir)
    figures = write_figures(spec, stats, fig_dir)
    print(markdown)
    print(f"sweep folder: {out_dir} ({len(rows)} run(s) in {RESULTS_FILE}, "
          f"{runner.launched} launched now)")
    if figures:
        print(f"figures:      {fig_dir}/ ({', '.join(f.name for f in figures)})")
    if interrupted:
        print(f"interrupted: rerun with --resume --out {out_dir} to finish", file=sys.stderr)
        return EXIT_INTERRUPTED
    expected = {job.identity for job in expand(spec)}
    current = [r for r in rows if row_identity(r, spec.keys) in expected]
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


def run_from_args(args: argparse.Namespace) -> int:
    return main(args.sweep, out_dir=args.out, workers=args.workers, resume=args.resume,
                show_progress=not getattr(args, "quiet", False))
