"""The world contract suite: one set of tests that any world implementation runs against.

A world is anything that honours docs/contract.md. Subclass `WorldContract`, implement
`start_world` to start your world as a process on a given endpoint and run id, and the tests
check it from the robots' side with fake robots made of plain Zenoh sessions (the way
python-can runs one back-to-back test case against every bus backend).
"""

from __future__ import annotations

import json
import queue
import subprocess
import time
from pathlib import Path

import msgpack
import pytest
import yaml
import zenoh

from fleet.node.session import SessionOptions, free_loopback_port, make_config
from fleet.wire.contract import (
    Command,
    CommandMsg,
    SensorMsg,
    decode_control,
    decode_sensor,
    encode_command,
    encode_stats,
)
from fleet.wire.keys import Keys

ROOT = Path(__file__).resolve().parent.parent
N_ROBOTS = 3
DT = 0.01
TICK_TIMEOUT_S = 2.0  # the suite's scenario: long enough for a loaded machine's answers


class FakeRobots:
    """Robots 1..3 in one Zenoh session: they answer every reading with (0.1, 0.0)."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.session = session
        self.keys = keys
        self.readings: queue.SimpleQueue = queue.SimpleQueue()
        self.controls: queue.SimpleQueue = queue.SimpleQueue()
        self.declared: list = []
        self.tokens: dict[int, zenoh.LivelinessToken] = {}
        self.publishers: dict[int, zenoh.Publisher] = {}
        for robot in range(1, N_ROBOTS + 1):
            self.declared.append(session.declare_subscriber(
                keys.sensor(robot), lambda s, r=robot: self.readings.put(
                    (r, s.payload.to_bytes(), time.monotonic()))))
            pub = session.declare_publisher(keys.command(robot))
            self.publishers[robot] = pub
            self.declared.append(pub)
        self.declared.append(session.declare_subscriber(
            keys.control(), lambda s: self.controls.put(s.payload.to_bytes())))

    def wait_for_the_world(self, timeout: float = 30.0) -> None:
        """As a robot does: until the world subscribes to the commands and its liveliness
        token is there (declared after every subscription)."""
        deadline = time.monotonic() + timeout
        while not all(p.matching_status.matching for p in self.publishers.values()):
            if time.monotonic() > deadline:
                raise AssertionError("the world never subscribed to the robots' commands")
            time.sleep(0.02)
        while not [r for r in self.session.liveliness().get(self.keys.alive_world(),
                                                             timeout=0.5) if r.ok]:
            if time.monotonic() > deadline:
                raise AssertionError("the world never declared its liveliness token")

    def join(self, *robots: int) -> None:
        for robot in robots:
            self.tokens[robot] = self.session.liveliness().declare_token(
                self.keys.alive_robot(robot))

    def answer(self, robot: int, tick: int, payload: bytes | None = None) -> None:
        t = tick * DT
        self.publishers[robot].put(payload if payload is not None else encode_command(
            CommandMsg(tick, t, (Command(tick, t, 0.1, 0.0),), (0.1, 0.0))))

    def next_reading(self, timeout: float = 10.0) -> tuple[int, bytes, float]:
        return self.readings.get(timeout=timeout)

    def close(self) -> None:
        for token in self.tokens.values():
            token.undeclare()
        for entity in self.declared:
            entity.undeclare()


class WorldContract:
    """Subclass and implement `start_world`; every test_* here then runs against it."""

    #: ticks in the short runs of this suite
    ticks = 40

    def start_world(self, config: Path, run_id: str, endpoint: str, out_dir: Path
                    ) -> subprocess.Popen:
        raise NotImplementedError

    # --- fixtures ------------------------------------------------------------------------

    @pytest.fixture
    def world(self, tmp_path: Path):
        raw = yaml.safe_load((ROOT / "configs" / "paper.yaml").read_text())
        raw["duration"] = self.ticks * DT
        raw["tick_timeout"] = TICK_TIMEOUT_S
        config = tmp_path / "scenario.yaml"
        config.write_text(yaml.safe_dump(raw))
        port = free_loopback_port()
        run_id = f"contract{port}"
        endpoint = f"tcp/127.0.0.1:{port}"
        out = tmp_path / "run"
        process = self.start_world(config, run_id, endpoint, out)
        options = SessionOptions("peer", (endpoint,))
        session = None
        try:
            deadline = time.monotonic() + 30
            while session is None:
                try:
                    session = zenoh.open(make_config(options))
                except zenoh.ZError:
                    if time.monotonic() > deadline or process.poll() is not None:
                        raise
                    time.sleep(0.1)  # the world is still starting: nothing to wait on yet
            robots = FakeRobots(session, Keys(run_id))
            robots.wait_for_the_world()
            yield robots, process, out, Keys(run_id), session
            robots.close()
        finally:
            if session is not None:
                session.close()
            if process.poll() is None:
                process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()

    # --- the contract --------------------------------------------------------------------

    def test_the_world_announces_itself_by_liveliness(self, world) -> None:
        robots, _, _, keys, session = world
        replies = list(session.liveliness().get(keys.alive_world(), timeout=2.0))
        assert [str(r.ok.key_expr) for r in replies if r.ok] == [keys.alive_world()]

    def test_no_tick_before_every_robot_is_alive(self, world) -> None:
        robots, *_ = world
        robots.join(1, 2)
        with pytest.raises(queue.Empty):
            robots.next_reading(timeout=0.5)
        robots.join(3)
        first = {robots.next_reading()[0] for _ in range(N_ROBOTS)}
        assert first == {1, 2, 3}

    def test_one_valid_envelope_per_robot_per_tick_and_lockstep(self, world) -> None:
        robots, process, out, keys, _ = world
        robots.join(1, 2, 3)
        seen: dict[int, list[int]] = {1: [], 2: [], 3: []}
        early: dict[int, SensorMsg] = {}  # the head's next tick, opened before the others'
        for tick in range(self.ticks):
            got: dict[int, SensorMsg] = early
            early = {}
            while len(got) < N_ROBOTS:
                robot, payload, _ = robots.next_reading()
                got[robot] = decode_sensor(keys.sensor(robot), payload)
            assert {m.tick for m in got.values()} == {tick}
            assert all(m.t == pytest.approx(tick * DT) for m in got.values())
            assert got[1].readings == () and not got[1].lead_expected
            for follower in (2, 3):
                assert got[follower].lead_expected
                assert len(got[follower].readings) == 1
                assert got[follower].readings[0].l >= 0
            for robot in (1, 2):
                robots.answer(robot, tick)
            if tick == 5:
                # Lockstep: without robot 3's answer, tick 6 opens for no follower. It may
                # open for the head, which answered tick 5: its message carries no reading.
                deadline = time.monotonic() + 0.6
                while (left := deadline - time.monotonic()) > 0:
                    try:
                        robot, payload, _ = robots.next_reading(timeout=left)
                    except queue.Empty:
                        break
                    msg = decode_sensor(keys.sensor(robot), payload)
                    assert (robot, msg.tick, msg.readings) == (1, 6, ()) and not early
                    early[robot] = msg
            robots.answer(3, tick)
            for robot, msg in got.items():
                seen[robot].append(msg.tick)
        assert all(ticks == list(range(self.ticks)) for ticks in seen.values())
        control = decode_control(keys.control(), robots.controls.get(timeout=10))
        assert control.kind == "end"

    @staticmethod
    def _end_and_summary(robots, process, out, keys, session) -> dict:
        """After the world's `end`: every robot reports, the world exits 0 with a completed
        summary, which is returned."""
        robots.controls.get(timeout=10)
        for robot in (1, 2, 3):
            session.put(keys.stats(robot), encode_stats(robot, {}, ""))
        assert process.wait(timeout=30) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["outcome"] == "completed"
        return summary

    def test_a_silent_robot_holds_its_tick_for_the_timeout_then_the_run_goes_on(
            self, world) -> None:
        """Ticks that end at once (in the callback that completes them, issue 14) do not
        stretch the timeout of the one that does not: it counts from that tick's readings."""
        robots, process, out, keys, session = world
        robots.join(1, 2, 3)
        silent_tick, opened = 8, 0.0
        for tick in range(self.ticks):
            arrived = [robots.next_reading(timeout=20.0) for _ in range(N_ROBOTS)]
            if tick == silent_tick + 1:
                waited = max(at for *_, at in arrived) - opened
                assert TICK_TIMEOUT_S - 0.2 <= waited < TICK_TIMEOUT_S + 1.5, waited
            opened = max(at for *_, at in arrived)
            for robot in (1, 2, 3):
                if not (robot == 3 and tick == silent_tick):
                    robots.answer(robot, tick)
        summary = self._end_and_summary(robots, process, out, keys, session)
        assert summary["ticks_completed"] == self.ticks
        assert summary["world"]["tick_timeouts"] == {"3": 1}

    def test_a_malformed_command_is_counted_and_dropped(self, world) -> None:
        robots, process, out, keys, session = world
        robots.join(1, 2, 3)
        for tick in range(self.ticks):
            for _ in range(N_ROBOTS):
                robots.next_reading()
            if tick == 3:
                robots.answer(2, tick, b"\xc1 not msgpack")
                robots.answer(2, tick, msgpack.packb({"schema": 1, "tick": tick, "t": 0.0,
                                                      "commands": [[tick, 0.0, "fast", 0]]}))
            for robot in (1, 2, 3):
                robots.answer(robot, tick)
            if tick == 10:
                status = [json.loads(r.ok.payload.to_bytes())
                          for r in session.get(keys.status(), timeout=2.0) if r.ok]
                assert status and status[0]["robots"]["2"]["links"]["cmd/2"]["invalid"] == 2
        summary = self._end_and_summary(robots, process, out, keys, session)
        assert summary["links"]["cmd/2"]["invalid"] == 2
        assert summary["ticks_completed"] == self.ticks


