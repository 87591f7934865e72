"""The spine end to end: `fleet run` starts real processes that talk over real Zenoh."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from fleet_helpers import (
    PAPER,
    ROOT,
    children_of,
    errors_by_tick,
    fleet_cmd,
    is_running,
    kill_all,
    read_rows,
    robot_pid,
    run_fleet,
    start_run,
    wait_for_ticks,
    wait_until,
)

from fleet.node.session import free_loopback_port


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("paper")
    result = run_fleet("run", str(PAPER), "--out", str(out), "--quiet")
    return out, result


def test_paper_scenario_converges_inside_the_ellipse(paper_run) -> None:
    out, result = paper_run
    assert result.returncode == 0, result.stderr + result.stdout
    rows = read_rows(out / "errors.csv")
    assert len(rows) == 2 * 3000
    last = {int(r["follower"]): float(r["E"]) for r in rows if float(r["t"]) >= 29.99 - 1e-9}
    assert set(last) == {2, 3}
    assert all(e < 1e-3 for e in last.values()), last
    # Every follower command, as the robot sent it, inside its ellipse at every tick.
    assert max(float(r["ellipse"]) for r in rows) <= 1.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    assert all(n == 0 for n in summary["world"]["saturations"].values())
    assert summary["seed"] == 0 and summary["clock"] == "lockstep"
    links = summary["links"]
    assert links.pop("sensor/1")["sent"] == 0  # the head sees no leader: only the clock
    assert sorted(links) == ["cmd/1", "cmd/2", "cmd/3", "lead/1->2", "lead/2->3",
                             "sensor/2", "sensor/3"]
    for link, counts in links.items():
        assert counts["sent"] == counts["received"] == 3000, link
    for name in ("fig5_trajectories", "fig6_formation_errors", "fig7_velocities",
                 "fig8_constraint_ellipses"):
        png = out / "figures" / f"{name}.png"
        assert png.read_bytes()[:4] == b"\x89PNG"
    assert "figures" in result.stdout


# How far the fleet's formation errors may be from the oracle's: measured 7.0e-13 at worst
# over the paper's 6000 (tick, follower) values (2026-12-24). The oracle integrates (2) as
# v/w (sin(theta + w dt) - sin(theta)), the world in the chord form, so the two part in the
# last digits only; 1e-10 leaves room for another machine's libm, and none for a wrong
# equation or a tick out of step (those show at 1e-4 and more).
ORACLE_TOLERANCE = 1e-10


def single_process_oracle(config_path: Path) -> dict[tuple[float, int], float]:
    """The paper's equations computed in one process, written out independently of the
    project's modules: (2) integrated exactly, (9)-(10), (24)-(25)."""
    raw = yaml.safe_load(config_path.read_text())
    dt, n_ticks = raw["dt"], round(raw["duration"] / raw["dt"])
    a, b, d = math.sqrt(2), math.sqrt(32), 1.0
    poses = [[0.0, 0.0, math.pi / 2], [-1.5, -1.5, 0.0], [-3.0, -0.5, -math.pi / 2]]
    out = {}
    for k in range(n_ticks):
        t = k * dt
        v1 = 0.5 * math.sin(t) + 0.5
        cmds = [(v1, v1 / 2 if t < 7.5 else -v1 / 2)]
        for j in (1, 2):
            (xi, yi, thi), (xj, yj, thj) = poses[j - 1], poses[j]
            lij = math.hypot(xi - xj, yi - yj)
            psi = math.atan2(yi - yj, xi - xj) - thj
            beta = thi - thj
            x, y = lij * math.cos(psi) - d, lij * math.sin(psi)
            out[(round(t, 6), j + 1)] = math.hypot(x, y)
            vi = cmds[j - 1][0]
            lam_x, lam_y = min(abs(x), 1), min(abs(y), 1)
            sx, sy = math.copysign(1, x) if x else 0, math.copysign(1, y) if y else 0
            cv = a * math.sqrt(max(0.0, 1 - (vi * math.sin(beta) / (d * b)) ** 2))
            bw = b * math.sqrt(max(0.0, 1 - (vi * math.cos(beta) / a) ** 2))
            vj = lam_x / 2 * (sx * cv - vi * math.cos(beta)) + vi * math.cos(beta)
            wj = lam_y / 2 * (sy * bw - vi * math.sin(beta) / d) + vi * math.sin(beta) / d
            cmds.append((vj, wj))
        for pose, (v, w) in zip(poses, cmds):
            th = pose[2]
            if abs(w) > 1e-12:
                pose[0] += v / w * (math.sin(th + w * dt) - math.sin(th))
                pose[1] -= v / w * (math.cos(th + w * dt) - math.cos(th))
            else:
                pose[0] += v * dt * math.cos(th)
                pose[1] += v * dt * math.sin(th)
            pose[2] = th + w * dt
    return out


