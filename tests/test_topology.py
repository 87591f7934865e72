"""`zenoh.topology`: a chain of peers (each robot linked to the world, its leader and its
follower only) runs the same lockstep as the default topology, and forms no mesh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest
from fleet_helpers import (
    PAPER,
    children_of,
    fleet_cmd,
    is_running,
    kill_all,
    robot_pid,
    run_fleet,
    start_run,
    wait_for_ticks,
    wait_until,
)

from bench.fleet_runs import write_column_config
from fleet.scenario.config import ZenohSpec, load_config
from fleet.scenario.network import resolve_topology
from fleet.topology import plan_network


@pytest.mark.parametrize(("mode", "n", "clock", "chosen", "expected"), [
    ("auto", 10, "lockstep", None, "mesh"),
    ("auto", 11, "lockstep", None, "chain"),  # the tick's hops down the column: one each
    ("auto", 11, "realtime", None, "router"),  # the router's one fan-out point
    ("peer", 50, "lockstep", None, "mesh"),
    ("client", 3, "lockstep", None, "router"),
    ("auto", 50, "lockstep", "router", "router"),  # --topology / --router win
    ("auto", 11, "lockstep", "connect", "router"),  # a chain takes no endpoints of the user's
])
def test_auto_picks_the_topology_by_size_and_clock(mode: str, n: int, clock: str,
                                                   chosen: str | None, expected: str) -> None:
    connect = ("tcp/127.0.0.1:7447",) if chosen == "connect" else ()
    spec = ZenohSpec(mode=mode, connect=connect)
    assert resolve_topology(spec, n, None if chosen == "connect" else chosen, clock) == expected


def test_a_chain_links_each_robot_to_the_world_and_its_leader() -> None:
    config = load_config(PAPER)
    ports = iter(range(9001, 9100))
    plan = plan_network(config, "chain", "tcp/127.0.0.1:9000", lambda: next(ports))
    assert plan.world == ("--listen", "tcp/127.0.0.1:9000") and not plan.start_router
    assert plan.robot(1) == ["--listen", "tcp/127.0.0.1:9001", "--connect", "tcp/127.0.0.1:9000"]
    assert plan.robot(3) == ["--listen", "tcp/127.0.0.1:9003", "--connect", "tcp/127.0.0.1:9000",
                             "--connect", "tcp/127.0.0.1:9002"]


def test_the_ports_a_run_listens_on_are_drawn_without_repeats(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """`fleet run` draws every listener's port before any process starts (a chain: N + 1),
    and none is held until its process listens: a port drawn twice left the world of a
    bench run with its port taken by a robot of its own run."""
    from fleet.node import session
    monkeypatch.setattr(session, "_handed_out", set())
    # 2000 draws from the ~12 000 ports below the ephemeral range: about 160 repeats by
    # chance alone.
    ports = [session.free_listen_port() for _ in range(2000)]
    assert len(set(ports)) == len(ports)


def test_a_chain_run_records_the_same_states_as_the_default_topology(tmp_path: Path) -> None:
    """Lockstep is deterministic: the topology may change the wall time, never a value."""
    states = {}
    for name, args in (("default", ()), ("chain", ("--topology", "chain"))):
        out = tmp_path / name
        result = run_fleet("run", str(PAPER), "--out", str(out), "--duration", "4", "--quiet",
                           "--no-figures", *args)
        assert result.returncode == 0, result.stderr
        summary = json.loads((out / "summary.json").read_text())
        assert summary["outcome"] == "completed" and "router" not in summary["processes"]
        assert json.loads((out / "run.json").read_text())["topology"] == (
            "chain" if name == "chain" else "mesh")
        states[name] = (out / "states.csv").read_bytes()
    assert len(states["chain"]) > 10_000
    assert states["chain"] == states["default"]


def _established_tcp(pid: int) -> int:
    """How many ESTABLISHED TCP connections process `pid` holds (its Zenoh links)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    count = 0
    for line in Path(f"/proc/{pid}/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[3] == "01" and fields[9] in inodes:  # 01: ESTABLISHED
            count += 1
    return count


@pytest.mark.parametrize("topology", ["chain", "mesh"])
def test_a_chain_forms_no_mesh_and_status_still_sees_every_robot(
        tmp_path: Path, topology: str) -> None:
    """Five robots: in a chain a robot holds at most three links (world, leader, follower),
    where the mesh links it to every process; `fleet status`, a client of the world, still
    hears every robot's liveliness and the world's view of each."""
    config = write_column_config(tmp_path / "five.yaml", 5, duration=600.0)
    out = tmp_path / "run"
    parent = start_run(config, out, "--topology", topology)
    pids: list[int] = []
    try:
        wait_for_ticks(out, 5_000)
        pids = children_of(parent.pid)
        links = {j: _established_tcp(robot_pid(pids, j)) for j in range(1, 6)}
        status = subprocess.run(fleet_cmd("status", str(out), "--json"), capture_output=True,
                                text=True, timeout=30)
        parent.send_signal(signal.SIGINT)
        parent.wait(timeout=20)
        wait_until(lambda: not any(is_running(p) for p in pids), 10, "every child to exit")
    finally:
        kill_all([parent.pid, *pids])
    if topology == "chain":
        assert links == {1: 2, 2: 3, 3: 3, 4: 3, 5: 2}, links
    else:
        assert all(n >= 5 for n in links.values()), links  # the world and the 4 others
    assert status.returncode == 0, status.stderr
    seen = json.loads(status.stdout)
    assert {f"robot/{j}" for j in range(1, 6)} <= set(seen["alive"]), seen["alive"]
    assert seen["world"] is not None
    assert parent.returncode == 130
