"""Zenoh security end to end: user/password authentication and access control on a real
router process (configs/security/), real world and robot processes as its clients, and an
attacker in this process. Optional mutual TLS, with throwaway certificates from `openssl`.

What Zenoh 1.10 does, as these tests pin it down: a session without valid credentials does not
open (zenoh.open raises ZError "Unable to connect"); a put the router's ACL denies returns
normally to its publisher and is dropped by the router, which logs the denial at TRACE level
(target zenoh::net::routing::interceptor::access_control).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import msgpack
import pytest
import zenoh
from fleet_helpers import ROOT, fleet_cmd, kill_all, read_rows, run_fleet, wait_until

from fleet.node.session import SessionOptions, free_loopback_port, make_config
from fleet.status import query_status
from fleet.wire.contract import Command, CommandMsg, encode_command
from fleet.wire.keys import Keys

SECURITY = ROOT / "configs" / "security"
SCENARIO = SECURITY / "paper_secure.yaml"
ROUTER_CONFIG = SECURITY / "router.json5"
DURATION = 8.0  # s of simulated time: 800 lockstep ticks
N_TICKS = 800
# The ACL decisions (TRACE) and the rejected handshakes (DEBUG), into the router's stderr.
ACL_TRACE = ("zenoh::net::routing::interceptor::access_control=trace,"
             "zenoh_transport::unicast::establishment=debug")
READY_S = 20.0
RUN_S = 60.0


def _client(endpoint: str, config_file: Path | None) -> zenoh.Config:
    return make_config(SessionOptions("client", (endpoint,), (),
                                      str(config_file) if config_file else None))


@contextlib.contextmanager
def _processes() -> Iterator[list[subprocess.Popen]]:
    """Child processes that are all gone when the block is left, whatever happened."""
    procs: list[subprocess.Popen] = []
    try:
        yield procs
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + 5.0
        for proc in procs:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        kill_all([p.pid for p in procs if p.poll() is None])
        for proc in procs:
            proc.wait()


def _start(procs: list[subprocess.Popen], logs: Path, name: str, *args: str,
           env: dict[str, str] | None = None) -> subprocess.Popen:
    with open(logs / f"{name}.out", "wb") as out, open(logs / f"{name}.err", "wb") as err:
        proc = subprocess.Popen(fleet_cmd(*args), cwd=ROOT, stdin=subprocess.DEVNULL,
                                stdout=out, stderr=err, env={**os.environ, **(env or {})})
    procs.append(proc)
    return proc


def _start_router(procs: list[subprocess.Popen], logs: Path, listen: str, config: Path,
                  env: dict[str, str] | None = None) -> subprocess.Popen:
    router = _start(procs, logs, "router", "router", "--listen", listen, "--zenoh-config",
                    str(config), "--ready", env=env)
    out = logs / "router.out"
    wait_until(lambda: '"ready"' in out.read_text() or router.poll() is not None, READY_S,
               "the router's ready line")
    assert router.poll() is None, (logs / "router.err").read_text()
    assert json.loads(out.read_text().splitlines()[0])["ready"]  # Zenoh's log is not on stdout
    return router


def _latest_tick(progress: Path) -> int:
    ticks = [json.loads(line).get("tick", 0) for line in progress.read_text().splitlines()
             if line.startswith("{")]
    return max(ticks, default=0)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper scenario, secured, as a user runs it: `fleet run ... --router`."""
    out = tmp_path_factory.mktemp("secure-reference")
    result = subprocess.run(
        fleet_cmd("run", str(SCENARIO), "--router", "--duration", str(DURATION), "--out",
                  str(out), "--quiet", "--no-figures"),
        capture_output=True, text=True, timeout=120, cwd=ROOT,
        env={**os.environ, "RUST_LOG": "zenoh::net::routing::interceptor::access_control=debug"})
    assert result.returncode == 0, result.stderr + result.stdout
    return out


