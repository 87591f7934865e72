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
from collections.abc import Callable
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


class Column:
    """The fake robots answering as a column's robots do: each robot its readings in tick
    order, a follower a tick only once its leader has answered that tick (its lead is out),
    whether the world opens a tick for every robot at once (a barrier) or for each robot
    once its leader has answered it (pipelined, `fleet.world.skew`)."""

    def __init__(self, robots: FakeRobots, keys: Keys) -> None:
        self.robots, self.keys = robots, keys
        self.answered = {robot: -1 for robot in range(1, N_ROBOTS + 1)}
        self.waiting: dict[int, SensorMsg] = {}
        self.seen: dict[int, list[int]] = {robot: [] for robot in self.answered}
        self.arrived: dict[tuple[int, int], float] = {}  # (robot, tick): monotonic time
        self.silent: set[tuple[int, int]] = set()  # (robot, tick) never answered
        self.before_answer: Callable[[int, int], None] = lambda robot, tick: None

    def receive(self, timeout: float = 10.0) -> tuple[int, SensorMsg]:
        """The next reading: a valid envelope of the tick after the one its robot answered."""
        robot, payload, at = self.robots.next_reading(timeout=timeout)
        msg = decode_sensor(self.keys.sensor(robot), payload)
        assert msg.tick == self.answered[robot] + 1 and robot not in self.waiting, \
            (robot, msg.tick, self.answered)
        assert msg.t == pytest.approx(msg.tick * DT)
        if robot == 1:
            assert msg.readings == () and not msg.lead_expected
        else:
            assert msg.lead_expected and len(msg.readings) == 1
            assert msg.readings[0].l >= 0
        self.seen[robot].append(msg.tick)
        self.arrived[robot, msg.tick] = at
        self.waiting[robot] = msg
        return robot, msg

    def answer_ready(self, skip: frozenset[int] = frozenset()) -> None:
        """Answer, down the column, every reading whose leader has answered its tick."""
        for robot in sorted(self.answered):
            msg = self.waiting.get(robot)
            if msg is None or robot in skip or (
                    robot > 1 and self.answered[robot - 1] < msg.tick):
                continue
            self.before_answer(robot, msg.tick)
            if (robot, msg.tick) not in self.silent:
                self.robots.answer(robot, msg.tick)
            self.answered[robot] = msg.tick
            del self.waiting[robot]

    def run(self, ticks: int, timeout: float = 90.0) -> None:
        """Until every robot has answered tick `ticks - 1`."""
        deadline = time.monotonic() + timeout
        while min(self.answered.values()) < ticks - 1:
            assert time.monotonic() < deadline, self.answered
            self.receive(timeout=20.0)
            self.answer_ready()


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
        robots, *_, keys, _ = world
        robots.join(1, 2)
        with pytest.raises(queue.Empty):
            robots.next_reading(timeout=0.5)
        robots.join(3)
        column = Column(robots, keys)
        column.run(1)
        assert {robot: ticks[0] for robot, ticks in column.seen.items()} == {1: 0, 2: 0, 3: 0}

    def test_one_valid_envelope_per_robot_per_tick_and_lockstep(self, world) -> None:
        robots, process, out, keys, _ = world
        robots.join(1, 2, 3)
        column = Column(robots, keys)

        def hold(robot: int, tick: int) -> None:
            """Lockstep: while robot 3 holds its answer to tick 5 back, no later tick opens
            for it, and the column ahead runs at most a tick per robot further: its
            leader's tick 6 (a pipelined world opens it) and the head's 7."""
            if (robot, tick) != (3, 5):
                return
            deadline = time.monotonic() + 0.6
            while (left := deadline - time.monotonic()) > 0:
                try:
                    early, msg = column.receive(timeout=left)
                except queue.Empty:
                    break
                assert early != 3 and msg.tick <= {1: 7, 2: 6}[early], (early, msg.tick)
                column.answer_ready(skip=frozenset({3}))

        column.before_answer = hold
        column.run(self.ticks)
        assert all(ticks == list(range(self.ticks)) for ticks in column.seen.values())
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
        column = Column(robots, keys)
        column.silent.add((3, 8))
        column.run(self.ticks)
        waited = column.arrived[3, 9] - column.arrived[3, 8]
        assert TICK_TIMEOUT_S - 0.2 <= waited < TICK_TIMEOUT_S + 1.5, waited
        summary = self._end_and_summary(robots, process, out, keys, session)
        assert summary["ticks_completed"] == self.ticks
        assert summary["world"]["tick_timeouts"] == {"3": 1}

    def test_a_malformed_command_is_counted_and_dropped(self, world) -> None:
        robots, process, out, keys, session = world
        robots.join(1, 2, 3)
        column = Column(robots, keys)

        def before_answer(robot: int, tick: int) -> None:
            if (robot, tick) == (2, 3):
                robots.answer(2, tick, b"\xc1 not msgpack")
                robots.answer(2, tick, msgpack.packb({"schema": 1, "tick": tick, "t": 0.0,
                                                      "commands": [[tick, 0.0, "fast", 0]]}))
            if (robot, tick) == (1, 10):
                status = [json.loads(r.ok.payload.to_bytes())
                          for r in session.get(keys.status(), timeout=2.0) if r.ok]
                assert status and status[0]["robots"]["2"]["links"]["cmd/2"]["invalid"] == 2

        column.before_answer = before_answer
        column.run(self.ticks)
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
