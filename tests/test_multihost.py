"""The fleet across hosts: network namespaces joined by veth pairs stand in for machines.

Topology (a star, no bridge), all of it created and removed by the test:

    h2 (robots 1, 3) 10.213.<a>.2 --veth-- 10.213.<a>.1  h1 (router, world)
    h3 (robot 2)     10.213.<b>.2 --veth-- 10.213.<b>.1  h1

Every process is a Zenoh client of the router in h1, as it would be on separate machines, and
robot 1 -> robot 2 -> robot 3 both cross between h2 and h3 through h1. In lockstep the run must
give the same formation errors, tick for tick, as the same scenario on one host.

Needs root (CAP_NET_ADMIN) and iproute2; skipped otherwise.
"""

from __future__ import annotations

import json
import os
import queue
import secrets
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import pytest
from fleet_helpers import PAPER, ROOT, errors_by_tick, fleet_cmd, read_rows, run_fleet
from test_fleet_run import ORACLE_TOLERANCE, single_process_oracle

ROUTER_PORT = 7447
IP_TIMEOUT_S = 10.0  # any one `ip` command
ROUTER_READY_S = 20.0
WORLD_TIMEOUT_S = 180.0  # the paper scenario takes ~5-10 s of wall time
ROBOT_EXIT_S = 15.0  # robots leave on their own once the world has finished
STOP_GRACE_S = 3.0


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT_S,
                          check=check)


@dataclass
class Link:
    """One veth pair between h1 and another namespace, on its own /24."""

    host: str  # the namespace at the far end
    h1_dev: str
    far_dev: str
    subnet: int  # 10.213.<subnet>.0/24

    @property
    def h1_addr(self) -> str:
        return f"10.213.{self.subnet}.1"

    @property
    def far_addr(self) -> str:
        return f"10.213.{self.subnet}.2"

    @property
    def router_endpoint(self) -> str:
        return f"tcp/{self.h1_addr}:{ROUTER_PORT}"


@dataclass
class Hosts:
    h1: str
    links: dict[str, Link]  # by far-end name: "h2", "h3"
    created: list[str] = field(default_factory=list)  # namespaces that exist now