def test_the_paper_scenario_runs_through_the_secured_router(reference: Path) -> None:
    summary = json.loads((reference / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["ticks_completed"] == N_TICKS
    links = summary["links"]
    assert links.pop("sensor/1")["sent"] == 0  # the head hears only the clock
    for link, counts in links.items():
        assert counts["sent"] == counts["received"] == N_TICKS, link
        assert counts["invalid"] == 0, link
    assert summary["robots_reporting"] == [1, 2, 3]  # stats got through the ACL too
    # `fleet run` gave the router the scenario's router config: access control is on.
    assert "Access control is enabled" in (reference / "logs" / "router.log").read_text()
    config = (reference / "config.yaml").read_text()
    assert str(SECURITY / "robot2.json5") in config


def test_no_credentials_no_session_and_robot2_cannot_steer_robot1(
        reference: Path, tmp_path: Path) -> None:
    run_id = "secure-attack"
    keys = Keys(run_id)
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{transport: {auth: {usrpwd: {user: "robot1", password: "guess"}}}}')
    common = [str(SCENARIO), "--run-id", run_id, "--duration", str(DURATION), "--mode",
              "client", "--connect", endpoint, "--startup-timeout", "30"]
    puts = 0
    ticks_seen: list[int] = []
    statuses: dict[str, dict] = {}
    with _processes() as procs:
        _start_router(procs, tmp_path, endpoint, ROUTER_CONFIG, env={"RUST_LOG": ACL_TRACE})
        world = _start(procs, tmp_path, "world", "world", *common, "--zenoh-config",
                       str(SECURITY / "world.json5"), "--out", str(tmp_path / "run"),
                       "--progress")
        for j in (1, 2, 3):
            _start(procs, tmp_path, f"robot{j}", "robot", *common, "--id", str(j),
                   "--zenoh-config", str(SECURITY / f"robot{j}.json5"))
        # Every process is started before this process opens a session (no fork after open).
        for config in (None, wrong):
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(_client(endpoint, config))
        with contextlib.ExitStack() as stack:
            attacker = stack.enter_context(zenoh.open(_client(endpoint,
                                                             SECURITY / "robot2.json5")))
            zid = str(attacker.zid())
            cmd1 = stack.enter_context(attacker.declare_publisher(keys.command(1)))
            # Robot 2 may not listen to robot 1 either (a session of its own: a session
            # hears its own puts locally, before any router).
            spy = stack.enter_context(zenoh.open(_client(endpoint, SECURITY / "robot2.json5")))
            heard: list[str] = []
            for key in (keys.all_commands(), keys.sensor(1)):
                stack.enter_context(spy.declare_subscriber(
                    key, lambda sample: heard.append(str(sample.key_expr))))
            own: list[str] = []  # the control: what robot 2 may hear, it hears
            stack.enter_context(spy.declare_subscriber(
                keys.sensor(2), lambda sample: own.append(str(sample.key_expr))))
            deadline = time.monotonic() + RUN_S
            for n in range(40_000):
                if world.poll() is not None or time.monotonic() > deadline:
                    break
                if cmd1.matching_status.matching:  # the world subscribes to robot/*/cmd
                    tick = _latest_tick(tmp_path / "world.out")
                    ticks_seen.append(tick)
                    turn = Command(tick, tick * 0.01, 0.8, 3.0)  # valid, feasible, wrong
                    cmd1.put(encode_command(CommandMsg(tick, tick * 0.01, (turn,), (0.8, 3.0))))
                    cmd1.put(b"\xc1garbage" if n % 2 else msgpack.packb({"schema": 1}))
                    puts += 2
                    if tick >= 100 and not statuses:  # mid-run: who may ask the world?
                        statuses = {who: query_status(run_id, SessionOptions(
                            "client", (endpoint,), (), str(SECURITY / f"{who}.json5")),
                            timeout=0.5) for who in ("operator", "robot2")}
                time.sleep(0.002)
        assert world.wait(RUN_S) == 0, (tmp_path / "world.err").read_text()
        for proc in procs[2:]:
            assert proc.wait(15) == 0
    # The attack lasted the whole run: from before the first progress report to the end.
    assert ticks_seen and min(ticks_seen) <= 50 and max(ticks_seen) == N_TICKS
    assert heard == [] and len(own) >= N_TICKS // 2
    assert statuses["operator"]["world"]["run_id"] == run_id  # `fleet status` works secured
    assert statuses["operator"]["alive"] == ["robot/1", "robot/2", "robot/3", "world"]
    assert statuses["robot2"]["world"] is None  # a robot may not ask
    attacked = tmp_path / "run"
    summary = json.loads((attacked / "summary.json").read_text())
    assert summary["outcome"] == "completed"
    assert summary["links"]["cmd/1"] == {"sent": N_TICKS, "received": N_TICKS, "invalid": 0,
                                         "late": 0, "dropped": 0}
    assert "dropped invalid command" not in (tmp_path / "world.err").read_text()
    # Robot 1 moved exactly as in the run nobody attacked, and so did everyone else.
    ref_rows = read_rows(reference / "states.csv")
    rows = read_rows(attacked / "states.csv")
    assert [r for r in rows if r["robot"] == "1"] == [r for r in ref_rows if r["robot"] == "1"]
    assert rows == ref_rows
    # The router refused each of those puts: robot 2's identity may not put on robot/1/cmd.
    log = (tmp_path / "router.err").read_text()
    assert "UsrPwd extension - Recv InitSyn. Expected extension." in log  # no credentials
    assert "UsrPwd extension - Recv OpenSyn. Invalid password." in log
    key = keys.command(1)
    assert any("Username(robot2)" in line and f"is unauthorized to Put (ingress) on {key}"
               in line for line in log.splitlines())
    denied = log.count(f"Using cached result: {zid} is unauthorized to Put (ingress) on {key}")
    # One denial logged per put that reached the router. The last pair may not: put as the
    # world went away, it can still sit in the attacker's queue when its session closes
    # (seen once in 1482 puts, 2026-12-22).
    assert puts - 2 <= denied <= puts and puts > 200, (denied, puts)
    assert f"{zid} is authorized to Put (ingress) on {key}" not in log


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def _make_certificates(folder: Path) -> None:
    """A CA, a router certificate for 127.0.0.1, a client certificate (CN robot1), and a
    client certificate from another CA. X.509 v3 throughout: rustls refuses v1."""
    (folder / "server.ext").write_text("basicConstraints=CA:FALSE\n"
                                       "subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    (folder / "client.ext").write_text("basicConstraints=CA:FALSE\n"
                                       "extendedKeyUsage=clientAuth\n")
    for ca in ("ca", "rogue-ca"):
        _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{ca}.key",
                 "-out", f"{ca}.pem", "-days", "1", "-subj", f"/CN=fleet-test-{ca}", cwd=folder)
    for name, ca, ext in (("router", "ca", "server.ext"), ("robot1", "ca", "client.ext"),
                          ("rogue", "rogue-ca", "client.ext")):
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out",
                 f"{name}.csr", "-subj", f"/CN={name}", cwd=folder)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey",
                 f"{ca}.key", "-CAcreateserial", "-out", f"{name}.pem", "-days", "1",
                 "-extfile", ext, cwd=folder)


