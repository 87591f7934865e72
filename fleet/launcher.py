"""`fleet run`: start the world and every robot as separate OS processes, show progress, stop
them all at the end or on Ctrl+C, and leave no orphan behind."""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet.faults import ProcessSchedule
from fleet.node.session import free_listen_port
from fleet.run_processes import (
    POLL_S,
    STOP_GRACE_S,
    Abort,
    Child,
    Fleet,
    StopFlag,
    pump_lines,
    start_and_wait_ready,
    wait_briefly,
)
from fleet.runfolder.outdir import (
    claim,
    close_summary,
    describe_exit,
    last_words,
    read_summary,
)
from fleet.scenario.config import ConfigError, ScenarioConfig
from fleet.scenario.handoff import handoff_fd
from fleet.scenario.network import resolve_topology, topology_problem
from fleet.topology import plan_network

ROBOT_EXIT_GRACE_S = 5.0  # after the world ends, robots leave on their own within this


@dataclass
class RunResult:
    exit_code: int
    out_dir: Path
    summary: dict[str, Any] | None
    failures: list[str]


def new_run_id(name: str) -> str:
    safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in name)[:40] or "run"
    return f"{safe}-{secrets.token_hex(4)}"


def default_out_dir(name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{name}-{stamp}-{secrets.token_hex(2)}"


def _common_args(config_path: str, overrides: Mapping[str, Any], allow_infeasible: bool,
                 run_id: str) -> list[str]:
    args = [config_path, "--run-id", run_id]
    for key, value in overrides.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    if allow_infeasible:
        args.append("--allow-infeasible")
    return args


def run_fleet(config: ScenarioConfig, config_path: str, *, out_dir: Path | None,
              overrides: Mapping[str, Any], allow_infeasible: bool, show_progress: bool = True,
              extra_world_args: Sequence[str] = (), extra_robot_args: Sequence[str] = (),
              router: bool = False, record: bool = False, force: bool = False,
              live_port: int | None = None, topology: str | None = None,
              on_clock: Callable[[], None] = lambda: None) -> RunResult:
    """Run one scenario as a fleet of processes; returns when every process is gone.
    `topology` (mesh, router, chain; `router` is short for "router") replaces the
    scenario's `zenoh.topology`. `on_clock` is called once, from this thread, when the
    world's clock starts (after the start-up, which it would slow down: e.g. the figures'
    imports). Raises ConfigError (before any process starts) if `out_dir` cannot be this
    run's, or the topology does not go with the scenario."""
    # First of all: from here on a Ctrl+C ends in a summary. The flag's handlers stay after
    # the run too: once the summary and its exit code are written, a late signal (while the
    # figures are drawn, or the interpreter exits) must not turn them into a -SIGINT death.
    stop = StopFlag()
    topology = "router" if router else topology
    if topology in ("mesh", "chain"):  # (a router suits any scenario: its processes are clients)
        problem = topology_problem(topology, config.zenoh.mode, config.zenoh.connect)
        if problem:
            raise ConfigError(config_path, "--topology", f"{problem}, got {topology}")
    out_dir = Path(out_dir) if out_dir else default_out_dir(config.name)
    claim(out_dir, force)
    return _run(config, config_path, out_dir, stop, overrides=overrides,
                allow_infeasible=allow_infeasible, show_progress=show_progress,
                extra_world_args=extra_world_args, extra_robot_args=extra_robot_args,
                topology=topology, record=record, live_port=live_port, on_clock=on_clock)


class _NoBar:
    """The progress bar of a run that shows none (not a terminal, --quiet, --json)."""

    n = 0

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(config: ScenarioConfig, show: bool) -> Any:
    if not show:  # tqdm is ~20 ms of the launcher's start, before any child is started
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=config.n_ticks, unit="tick", desc=config.name, file=sys.stderr,
                dynamic_ncols=True)