class SimWorldContract(WorldContract):
    """The simulator: `fleet world`."""

    def start_world(self, config: Path, run_id: str, endpoint: str, out_dir: Path
                    ) -> subprocess.Popen:
        return subprocess.Popen(
            [*_fleet(), "world", str(config), "--run-id", run_id, "--out", str(out_dir),
             "--listen", endpoint], cwd=ROOT, stdout=subprocess.DEVNULL,
            stderr=open(out_dir.parent / "world.log", "wb"))


class GatewayWorldContract(WorldContract):
    """The hardware gateway with a scripted reading source: `fleet gateway`."""

    def start_world(self, config: Path, run_id: str, endpoint: str, out_dir: Path
                    ) -> subprocess.Popen:
        readings = out_dir.parent / "readings.csv"
        readings.write_text("t,robot,l,psi,beta\n0,2,1.5,0.2,0.1\n0,3,1.2,-0.1,0.0\n"
                            "0.2,2,1.3,0.1,0.05\n")
        return subprocess.Popen(
            [*_fleet(), "gateway", str(config), "--run-id", run_id, "--out", str(out_dir),
             "--listen", endpoint, "--readings", str(readings)], cwd=ROOT,
            stdout=subprocess.DEVNULL, stderr=open(out_dir.parent / "world.log", "wb"))


def _fleet() -> list[str]:
    import sys

    return [sys.executable, "-m", "fleet"]


__all__ = ["GatewayWorldContract", "SimWorldContract", "WorldContract"]