def _cleanup_hosts(hosts: Hosts) -> None:
    """Kill whatever still runs in our namespaces, delete our veths, then the namespaces."""
    for ns in hosts.created:
        pids = _ip("netns", "pids", ns, check=False).stdout.split()
        for pid in pids:
            try:
                os.kill(int(pid), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass
    for link in hosts.links.values():
        if hosts.h1 in hosts.created:
            _ip("-n", hosts.h1, "link", "del", link.h1_dev, check=False)
    for ns in reversed(hosts.created):
        deadline = time.monotonic() + IP_TIMEOUT_S
        while _ip("netns", "del", ns, check=False).returncode != 0:
            if time.monotonic() > deadline:
                break
            time.sleep(0.1)
    hosts.created.clear()


def _make_hosts(tag: str, subnet_base: int) -> Hosts:
    """Namespaces fleet-h{1,2,3}-<tag>, veths h1<->h2 and h1<->h3, each link its own /24."""
    h1 = f"fleet-h1-{tag}"
    short = secrets.token_hex(3)  # interface names are at most 15 characters
    links = {
        name: Link(f"fleet-{name}-{tag}", f"f{short}{name}a", f"f{short}{name}b",
                   subnet_base + i)
        for i, name in enumerate(("h2", "h3"))
    }
    hosts = Hosts(h1, links)
    try:
        for ns in (h1, *(link.host for link in links.values())):
            result = _ip("netns", "add", ns, check=False)
            if result.returncode != 0:
                pytest.skip(f"cannot create network namespaces: {result.stderr.strip()}")
            hosts.created.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        probe = _ip("netns", "exec", h1, "true", check=False)
        if probe.returncode != 0:
            pytest.skip(f"`ip netns exec` does not work here: {probe.stderr.strip()}")
        for link in links.values():
            # Both ends are created inside the namespaces: nothing touches the host's stack.
            result = _ip("-n", h1, "link", "add", link.h1_dev, "type", "veth", "peer", "name",
                         link.far_dev, "netns", link.host, check=False)
            if result.returncode != 0:
                pytest.skip(f"cannot create veth pairs: {result.stderr.strip()}")
            _ip("-n", h1, "addr", "add", f"{link.h1_addr}/24", "dev", link.h1_dev)
            _ip("-n", link.host, "addr", "add", f"{link.far_addr}/24", "dev", link.far_dev)
            _ip("-n", h1, "link", "set", link.h1_dev, "up")
            _ip("-n", link.host, "link", "set", link.far_dev, "up")
    except BaseException:
        _cleanup_hosts(hosts)
        raise
    return hosts


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("network namespaces need root (CAP_NET_ADMIN)")
    if shutil.which("ip") is None:
        pytest.skip("iproute2 `ip` not found")
    # Unique per run: the pid for the names, a random /24 block so that logs never mix up
    # two parallel runs (the namespaces are isolated from each other anyway).
    tag = f"{os.getpid()}-{secrets.token_hex(2)}"
    made = _make_hosts(tag, subnet_base=2 + 2 * secrets.randbelow(120))
    try:
        yield made
    finally:
        _cleanup_hosts(made)


@dataclass
class NsProcess:
    name: str
    ns: str
    process: subprocess.Popen
    log_path: Path
    log: IO[bytes]

    def log_text(self) -> str:
        self.log.flush()
        return self.log_path.read_text(errors="replace")[-4000:]


class NsFleet:
    """Processes started in namespaces with `ip netns exec` (which execs into the command, so
    each Popen pid is the fleet process itself), each in its own process group."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.children: list[NsProcess] = []
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, ns: str, *args: str, stdout: int | None = None) -> NsProcess:
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1",
                   FLEET_PARENT_PID=str(os.getpid()))  # they die with the test
        process = subprocess.Popen(
            ["ip", "netns", "exec", ns, *fleet_cmd(*args)], cwd=ROOT, env=env,
            stdin=subprocess.DEVNULL, stdout=stdout if stdout is not None else log, stderr=log,
            start_new_session=True)
        child = NsProcess(name, ns, process, log_path, log)
        self.children.append(child)
        return child

    def stop(self) -> None:
        for child in self.children:
            if child.process.poll() is None:
                _signal_group(child.process, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in self.children:
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(child.process, signal.SIGKILL)
                child.process.wait(STOP_GRACE_S)
        for child in self.children:
            child.log.close()

    def logs(self) -> str:
        return "\n".join(f"--- {c.name} ({c.ns}) rc={c.process.returncode}\n{c.log_text()}"
                         for c in self.children)


def _signal_group(process: subprocess.Popen, sig: signal.Signals) -> None:
    try:
        os.killpg(process.pid, sig)  # start_new_session: the group id is the pid
    except ProcessLookupError:
        pass


def _wait_ready(router: NsProcess, timeout: float) -> dict:
    """The router's JSON ready line, read off its stdout by a thread (bounded wait)."""
    lines: queue.SimpleQueue = queue.SimpleQueue()

    def pump() -> None:
        assert router.process.stdout is not None
        for line in router.process.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            break
        if line is None:
            break
        try:
            message = json.loads(line)
        except ValueError:
            continue
        if message.get("ready"):
            return message
    raise AssertionError(f"the router did not become ready in {timeout} s:\n{router.log_text()}")


def _veth_bytes(ns: str, dev: str) -> tuple[int, int]:
    """(received, sent) bytes of an interface, from the namespace's own /sys."""
    stats = f"/sys/class/net/{dev}/statistics"
    out = _ip("netns", "exec", ns, "cat", f"{stats}/rx_bytes", f"{stats}/tx_bytes").stdout
    rx, tx = (int(n) for n in out.split())
    return rx, tx


@pytest.fixture(scope="module")
def single_host_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("one-host")
    result = run_fleet("run", str(PAPER), "--out", str(out), "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr + result.stdout
    return out


def test_three_hosts_through_one_router_match_the_single_host_run(
        hosts: Hosts, single_host_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "multihost"
    run_id = f"multihost-{secrets.token_hex(4)}"
    h2, h3 = hosts.links["h2"], hosts.links["h3"]
    config = str(PAPER.relative_to(ROOT))
    placement = {1: h2, 2: h3, 3: h2}  # each leader -> follower link crosses hosts
    fleet = NsFleet(tmp_path / "logs")
    t0 = time.monotonic()
    try:
        router = fleet.start("router", hosts.h1, "router", "--listen", h2.router_endpoint,
                             "--listen", h3.router_endpoint, "--ready", stdout=subprocess.PIPE)
        ready = _wait_ready(router, ROUTER_READY_S)
        assert sorted(ready["listen"]) == sorted([h2.router_endpoint, h3.router_endpoint])
        world = fleet.start("world", hosts.h1, "world", config, "--run-id", run_id,
                            "--out", str(out), "--mode", "client",
                            "--connect", h2.router_endpoint)
        robots = [fleet.start(f"robot-{k}", link.host, "robot", config, "--id", str(k),
                              "--run-id", run_id, "--mode", "client",
                              "--connect", link.router_endpoint)
                  for k, link in placement.items()]
        try:
            world_rc = world.process.wait(WORLD_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the world did not finish in {WORLD_TIMEOUT_S} s:\n"
                                 f"{fleet.logs()}") from None
        wall = time.monotonic() - t0
        deadline = time.monotonic() + ROBOT_EXIT_S
        for robot in robots:
            try:
                robot.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        assert world_rc == 0, fleet.logs()
        assert [r.process.returncode for r in robots] == [0, 0, 0], fleet.logs()
        traffic = {link.host: _veth_bytes(hosts.h1, link.h1_dev)
                   for link in hosts.links.values()}
    finally:
        fleet.stop()

    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    assert summary["ticks_completed"] == summary["ticks_planned"] == 3000
    links = summary["links"]
    for name, counts in links.items():
        if name != "sensor/1":  # the head has no leader to see
            assert counts["sent"] == counts["received"] == 3000, name

    # The traffic really went over the veths: 3000 ticks of sensor readings and commands
    # to robots on the far side of each link, and their answers back.
    for host, (rx, tx) in traffic.items():
        assert rx > 100_000 and tx > 100_000, (host, rx, tx)

    # Tick for tick the same formation errors as the same scenario on one host.
    recorded = errors_by_tick(out / "errors.csv")
    reference = errors_by_tick(single_host_run / "errors.csv")
    assert recorded.keys() == reference.keys()
    assert len(recorded) == 2 * 3000
    worst = max(abs(recorded[k] - reference[k]) for k in reference)
    assert worst <= 1e-9, worst
    # ... and with the paper's equations computed in one process.
    oracle = single_process_oracle(PAPER)
    assert recorded.keys() == oracle.keys()
    assert max(abs(recorded[k] - oracle[k]) for k in oracle) < ORACLE_TOLERANCE
    rows = read_rows(out / "errors.csv")
    final = {int(r["follower"]): float(r["E"]) for r in rows if float(r["t"]) >= 29.99 - 1e-9}
    assert all(e < 1e-3 for e in final.values()), final

    identical = (out / "errors.csv").read_bytes() == (single_host_run / "errors.csv").read_bytes()
    print(f"\nmultihost: {len(recorded)} errors, worst |dE| vs one host {worst:.3e}, "
          f"errors.csv byte-identical: {identical}; wall {wall:.1f} s "
          f"(world: {summary['wall_time_s']}); veth bytes rx/tx at h1: {traffic}")