def _run(config: ScenarioConfig, config_path: str, out_dir: Path, stop: StopFlag, *,
         overrides: Mapping[str, Any], allow_infeasible: bool, show_progress: bool,
         extra_world_args: Sequence[str], extra_robot_args: Sequence[str],
         topology: str | None, record: bool, live_port: int | None = None,
         on_clock: Callable[[], None] = lambda: None) -> RunResult:
    run_id = new_run_id(config.name)
    # Below the ephemeral range (free_listen_port): forked robots start at once and connect
    # again and again until the world listens, and an outgoing connection's source port
    # once took the world's port before it could bind it (seen in CI).
    endpoint = config.zenoh.world_endpoint or f"tcp/127.0.0.1:{free_listen_port()}"
    common = _common_args(config_path, overrides, allow_infeasible, run_id)
    fleet = Fleet(out_dir)
    net = plan_network(config, resolve_topology(config.zenoh, len(config.robots), topology,
                                                config.clock),
                       endpoint, free_listen_port)
    if net.topology == "chain" and config.zenoh.topology != "chain":
        # The processes load the scenario themselves: tell them it is a chain (gossip off).
        common += ["--set", 'zenoh.topology="chain"']
        handed_config = dataclasses.replace(
            config, zenoh=dataclasses.replace(config.zenoh, topology="chain"))
    else:
        handed_config = config
    # The world and the robots get the scenario as loaded here, overrides and all
    # (fleet.scenario.handoff): none of them parses and checks the YAML again (the world's
    # start is what every robot waits for).
    handoff = handoff_fd(handed_config)
    handed_common = common if handoff is None else [config_path, "--run-id", run_id,
                                                    "--resolved-fd", str(handoff)]
    handed = () if handoff is None else (handoff,)
    schedule = ProcessSchedule(config.faults.processes, config.dt)
    scheduled = schedule.process_names(config.faults.processes)
    world_restarts = schedule.world_restarts()
    world: Child | None = None
    started = False  # the world's clock runs: from then on a robot's death is its business
    abort: Abort | None = None

    def watch() -> None:
        """Every POLL_S: a signal, or a child that died before the clock started."""
        stop.check()
        if started:
            return
        for child in fleet.children:
            code = child.process.poll()
            # (a fork server that fails costs only speed: robots start without it)
            if child is not world and code is not None and child.name != "forkserver":
                raise Abort("startup_failed", f"{child.name} exited with "
                                               f"{describe_exit(code)} during start-up"
                                               f"{last_words(code, child.log_path)} "
                                               f"(log: {child.log_path})")

    def start_robot(robot_id: int) -> None:
        fleet.start_robot(f"robot-{robot_id}", [
            "robot", *handed_common, "--id", str(robot_id), *net.robot(robot_id),
            *_zenoh_config_arg(config.robot(robot_id).zenoh_config), *extra_robot_args],
            handed, watch)

    def on_progress(tick: int) -> None:
        nonlocal started
        if not started:
            on_clock()
        started = True
        bar.n = tick
        bar.refresh()

    bar = _progress_bar(config, show_progress)
    recorder: Child | None = None
    try:
        stop.check()
        if net.start_router:
            # Our own router on the run's endpoint; the world and the robots are its clients.
            _start_router(fleet, endpoint, config.zenoh.router_config, watch)
        if handoff is not None:  # it imports while the world starts (fleet.forkserver)
            fleet.start_forkserver(handed)
        world_args = ["world", *handed_common, "--out", str(out_dir), *net.world, "--progress",
                      *_zenoh_config_arg(config.zenoh.world_config), *extra_world_args]
        def on_listening() -> None:
            # How to reach this run while it lives (`fleet status RUN_DIR` reads it), written
            # once the world listens, so that a client reading it at once can connect.
            path = out_dir / "run.json"
            if not path.exists():  # a resumed world listens again: the first one stands
                path.write_text(json.dumps(
                    {"run_id": run_id, "endpoint": endpoint,
                     "through_router": net.topology == "router", "topology": net.topology,
                     "config": config_path, "started": time.time()}, indent=2))

        world = fleet.start("world", world_args, stdout=subprocess.PIPE, pass_fds=handed)
        if record:
            # Before any robot: the recorder must see tick 0.
            recorder = _start_recorder(fleet, run_id, out_dir / "run.mcap", [*net.observer],
                                       watch)
        if live_port is not None:  # `--live`: a Foxglove server, started like the recorder
            from fleet.mcap.live import viewer_args

            start_and_wait_ready(fleet, "viewer", viewer_args(run_id, live_port,
                                                               [*net.observer]), watch)
            print(f"live: ws://127.0.0.1:{live_port} (Foxglove: Open connection)"
                  if live_port else "live: see logs/viewer.log for the port", file=sys.stderr)
        for robot in config.robots:
            start_robot(robot.id)
        if not any(f.robot_id is not None and f.restart_at is not None
                   for f in config.faults.processes):
            fleet.close_forkserver()  # no robot to restart: the run is its usual processes
        while True:
            world_exit = _follow_world(world, on_progress, start_robot, watch, on_listening)
            if world_exit == -signal.SIGKILL and world_restarts:
                fault = world_restarts.pop(0)
                # The world is the clock: while it is down no simulated time passes, so
                # its downtime is wall time (restart_at - kill_at).
                stop.sleep(max(0.0, fault.down_until - fault.kill_at))
                world = fleet.start("world", [*world_args, "--resume"], stdout=subprocess.PIPE,
                                    pass_fds=handed)
                continue
            break
        # The robots leave on their own once the world's end reaches them: those whose
        # final counters the world got (`robots_reporting`) heard it. The others cannot
        # leave on their own (a world that wrote no summary sent no end; a lost router
        # carries none): waiting for them would only add ROBOT_EXIT_GRACE_S to the run, so
        # `fleet.stop` stops them now, with the router, recorder and viewer.
        summary = read_summary(out_dir) or {}
        heard = {f"robot-{robot}" for robot in summary.get("robots_reporting", ())}
        deadline = time.monotonic() + ROBOT_EXIT_GRACE_S
        for child in fleet.running():
            if child.name not in heard:
                continue
            while child.process.poll() is None and time.monotonic() < deadline:
                stop.check()
                wait_briefly(child.process)
    except Abort as exc:
        abort = exc
    finally:
        bar.close()
        fleet.stop()
        if handoff is not None:
            os.close(handoff)
    result = _close(out_dir, config, fleet, world, scheduled, abort,
                    signalled=stop.signal is not None)
    if recorder is not None:
        # After the summary is final: the recording holds the run folder as it stays.
        from fleet.mcap.foxglove_file import finish_recording

        finish_recording(out_dir, out_dir / "run.mcap")
    return result