def test_distributed_lockstep_matches_a_single_process_computation(paper_run) -> None:
    out, result = paper_run
    assert result.returncode == 0
    recorded = errors_by_tick(out / "errors.csv")
    expected = single_process_oracle(PAPER)
    assert recorded.keys() == expected.keys()
    worst = max(abs(recorded[k] - expected[k]) for k in expected)
    assert worst < ORACLE_TOLERANCE, worst
    # Issue 14: every tick ran pipelined down the column (fleet.world.skew: robot n at tick
    # s - n in step s; N - 1 steps more than ticks, to fill and drain), and every step ended
    # in the callback that completed it (fleet.world.lockstep): the numbers above are the
    # same as a barrier tick's, off the hand-off and the column's serial path.
    summary = json.loads((out / "summary.json").read_text())
    ticks, robots = summary["ticks_completed"], len(summary["pairs"]) + 1
    assert summary["ticks_pipelined"] == ticks == 3000
    assert summary["pipelined_steps"] == ticks + robots - 1
    assert summary["ticks_ended_in_callback"] == summary["pipelined_steps"]


def test_same_seed_with_noise_gives_identical_errors(tmp_path: Path) -> None:
    noise = ["--set", "noise={l: 0.01, psi: 0.005, beta: 0.005}", "--duration", "4"]
    runs = []
    for name, seed in (("a", "5"), ("b", "5"), ("c", "6")):
        cfg = tmp_path / f"{name}.yaml"
        raw = yaml.safe_load(PAPER.read_text())
        for robot in raw["robots"][1:]:
            robot.pop("noise")
        cfg.write_text(yaml.safe_dump(raw))
        result = run_fleet("run", str(cfg), "--out", str(tmp_path / name), "--seed", seed,
                           "--quiet", "--no-figures", *noise)
        assert result.returncode == 0, result.stderr
        runs.append((tmp_path / name / "errors.csv").read_bytes())
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]  # the noise is really on, and the seed drives it


