"""Membership and status of a live run: liveliness and the world's status queryable."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from fleet_helpers import (
    PAPER,
    children_of,
    kill_all,
    robot_pid,
    run_fleet,
    start_run,
    wait_for_ticks,
)

from fleet.node.session import SessionOptions
from fleet.status import query_status, run_info


def test_status_lists_the_live_processes_and_a_sigkilled_robot_is_gone_within_a_second(
        tmp_path: Path) -> None:
    out = tmp_path / "live"
    parent = start_run(PAPER, out, "--duration", "600")
    pids: list[int] = []
    try:
        wait_for_ticks(out, 5_000)
        info = run_info(out)
        options = SessionOptions("client", (info["endpoint"],))
        status = query_status(info["run_id"], options)
        assert status["alive"] == ["robot/1", "robot/2", "robot/3", "world"]
        world = status["world"]
        assert world["running"] and world["tick"] > 0
        assert world["robots"]["2"]["alive"] and world["robots"]["2"]["last_command_tick"] > 0
        assert world["robots"]["2"]["links"]["cmd/2"]["received"] > 0

        result = run_fleet("status", str(out))
        assert result.returncode == 0 and "alive robot/1, robot/2, robot/3, world" in \
            result.stdout

        pids = children_of(parent.pid)
        os.kill(robot_pid(pids, 2), signal.SIGKILL)
        killed = time.monotonic()
        while True:
            status = query_status(info["run_id"], options, timeout=0.5)
            if "robot/2" not in status["alive"]:
                break
            assert time.monotonic() - killed < 5.0, "robot 2 still listed as alive"
        assert time.monotonic() - killed < 1.0
        assert status["world"]["robots"]["2"]["alive"] is False
        assert status["world"]["robots"]["2"]["in_barrier"] is False
        parent.send_signal(signal.SIGINT)
        parent.wait(timeout=20)
    finally:
        kill_all([parent.pid, *pids])
    events = (out / "events.jsonl").read_text()
    assert '"kind": "robot_left", "target": "robot:2"' in events  # the leave, with its time


def test_status_of_a_run_that_is_not_there(tmp_path: Path) -> None:
    result = run_fleet("status", "--run-id", "nothing-here", "--connect",
                       "tcp/127.0.0.1:9", "--timeout", "0.2")
    assert result.returncode == 1
    assert "cannot reach run nothing-here at tcp/127.0.0.1:9" in result.stderr


def test_every_payload_says_its_encoding(tmp_path: Path) -> None:
    """A client the project did not write (a plain zenoh-python subscriber) is told what each
    payload is: msgpack for the data, JSON for the status reply (docs/contract.md)."""
    import zenoh

    from fleet.node.session import make_config

    out = tmp_path / "live"
    parent = start_run(PAPER, out, "--duration", "600")
    try:
        wait_for_ticks(out, 500)
        info = run_info(out)
        options = SessionOptions("client", (info["endpoint"],))
        seen: dict[str, set[str]] = {}
        with zenoh.open(make_config(options)) as session:
            def on_sample(sample: zenoh.Sample) -> None:
                kind = str(sample.key_expr).split("/", 2)[2].rsplit("/", 1)[0]
                seen.setdefault(kind, set()).add(str(sample.encoding))
            subscriber = session.declare_subscriber(f"fleet/{info['run_id']}/**", on_sample)
            deadline = time.monotonic() + 20.0
            while not {"world/sensor", "robot/2", "world"} <= seen.keys():
                assert time.monotonic() < deadline, sorted(seen)
                time.sleep(0.05)
            replies = list(session.get(f"fleet/{info['run_id']}/world/status", timeout=5.0))
            subscriber.undeclare()
        assert seen["world/sensor"] == {"application/msgpack"}
        assert seen["robot/2"] == {"application/msgpack"}  # robot/2/cmd
        assert seen["world"] == {"application/msgpack"}  # world/truth
        assert replies and str(replies[0].ok.encoding) == "application/json"
        parent.send_signal(signal.SIGINT)
        parent.wait(timeout=20)
    finally:
        kill_all([parent.pid, *children_of(parent.pid)])