def _close(out_dir: Path, config: ScenarioConfig, fleet: Fleet, world: Child | None,
           scheduled: set[str], abort: Abort | None, *, signalled: bool = False
           ) -> RunResult:
    """The summary the run leaves, whatever ended it, and an exit code that agrees with it:
    0 completed (every process fine), 130 stopped by a signal, 1 anything else."""
    summary = read_summary(out_dir)
    if abort is not None:
        outcome, error = abort.outcome, abort.error
    elif world is None or world.process.returncode is None:
        outcome, error = "world_failed", "the world did not exit"
    else:
        code = world.process.returncode
        outcome, error = "world_failed", (
            f"the world exited with {describe_exit(code)} and wrote no summary"
            f"{last_words(code, world.log_path)} (log: {world.log_path})")
    final = outcome if summary is None else summary.get("outcome")
    # A child that the user's SIGINT ended (130) after the world completed is no failure:
    # the run's outcome stands, and the exit code agrees with it.
    failures = fleet.failures(scheduled, stopped=final == "stopped" or signalled)
    if summary is None and final not in ("stopped", "startup_failed"):
        failures.insert(0, error)  # (a start-up failure names its process in the list)
    elif summary is not None and final not in ("completed", "stopped"):
        failures.append(f"world: {summary.get('error')}")
    code = 130 if final == "stopped" else 0 if final == "completed" and not failures else 1
    summary = close_summary(out_dir, summary, outcome=outcome, error=error,
                            ticks_planned=config.n_ticks, processes=fleet.exits(),
                            failures=failures, exit_code=code)
    return RunResult(code, out_dir, summary, failures)


def _zenoh_config_arg(path: str | None) -> list[str]:
    """`--zenoh-config FILE` for one process, when the scenario names its own config."""
    return ["--zenoh-config", path] if path else []


def _start_router(fleet: Fleet, endpoint: str, zenoh_config: str | None,
                  watch: Callable[[], None]) -> Child:
    return start_and_wait_ready(fleet, "router", ["router", "--listen", endpoint,
                                                  *_zenoh_config_arg(zenoh_config), "--ready"],
                                watch)


def _start_recorder(fleet: Fleet, run_id: str, path: Path, network: list[str],
                    watch: Callable[[], None]) -> Child:
    return start_and_wait_ready(fleet, "recorder", [
        "record", "--run-id", run_id, "--out", str(path), "--wait-for", "alive/world",
        "--ready-line", *network], watch)


def _follow_world(world: Child, on_progress: Callable[[int], None],
                  start_robot: Callable[[int], None], watch: Callable[[], None],
                  on_listening: Callable[[], None] = lambda: None) -> int | None:
    """Read the world's progress and requests until it exits; returns its exit code.
    `watch` runs every POLL_S and raises `Abort` to end the run early."""
    lines: queue.SimpleQueue = queue.SimpleQueue()
    threading.Thread(target=pump_lines, args=(world.process.stdout, lines),
                     daemon=True).start()
    while True:
        watch()
        try:
            line = lines.get(timeout=POLL_S)
        except queue.Empty:
            line = b""
        if line is None:
            break
        if line:
            try:
                message = json.loads(line)
            except ValueError:
                message = {}
            if message.get("listening"):
                on_listening()
            if "tick" in message:
                on_progress(int(message["tick"]))
            if message.get("request") == "start":
                start_robot(int(message["robot"]))
    deadline = time.monotonic() + ROBOT_EXIT_GRACE_S + STOP_GRACE_S
    while world.process.poll() is None and time.monotonic() < deadline:
        watch()
        wait_briefly(world.process)  # its stdout closes as it exits: this returns at once
    return world.process.poll()
