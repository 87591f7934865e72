"""Attacks on a live run, as issue 15 made them: real `fleet run` processes, and an attacker
in this process that is nothing but a plain zenoh-python session.

Each attacked run is compared with a clean run of the same seed (lockstep: the same seed gives
the same run, number for number). The attacker follows the run's clock on a sensor key and,
every few ticks, publishes well-formed messages whose `t` or tick is poisoned, forged stats,
and invalid messages of a megabyte. What a user checks: errors.csv within 1e-9 of the clean
run, every poisoned message counted invalid in summary.json, the summary saying data was
refused, logs and summary small.
"""

from __future__ import annotations

import contextlib
import json
import queue
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import pytest
import zenoh
from fleet_helpers import PAPER, ROOT, fleet_cmd, read_rows, stop_processes, wait_until

from fleet.node.session import SessionOptions, free_loopback_port, make_config
from fleet.wire.contract import (
    Command,
    CommandMsg,
    ControlMsg,
    Reading,
    SensorMsg,
    decode_sensor,
    encode_command,
    encode_control,
    encode_sensor,
)
from fleet.wire.keys import Keys

SECURITY = ROOT / "configs" / "security"
SECURE = SECURITY / "paper_secure.yaml"
DT = 0.01
DURATION = 20.0  # s simulated: long enough for the attacker to act on many ticks
N_TICKS = round(DURATION / DT)
ROUNDS = 10  # attack rounds, each on a later tick
EVERY = 15  # ticks between rounds
MEGABYTE = 1 << 20
FLOOD = 200  # one-megabyte invalid messages per run
HUGE_TICK = 10**9


def _poisoned_items(k: int) -> list[tuple[int, int, float]]:
    """(envelope tick, item tick, item t): t off its tick, an item after its message, a
    message far ahead of every receiver's clock (with a consistent item)."""
    return [(k, k, 1e300), (k, HUGE_TICK, HUGE_TICK * DT), (HUGE_TICK, HUGE_TICK, HUGE_TICK * DT)]


def _sensor(k: int, item_tick: int, item_t: float) -> bytes:
    return encode_sensor(SensorMsg(k, k * DT, (Reading(item_tick, item_t, 1.0, 0.3, 0.1),),
                                   True))


def _command(k: int, item_tick: int, item_t: float, sent: bool) -> bytes:
    return encode_command(CommandMsg(k, k * DT, (Command(item_tick, item_t, 0.0, 2.0),),
                                     (0.0, 2.0) if sent else None))


def _stats(robot: int, links: dict) -> bytes:
    return msgpack.packb({"schema": 1, "robot": robot, "links": links, "last_error": ""})


def _junk(n: int) -> bytes:
    """A megabyte that is almost a message: a map whose `tick` is a 1 MB string."""
    return msgpack.packb({"schema": 1, "tick": "A" * (MEGABYTE - 40), "n": n})


@contextlib.contextmanager
def _run(config: Path, out: Path, *args: str) -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen(fleet_cmd("run", str(config), "--out", str(out), "--quiet",
                                      "--no-figures", "--duration", str(DURATION), *args),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        stop_processes([proc])


def _finish(proc: subprocess.Popen) -> None:
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr[-2000:]


class Attacker:
    """A plain Zenoh session with a publisher per attacked key, following the run's clock."""

    def __init__(self, session: zenoh.Session, keys: Keys, clock_key: str,
                 targets: list[str]) -> None:
        self.session = session
        self.ticks: queue.SimpleQueue = queue.SimpleQueue()
        # BLOCK: Zenoh's default for a put drops under congestion, and every message sent
        # must arrive for the counts to be exact.
        self.pubs = {key: session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK) for key in targets}
        self.sub = session.declare_subscriber(clock_key, self._on_clock)
        self.sent: dict[str, int] = dict.fromkeys(targets, 0)

    def _on_clock(self, sample: zenoh.Sample) -> None:
        self.ticks.put(decode_sensor(str(sample.key_expr), sample.payload.to_bytes()).tick)

    def wait_tick(self, at_least: int, timeout: float = 60.0) -> int:
        while True:
            tick = self.ticks.get(timeout=timeout)
            if tick >= at_least:
                return tick

    def put(self, key: str, payload: bytes) -> None:
        self.pubs[key].put(payload)
        self.sent[key] += 1

    def close(self) -> None:
        self.sub.undeclare()
        for pub in self.pubs.values():
            pub.undeclare()


