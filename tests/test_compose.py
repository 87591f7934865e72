"""docker-compose.yml and the Dockerfile, checked without a Docker engine: the services are the
router, the world and one per robot of configs/paper.yaml; every fleet service runs a command
the CLI accepts, as a Zenoh client of the router, with one shared run id."""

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
DOCKERFILE = ROOT / "Dockerfile"
ROUTER = "router"


def compose() -> dict[str, Any]:
    data = yaml.safe_load(COMPOSE.read_text())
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


def test_services_are_the_router_the_world_and_one_per_robot() -> None:
    config = load_config(PAPER)
    expected = {ROUTER, "world", *(f"robot-{r.id}" for r in config.robots)}
    assert set(services()) == expected
    robot_ids = set()
    for name, service in fleet_services().items():
        args = parse(command_of(service))
        if name == "world":
            assert args.command == "world"
        else:
            assert args.command == "robot"
            assert name == f"robot-{args.id}"
            robot_ids.add(args.id)
        # The scenario the container reads (relative to the image's WORKDIR) is the paper's.
        assert (ROOT / args.config).resolve() == PAPER.resolve()
    assert robot_ids == {r.id for r in config.robots} == {1, 2, 3}


def test_the_router_is_eclipse_zenoh_listening_on_7447() -> None:
    router = services()[ROUTER]
    assert str(router["image"]).startswith("eclipse/zenoh")
    assert "build" not in router
    assert router_port() == 7447
    assert "healthcheck" in router  # clients fail at once if it is not listening yet


def test_every_fleet_service_is_a_client_of_the_router_with_one_run_id() -> None:
    endpoint = f"tcp/{ROUTER}:{router_port()}"
    run_ids = set()
    for name, service in fleet_services().items():
        args = parse(command_of(service))
        assert args.mode == "client", name
        assert args.connect == [endpoint], name
        assert args.listen == [], name
        run_ids.add(args.run_id)
        depends = service.get("depends_on")
        assert depends is not None and ROUTER in depends, name
        if isinstance(depends, dict):
            assert depends[ROUTER].get("condition") == "service_healthy", name
        assert "entrypoint" not in service, name  # the image's: fleet
    assert len(run_ids) == 1 and run_ids != {"default"}, run_ids


def test_the_fleet_services_use_the_project_image_and_the_world_writes_into_a_volume() -> None:
    world = parse(command_of(services()["world"]))
    out = workdir() / world.out
    for name, service in fleet_services().items():
        assert service.get("build") in (".", {"context": "."}), name
        assert service.get("image") == services()["world"].get("image"), name
    mounts = [str(v).split(":") for v in services()["world"].get("volumes", [])]
    targets = [PurePosixPath(m[1]) for m in mounts if len(m) >= 2]
    assert any(target == out or target in out.parents for target in targets), (out, targets)


def test_the_dockerfile_installs_the_project_with_fleet_as_entrypoint() -> None:
    steps = dockerfile_instructions()
    assert steps[0] == ("FROM", "python:3.11-slim")
    copies = [rest for word, rest in steps if word == "COPY"]
    assert any(rest.split()[0] == "." for rest in copies), copies
    runs = " ".join(rest for word, rest in steps if word == "RUN")
    assert re.search(r"\bpip install (--\S+ )*\.(\s|$)", runs), runs
    entrypoint = [rest for word, rest in steps if word == "ENTRYPOINT"]
    assert entrypoint and json.loads(entrypoint[-1]) == ["fleet"]
    # The build context keeps what the install and the commands need.
    ignored = (ROOT / ".dockerignore").read_text().split()
    for needed in ("fleet", "robots", "sim_world", "configs", "pyproject.toml", "README.md"):
        assert needed not in ignored and f"{needed}/" not in ignored, needed
        assert (ROOT / needed).exists(), needed
    assert ".venv" in ignored and "runs" in ignored


def test_the_compose_commands_make_a_run_through_a_router(tmp_path: Path) -> None:
    """The services' commands as they stand, on loopback: only the router's host name becomes
    127.0.0.1, the run folder a temporary one, and the run 2 s (`fleet router` stands in for
    the eclipse/zenoh container)."""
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

    try:
        router = start(["router", "--listen", endpoint, "--ready"], "router",
                       stdout=subprocess.PIPE)
        assert router.stdout is not None
        readable, _, _ = select.select([router.stdout], [], [], 20.0)  # bounded wait
        assert readable, "the router printed no ready line in 20 s"
        assert json.loads(router.stdout.readline() or "{}").get("ready"), "router not ready"
        by_name = {name: start(adapt(command_of(s)), name)
                   for name, s in fleet_services().items()}
        assert by_name["world"].wait(timeout=120) == 0
        for name, proc in by_name.items():
            assert proc.wait(timeout=20) == 0, name
    finally:
        stop_processes(procs, grace=5.0)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["ticks_completed"] == 200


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