def test_ctrl_c_stops_every_process_and_keeps_the_csvs(tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    parent = start_run(PAPER, out, "--duration", "600")
    pids: list[int] = []
    try:
        wait_for_ticks(out, 20_000)
        pids = children_of(parent.pid)
        assert len(pids) == 4  # the world and three robots
        parent.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        parent.wait(timeout=10)
        wait_until(lambda: not any(is_running(p) for p in pids), 5, "every child to exit")
        assert time.monotonic() - t0 < 5.0
    finally:
        kill_all([parent.pid, *pids])
    assert parent.returncode == 130
    rows = read_rows(out / "states.csv")
    assert len(rows) > 100 and all(None not in r.values() and "" not in r.values()
                                   for r in rows)
    assert len(read_rows(out / "errors.csv")) > 50
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "stopped"


def test_sigusr1_prints_every_thread_of_a_waiting_world_which_goes_on(tmp_path: Path) -> None:
    """What a stuck process is doing, for a bug report: its stacks, and it is not stopped."""
    port = free_loopback_port()
    world = subprocess.Popen(fleet_cmd("world", str(PAPER), "--out", str(tmp_path / "w"),
                                       "--run-id", f"usr1{port}", "--listen",
                                       f"tcp/127.0.0.1:{port}", "--startup-timeout", "60"),
                             cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True)
    try:
        assert world.stderr is not None
        line = ""
        deadline = time.monotonic() + 30
        while "waiting for robots" not in line:  # bounded by the world's own start-up
            assert time.monotonic() < deadline and world.poll() is None, line
            line = world.stderr.readline()
        world.send_signal(signal.SIGUSR1)
        dump = [world.stderr.readline() for _ in range(3)]
        assert any("most recent call first" in d for d in dump), dump
        time.sleep(0.5)
        assert world.poll() is None  # still waiting for its robots
        world.send_signal(signal.SIGTERM)
        world.wait(timeout=10)
    finally:
        kill_all([world.pid])


def test_a_killed_robot_fails_the_run_which_goes_on_without_it(tmp_path: Path) -> None:
    out = tmp_path / "crash"
    parent = start_run(PAPER, out, "--duration", "40")
    pids: list[int] = []
    try:
        wait_for_ticks(out, 20_000)
        pids = children_of(parent.pid)
        os.kill(robot_pid(pids, 2), signal.SIGKILL)
        stdout, stderr = parent.communicate(timeout=120)
    finally:
        kill_all([parent.pid, *pids])
    assert parent.returncode == 1
    assert "robot-2 exited with -9" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "robot_lost" and "robot 2 left" in summary["error"]
    assert summary["ticks_completed"] == 4000  # the others went on to the end
    assert not any(is_running(p) for p in pids)
    # The dead robot stands where it died.
    rows = [r for r in read_rows(out / "states.csv") if r["robot"] == "2"]
    assert (rows[-1]["x"], rows[-1]["y"]) == (rows[-2]["x"], rows[-2]["y"])
    assert float(rows[-1]["v"]) == 0.0


def test_a_broken_config_fails_before_any_process_starts(tmp_path: Path) -> None:
    raw = yaml.safe_load(PAPER.read_text())
    raw["robots"][1]["d"] = -1
    cfg = tmp_path / "broken.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    result = run_fleet("run", str(cfg), "--out", str(tmp_path / "never"))
    assert result.returncode == 2
    assert f"{cfg}: robots[1].d: must be > 0" in result.stderr
    assert not (tmp_path / "never").exists()


def test_realtime_clock_runs_and_counts(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    result = run_fleet("run", str(PAPER), "--out", str(out), "--clock", "realtime",
                       "--duration", "3", "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["clock"] == "realtime" and summary["ticks_completed"] == 300
    assert summary["wall_time_s"]["simulation"] >= 2.9  # ticks at the wall-clock period
    assert "missing_commands" in summary["world"]
    rows = read_rows(out / "errors.csv")
    first = [float(r["E"]) for r in rows[:2]]
    final = [float(r["E"]) for r in rows[-2:]]
    assert all(f < i for f, i in zip(final, first))  # the column is forming


def test_a_run_warns_of_a_head_that_leaves_its_ellipse(tmp_path: Path) -> None:
    """`fleet check` fails on it; `fleet run` runs and warns (the warning is computed while
    the processes start, issue 14), and keeps its exit code."""
    raw = yaml.safe_load(PAPER.read_text())
    raw["robots"][0]["a"] = 0.5  # the paper's head runs at up to ~1 m/s
    cfg = tmp_path / "fast_head.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    result = run_fleet("run", str(cfg), "--out", str(tmp_path / "run"), "--duration", "0.5",
                       "--allow-infeasible", "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr
    assert "robot 1 (the head) leaves its ellipse (3)" in result.stderr
    assert result.stderr.count("leaves its ellipse") == 1