def _attack(attacker: Attacker, poison: dict[str, Callable[[int, int, float], bytes]],
            stats_key: str, forged_stats: list[bytes], flood_keys: list[str]) -> int:
    """The flood, poisoned rounds on later and later ticks, forged stats; returns the tick
    the attack ended at."""
    tick = attacker.wait_tick(20)
    for n in range(FLOOD):
        attacker.put(flood_keys[n % len(flood_keys)], _junk(n))
    tick = attacker.wait_tick(tick + EVERY)
    for _ in range(ROUNDS):
        for key, make in poison.items():
            for envelope, item_tick, item_t in _poisoned_items(tick):
                attacker.put(key, make(envelope, item_tick, item_t))
        tick = attacker.wait_tick(tick + EVERY)
    for payload in forged_stats:
        attacker.put(stats_key, payload)
    # Everything sent had a second of the run to arrive in.
    assert tick < N_TICKS - 100, f"the run was nearly over (tick {tick}) when the attack ended"
    return tick


def _wait_run_id(out: Path) -> str:
    wait_until(lambda: (out / "run.json").exists(), 30, "run.json")
    wait_until(lambda: "run_id" in (out / "run.json").read_text(), 5, "run.json written")
    return json.loads((out / "run.json").read_text())["run_id"]


def _assert_same_errors(clean: Path, attacked: Path) -> None:
    ref, got = read_rows(clean / "errors.csv"), read_rows(attacked / "errors.csv")
    assert len(got) == len(ref) > 0
    for a, b in zip(ref, got, strict=True):
        assert (a["t"], a["follower"]) == (b["t"], b["follower"])
        for field in ("x_err", "y_err", "E"):
            assert abs(float(a[field]) - float(b[field])) <= 1e-9, (a, b)


def _assert_small(out: Path) -> None:
    logs = sum(p.stat().st_size for p in (out / "logs").iterdir())
    assert logs < MEGABYTE, f"logs hold {logs} bytes"
    assert (out / "summary.json").stat().st_size < MEGABYTE


FORGED_STATS = [
    _stats(1, {"cmd/1": {"sent": 0, "invalid": 777}}),  # the body names another robot
    _stats(2, {"cmd/1": {"sent": 0, "invalid": 777}}),  # another robot's link
    _stats(2, {"sensor/2": {"received": -5}}),  # a negative count
]


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("attacks") / "clean"
    with _run(PAPER, out) as proc:
        _finish(proc)
    return out


