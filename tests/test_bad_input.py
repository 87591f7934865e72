"""Broken scenarios of every kind, through the real CLI (`python -m fleet check|run` in a
subprocess): one line on stderr naming the file (or --set) and the key, exit status 2, no
traceback, and for `run` no run folder: nothing was started."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
BASE = yaml.safe_load(PAPER.read_text())
EXIT_CONFIG = 2


@dataclass(frozen=True)
class Case:
    name: str
    key: str  # the key the error line must name
    words: str  # and these words, in this order of appearance not required
    edit: Callable[[dict[str, Any]], Any] | None = None  # applied to configs/paper.yaml
    text: bytes | None = None  # or the file's bytes
    args: tuple[str, ...] = ()
    command: str = "check"
    source: str | None = None  # what the line names instead of the file (--set)
    files: dict[str, str] = field(default_factory=dict)


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(raw: dict[str, Any]) -> None:
        node: Any = raw
        steps = path.replace("]", "").replace("[", ".").split(".")
        for step in steps[:-1]:
            node = node[int(step)] if step.isdigit() else node.setdefault(step, {})
        last = steps[-1]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value
    return edit


def _pop(path: str) -> Callable[[dict[str, Any]], None]:
    def edit(raw: dict[str, Any]) -> None:
        head, _, last = path.rpartition(".")
        node: Any = raw
        for step in head.replace("]", "").replace("[", ".").split(".") if head else []:
            node = node[int(step)] if step.isdigit() else node[step]
        if last.endswith("]"):
            name, index = last[:-1].split("[")
            node[name].pop(int(index))
        else:
            node.pop(last)
    return edit


def _many_robots() -> Callable[[dict[str, Any]], None]:
    """Twice as many robots as this machine's memory holds at ~55 MB per robot process."""
    total_kb = next(int(line.split()[1]) for line in Path("/proc/meminfo").read_text()
                    .splitlines() if line.startswith("MemTotal:"))
    n = int(2 * total_kb / 1024 / 55) + 10

    def edit(raw: dict[str, Any]) -> None:
        follower = raw["robots"][1]
        raw["robots"] = raw["robots"][:1] + [
            {**copy.deepcopy(follower), "id": j, "pose": [-1.5 * j, 0.0, 0.0]}
            for j in range(2, n + 1)]
    return edit


LINK = {"links": [{"match": "*", "loss": 0.1}]}

