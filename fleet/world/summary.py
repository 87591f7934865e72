"""The world's counters and the run's summary (summary.json), built from them."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Set
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fleet.faults import SensorFaults
from fleet.node.links import InLink, LinkCounters, OutLink, merge_link_counts
from fleet.scenario.config import ScenarioConfig
from fleet.world.backend import WorldBackend


@dataclass
class WorldStats:
    tick_timeouts: dict[int, int] = field(default_factory=dict)
    late_commands: dict[int, int] = field(default_factory=dict)
    missing_commands: dict[int, int] = field(default_factory=dict)
    last_command_tick: dict[int, int] = field(default_factory=dict)
    last_error: dict[int, str] = field(default_factory=dict)

    def bump(self, table: dict[int, int], robot: int) -> None:
        table[robot] = table.get(robot, 0) + 1


def tick_percentiles(ends: list[float]) -> dict[str, float] | None:
    """p50, p99 and mean of the wall time between consecutive tick ends, in ms."""
    if len(ends) < 2:
        return None
    spans = np.diff(np.array(ends)) * 1e3
    return {"p50": round(float(np.percentile(spans, 50)), 4),
            "p99": round(float(np.percentile(spans, 99)), 4),
            "mean": round(float(spans.mean()), 4)}


def status_snapshot(run_id: str, config: ScenarioConfig, tick: int, running: bool,
                    backend: WorldBackend, alive: Set[int], active: Set[int],
                    stats: WorldStats, counters: LinkCounters,
                    robot_errors: Mapping[int, str] | None = None) -> dict[str, Any]:
    """What `fleet status` shows of a live world: the clock and each robot's view (and the
    error a robot reported itself, e.g. an axis out of closed loop)."""
    links = counters.as_dict()
    robots = {str(robot): {
        "alive": robot in alive, "in_barrier": robot in active,
        "last_command_tick": stats.last_command_tick.get(robot),
        "last_error": stats.last_error.get(robot, ""),
        "robot_error": (robot_errors or {}).get(robot, ""),
        "links": {name: counts for name, counts in links.items()
                  if name.split("/")[1].split("->")[-1] == str(robot)}}
        for robot in backend.robot_ids}
    return {"run_id": run_id, "clock": config.clock, "tick": tick,
            "t": round(tick * config.dt, 9), "ticks": config.n_ticks, "running": running,
            "world": backend.kind.name, "robots": robots}


def _by_robot(table: Mapping[int, Any]) -> dict[str, Any]:
    return {str(k): v for k, v in table.items()}


def build_summary(*, outcome: str, error: str | None, ticks_done: int, ticks_planned: int,
                  dt: float,
                  resumed_at: int | None, startup: float, sim_wall: float,
                  tick_walls: list[float], counters: LinkCounters, ends: Iterable[OutLink | InLink],
                  robot_stats: Mapping[int, dict[str, dict[str, int]]],
                  robot_errors: Mapping[int, str], stats: WorldStats,
                  controller_errors: Mapping[int, int] | None = None,
                  sensor_faults: Mapping[int, SensorFaults | None],
                  backend: WorldBackend) -> dict[str, Any]:
    """summary.json: the outcome, the link counts of both sides, the world's counters."""
    for out in ends:  # the world's ends of faulty links: the readings, the commands
        for name, n in out.fault_stats().items():
            if name not in ("offered", "delivered"):
                counters.add(out.name, f"fault_{name}", n)
    robot_sides = [robot_stats[r] for r in sorted(robot_stats)]
    links = merge_link_counts(counters.as_dict(), *robot_sides)
    return {
        "outcome": outcome,
        "error": error,
        "ticks_completed": ticks_done,
        "ticks_planned": ticks_planned,
        "dt": dt,
        "resumed_at_tick": resumed_at,
        "wall_time_s": {"startup": round(startup, 4), "simulation": round(sim_wall, 4)},
        "tick_wall_ms": tick_percentiles(tick_walls),
        "links": links,
        "messages_dropped": sum(c["dropped"] for c in links.values()),
        "robots_reporting": sorted(robot_stats),
        "world": {
            "kind": backend.kind.name,
            "saturations": _by_robot(backend.saturations()),
            "tick_timeouts": _by_robot(stats.tick_timeouts),
            "late_commands": _by_robot(stats.late_commands),
            "missing_commands": _by_robot(stats.missing_commands),
            "last_errors": _by_robot(stats.last_error),
            "sensor_faults": {str(r): f.stats() for r, f in sensor_faults.items() if f},
            "wheels": _by_robot(backend.wheel_report()),
        },
        "robot_errors": {str(k): v for k, v in robot_errors.items() if v},
        # Ticks each robot's controller failed on, and commanded a stop (robots/api.py).
        "controller_errors": {str(k): v for k, v in sorted((controller_errors or {}).items())},
    }
