"""docker-compose.yml, docker-compose.local.yml and the Dockerfile, checked without a
container engine: the services are the router, the world and one `robot` service that
claims its id (`--id auto`); every fleet service runs a command the CLI accepts, as a Zenoh
client of the router, with one shared run id; the local override's router is `fleet router`
with the same arguments. tests/test_compose_run.py runs the files for real."""

from __future__ import annotations

import argparse
import json
import os
import re
import select
import shlex
import shutil
import subprocess
from pathlib import Path, PurePosixPath
from typing import Any

import pytest
import yaml
from fleet_helpers import (
    PAPER,
    ROOT,
    fleet_cmd,
    stop_processes,
)

from fleet.cli import build_parser
from fleet.node.session import free_loopback_port
from fleet.scenario.config import load_config

COMPOSE = ROOT / "docker-compose.yml"
LOCAL = ROOT / "docker-compose.local.yml"
DOCKERFILE = ROOT / "Dockerfile"
ROUTER = "router"


def interpolate(value: Any) -> Any:
    """Compose's ${VAR:-default} with the environment of the test: the defaults."""
    if isinstance(value, str):
        return re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: m.group(2), value)
    if isinstance(value, list):
        return [interpolate(v) for v in value]
    if isinstance(value, dict):
        return {k: interpolate(v) for k, v in value.items()}
    return value


def compose(path: Path = COMPOSE) -> dict[str, Any]:
    data = interpolate(yaml.safe_load(path.read_text()))
    assert isinstance(data, dict) and isinstance(data.get("services"), dict), data
    return data


def services() -> dict[str, dict[str, Any]]:
    return compose()["services"]


def fleet_services() -> dict[str, dict[str, Any]]:
    return {name: s for name, s in services().items() if name != ROUTER}


def command_of(service: dict[str, Any]) -> list[str]:
    command = service.get("command")
    if isinstance(command, str):
        command = shlex.split(command)
    assert isinstance(command, list) and all(isinstance(a, str) for a in command), command
    return command


def parse(command: list[str]) -> argparse.Namespace:
    """The service's command as `fleet <command>` parses it (the image's entrypoint)."""
    try:
        return build_parser().parse_args(command)
    except SystemExit as exc:  # argparse's way of rejecting
        raise AssertionError(f"`fleet {shlex.join(command)}` is not a valid fleet command") \
            from exc


def router_port() -> int:
    command = command_of(services()[ROUTER])
    listen = [command[i + 1] for i, a in enumerate(command[:-1]) if a in ("--listen", "-l")]
    assert listen == ["tcp/0.0.0.0:7447"], command
    return int(listen[0].rsplit(":", 1)[1])


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments), comments dropped and continuation lines joined."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def workdir() -> PurePosixPath:
    dirs = [rest for word, rest in dockerfile_instructions() if word == "WORKDIR"]
    assert dirs, "the Dockerfile sets no WORKDIR"
    return PurePosixPath(dirs[-1])


def test_services_are_the_router_the_world_and_one_scaled_robot_service() -> None:
    assert set(services()) == {ROUTER, "world", "robot"}
    assert "name" not in compose()  # a Compose v2 key: podman-compose and v1 refuse it
    world = parse(command_of(services()["world"]))
    robot = parse(command_of(services()["robot"]))
    assert world.command == "world" and robot.command == "robot"
    assert robot.id == "auto"  # replicas of one command line claim their ids
    # The scenario the containers read (relative to the image's WORKDIR) is the paper's,
    # and the replicas by default are its robots.
    for args in (world, robot):
        assert (ROOT / args.config).resolve() == PAPER.resolve()
    replicas = int(services()["robot"]["deploy"]["replicas"])
    assert replicas == len(load_config(PAPER).robots) == 3
    assert "container_name" not in services()["robot"]  # a fixed name cannot scale
    assert "hostname" not in services()["robot"]  # the claim key: each container's own


def test_the_router_is_eclipse_zenoh_listening_on_7447() -> None:
    router = services()[ROUTER]
    assert str(router["image"]).startswith("eclipse/zenoh:1.10.2")
    assert "build" not in router
    assert router_port() == 7447


def test_the_local_override_runs_fleet_router_with_the_same_arguments() -> None:
    local = compose(LOCAL)["services"]
    assert set(local) <= set(services())
    router = local[ROUTER]
    assert router["entrypoint"] == ["fleet", "router"]
    assert router["image"] == services()["world"]["image"]
    args = parse(["router", *command_of(services()[ROUTER])])
    assert args.listen == ["tcp/0.0.0.0:7447"]
    for name, service in local.items():
        build_args = service["build"]["args"]
        assert build_args["BASE"] == "localhost/column-fleet-base:bookworm", name
        assert "--no-index" in build_args["PIP_OPTIONS"], name


def test_every_fleet_service_is_a_client_of_the_router_with_one_run_id() -> None:
    endpoint = f"tcp/{ROUTER}:{router_port()}"
    run_ids = set()
    for name, service in fleet_services().items():
        args = parse(command_of(service))
        assert args.mode == "client", name
        assert args.connect == [endpoint], name
        assert args.listen == [], name
        assert (ROOT / args.zenoh_config).is_file(), name  # the router's connect time-out
        run_ids.add(args.run_id)
        depends = service.get("depends_on")
        assert depends is not None and ROUTER in depends, name
        assert "entrypoint" not in service, name  # the image's: fleet
    assert len(run_ids) == 1 and run_ids != {"default"}, run_ids
    # The robots start once the world answers its status query (its health check).
    assert services()["robot"]["depends_on"]["world"]["condition"] == "service_healthy"
    check = services()["world"]["healthcheck"]["test"]
    assert check[0] == "CMD-SHELL"
    probe = shlex.split(check[1])
    status = parse(probe[1:probe.index(">")])
    assert probe[0] == "fleet" and status.command == "status"
    assert status.run_id in run_ids and status.connect == [endpoint]


