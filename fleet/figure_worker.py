"""Figs. 5-8 drawn on two cores by a worker process prepared while the run goes on.

`fleet run` starts the worker once the world's clock runs (`Figures.prepare`), so that its
matplotlib import (~0.5 s of CPU) overlaps the simulation, not its start-up, and the
launcher itself never imports matplotlib. When the run is over the worker loads the run
folder once, forks (it is a fresh interpreter with no Zenoh session and no thread: the
fork is safe there, unlike in the launcher), and the two processes draw half the figures
each (issue 14). `fleet report DIR` does the same, the worker's import being its own.

The worker is a fresh interpreter (`python -m fleet.figure_worker`, exec'd, never a fork
of the launcher) started as the fleet's processes are (`start_fleet_child`, no orphan guard:
one interpreter, not two): it asks for SIGTERM when its parent dies (`die_with_parent`),
and its fork likewise when the worker dies. It reads one job, a JSON line
on stdin, draws, answers with one JSON line on stdout and exits; an end of stdin without
a job ends it too. Whatever goes wrong with it (it died, it hung past DRAW_TIMEOUT_S, it
answered nonsense), the launcher kills it and draws the figures itself, so that a broken
run folder fails in the launcher with the usual error.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from fleet.node.children import die_with_launcher, die_with_parent, start_fleet_child
from fleet.run_processes import pump_lines
from fleet.runfolder.layout import FIGURE_NAMES, figures_dir

# What the worker's fork draws: about half the drawing time of the paper run (fig5 + fig6
# against fig7 + fig8, ~0.4 s of CPU each).
FORK_FIGURES = ("fig5_trajectories.png", "fig6_formation_errors.png")
MODULE = "fleet.figure_worker"
DRAW_TIMEOUT_S = 30.0  # for the worker's answer, from the job
STOP_GRACE_S = 2.0
# numpy's BLAS would start a thread pool at import: the worker is to have no thread when
# it forks (and draws no linear algebra).
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class FigureWorker:
    """The launcher's handle on one worker process."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.process = process
        self.answered = False
        self.drawn_by: list[int] = []  # the pid that drew each figure of the answer
        self._lines: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        threading.Thread(target=pump_lines, args=(process.stdout, self._lines),
                         name="figure-worker", daemon=True).start()

    @classmethod
    def start(cls) -> FigureWorker | None:
        """A worker importing matplotlib from now on; None if it cannot be started (the
        figures are then drawn here). Start it from the thread that will wait for it: its
        parent-death signal is tied to that thread."""
        try:
            process = start_fleet_child([], {**os.environ, **WORKER_ENV}, module=MODULE,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        except OSError:
            return None
        return cls(process)

    def submit(self, run_dir: Path, out_dir: Path | None, names: Sequence[str]) -> bool:
        """Send the job; False if the worker is gone already."""
        job = {"run_dir": str(run_dir), "out_dir": None if out_dir is None else str(out_dir),
               "names": list(names)}
        try:
            assert self.process.stdin is not None
            self.process.stdin.write((json.dumps(job) + "\n").encode())
            self.process.stdin.close()
        except (OSError, ValueError):  # a broken pipe: the worker died
            return False
        return True

    def result(self, names: Sequence[str], timeout: float = DRAW_TIMEOUT_S
               ) -> list[Path] | None:
        """The figures the worker drew, or None if it failed, died or took too long."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._lines.get(timeout=left)
            except queue.Empty:
                break
            if line is None:  # its stdout closed without an answer: it died
                return None
            try:
                answer = json.loads(line)
            except ValueError:
                continue  # not ours (a library printing): the answer is a JSON object
            if not isinstance(answer, dict) or not ({"drawn", "error"} & set(answer)):
                continue
            self.answered = True
            paths = [Path(p) for p in answer.get("drawn") or ()]
            if sorted(p.name for p in paths) != sorted(names) or not all(
                    p.is_file() for p in paths):
                return None
            self.drawn_by = [int(pid) for pid in answer.get("by") or ()]
            return paths
        return None

    def close(self) -> None:
        """Reap the worker: it exits by itself once it has answered; killed otherwise (it
        has no job, or it is late), so that it never writes a figure after this."""
        if not self.answered:
            self.process.kill()
        try:
            self.process.wait(STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        if self.process.stdin is not None:
            try:
                self.process.stdin.close()
            except OSError:
                pass


def write_figures_parallel(run_dir: Path, out_dir: Path | None = None,
                           worker: FigureWorker | None = None,
                           timeout: float = DRAW_TIMEOUT_S) -> list[Path]:
    """`fleet.report.write_figures`, drawn by `worker` (in this process without one, or
    when it fails or has not answered within `timeout` s). Closes the worker."""
    if worker is not None:
        try:
            drawn = (worker.result(FIGURE_NAMES, timeout)
                     if worker.submit(run_dir, out_dir, FIGURE_NAMES) else None)
        finally:
            worker.close()  # (killed unless it answered) before this process draws
        if drawn is not None:
            return sorted(drawn, key=lambda path: FIGURE_NAMES.index(path.name))
        # A worker killed while it wrote leaves its temporary files (fleet.report._save).
        folder = Path(out_dir) if out_dir is not None else figures_dir(Path(run_dir))
        for partial in folder.glob("*.png.*.tmp"):
            partial.unlink(missing_ok=True)
    from fleet.report import write_figures

    return write_figures(run_dir, out_dir)


class Figures:
    """A run's figures, made ready while it runs: `prepare` starts the worker; `draw` has
    it draw them (draws them here if `prepare` was not called); `close` ends the worker
    if `draw` did not."""

    def __init__(self) -> None:
        self.worker: FigureWorker | None = None

    def prepare(self) -> None:
        if self.worker is None:
            self.worker = FigureWorker.start()  # from this thread, which draws later

    def draw(self, run_dir: Path, out_dir: Path | None = None) -> list[Path]:
        return write_figures_parallel(run_dir, out_dir, self.worker)

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()


def _draw_in_two(run_dir: Path, out_dir: Path | None, names: Sequence[str]
                 ) -> tuple[list[Path], list[int]]:
    """The figures `names` of a run, FORK_FIGURES drawn by a fork of this process
    meanwhile; (their paths, the pid that drew each)."""
    from fleet.report import draw_figures
    from fleet.runfolder.traces import load_run

    run = load_run(run_dir)
    out = Path(out_dir) if out_dir is not None else figures_dir(run.run_dir)
    theirs = [name for name in names if name in FORK_FIGURES]
    mine = [name for name in names if name not in FORK_FIGURES]
    me = os.getpid()
    if not (theirs and mine):
        return draw_figures(run, out, names), [me] * len(names)
    child = os.fork()
    if child == 0:  # the fork: draw its share and exit, never return (nor raise) from here
        code = 1
        try:
            if die_with_parent(me):
                draw_figures(run, out, theirs)
                code = 0
        finally:
            os._exit(code)
    drawn = draw_figures(run, out, mine)
    _, status = os.waitpid(child, 0)
    if os.waitstatus_to_exitcode(status) == 0:
        return [*drawn, *(out / name for name in theirs)], [me] * len(mine) + [child] * len(
            theirs)
    # The fork failed: its figures here (an error in them is then the answer).
    return [*drawn, *draw_figures(run, out, theirs)], [me] * len(names)


def main() -> int:
    """The worker: import, take one job from stdin, draw it, answer on stdout."""
    # Ctrl+C reaches the whole process group; it stops the run, whose figures are still
    # drawn: the launcher decides when this process ends (it closes stdin, or it dies).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not die_with_launcher():
        return 1  # the launcher is gone already
    try:
        import fleet.report  # noqa: F401  (now, while the run goes on)

        line = sys.stdin.readline()
        if not line.strip():
            return 0  # no job: the run ended without figures
        job = json.loads(line)
        out_dir = Path(job["out_dir"]) if job.get("out_dir") else None
        paths, by = _draw_in_two(Path(job["run_dir"]), out_dir, job["names"])
        answer: dict[str, object] = {"drawn": [str(p) for p in paths], "by": by}
    except Exception as exc:  # the launcher draws them itself and reports what fails
        answer = {"error": f"{type(exc).__name__}: {exc}"}
    sys.stdout.write(json.dumps(answer) + "\n")
    sys.stdout.flush()
    # The figures are written and closed: skip the interpreter's teardown of matplotlib.
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
