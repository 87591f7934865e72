"""The pipelined column (`fleet.world.skew`, issue 14), its logic alone: a window of steps in
which each robot is at its own tick writes the run folder the barrier ticks write, byte for
byte, with noise on; and its steps fill, run and drain as the docstring says. The robots
here are a pure function of their reading and their leader's command of the same tick (no
Zenoh: the real fleet's runs are compared in tests/test_fleet_run.py and the oracle test)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import ROOT

from fleet.runfolder.writer import RunRecorder
from fleet.scenario.config import ScenarioConfig
from fleet.scenario.load import parse_config, read_document
from fleet.wire.contract import Command, CommandMsg
from fleet.world.answers import Answer
from fleet.world.backend import Sensed
from fleet.world.events import EventLog
from fleet.world.skew import Pipeline
from fleet.world.tick import HeldCommands, TickStep
from sim_world.backend import SimWorld

N_ROBOTS = 6
TICKS = 40


class Silent:
    """The truth publisher of a run nobody watches."""

    class matching_status:  # noqa: N801 - the attribute Zenoh's publisher has
        matching = False

    def put(self, payload: bytes) -> None:
        raise AssertionError("nobody listens")


def _config() -> ScenarioConfig:
    """configs/column10.yaml cut to N_ROBOTS robots, every follower's sensor noisy."""
    raw = read_document(ROOT / "configs" / "column10.yaml")
    raw.update(duration=TICKS * 0.01, seed=5, robots=raw["robots"][:N_ROBOTS])
    for robot in raw["robots"][1:]:
        robot["noise"] = {"l": 0.02, "psi": 0.01, "beta": 0.03}
    return parse_config(raw, "column10 cut")


def _command(robot: int, tick: int, reading: tuple[float, float, float] | None,
             lead: tuple[float, float] | None) -> tuple[float, float]:
    """A robot's answer to tick k: any pure function of what it heard of tick k."""
    if reading is None:
        return 0.3 + 0.01 * math.sin(tick), 0.05 * math.cos(tick)
    assert lead is not None
    l_ij, psi, beta = reading
    return lead[0] + 0.4 * (l_ij - 1.0), lead[1] + 0.8 * psi - 0.1 * beta


def _answer(robot: int, tick: int, vw: tuple[float, float], dt: float) -> Answer:
    t = tick * dt
    return CommandMsg(tick, t, (Command(tick, t, *vw),), vw)


def _parts(config: ScenarioConfig, out: Path) -> tuple[SimWorld, HeldCommands, TickStep,
                                                        EventLog, RunRecorder]:
    world = SimWorld(config)
    held = HeldCommands(world.robot_ids)
    recorder = RunRecorder(out, config).open()
    events = EventLog(out / "events.jsonl", append=False)
    step = TickStep(config, world, held, recorder, Silent(), events, None, lambda m: None)
    return world, held, step, events, recorder


def _rows(sensed: Sensed) -> list[tuple[float, float, float]]:
    return list(zip(sensed.l.tolist(), sensed.psi.tolist(), sensed.beta.tolist()))


def _barrier_run(config: ScenarioConfig, out: Path) -> None:
    world, _held, step, events, recorder = _parts(config, out)
    with events:
        for k in range(TICKS):
            readings = _rows(world.sense_arrays(k, k * config.dt))
            commands: dict[int, tuple[float, float]] = {}
            for n, robot in enumerate(world.robot_ids):  # down the column, head first
                commands[robot] = _command(robot, k, None if n == 0 else readings[n - 1],
                                           None if n == 0 else commands[robot - 1])
            step.step(k, k * config.dt, {r: _answer(r, k, vw, config.dt)
                                         for r, vw in commands.items()}, {})
    recorder.close()


def _pipelined_run(config: ScenarioConfig, out: Path) -> list[dict[int, int]]:
    world, held, step, events, recorder = _parts(config, out)
    leads: dict[tuple[int, int], tuple[float, float]] = {}  # (robot, tick): its command
    steps = []
    with events:
        pipe = Pipeline(config, world, held, step, events, 0, TICKS)
        while not pipe.over():
            expect, sensed, followers = pipe.open()
            steps.append(expect)
            readings = dict(zip(followers, _rows(sensed))) if sensed is not None else {}
            pending: dict[int, Answer] = {}
            for robot, k in expect.items():
                if robot != 1:  # its leader's answer to the same tick came a step before
                    assert (robot - 1, k) in leads
                vw = _command(robot, k, readings.get(robot), leads.get((robot - 1, k)))
                leads[robot, k] = vw
                pending[robot] = _answer(robot, k, vw, config.dt)
            pipe.advance(pending)()
    recorder.close()
    return steps


def test_a_pipelined_window_writes_the_barrier_ticks_run_folder_byte_for_byte(
        tmp_path: Path) -> None:
    config = _config()
    _barrier_run(config, tmp_path / "barrier")
    _pipelined_run(config, tmp_path / "pipelined")
    for name in ("states.csv", "errors.csv", "commands.csv"):
        barrier = (tmp_path / "barrier" / name).read_bytes()
        assert barrier.count(b"\n") > TICKS  # rows were written
        assert (tmp_path / "pipelined" / name).read_bytes() == barrier, name


def test_the_column_fills_runs_one_tick_apart_and_drains(tmp_path: Path) -> None:
    steps = _pipelined_run(_config(), tmp_path)
    # TICKS ticks of each robot, robot n starting n steps late: TICKS + N - 1 steps.
    assert len(steps) == TICKS + N_ROBOTS - 1
    assert steps[0] == {1: 0}
    assert steps[2] == {1: 2, 2: 1, 3: 0}
    middle = steps[N_ROBOTS]
    assert list(middle.values()) == [N_ROBOTS - n for n in range(N_ROBOTS)]
    assert steps[-1] == {N_ROBOTS: TICKS - 1}
    for robot in range(1, N_ROBOTS + 1):  # every tick once, in order
        assert [s[robot] for s in steps if robot in s] == list(range(TICKS))


def test_a_window_needs_a_separable_world(paper_can_config: ScenarioConfig,
                                          tmp_path: Path) -> None:
    world, held, step, events, _ = _parts(paper_can_config, tmp_path)
    assert not world.kind.separable  # its wheels are driven through CAN drivers
    with pytest.raises(ValueError, match="not separable"):
        Pipeline(paper_can_config, world, held, step, events, 0, 10)


def test_noise_is_drawn_per_tick_for_all_followers_whoever_reads_first(
        tmp_path: Path) -> None:
    config = _config()
    barrier, skewed = SimWorld(config), SimWorld(config)
    ticks = [barrier.sense_arrays(k, k * config.dt) for k in range(3)]
    rows = np.arange(1, N_ROBOTS)
    # The first follower reads tick 2 before anyone read 0, the last reads 0 after: the
    # same draws as the barrier ticks, drawn in tick order.
    first, _ = skewed.sense_rows(rows[:1], np.array([2]), skewed.truth()[:1])
    for k in (0, 1):
        skewed.sense_rows(rows[:1], np.array([k]), skewed.truth()[:1])
    tail, _ = skewed.sense_rows(rows[-1:], np.array([0]), skewed.truth()[-2:-1])
    assert tail.l.tolist() == ticks[0].l[-1:].tolist()
    assert first.psi.tolist() == ticks[2].psi[:1].tolist()