def test_the_fleet_services_use_the_project_image_and_the_world_writes_into_a_volume() -> None:
    world = parse(command_of(services()["world"]))
    out = workdir() / world.out
    for name, service in fleet_services().items():
        assert service.get("build") == {"context": "."}, name
        assert service.get("image") == services()["world"].get("image"), name
    mounts = [str(v).split(":") for v in services()["world"].get("volumes", [])]
    targets = [PurePosixPath(m[1]) for m in mounts if len(m) >= 2]
    assert any(target == out or target in out.parents for target in targets), (out, targets)
    volumes = [rest for word, rest in dockerfile_instructions() if word == "VOLUME"]
    assert volumes and str(workdir() / "runs") in json.loads(volumes[-1])


def test_the_dockerfile_caches_the_dependencies_apart_from_the_source() -> None:
    steps = dockerfile_instructions()
    assert steps[0] == ("ARG", "BASE=python:3.11-slim")
    assert ("FROM", "${BASE}") in steps
    words = [word for word, _ in steps]
    copies = [(i, rest.split()) for i, (word, rest) in enumerate(steps) if word == "COPY"]
    first_source = min(i for i, c in copies if c[0] in ("fleet", "robots", "sim_world", "."))
    deps = [i for i, c in copies if c[0] == "pyproject.toml"]
    assert deps and deps[0] < first_source
    deps_install = [i for i, (word, rest) in enumerate(steps)
                    if word == "RUN" and "pip install" in rest and "-r " in rest]
    assert deps_install and deps[0] < deps_install[0] < first_source
    runs = " ".join(rest for word, rest in steps[first_source:] if word == "RUN")
    assert re.search(r"\bpip install (\S+ )*--no-deps (\S+ )*\.(\s|$)", runs), runs
    # Every package the project installs is copied in.
    copied = {c[0] for _, c in copies}
    for package in ("fleet", "robots", "sim_world", "configs", "README.md"):
        assert package in copied, package
    users = [rest for word, rest in steps if word == "USER"]
    assert users and users[-1] not in ("root", "0") and words.index("USER") > first_source
    entrypoint = [rest for word, rest in steps if word == "ENTRYPOINT"]
    assert entrypoint and json.loads(entrypoint[-1]) == ["fleet"]
    assert "ARG" in words and any(rest.startswith("PIP_OPTIONS") for word, rest in steps
                                  if word == "ARG")
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert ".venv" in ignored and "runs" in ignored


def test_the_compose_commands_make_a_run_through_a_router(tmp_path: Path) -> None:
    """The services' commands as they stand, on loopback: only the router's host name becomes
    127.0.0.1, the run folder a temporary one, and the run 2 s; the router is the local
    override's `fleet router` with the compose file's arguments; the robot service three
    times (its replicas), each claiming its id."""
    port = free_loopback_port()
    compose_endpoint = f"tcp/{ROUTER}:{router_port()}"
    endpoint = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", FLEET_PARENT_PID=str(os.getpid()))
    procs: list[subprocess.Popen] = []

    def start(args: list[str], log: str, stdout: int | None = None) -> subprocess.Popen:
        handle = open(tmp_path / f"{log}.log", "wb")
        proc = subprocess.Popen(fleet_cmd(*args), cwd=ROOT, env=env, stdin=subprocess.DEVNULL,
                                stdout=stdout if stdout is not None else handle, stderr=handle)
        handle.close()
        procs.append(proc)
        return proc

    def adapt(command: list[str]) -> list[str]:
        out = [endpoint if a == compose_endpoint else a for a in command]
        if "--out" in out:
            out[out.index("--out") + 1] = str(tmp_path / "run")
        return [*out, "--duration", "2", "--startup-timeout", "30"]

    router_args = ["router", *command_of(services()[ROUTER])]
    router_args[router_args.index("tcp/0.0.0.0:7447")] = endpoint
    try:
        router = start([*router_args, "--ready"], "router", stdout=subprocess.PIPE)
        assert router.stdout is not None
        readable, _, _ = select.select([router.stdout], [], [], 20.0)  # bounded wait
        assert readable, "the router printed no ready line in 20 s"
        assert json.loads(router.stdout.readline() or "{}").get("ready"), "router not ready"
        world = start(adapt(command_of(services()["world"])), "world")
        robots = [start(adapt(command_of(services()["robot"])) + ["--claim-key", f"r{i}"],
                        f"robot-{i}") for i in range(3)]
        assert world.wait(timeout=120) == 0
        for i, proc in enumerate(robots):
            assert proc.wait(timeout=20) == 0, i
    finally:
        stop_processes(procs, grace=5.0)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["ticks_completed"] == 200
    assert summary["robots_reporting"] == [1, 2, 3]


def test_docker_compose_config_accepts_the_file() -> None:
    docker = shutil.which("docker")
    if docker is None:
        pytest.skip("no docker CLI")
    probe = subprocess.run([docker, "compose", "version"], capture_output=True, text=True,
                           timeout=30)
    if probe.returncode != 0:
        pytest.skip(f"no `docker compose` plugin: {probe.stderr.strip() or probe.stdout}")
    result = subprocess.run([docker, "compose", "-f", str(COMPOSE), "config", "--format",
                             "json"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    if result.returncode != 0 and "daemon" in result.stderr.lower():
        pytest.skip(f"`docker compose config` needs an engine here: {result.stderr.strip()}")
    assert result.returncode == 0, result.stderr
    assert set(json.loads(result.stdout)["services"]) == set(services())
