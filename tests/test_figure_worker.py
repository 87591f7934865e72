"""The figures drawn on two cores (fleet.figure_worker): a real worker process and its fork
draw them, and whatever happens to the worker (killed, hung, its parent gone) the four
figures are still drawn, the same as in one process, and no process is left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from fleet_helpers import PAPER, ROOT, children_of, fleet_cmd, is_running, wait_until
from test_report import _write_run

from fleet.figure_worker import FORK_FIGURES, FigureWorker, write_figures_parallel
from fleet.report import FIGURE_NAMES, write_figures


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write_run(tmp_path_factory.mktemp("figs") / "run")


@pytest.fixture(scope="module")
def reference(run_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """The four PNGs drawn in this process alone."""
    out = tmp_path_factory.mktemp("reference")
    return {p.name: p.read_bytes() for p in write_figures(run_dir, out)}


def _worker() -> FigureWorker:
    worker = FigureWorker.start()
    assert worker is not None
    return worker


def _assert_same_figures(paths: list[Path], out: Path, reference: dict[str, bytes]) -> None:
    assert [p.name for p in paths] == list(FIGURE_NAMES)
    assert all(p.parent == out for p in paths)
    for p in paths:  # pixel for pixel what one process draws
        assert p.read_bytes() == reference[p.name], p.name
    assert not list(out.glob("*.tmp"))


def test_a_worker_draws_the_figures_it_is_given(run_dir: Path, tmp_path: Path) -> None:
    worker = _worker()
    names = ["fig7_velocities.png", FORK_FIGURES[0]]
    assert worker.submit(run_dir, tmp_path, names)
    paths = worker.result(names)
    worker.close()
    assert paths is not None and sorted(p.name for p in paths) == sorted(names)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)
    assert worker.process.returncode == 0
    # Drawn by two processes, the worker and its fork, neither of them this one.
    assert len(set(worker.drawn_by)) == 2 and worker.process.pid in worker.drawn_by
    assert os.getpid() not in worker.drawn_by


def test_two_processes_draw_what_one_draws(run_dir: Path, tmp_path: Path,
                                           reference: dict[str, bytes]) -> None:
    worker = _worker()
    paths = write_figures_parallel(run_dir, tmp_path, worker)
    assert worker.answered and worker.process.returncode == 0
    assert len(set(worker.drawn_by)) == 2
    _assert_same_figures(paths, tmp_path, reference)


def test_a_killed_worker_leaves_its_figures_to_this_process(
        run_dir: Path, tmp_path: Path, reference: dict[str, bytes]) -> None:
    worker = _worker()
    worker.process.kill()
    worker.process.wait(timeout=10)
    # What a worker killed in the middle of a savefig leaves behind: no figure of ours.
    (tmp_path / f"{FORK_FIGURES[0]}.{worker.process.pid}.tmp").write_bytes(b"\x89PNG half")
    paths = write_figures_parallel(run_dir, tmp_path, worker)
    assert not worker.answered
    _assert_same_figures(paths, tmp_path, reference)


def test_a_hung_worker_is_killed_after_the_timeout(run_dir: Path, tmp_path: Path,
                                                   reference: dict[str, bytes]) -> None:
    worker = _worker()
    os.kill(worker.process.pid, signal.SIGSTOP)  # alive, and never answering
    paths = write_figures_parallel(run_dir, tmp_path, worker, timeout=1.0)
    assert worker.process.returncode == -signal.SIGKILL
    _assert_same_figures(paths, tmp_path, reference)


def test_the_fork_dies_with_the_worker(run_dir: Path, tmp_path: Path) -> None:
    worker = _worker()
    assert worker.submit(run_dir, tmp_path, list(FIGURE_NAMES))
    # While the two draw: the worker has its fork as its one child.
    wait_until(lambda: children_of(worker.process.pid), 60.0, "the worker to fork")
    [fork] = children_of(worker.process.pid)
    worker.close()  # it has not answered: killed
    assert worker.process.returncode == -signal.SIGKILL
    wait_until(lambda: not is_running(fork), 10.0, "the fork to die with the worker")


def test_a_worker_given_no_job_exits() -> None:
    worker = _worker()
    assert worker.process.stdin is not None
    worker.process.stdin.close()  # the run ended without figures
    assert worker.process.wait(timeout=60) == 0


def test_the_worker_dies_with_its_parent() -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", "import sys; from fleet.figure_worker import FigureWorker; "
         "w = FigureWorker.start(); print(w.process.pid, flush=True); sys.stdin.read()"],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        pid = int(parent.stdout.readline())
        assert is_running(pid)
        parent.kill()
        parent.wait(timeout=10)
        wait_until(lambda: not is_running(pid), 10.0, "the worker to die with its parent")
    finally:
        parent.kill()
        parent.wait(timeout=10)


def _is_worker(pid: int) -> bool:
    try:
        return b"fleet.figure_worker" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


@pytest.mark.parametrize("kill_worker", [False, True], ids=["worker", "killed-worker"])
def test_fleet_run_draws_the_four_figures_with_a_worker(tmp_path: Path,
                                                        kill_worker: bool) -> None:
    out = tmp_path / "run"
    # 2000 ticks (~2 s in lockstep): the worker waits for its job while they run, so that
    # it is killed before it draws (200 ticks once ended before the test saw it twice).
    run = subprocess.Popen(fleet_cmd("run", str(PAPER), "--out", str(out), "--quiet",
                                     "--duration", "20"),
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers: list[int] = []

    def started() -> bool:
        workers[:] = [p for p in children_of(run.pid) if _is_worker(p)]
        return bool(workers)

    try:
        # `fleet run` starts the worker itself, as its own child, while the run goes on.
        wait_until(started, 30.0, "fleet run to start its figure worker")
        [worker] = workers
        if kill_worker:
            os.kill(worker, signal.SIGKILL)
        stdout, stderr = run.communicate(timeout=120)
    finally:
        run.kill()
        run.wait(timeout=10)
    assert run.returncode == 0, stderr + stdout
    assert "figures not drawn" not in stderr
    for name in FIGURE_NAMES:
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert f"figures:    {out / 'figures'}/" in stdout
    assert not is_running(worker)