CASES = [
    # wrong type
    Case("dt-a-word", "dt", "must be a number unknown name 'fast'", _set("dt", "fast")),
    Case("dt-true", "dt", "must be a number got True", _set("dt", True)),
    Case("seed-float", "seed", "must be an integer", _set("seed", 1.5)),
    Case("robots-a-number", "robots", "at least two robots", _set("robots", 5)),
    Case("pose-a-word", "robots[1].pose", "[x, y, theta]", _set("robots[1].pose", "north")),
    Case("can-enabled-yes", "can.enabled", "true or false", _set("can", {"enabled": "yes"})),
    Case("connect-a-number", "zenoh.connect", "must be a string or a list",
         _set("zenoh", {"connect": 7})),
    Case("faults-a-list", "faults", "must be a mapping", _set("faults", [1])),
    Case("noise-nan", "robots[1].noise.l", "must be finite", _set("robots[1].noise.l",
                                                                  float("nan"))),
    # unknown key
    Case("top-typo", "wrold", "unknown key did you mean 'world'", _set("wrold", {})),
    Case("robot-colour", "robots[1].colour", "unknown key", _set("robots[1].colour", "red")),
    Case("link-typo", "faults.links[0].lose", "did you mean 'loss'",
         _set("faults", {"links": [{"match": "*", "lose": 0.1}]})),
    Case("safety-typo", "safety.max_reading_ag", "did you mean 'max_reading_age'",
         _set("safety", {"max_reading_ag": 1})),
    Case("trajectory-typo", "robots[0].trajectory.vv", "did you mean 'v'",
         _set("robots[0].trajectory", {"kind": "constant", "vv": 1})),
    Case("controller-kind", "robots[1].controller.kind", "unknown controller 'papr'",
         _set("robots[1].controller", "papr")),
    Case("world-kind", "world.kind", "must be one of kinematic", _set("world", {"kind": "unity"})),
    # out of range
    Case("d-negative", "robots[1].d", "must be > 0 got -1", _set("robots[1].d", -1)),
    Case("dt-zero", "dt", "must be > 0", _set("dt", 0)),
    Case("noise-negative", "robots[2].noise.psi", "must be >= 0",
         _set("robots[2].noise.psi", -0.1)),
    Case("loss-above-one", "faults.links[0].loss", "must be in [0, 1] got 1.5",
         _set("faults", {"links": [{"match": "*", "loss": 1.5}]})),
    Case("clock", "clock", "must be one of lockstep, realtime", _set("clock", "fast")),
    Case("can-log", "can.log", "must be one of candump, blf", _set("can", {"log": "pcap"})),
    Case("seed-negative", "seed", "must be an integer >= 0", _set("seed", -1)),
    Case("duration-below-dt", "duration", "at least one tick", _set("duration", 0.001)),
    Case("can-node", "robots[1].can.left", "ODrive node id 0..63",
         _set("robots[1].can", {"left": 99})),
    Case("sensor-robot", "faults.sensors[0].robot", "robot id >= 1",
         _set("faults", {"sensors": [{"robot": 0}]})),
    Case("process-target", "faults.processes[0].target", "no robot:9",
         _set("faults", {"processes": [{"target": "robot:9", "kill_at": 1}]})),
    Case("restart-before-kill", "faults.processes[0].restart_at", "must be > kill_at",
         _set("faults", {"processes": [{"target": "world", "kill_at": 2, "restart_at": 1}]})),
    # rules across fields
    Case("robot-2-missing", "robots[1].id", "robot 2 missing", _pop("robots[1]")),
    Case("head-with-d", "robots[0].d", "follows no one", _set("robots[0].d", 1.0)),
    Case("follower-without-d", "robots[1].d", "missing", _pop("robots[1].d")),
    Case("a-without-b", "robots[1].b", "missing", _pop("robots[1].b")),
    Case("segments-order", "robots[0].trajectory.segments", "start times must increase",
         _set("robots[0].trajectory", {"kind": "segments", "segments": [
             {"t": 2, "v": 1}, {"t": 1, "v": 0}]})),
    # bad expressions
    Case("expr-complex", "robots[1].a", "not a real number", _set("robots[1].a", "(-1)**0.5")),
    Case("expr-overflow", "robots[1].a", "overflows", _set("robots[1].a", "10**10**10")),
    Case("expr-name", "robots[1].b", "unknown name 'two'", _set("robots[1].b", "sqrt(two)")),
    Case("expr-minus-signs", "robots[1].a", "too long", _set("robots[1].a", "-" * 100_000 + "1")),
    Case("expr-plus-terms", "robots[1].a", "too long", _set("robots[1].a", "+1" * 50_000)),
    Case("expr-zero-division", "dt", "division by zero", _set("dt", "1/0")),
    Case("expr-domain", "robots[2].a", "math domain", _set("robots[2].a", "sqrt(-2)")),
    Case("expr-call", "dt", "unknown function '__import__'", _set("dt", "__import__('os')")),
    # paths and endpoints
    Case("zenoh-config-file", "zenoh.config_file", "no such file",
         _set("zenoh", {"config_file": "absent.json5"})),
    Case("robot-zenoh-config", "robots[2].zenoh_config", "no such file",
         _set("robots[2].zenoh_config", "robot3.json5")),
    Case("router-config", "zenoh.router_config", "no such file",
         _set("zenoh", {"router_config": "router.json5"})),
    Case("endpoint-port", "zenoh.world_endpoint", "port must be 1-65535",
         _set("zenoh", {"world_endpoint": "tcp/127.0.0.1:99999"})),
    Case("endpoint-no-port", "zenoh.connect[0]", "<host>:<port>",
         _set("zenoh", {"connect": ["tcp/127.0.0.1"]})),
    Case("endpoint-shape", "zenoh.world_endpoint", "must look like tcp/127.0.0.1:7447",
         _set("zenoh", {"world_endpoint": "127.0.0.1:7447"})),
    Case("topology-name", "zenoh.topology", "must be one of auto, mesh, router, chain",
         _set("zenoh", {"topology": "ring"})),
    Case("topology-chain-client", "zenoh.topology", "chain links peers, but zenoh.mode is client",
         _set("zenoh", {"topology": "chain", "mode": "client"})),
    # the file itself
    Case("binary", "<file>", "not a text file", text=bytes(range(256)) * 4),
    Case("latin-1", "<file>", "not UTF-8", text="name: caf\u00e9\n".encode("latin-1")),
    Case("not-a-mapping", "<top level>", "must be a mapping", text=b"- 1\n- 2\n"),
    Case("yaml-syntax", "<file>", "not valid YAML line", text=b"robots: [\n  {id: 1\n"),
    Case("key-not-a-string", "<top level>", "keys must be strings", text=b"1: 2\n"),
    # --set
    Case("set-bad-yaml", "dt", "not valid YAML", args=("--set", "dt=[1"), source="--set"),
    Case("set-no-equals", "dt", "expected KEY=VALUE", args=("--set", "dt"), source="--set"),
    Case("set-no-such-key", "robots[7].d", "no such key", args=("--set", "robots[7].d=1")),
    Case("set-bad-value", "robots[1].d", "must be > 0", args=("--set", "robots[1].d=-2")),
    # through `fleet run`: refused before any process starts
    Case("run-infeasible", "robots[2]", "fails Theorem 1 --allow-infeasible",
         _set("robots[2].a", 0.5), command="run"),
    Case("run-expression", "robots[1].a", "not a real number",
         _set("robots[1].a", "(-1)**0.5"), command="run"),
    Case("run-missing-path", "zenoh.world_config", "no such file",
         _set("zenoh", {"world_config": "world.json5"}), command="run"),
    Case("run-endpoint", "zenoh.world_endpoint", "port must be 1-65535",
         _set("zenoh", {"world_endpoint": "tcp/127.0.0.1:0"}), command="run"),
    Case("run-binary", "<file>", "not a text file", text=b"\x7fELF\x02\x01\x01\x00" * 64,
         command="run"),
    Case("run-bad-set", "dt", "not valid YAML", args=("--set", "dt=[1"), source="--set",
         command="run"),
    Case("run-too-many-robots", "robots", "too many for this machine --force-resources",
         _many_robots(), command="run"),
]


