"""`fleet run`: start the world and every robot as separate OS processes, show progress, stop
them all at the end or on Ctrl+C, and leave no orphan behind."""

from __future__ import annotations

import json
import os
import queue
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from fleet.faults import ProcessSchedule
from fleet.node.session import free_loopback_port
from fleet.scenario.config import AUTO_ROUTER_ABOVE, ScenarioConfig

STOP_GRACE_S = 3.0  # SIGTERM, then this long, then SIGKILL
ROBOT_EXIT_GRACE_S = 5.0  # after the world ends, robots leave on their own within this


@dataclass
class Child:
    name: str
    process: subprocess.Popen
    log_path: Path
    log_file: IO[bytes] = field(repr=False)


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


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["FLEET_PARENT_PID"] = str(os.getpid())
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _common_args(config_path: str, overrides: Mapping[str, Any], allow_infeasible: bool,
                 run_id: str) -> list[str]:
    args = [config_path, "--run-id", run_id]
    for key, value in overrides.items():
        args += ["--set", f"{key}={json.dumps(value)}"]
    if allow_infeasible:
        args.append("--allow-infeasible")
    return args


class Fleet:
    """The child processes of one run."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self.children: list[Child] = []
        (out_dir / "logs").mkdir(parents=True, exist_ok=True)

    def start(self, name: str, args: Sequence[str], stdout: int | None = None) -> Child:
        log_path = self.out_dir / "logs" / f"{name}.log"
        log_file = open(log_path, "ab")  # a restarted process continues its log
        process = subprocess.Popen(
            [sys.executable, "-m", "fleet", *args], stdin=subprocess.DEVNULL,
            stdout=stdout if stdout is not None else log_file, stderr=log_file,
            env=_child_env())
        child = Child(name, process, log_path, log_file)
        self.children.append(child)
        return child

    def running(self) -> list[Child]:
        return [c for c in self.children if c.process.poll() is None]

    def stop(self, grace: float = STOP_GRACE_S) -> None:
        """SIGTERM every child still running, SIGKILL what is left after `grace`."""
        for child in self.running():
            child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for child in self.children:
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.process.kill()
                child.process.wait()
        for child in self.children:
            child.log_file.close()

    def failures(self, scheduled_kills: set[str]) -> list[str]:
        """Children that ended badly, except the SIGKILLs the scenario scheduled."""
        out = []
        for child in self.children:
            code = child.process.returncode
            if code == -signal.SIGKILL and child.name in scheduled_kills:
                continue
            if code not in (0, None):
                out.append(f"{child.name} exited with {code} (log: {child.log_path})")
        return out

    def latest(self, name: str) -> Child | None:
        matching = [c for c in self.children if c.name == name]
        return matching[-1] if matching else None


def _pump_lines(stream: IO[bytes], into: queue.SimpleQueue) -> None:
    for line in stream:
        into.put(line)
    into.put(None)


def run_fleet(config: ScenarioConfig, config_path: str, *, out_dir: Path | None,
              overrides: Mapping[str, Any], allow_infeasible: bool, show_progress: bool = True,
              extra_world_args: Sequence[str] = (), extra_robot_args: Sequence[str] = (),
              router: bool = False, record: bool = False) -> RunResult:
    """Run one scenario as a fleet of processes; returns when every process is gone."""
    from tqdm import tqdm

    out_dir = Path(out_dir) if out_dir else default_out_dir(config.name)
    out_dir.mkdir(parents=True, exist_ok=True)
    run_id = new_run_id(config.name)
    endpoint = config.zenoh.world_endpoint or f"tcp/127.0.0.1:{free_loopback_port()}"
    common = _common_args(config_path, overrides, allow_infeasible, run_id)
    fleet = Fleet(out_dir)
    through_router = router or config.zenoh.mode == "client" or (
        config.zenoh.mode == "auto" and len(config.robots) > AUTO_ROUTER_ABOVE)
    if through_router and not config.zenoh.connect:
        # Our own router on the run's endpoint; the world and the robots are its clients.
        _start_router(fleet, endpoint, config.zenoh.router_config)
        world_net = ["--mode", "client", "--connect", endpoint]
        robot_net = world_net
    elif through_router:
        world_net, robot_net = ["--mode", "client"], ["--mode", "client"]
    else:
        world_net, robot_net = ["--listen", endpoint], ["--connect", endpoint]
    world_args = ["world", *common, "--out", str(out_dir), *world_net, "--progress",
                  *_zenoh_config_arg(config.zenoh.world_config), *extra_world_args]
    # How to reach this run while it lives: `fleet status RUN_DIR` reads it.
    (out_dir / "run.json").write_text(json.dumps(
        {"run_id": run_id, "endpoint": endpoint, "through_router": through_router,
         "config": config_path, "started": time.time()}, indent=2))
    schedule = ProcessSchedule(config.faults.processes, config.dt)
    scheduled = schedule.process_names(config.faults.processes)
    world_restarts = schedule.world_restarts()
    interrupted = False
    world_exit: int | None = None

    def start_robot(robot_id: int) -> None:
        fleet.start(f"robot-{robot_id}", ["robot", *common, "--id", str(robot_id),
                                          *robot_net,
                                          *_zenoh_config_arg(config.robot(robot_id).zenoh_config),
                                          *extra_robot_args])

    def on_term(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    # Both, explicitly: a shell starting us in the background leaves SIGINT ignored.
    previous = {sig: signal.signal(sig, on_term) for sig in (signal.SIGINT, signal.SIGTERM)}
    bar = tqdm(total=config.n_ticks, unit="tick", desc=config.name, disable=not show_progress,
               file=sys.stderr, dynamic_ncols=True)
    recorder: Child | None = None
    try:
        world = fleet.start("world", world_args, stdout=subprocess.PIPE)
        if record:
            # Before any robot: the recorder must see tick 0.
            recorder = _start_recorder(fleet, run_id, out_dir / "run.mcap",
                                       world_net if through_router else ["--connect", endpoint])
        for robot in config.robots:
            start_robot(robot.id)
        while True:
            world_exit = _follow_world(world, bar, start_robot)
            if world_exit == -signal.SIGKILL and world_restarts:
                fault = world_restarts.pop(0)
                # The world is the clock: while it is down no simulated time passes, so
                # its downtime is wall time (restart_at - kill_at).
                time.sleep(max(0.0, fault.down_until - fault.kill_at))
                world = fleet.start("world", [*world_args, "--resume"], stdout=subprocess.PIPE)
                continue
            break
        deadline = time.monotonic() + ROBOT_EXIT_GRACE_S
        for child in fleet.running():
            if child.name in ("router", "recorder"):
                continue  # they serve until told to stop
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        fleet.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    summary_path = out_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    if recorder is not None:
        from fleet.mcap.record import record_run_folder

        record_run_folder(out_dir, out_dir / "run.mcap")
    failures = fleet.failures(scheduled)
    if summary is not None and summary.get("outcome") not in ("completed", "stopped"):
        failures.append(f"world: {summary.get('error')}")
    if interrupted:
        code = 130
    elif failures or world_exit != 0:
        code = 1
    else:
        code = 0
    return RunResult(code, out_dir, summary, failures)


READY_TIMEOUT_S = 20.0


def _zenoh_config_arg(path: str | None) -> list[str]:
    """`--zenoh-config FILE` for one process, when the scenario names its own config."""
    return ["--zenoh-config", path] if path else []


def _start_and_wait_ready(fleet: Fleet, name: str, args: list[str]) -> Child:
    """Start a child that prints one JSON ready line, and wait for that line: the router
    before any client connects, the recorder before any robot sends."""
    child = fleet.start(name, args, stdout=subprocess.PIPE)
    lines: queue.SimpleQueue = queue.SimpleQueue()
    threading.Thread(target=_pump_lines, args=(child.process.stdout, lines),
                     daemon=True).start()
    try:
        line = lines.get(timeout=READY_TIMEOUT_S)
    except queue.Empty:
        line = None
    try:
        ready = bool(line) and bool(json.loads(line).get("ready"))
    except ValueError:
        ready = False
    if not ready:
        raise RuntimeError(f"the {name} did not start (log: {child.log_path})")
    return child


def _start_router(fleet: Fleet, endpoint: str, zenoh_config: str | None = None) -> Child:
    return _start_and_wait_ready(fleet, "router", ["router", "--listen", endpoint,
                                                   *_zenoh_config_arg(zenoh_config), "--ready"])


def _start_recorder(fleet: Fleet, run_id: str, path: Path, network: list[str]) -> Child:
    return _start_and_wait_ready(fleet, "recorder", [
        "record", "--run-id", run_id, "--out", str(path), "--wait-for", "alive/world",
        "--ready-line", *network])


def _follow_world(world: Child, bar: Any, start_robot: Any) -> int | None:
    """Read the world's progress and requests until it exits; returns its exit code."""
    lines: queue.SimpleQueue = queue.SimpleQueue()
    threading.Thread(target=_pump_lines, args=(world.process.stdout, lines),
                     daemon=True).start()
    while True:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            line = b""
        if line is None:
            break
        if line:
            try:
                message = json.loads(line)
            except ValueError:
                message = {}
            if "tick" in message:
                bar.n = int(message["tick"])
                bar.refresh()
            if message.get("request") == "start":
                start_robot(int(message["robot"]))
    try:
        return world.process.wait(timeout=ROBOT_EXIT_GRACE_S + STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        return None
