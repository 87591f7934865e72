"""Wheel commands as CAN frames, end to end: real processes, real python-can buses."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import can
import numpy as np
import pytest
from fleet_helpers import (
    ROOT,
    children_of,
    fleet_cmd,
    is_running,
    kill_all,
    read_rows,
    robot_pid,
    run_fleet,
    start_run,
    stop_processes,
    wait_for_ticks,
    wait_until,
)

from fleet.node.session import free_loopback_port
from fleet.wire.can_codec import (
    CMD_HEARTBEAT,
    CMD_SET_INPUT_VEL,
    body_velocity,
    decode_frame,
    encode_heartbeat,
    read_can_log,
    rev_s_to_rad_s,
    split_id,
)

PAPER_CAN = ROOT / "configs" / "paper_can.yaml"
R, L = 0.1, 0.5  # wheel radius and track of configs/paper_can.yaml
NODES = {1: (0, 1), 2: (2, 3), 3: (4, 5)}
FLOAT32_EPS = float(np.finfo(np.float32).eps)


@pytest.fixture(scope="module")
def can_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("paper_can")
    result = run_fleet("run", str(PAPER_CAN), "--out", str(out), "--quiet", "--no-figures")
    assert result.returncode == 0, result.stderr
    return out


def test_paper_with_can_converges_like_the_plain_run(can_run: Path) -> None:
    summary = json.loads((can_run / "summary.json").read_text())
    for pair in summary["pairs"].values():
        assert pair["final_E"] < 1e-3
        assert pair["max_ellipse"] <= 1.0
    wheels = summary["world"]["wheels"]
    assert set(wheels) == {"1", "2", "3"}
    for report in wheels.values():
        assert 0.0 < report["max_wheel_speed_over_V"] < 1.0  # no wheel ever reaches V
        assert report["saturations"] == 0 and report["rejected"] == {}
        assert report["accepted"] == 2 * 3000


def test_the_can_log_decodes_to_the_commands_the_robots_sent(can_run: Path) -> None:
    frames = read_can_log(can_run / "can.log")
    wheel = {}  # (t, node) -> rev/s
    for frame in frames:
        decoded = decode_frame(frame)
        if decoded.cmd_id == CMD_SET_INPUT_VEL:
            wheel[(round(frame.timestamp, 6), decoded.node_id)] = decoded.signals["Input_Vel"]
    sent = read_rows(can_run / "commands.csv")
    assert len(sent) == 3 * 3000
    assert len(wheel) == 2 * len(sent)
    for row in sent:
        t, robot = round(float(row["t"]), 6), int(row["robot"])
        left, right = NODES[robot]
        v, w = body_velocity(rev_s_to_rad_s(wheel[(t, left)]), rev_s_to_rad_s(wheel[(t, right)]),
                             R, L)
        # float32 on the wire: each wheel speed carries a relative error of eps/2.
        v_sent, w_sent = float(row["v"]), float(row["w"])
        tol = 4 * FLOAT32_EPS * (abs(v_sent) + abs(w_sent) * L / 2 + 1e-6)
        assert abs(v - v_sent) <= tol and abs(w - w_sent) * L / 2 <= tol, (row, v, w)


def test_heartbeats_come_back_every_100_ms(can_run: Path) -> None:
    beats = [f for f in read_can_log(can_run / "can.log")
             if split_id(f.arbitration_id)[1] == CMD_HEARTBEAT
             and split_id(f.arbitration_id)[0] == 2]
    times = np.array([f.timestamp for f in beats])
    assert len(beats) == 300 and np.allclose(np.diff(times), 0.1)
    assert all(decode_frame(f).signals["Axis_Error"] == 0 for f in beats)


def test_a_killed_robots_wheels_stop_within_the_watchdog_timeout(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    parent = start_run(PAPER_CAN, out, "--duration", "40")
    pids: list[int] = []
    try:
        wait_for_ticks(out, 30_000)
        pids = children_of(parent.pid)
        os.kill(robot_pid(pids, 2), signal.SIGKILL)
        parent.wait(timeout=120)
    finally:
        kill_all([parent.pid, *pids])
    assert parent.returncode == 1  # a robot died
    last_sent = max(float(r["t"]) for r in read_rows(out / "commands.csv") if r["robot"] == "2")
    rows = [r for r in read_rows(out / "states.csv") if r["robot"] == "2"]
    moving = [float(r["t"]) for r in rows if float(r["v"]) != 0.0 or float(r["w"]) != 0.0]
    # The wheels keep the last set-point until the watchdog (0.2 s) trips, then stop.
    assert last_sent < max(moving) <= last_sent + 0.2 + 1e-9
    assert float(rows[-1]["t"]) > last_sent + 1.0  # the run went on with robot 2 stopped
    beats = [decode_frame(f) for f in read_can_log(out / "can.log")
             if split_id(f.arbitration_id) == (2, CMD_HEARTBEAT)]
    assert beats[-1].signals["Axis_Error"] != 0  # the heartbeat shows the watchdog error
    assert not any(is_running(p) for p in pids)


def test_the_bridge_carries_frames_both_ways(tmp_path: Path) -> None:
    port, bus_port = free_loopback_port(), free_loopback_port()
    run_id = f"bridge{bus_port}"
    group = "239.74.163.2"
    common = [str(PAPER_CAN), "--run-id", run_id, "--clock", "realtime", "--duration", "6"]
    logs = {name: open(tmp_path / f"{name}.log", "wb") for name in ("world", "r1", "r2", "r3",
                                                                   "bridge")}
    procs = []
    try:
        with can.Bus(interface="udp_multicast", channel=group, port=bus_port) as bus:
            procs.append(subprocess.Popen(fleet_cmd(
                "can-bridge", *common, "--id", "1", "--interface", "udp_multicast",
                "--channel", group, "--bus-option", f"port={bus_port}",
                "--connect", f"tcp/127.0.0.1:{port}"), cwd=ROOT, stderr=logs["bridge"]))
            procs.append(subprocess.Popen(fleet_cmd(
                "world", *common, "--out", str(tmp_path / "run"), "--listen",
                f"tcp/127.0.0.1:{port}"), cwd=ROOT, stderr=logs["world"]))
            for k in (1, 2, 3):
                procs.append(subprocess.Popen(fleet_cmd(
                    "robot", *common, "--id", str(k), "--connect", f"tcp/127.0.0.1:{port}"),
                    cwd=ROOT, stderr=logs[f"r{k}"]))
            got: list[can.Message] = []
            deadline = time.monotonic() + 30
            while len(got) < 20 and time.monotonic() < deadline:
                frame = bus.recv(timeout=0.5)
                if frame is not None and split_id(frame.arbitration_id)[0] in (0, 1):
                    got.append(frame)
            assert len(got) >= 20, "no Set_Input_Vel frames of robot 1 on the bus"
            assert all(decode_frame(f).cmd_id == CMD_SET_INPUT_VEL for f in got)
            # A driver on the bus reports an error: the robot must hear of it.
            bus.send(encode_heartbeat(0, axis_error=0x1, axis_state=1))
            robot_log = tmp_path / "r1.log"
            wait_until(lambda: b"axis 0 heartbeat: axis_error 0x1" in robot_log.read_bytes(),
                       20, "robot 1 to log the heartbeat from the bus")
        for proc in procs[1:]:
            proc.wait(timeout=60)
    finally:
        stop_processes(procs)
        for f in logs.values():
            f.close()
    assert procs[1].returncode == 0