@dataclass
class Outcome:
    path: Path
    out_dir: Path
    code: int
    stdout: str
    stderr: str


def _run(case: Case, folder: Path) -> Outcome:
    folder.mkdir()
    path = folder / f"{case.name}.yaml"
    if case.text is not None:
        path.write_bytes(case.text)
    else:
        raw = copy.deepcopy(BASE)
        if case.edit is not None:
            case.edit(raw)
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
    out_dir = folder / "run"
    cmd = [sys.executable, "-m", "fleet", case.command, str(path), *case.args]
    if case.command == "run":
        cmd += ["--out", str(out_dir), "--quiet", "--no-figures"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env,
                            cwd=folder)
    return Outcome(path, out_dir, result.returncode, result.stdout, result.stderr)


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Outcome]:
    """Every case at once, a few processes in parallel: each is a fresh interpreter."""
    base = tmp_path_factory.mktemp("bad-input")
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {c.name: pool.submit(_run, c, base / c.name) for c in CASES}
        return {name: f.result() for name, f in futures.items()}


def test_the_table_covers_every_kind() -> None:
    assert len(CASES) >= 40
    assert len({c.name for c in CASES}) == len(CASES)
    assert sum(c.command == "run" for c in CASES) >= 5


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_one_clear_line_and_exit_2(case: Case, outcomes: dict[str, Outcome]) -> None:
    out = outcomes[case.name]
    assert out.code == EXIT_CONFIG, (out.stdout, out.stderr)
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, out.stderr
    line = lines[0]
    assert "Traceback" not in out.stderr and len(line) < 600, line
    where = case.source or str(out.path)
    assert line.startswith(f"config error: {where}: {case.key}: "), line
    for word in case.words.split():
        assert word in line, (word, line)
    if case.command == "run":
        assert not out.out_dir.exists(), "a refused run must leave no run folder"