def test_poison_forged_stats_and_a_flood_leave_the_run_as_it_was(
        clean: Path, tmp_path: Path) -> None:
    out = tmp_path / "attacked"
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    with _run(PAPER, out, "--set", f"zenoh.world_endpoint={endpoint}") as proc:
        keys = Keys(_wait_run_id(out))
        conf = make_config(SessionOptions("peer", (endpoint,), ()))
        with zenoh.open(conf) as session:
            attacker = Attacker(session, keys, keys.sensor(3), [
                keys.sensor(2), keys.command(1), keys.command(2), keys.stats(2), keys.stats(9),
                keys.control()])
            try:
                wait_until(lambda: all(p.matching_status.matching
                                       for k, p in attacker.pubs.items()
                                       if k != keys.stats(9)), 30, "the run's subscribers")
                _attack(attacker, {
                    keys.sensor(2): _sensor,
                    # Robot 1's one publication: the world and robot 2 both hear it.
                    keys.command(1): lambda k, i, t: _command(k, i, t, False),
                    keys.command(2): lambda k, i, t: _command(k, i, t, True),
                }, keys.stats(2), FORGED_STATS,
                    [keys.sensor(2), keys.command(1), keys.command(2), keys.stats(2),
                     keys.control()])
                attacker.put(keys.stats(9), _stats(9, {}))  # no robot 9 in this run
                # A control `end` far off the run's clock: the robots refuse it.
                attacker.put(keys.control(), encode_control(ControlMsg("end", HUGE_TICK)))
            finally:
                attacker.close()
        _finish(proc)
    _assert_same_errors(clean, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["data_refused"] is True
    poisoned = 3 * ROUNDS
    per_key = FLOOD // 5
    links, ref_links = summary["links"], json.loads((clean / "summary.json").read_text())["links"]
    assert links["sensor/2"]["invalid"] == poisoned + per_key  # robot 2 counted them
    assert links["lead/1->2"]["invalid"] == poisoned + per_key  # robot 2 counted them...
    assert links["cmd/1"]["invalid"] == poisoned + per_key  # ...and the world
    assert links["cmd/2"]["invalid"] == poisoned + per_key  # the world counted them
    for robot in (1, 2, 3):  # each robot refused the junk and the far-off `end`
        assert links[f"control/{robot}"]["invalid"] == per_key + 1
    assert summary["refused"]["cmd/2"] == poisoned + per_key
    # Forged stats changed no counter: robot 1's links are the clean run's.
    assert {k: n for k, n in links["cmd/1"].items() if k != "invalid"} == {
        k: n for k, n in ref_links["cmd/1"].items() if k != "invalid"}
    assert links["sensor/2"]["received"] == ref_links["sensor/2"]["received"]
    assert summary["invalid_messages"]["stats"] == len(FORGED_STATS) + per_key + 1
    assert summary["invalid_messages"]["control_forged"] == 1  # counted, though refused
    _assert_small(out)


def test_a_forged_end_stops_a_non_secure_run_and_is_counted(tmp_path: Path) -> None:
    """What secure mode is for (docs/security.md): anyone may end a non-secure run."""
    out = tmp_path / "ended"
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    with _run(PAPER, out, "--set", f"zenoh.world_endpoint={endpoint}") as proc:
        keys = Keys(_wait_run_id(out))
        with zenoh.open(make_config(SessionOptions("peer", (endpoint,), ()))) as session:
            attacker = Attacker(session, keys, keys.sensor(3), [keys.control()])
            try:
                tick = attacker.wait_tick(50)
                attacker.put(keys.control(), encode_control(ControlMsg("end", tick)))
            finally:
                attacker.close()
        _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "robot_lost"
    assert summary["invalid_messages"]["control_forged"] == 1
    # Every robot took the forged `end` for the world's and left; the world ran on alone.
    assert all(f"robot {r} left" in summary["error"] for r in (1, 2, 3))
    assert "did not send" in summary["error"]


@pytest.fixture(scope="module")
def clean_secure(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("attacks") / "clean-secure"
    with _run(SECURE, out, "--router") as proc:
        _finish(proc)
    return out


def test_robot2s_own_credentials_cannot_poison_forge_or_flood(
        clean_secure: Path, tmp_path: Path) -> None:
    out = tmp_path / "attacked-secure"
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    with _run(SECURE, out, "--router", "--set", f"zenoh.world_endpoint={endpoint}") as proc:
        keys = Keys(_wait_run_id(out))
        conf = make_config(SessionOptions("client", (endpoint,), (),
                                          str(SECURITY / "robot2.json5")))
        with zenoh.open(conf) as session:
            # Robot 2 may hear its own sensor (the clock) and publish its own keys only.
            attacker = Attacker(session, keys, keys.sensor(2), [
                keys.command(2), keys.stats(2)])
            try:
                wait_until(lambda: all(p.matching_status.matching
                                       for p in attacker.pubs.values()), 30,
                           "the run's subscribers")
                _attack(attacker, {  # robot 2's one publication: the world and robot 3 hear it
                    keys.command(2): lambda k, i, t: _command(k, i, t, True),
                }, keys.stats(2), FORGED_STATS, [keys.command(2), keys.stats(2)])
            finally:
                attacker.close()
        _finish(proc)
    _assert_same_errors(clean_secure, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "completed" and summary["data_refused"] is True
    poisoned, flood = 3 * ROUNDS, [FLOOD // 2 + (1 if n < FLOOD % 2 else 0) for n in range(2)]
    links = summary["links"]
    ref_links = json.loads((clean_secure / "summary.json").read_text())["links"]
    assert links["lead/2->3"]["invalid"] == poisoned + flood[0]  # robot 3 counted them
    assert links["cmd/2"]["invalid"] == poisoned + flood[0]  # and the world
    assert links["cmd/1"] == ref_links["cmd/1"]  # robot 1's counters are robot 1's
    assert summary["invalid_messages"]["stats"] == len(FORGED_STATS) + flood[1]
    _assert_small(out)
