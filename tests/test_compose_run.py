"""docker-compose.yml, really run: podman + podman-compose on this machine, the project image
built from a Debian base made here (docker-compose.local.yml, .ci/containers-setup). The
paper scenario through the router with `--scale robot=3` (podman-compose 1.0.3 takes
deploy.replicas, i.e. ROBOTS): the run folder on the host equals `fleet run --router`'s,
the compose command's status is 0, no container is left. Then a 10-robot column with one
robot container killed mid-run and started again: same id, the column reconverges, the
summary and events say so. Skipped, with the reason, where podman cannot run at all."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fleet_helpers import (
    PAPER,
    ROOT,
    errors_by_tick,
    last_recorded_t,
    read_jsonl,
    run_fleet,
    wait_until,
)

SETUP = ROOT / ".ci" / "containers-setup"
COLUMN10 = ROOT / "configs" / "column10.yaml"
COMPOSE_FILES = ["-f", str(ROOT / "docker-compose.yml"), "-f",
                 str(ROOT / "docker-compose.local.yml")]
IMAGE_UID = 1000  # the image's user `fleet`

pytestmark = pytest.mark.timeout(900)


def _env(**extra: str) -> dict[str, str]:
    return dict(os.environ, CONTAINERS_CONF=str(ROOT / "containers" / "containers.conf"),
                **extra)


def _podman_unusable() -> str | None:
    """Why podman cannot run containers here, or None."""
    for tool in ("podman", "podman-compose"):
        if shutil.which(tool) is None:
            return f"no {tool} on PATH (.ci/containers-setup installs it)"
    probe = subprocess.run(["podman", "info", "--format", "{{.Host.OCIRuntime.Name}}"],
                           capture_output=True, text=True, timeout=60, env=_env())
    if probe.returncode != 0:
        return f"`podman info` fails: {probe.stderr.strip()[-300:]}"
    return None


@pytest.fixture(scope="module")
def image() -> None:
    """The base image (kept between runs), the wheels, then the project image (cached
    layers: a source change rebuilds only the last ones)."""
    reason = _podman_unusable()
    if reason:
        print(f"SKIP compose run: {reason}", file=sys.stderr)
        pytest.skip(reason)
    for step in ("wheels", "base"):
        done = subprocess.run([str(SETUP), step], capture_output=True, text=True, timeout=900,
                              env=_env(PYTHON=sys.executable))
        assert done.returncode == 0, f"containers-setup {step}: {done.stdout}{done.stderr}"
    build = subprocess.run(["podman-compose", "-p", "cfleet-build", *COMPOSE_FILES, "build",
                            "world"], capture_output=True, text=True, timeout=900, cwd=ROOT,
                           env=_env())
    assert build.returncode == 0, build.stdout[-2000:] + build.stderr[-2000:]


class Project:
    """One compose project: its own name, network and run folder; `down` leaves nothing."""

    def __init__(self, name: str, runs: Path, **env: str) -> None:
        self.name = name
        self.runs = runs
        runs.mkdir(parents=True, exist_ok=True)
        if os.getuid() == 0:
            os.chown(runs, IMAGE_UID, IMAGE_UID)  # the containers write as `fleet`
        else:
            env.update(FLEET_UID=str(os.getuid()), FLEET_GID=str(os.getgid()))
        self.env = _env(FLEET_RUNS=str(runs), **env)

    def compose(self, *args: str, timeout: float = 600.0) -> subprocess.CompletedProcess:
        """Output to a file, not a pipe: podman-compose 1.0.3 leaves its `podman start -a`
        children (the router's) running until `down`, and they hold a pipe open."""
        log = self.runs.parent / f"compose-{args[0]}.log"
        with open(log, "w") as f:
            proc = subprocess.Popen(["podman-compose", "-p", self.name, *COMPOSE_FILES, *args],
                                    stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    text=True, cwd=ROOT, env=self.env)
            try:
                code = proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
                raise
        output = log.read_text()
        return subprocess.CompletedProcess(proc.args, code, output, output)

    def podman(self, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
        return subprocess.run(["podman", *args], capture_output=True, text=True,
                              timeout=timeout, env=self.env)

    def containers(self) -> list[str]:
        out = self.podman("ps", "-a", "--format", "{{.Names}}", "--filter",
                          f"label=io.podman.compose.project={self.name}").stdout
        return sorted(out.split())

    def down(self) -> None:
        self.compose("down", "-t", "5", timeout=300)
        for name in self.containers():  # whatever `down` missed
            self.podman("rm", "-f", "-t", "2", name)
        self.podman("network", "rm", "-f", f"{self.name}_default")


@pytest.fixture
def project(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Project]:
    made: list[Project] = []

    def make(**env: str) -> Project:
        made.append(Project(f"cfleet{os.getpid()}{request.node.name[-6:]}".lower(),
                            tmp_path / "runs", **env))
        return made[-1]

    yield make  # type: ignore[misc]
    for p in made:
        p.down()
        assert p.containers() == [], f"containers left behind: {p.containers()}"


def test_the_paper_scenario_in_containers_equals_fleet_run_with_a_router(
        image: None, project, tmp_path: Path) -> None:
    p: Project = project(ROBOTS="3")
    t0 = time.monotonic()
    up = p.compose("up", "--scale", "robot=3", "--exit-code-from", "world")
    wall = time.monotonic() - t0
    print(f"compose up of the paper scenario: {wall:.1f} s", file=sys.stderr)
    assert up.returncode == 0, up.stdout[-3000:] + up.stderr[-3000:]
    out = p.runs / "paper"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["ticks_completed"] == 3000
    assert summary["robots_reporting"] == [1, 2, 3]

    host = tmp_path / "host"
    run = run_fleet("run", str(PAPER), "--router", "--out", str(host), "--quiet",
                    "--no-figures", timeout=300)
    assert run.returncode == 0, run.stderr
    in_containers, on_host = errors_by_tick(out / "errors.csv"), errors_by_tick(
        host / "errors.csv")
    assert in_containers.keys() == on_host.keys() and len(on_host) == 2 * 3000
    worst = max(abs(in_containers[k] - on_host[k]) for k in on_host)
    assert worst <= 1e-9, worst
    claimed = [e for e in read_jsonl(out / "events.jsonl") if e["kind"] == "id_claimed"]
    assert sorted(e["target"] for e in claimed) == ["robot:1", "robot:2", "robot:3"]


def _claimed_ids(p: Project, container: str) -> list[int]:
    logs = p.podman("logs", container)
    return [int(line.rsplit(" ", 1)[1]) for line in (logs.stdout + logs.stderr).splitlines()
            if "robot id " in line and "claim key" in line]


def _exit_code(p: Project, container: str, states: Path, timeout: float = 600.0,
               stalled: float = 120.0) -> int:
    """The container's exit code, once it has exited: polled. A run whose states.csv gains
    less than 1 s of simulated time in `stalled` s fails then, with what it was doing."""
    deadline = time.monotonic() + timeout
    mark = (time.monotonic(), last_recorded_t(states))
    while True:
        state = p.podman("inspect", "--format", "{{.State.Status}} {{.State.ExitCode}}",
                         container).stdout.split()
        if state and state[0] in ("exited", "stopped"):
            return int(state[1])
        now, t = time.monotonic(), last_recorded_t(states)
        crawling = now - mark[0] >= stalled and t - mark[1] < 1.0
        if now > deadline or crawling:
            pytest.fail(f"{container}: {state} after {timeout - deadline + now:.0f} s, "
                        f"states.csv at t = {t} s ({mark[1]} s {now - mark[0]:.0f} s "
                        f"before)\n{_what_it_does(p, container)}")
        if now - mark[0] >= stalled:
            mark = (now, t)
        time.sleep(1.0)


def _what_it_does(p: Project, container: str) -> str:
    """For a container that does not exit: the world's view of each robot (`fleet status`,
    from inside the world's container), each robot's last lines, and the container's log
    with its threads' stacks (SIGUSR1)."""
    status = p.podman("exec", f"{p.name}_world_1", "fleet", "status", "--run-id", "column10",
                      "--connect", "tcp/router:7447", "--timeout", "5", "--json", timeout=60.0)
    robots = [name for name in p.containers() if "_robot_" in name]
    tails = [f"--- {name}:\n" + p.podman("logs", "--tail", "8", name).stderr[-1500:]
             for name in robots]
    try:
        view = json.loads(status.stdout)["world"]
        seen = f"world at tick {view['tick']}; " + "; ".join(
            f"{r}: alive {v['alive']} in barrier {v['in_barrier']} last command "
            f"{v['last_command_tick']} {v['last_error'] or v['robot_error']}".rstrip()
            for r, v in view["robots"].items())
    except (ValueError, KeyError, TypeError):
        seen = status.stdout[-3000:] + status.stderr[-1000:]
    p.podman("kill", "--signal", "USR1", container)
    time.sleep(2.0)
    log = p.podman("logs", "--tail", "150", container).stderr[-12000:]
    return f"fleet status: {seen}\n" + "\n".join(tails) + f"\n--- {container}:\n{log}"


def test_a_killed_robot_container_comes_back_with_its_id_and_the_column_reconverges(
        image: None, project) -> None:
    p: Project = project(ROBOTS="10", SCENARIO="configs/column10.yaml", RUN_ID="column10")
    t0 = time.monotonic()
    up = p.compose("up", "-d", "--scale", "robot=10")
    assert up.returncode == 0, up.stdout[-3000:] + up.stderr[-3000:]
    out = p.runs / "column10"
    world = f"{p.name}_world_1"
    robots = [f"{p.name}_robot_{i}" for i in range(1, 11)]
    assert set(robots) <= set(p.containers()), p.containers()
    wait_until(lambda: last_recorded_t(out / "states.csv") >= 8.0, 300,
               "the column to reach t = 8 s")
    print(f"column10: t = 8 s after {time.monotonic() - t0:.1f} s", file=sys.stderr)
    by_id = {_claimed_ids(p, name)[0]: name for name in robots}
    assert sorted(by_id) == list(range(1, 11)), by_id
    victim = by_id[5]
    assert p.podman("kill", victim).returncode == 0
    killed_at = last_recorded_t(out / "states.csv")
    # `podman kill` returns once the signal is sent, and `podman start` of a container
    # still running does nothing.
    assert _exit_code(p, victim, out / "states.csv", timeout=60.0) == 137
    assert p.podman("start", victim).returncode == 0
    status = _exit_code(p, world, out / "states.csv")
    assert status == 0, p.podman("logs", world).stderr[-3000:]

    assert _claimed_ids(p, victim) == [5, 5]  # claimed again with its host name: same id
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed", summary["error"]
    assert [r["robot"] for r in summary["robots_rejoined"]] == [5]
    rejoined_t = summary["robots_rejoined"][0]["rejoined_t"]
    assert killed_at < rejoined_t < 70.0, (killed_at, rejoined_t)  # with time to reconverge
    events = read_jsonl(out / "events.jsonl")
    mine = [e["kind"] for e in events if e["target"] == "robot:5"]
    assert mine[:2] == ["id_claimed", "robot_joined"], mine
    assert mine[-3:] == ["robot_left", "robot_lost", "robot_joined"] or \
        mine[-4:] == ["robot_left", "robot_lost", "robot_joined", "robot_rejoined"], mine
    assert "robot_rejoined" in mine
    assert len([e for e in events if e["kind"] == "id_claimed"]) == 10  # 5's once
    # While it was down robot 6 lost its leader; by the end the column is back together.
    final = {name: pair["final_E"] for name, pair in summary["pairs"].items()}
    print(f"column10 final E: {final}; rejoined at t = {rejoined_t} s", file=sys.stderr)
    assert all(math.isfinite(e) and e < 0.05 for e in final.values()), final
