"""Resource pre-flight: will a scenario's processes fit this machine?

`fleet run` starts one process per robot plus the world (and maybe a router). Each costs
memory and a start-up burst of CPU (imports, a Zenoh session) before tick 0, and then CPU per
message. The figures below were measured on the 2-core machines this project runs on.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fleet.scenario.errors import ConfigError
from fleet.scenario.runtime import ScenarioConfig

ROBOT_RSS_MB = 55.0  # resident set of one robot process in a run
WORLD_RSS_MB = 80.0  # the world, plus the launcher
START_CPU_S = 0.3  # CPU seconds a process spends before it is ready (imports, session)
MESSAGE_CPU_S = 110e-6  # CPU per Zenoh message through the Python binding
MESSAGES_PER_ROBOT_TICK = 6  # reading, lead in and out, command in and out, world side
STARTUP_TIMEOUT_S = 60.0  # robots wait this long for the world (fleet robot --startup-timeout)
FORCE_FLAG = "--force-resources"


@dataclass(frozen=True)
class Machine:
    cores: int
    memory_available_mb: float


@dataclass(frozen=True)
class Estimate:
    processes: int
    memory_mb: float
    startup_s: float  # wall time to start every process, all cores busy
    realtime_cores: float  # cores a realtime run needs to keep up


def this_machine(meminfo: Path = Path("/proc/meminfo")) -> Machine:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    available = float("inf")
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass  # no /proc: the memory check is skipped, the CPU check still holds
    return Machine(cores, available)


def estimate(config: ScenarioConfig, machine: Machine) -> Estimate:
    n = len(config.robots)
    processes = n + 1
    return Estimate(
        processes=processes,
        memory_mb=ROBOT_RSS_MB * n + WORLD_RSS_MB,
        startup_s=START_CPU_S * processes / machine.cores,
        realtime_cores=MESSAGES_PER_ROBOT_TICK * n * MESSAGE_CPU_S / config.dt)


def preflight(config: ScenarioConfig, *, force: bool = False, machine: Machine | None = None,
              warn: Callable[[str], None] | None = None) -> Estimate:
    """Refuse (ConfigError at key ``robots``) a fleet far beyond this machine unless
    `force`; `warn` about one that is tight. Returns the estimate."""
    machine = machine or this_machine()
    need = estimate(config, machine)
    n = len(config.robots)
    refusals = []
    if need.memory_mb > 0.9 * machine.memory_available_mb:
        refusals.append(f"~{need.memory_mb / 1024:.1f} GB of memory ({ROBOT_RSS_MB:g} MB per "
                        f"robot process), {machine.memory_available_mb / 1024:.1f} GB available")
    if need.startup_s > STARTUP_TIMEOUT_S:
        refusals.append(f"~{need.startup_s:.0f} s of start-up on {machine.cores} core(s) "
                        f"({START_CPU_S:g} CPU s per process), beyond the "
                        f"{STARTUP_TIMEOUT_S:g} s start-up timeout")
    if refusals and not force:
        raise ConfigError(config.source, "robots",
                          f"{n} robots need {' and '.join(refusals)}: too many for this "
                          f"machine; pass {FORCE_FLAG} to start them anyway")
    notes = []
    if need.memory_mb > 0.5 * machine.memory_available_mb:
        notes.append(f"~{need.memory_mb / 1024:.1f} GB of "
                     f"{machine.memory_available_mb / 1024:.1f} GB available memory")
    if need.startup_s > STARTUP_TIMEOUT_S / 3:
        notes.append(f"~{need.startup_s:.0f} s to start")
    if config.clock == "realtime" and need.realtime_cores > machine.cores:
        notes.append(f"~{need.realtime_cores:.1f} cores to keep realtime at dt={config.dt:g} "
                     f"s, {machine.cores} here: ticks will be late")
    if (notes or refusals) and warn is not None:
        warn(f"{config.source}: {n} robots are tight for this machine: "
             f"{'; '.join(refusals or notes)}")
    return need