def _tls_client_config(folder: Path, name: str, cert: str | None) -> Path:
    tls: dict[str, object] = {"root_ca_certificate": "ca.pem"}
    if cert is not None:
        tls.update(enable_mtls=True, connect_private_key=f"{cert}.key",
                   connect_certificate=f"{cert}.pem")
    path = folder / f"{name}.json5"
    path.write_text(json.dumps({"transport": {"link": {"tls": tls}}}))
    return path


def test_mutual_tls_admits_only_certified_clients(tmp_path: Path) -> None:
    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl command line to make throwaway certificates")
    _make_certificates(tmp_path)
    router_config = tmp_path / "router_tls.json5"  # relative paths: from the file's folder
    router_config.write_text(json.dumps({"transport": {"link": {"tls": {
        "root_ca_certificate": "ca.pem", "listen_private_key": "router.key",
        "listen_certificate": "router.pem", "enable_mtls": True}}}}))
    good = _tls_client_config(tmp_path, "good", "robot1")
    endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
    with _processes() as procs:
        _start_router(procs, tmp_path, endpoint, router_config)
        got: list[bytes] = []
        with zenoh.open(_client(endpoint, good)) as listener, \
                zenoh.open(_client(endpoint, good)) as talker:
            with listener.declare_subscriber("fleet/tls/**",
                                             lambda s: got.append(s.payload.to_bytes())):
                with talker.declare_publisher("fleet/tls/hello") as pub:
                    wait_until(lambda: pub.matching_status.matching, 10, "the subscriber")
                    pub.put(b"over mTLS")
                    wait_until(lambda: got == [b"over mTLS"], 10, "the message")
        for name, cert in (("no-cert", None), ("rogue", "rogue")):
            config = _tls_client_config(tmp_path, name, cert)
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(_client(endpoint, config))


def test_the_secure_scenario_is_the_paper_scenario() -> None:
    """paper_secure.yaml only adds the Zenoh wiring to configs/paper.yaml."""
    result = run_fleet("check", str(SCENARIO), "--duration", "1")
    assert result.returncode == 0, result.stdout + result.stderr
    import yaml

    secure = yaml.safe_load(SCENARIO.read_text())
    paper = yaml.safe_load((ROOT / "configs" / "paper.yaml").read_text())
    secure.pop("zenoh")
    for robot in secure["robots"]:
        assert robot.pop("zenoh_config") == f"robot{robot['id']}.json5"
    assert {k: v for k, v in secure.items() if k != "name"} == \
        {k: v for k, v in paper.items() if k != "name"}
