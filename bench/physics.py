"""The physics world's speed: `python -m bench.physics` (also part of `python -m bench`).

Goals (issue 11): 3 robots at dt = 10 ms in lockstep at least 5x faster than real time, 20
robots at least real time. Measured two ways: the whole fleet (`fleet run`, real processes
and Zenoh) and the world's step alone (MujocoWorld.sense + actuate per tick, in process),
each against the kinematic world on the same scenario.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from bench.fleet_runs import column_config, run_fleet_cli

DT = 0.01


def physics_column(n: int, duration: float, world: str) -> dict[str, Any]:
    """The bench's N-robot column (bench.fleet_runs) on the given world; the robots' wheels
    follow from their ellipses by eq. (1), wheel radius 0.1 m."""
    raw = column_config(n, dt=DT, duration=duration, zenoh_mode="peer" if n <= 10 else "auto")
    raw["world"] = {"kind": world}
    return raw


def world_step(n: int, ticks: int = 500) -> dict[str, Any]:
    """Wall seconds per tick of the world alone: sense + actuate, for each world kind."""
    from fleet.scenario.config import parse_config
    from fleet.worlds import create_backend as create_world

    out: dict[str, Any] = {"n": n, "ticks": ticks}
    for kind in ("kinematic", "mujoco"):
        world = create_world(parse_config(physics_column(n, ticks * DT, kind), "<bench>"))
        commands = {r: (0.3, 0.05) for r in world.robot_ids}
        t0 = time.perf_counter()
        for k in range(ticks):
            world.sense(k, k * DT)
            world.actuate(commands, DT)
        tick_s = (time.perf_counter() - t0) / ticks
        out[f"{kind}_tick_s"] = tick_s
        out[f"{kind}_x_realtime"] = DT / tick_s
    return out


def fleet_lockstep(n: int, duration: float, work: Path) -> dict[str, Any]:
    """The whole fleet in lockstep: simulated seconds per wall second, for each world kind."""
    out: dict[str, Any] = {"n": n, "duration_s": duration}
    for kind in ("kinematic", "mujoco"):
        tag = f"{kind}-n{n}-{time.monotonic_ns()}"
        config = work / f"{tag}.yaml"
        config.write_text(yaml.safe_dump(physics_column(n, duration, kind), sort_keys=False))
        _, summary = run_fleet_cli(config, work / tag, ["--no-figures"], timeout=600)
        if summary["outcome"] != "completed":
            raise RuntimeError(f"{kind} N={n}: {summary['outcome']}: {summary.get('error')}")
        sim = summary["wall_time_s"]["simulation"]
        out[f"{kind}_simulation_s"] = sim
        out[f"{kind}_x_realtime"] = duration / sim
        out[f"{kind}_tick_timeouts"] = sum(summary["world"]["tick_timeouts"].values())
    return out


def run(work: Path, quick: bool = False) -> dict[str, Any]:
    sizes = [3] if quick else [3, 20]
    return {"goal_x_realtime": {"3": 5.0, "20": 1.0},
            "world_step": [world_step(n, 50 if quick else 1000) for n in sizes],
            "fleet": [fleet_lockstep(n, 0.5 if quick else 10.0, work) for n in sizes]}


def table(results: dict[str, Any]) -> str:
    goals = results["goal_x_realtime"]
    lines = ["physics world (MuJoCo) against the kinematic world, dt = 10 ms, lockstep",
             f"{'N':>4} {'what':>18} {'kinematic':>12} {'mujoco':>12} {'goal':>6}"]
    for step in results["world_step"]:
        lines.append(f"{step['n']:>4} {'world step alone':>18} "
                     f"{step['kinematic_x_realtime']:11.0f}x {step['mujoco_x_realtime']:11.1f}x "
                     f"{'':>6}")
    for fleet in results["fleet"]:
        goal = goals.get(str(fleet["n"]))
        lines.append(f"{fleet['n']:>4} {'whole fleet':>18} "
                     f"{fleet['kinematic_x_realtime']:11.2f}x {fleet['mujoco_x_realtime']:11.2f}x "
                     f"{'' if goal is None else f'{goal:.0f}x':>6}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.physics", description=__doc__)
    p.add_argument("--quick", action="store_true", help="3 robots, few ticks (a smoke run)")
    p.add_argument("--json", type=Path, help="also write the figures here")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-physics-") as work:
        results = run(Path(work), args.quick)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
