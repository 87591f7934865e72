"""`fleet run`: the launch (`fleet.launcher`), the head's warnings computed while the
processes start, the figures drawn by the worker (`fleet.figure_worker`) and the printout."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from fleet.scenario.runtime import ScenarioConfig

if TYPE_CHECKING:
    from fleet.figure_worker import Figures
    from fleet.launcher import RunResult


class Loader(Protocol):
    def __call__(self, args: argparse.Namespace, *, resources: bool = False
                 ) -> tuple[ScenarioConfig, dict[str, Any]]: ...


def _head_warnings_in_background(config: ScenarioConfig) -> Callable[[], None]:
    """Computes `fleet.check.head_warnings` in a thread; the function returned (called from
    the launcher's thread only) logs them, once, when they are ready (bounded wait)."""
    found: list[str] = []
    logged = False

    def compute() -> None:
        from fleet.check import head_warnings

        try:
            found.extend(head_warnings(config))
        except Exception as exc:  # a warning, not the run's fault: one line, no traceback
            found.append(f"the head's trajectory was not checked: {exc}")

    thread = threading.Thread(target=compute, name="head-warnings", daemon=True)
    thread.start()

    def log() -> None:
        nonlocal logged
        if not logged:
            logged = True
            thread.join(timeout=30.0)
            for warning in found:
                logging.getLogger("fleet").warning("%s", warning)
    return log


def _on_clock(warnings: Callable[[], None], figures: Figures, want_figures: bool) -> None:
    warnings()
    if want_figures:
        figures.prepare()


def run(args: argparse.Namespace, load: Loader) -> int:
    """`fleet run`: the scenario loaded by `load` (fleet.commands._load), the run, its
    figures and its printout; the exit code."""
    from fleet.figure_worker import Figures
    from fleet.launcher import run_fleet

    config, overrides = load(args, resources=True)
    # `fleet check` fails on these; a run warns of them as its processes start (numpy and
    # the check are ~70 ms of the launcher's own start, which the whole run waits for).
    warnings = _head_warnings_in_background(config)
    # Issue 14: a worker process imports matplotlib while the world's clock runs, and
    # draws the figures on two cores when the run is over.
    figures = Figures()
    want_figures = not args.no_figures and not args.json
    try:
        result = run_fleet(config, args.config, out_dir=args.out, overrides=overrides,
                           allow_infeasible=args.allow_infeasible,
                           show_progress=not args.quiet and sys.stderr.isatty() and not args.json,
                           router=args.router, record=args.record, force=args.force,
                           live_port=args.live, topology=args.topology,
                           on_clock=lambda: _on_clock(warnings, figures, want_figures))
        warnings()  # if the clock never started
        # The run and its summary are done: its exit code stands, whatever signal comes now
        # (the launcher's handlers only record it).
        if args.json:  # the summary alone on stdout, for scripts
            print(json.dumps(result.summary, indent=2))
            return result.exit_code
        _report_run(args, result, figures)
    finally:
        figures.close()
    return result.exit_code


def _report_run(args: argparse.Namespace, result: RunResult, prepared: Figures) -> None:
    figures: list[Path] = []
    if result.summary is not None and not args.no_figures:
        try:
            figures = prepared.draw(result.out_dir)
            if args.animate:
                from fleet.animate import write_animation

                figures.append(write_animation(result.out_dir))
        except (ValueError, FileNotFoundError) as exc:
            print(f"figures not drawn: {exc}", file=sys.stderr)
    print_result(result.out_dir, result.summary, figures)
    for failure in result.failures:
        print(f"error: {failure}", file=sys.stderr)


def print_result(out_dir: Path, summary: dict[str, Any] | None, figures: list[Path]) -> None:
    if summary is None:
        print(f"run folder: {out_dir} (no summary: the world did not finish)")
        return
    print(f"outcome: {summary['outcome']}  ticks: {summary.get('ticks_completed')}/"
          f"{summary.get('ticks_planned')}  wall: {summary.get('wall_time_s')}")
    if summary.get("error"):
        print(f"error:   {summary['error']}")
    if summary.get("data_refused"):
        print(f"refused: {summary.get('refused')} {summary.get('invalid_messages')}")
    print(f"{'pair':>8} {'final E':>12} {'max E>20s':>12} {'max ellipse':>12} {'settle s':>9}")
    late = (summary.get("ticks_planned") or 0) * summary.get("dt", 0.01) > 20.0
    for name, pair in summary.get("pairs", {}).items():
        settle = pair["settling_time_E_below_0.05"]
        # A run shorter than 20 s has no "after 20 s": n/a, not a misleading 0.
        after = f"{pair['max_E_after_20s']:12.3e}" if late else f"{'n/a':>12}"
        print(f"{name:>8} {pair['final_E']:12.3e} {after} "
              f"{pair['max_ellipse']:12.4f} {settle if settle is not None else '-':>9}")
    saturations = summary.get("world", {}).get("saturations", {})
    if any(saturations.values()):
        print(f"saturated commands (world limit): {saturations}")
    if any(summary.get("controller_errors", {}).values()):
        print(f"controller errors (robot commanded a stop): {summary['controller_errors']}")
    print(f"run folder: {out_dir}")
    if figures:
        print(f"figures:    {figures[0].parent}/ ({', '.join(f.name for f in figures)})")
