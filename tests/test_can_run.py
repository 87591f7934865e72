"""Wheel commands as CAN frames, end to end: real processes, real python-can buses."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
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
    AXIS_STATE_CLOSED_LOOP_CONTROL,
    AXIS_STATE_IDLE,
    CMD_GET_ENCODER_ESTIMATES,
    CMD_HEARTBEAT,
    CMD_SET_INPUT_VEL,
    decode_frame,
    encode_heartbeat,
    read_can_log,
    split_id,
)
from fleet.wire.keys import Keys
from fleet.wire.wheels import body_velocity, rev_s_to_rad_s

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
    # The answer to the start-up at t = 0, one every 100 ms, the answer to the IDLE request.
    times = np.array([f.timestamp for f in beats])
    assert len(beats) == 302 and np.allclose(np.diff(times[:-1]), 0.1) and times[-1] == 30.0
    assert all(decode_frame(f).signals["Axis_Error"] == 0 for f in beats)
    states = [decode_frame(f).signals["Axis_State"] for f in beats]
    assert states[:-1] == [AXIS_STATE_CLOSED_LOOP_CONTROL] * 301
    assert states[-1] == AXIS_STATE_IDLE  # a clean exit leaves the axes disarmed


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
            # The robots start once the bridge hears: their start-up frames go first.
            _wait_for_token(f"tcp/127.0.0.1:{port}", Keys(run_id).alive_bridge(1))
            for k in (1, 2, 3):
                procs.append(subprocess.Popen(fleet_cmd(
                    "robot", *common, "--id", str(k), "--connect", f"tcp/127.0.0.1:{port}"),
                    cwd=ROOT, stderr=logs[f"r{k}"]))
            got: list[can.Message] = []
            deadline = time.monotonic() + 30
            while len(got) < 26 and time.monotonic() < deadline:
                frame = bus.recv(timeout=0.5)
                if frame is not None and split_id(frame.arbitration_id)[0] in (0, 1):
                    got.append(frame)
            assert len(got) >= 26, "no Set_Input_Vel frames of robot 1 on the bus"
            names = [decode_frame(f).name for f in got]
            # What a real ODrive needs first, then the set-points.
            assert names[:6] == ["Clear_Errors", "Set_Controller_Mode", "Set_Axis_State"] * 2
            assert set(names[6:]) == {"Set_Input_Vel"}
            # A driver on the bus reports an error: the robot must hear of it.
            bus.send(encode_heartbeat(0, axis_error=0x1, axis_state=1))
            robot_log = tmp_path / "r1.log"
            wait_until(lambda: b"axis 0 reports IDLE with INITIALIZING" in
                       robot_log.read_bytes(), 20, "robot 1 to log the heartbeat from the bus")
        for proc in procs[1:]:
            proc.wait(timeout=60)
    finally:
        stop_processes(procs)
        for f in logs.values():
            f.close()
    assert procs[1].returncode == 0


def test_every_frame_decodes_with_the_runs_dbc_through_the_cantools_cli(can_run: Path) -> None:
    log = can_run / "can.log"
    n_frames = len(log.read_text().splitlines())
    with open(log) as stdin:
        result = subprocess.run([sys.executable, "-m", "cantools", "decode",
                                 str(can_run / "can.dbc")], stdin=stdin, capture_output=True,
                                text=True, timeout=300, cwd=can_run)
    assert result.returncode == 0, result.stderr
    heads = [line for line in result.stdout.splitlines() if " :: " in line or
             line.endswith(" ::")]
    assert len(heads) == n_frames > 6 * 3000
    unknown = [line for line in heads if not line.endswith(" ::")]
    assert unknown == []  # no "Unknown frame id": every id is in can.dbc, no mask
    names = set(re.findall(r"^(Axis\d+_\w+)\($", result.stdout, re.MULTILINE))
    assert {f"Axis{n}_Set_Input_Vel" for n in range(6)} <= names
    assert {"Axis3_Heartbeat", "Axis3_Clear_Errors", "Axis3_Set_Controller_Mode"} <= names
    assert "Axis_State: CLOSED_LOOP_CONTROL" in result.stdout  # the value tables came along


def test_frames_carry_their_direction_and_time_never_goes_back(can_run: Path) -> None:
    frames = read_can_log(can_run / "can.log")
    times = [f.timestamp for f in frames]
    assert all(b >= a for a, b in zip(times, times[1:]))
    from_drivers = {CMD_HEARTBEAT, CMD_GET_ENCODER_ESTIMATES}
    for frame in frames:
        node, cmd = split_id(frame.arbitration_id)
        assert frame.is_rx == (cmd in from_drivers), frame  # R: a driver sent it, T: the robot
        assert frame.channel == f"robot{1 + node // 2}"


def test_each_robot_arms_its_axes_before_its_first_set_point(can_run: Path) -> None:
    frames = read_can_log(can_run / "can.log")
    for robot, nodes in NODES.items():
        mine = [decode_frame(f) for f in frames if f.channel == f"robot{robot}"]
        names = [d.name for d in mine]
        first = names.index("Set_Input_Vel")
        assert names[:6] == ["Clear_Errors", "Set_Controller_Mode", "Set_Axis_State"] * 2
        arm = [d for d in mine[:6] if d.name == "Set_Axis_State"]
        assert [(d.node_id, d.signals["Axis_Requested_State"]) for d in arm] == [
            (nodes[0], AXIS_STATE_CLOSED_LOOP_CONTROL), (nodes[1], AXIS_STATE_CLOSED_LOOP_CONTROL)]
        answers = [d for d in mine[6:first] if d.name == "Heartbeat"]
        assert {d.node_id for d in answers} == set(nodes)
        assert all(d.signals["Axis_State"] == AXIS_STATE_CLOSED_LOOP_CONTROL for d in answers)
        idle = [d for d in mine if d.name == "Set_Axis_State"][-2:]
        assert [d.signals["Axis_Requested_State"] for d in idle] == [AXIS_STATE_IDLE] * 2


def test_a_blf_log_keeps_the_direction_and_decodes_with_the_runs_dbc(tmp_path: Path) -> None:
    out = tmp_path / "blf"
    result = run_fleet("run", str(PAPER_CAN), "--out", str(out), "--quiet", "--no-figures",
                       "--duration", "2", "--set", "can.log=blf")
    assert result.returncode == 0, result.stderr
    frames = read_can_log(out / "can.blf")
    db = cantools.database.load_file(out / "can.dbc")
    times = [f.timestamp for f in frames]
    assert len(frames) > 6 * 200 and all(b >= a for a, b in zip(times, times[1:]))
    for frame in frames:
        message = db.get_message_by_frame_id(frame.arbitration_id)  # KeyError = not in DBC
        message.decode(frame.data)
        assert frame.is_rx == message.name.endswith(("_Heartbeat", "_Get_Encoder_Estimates"))


def _wait_for_token(endpoint: str, key: str, timeout: float = 30.0) -> None:
    """Bounded: until a liveliness token is seen through the world's endpoint."""
    import zenoh

    from fleet.node.session import SessionOptions, make_config

    deadline = time.monotonic() + timeout
    session = None
    while session is None:
        try:
            session = zenoh.open(make_config(SessionOptions("peer", (endpoint,))))
        except zenoh.ZError:
            assert time.monotonic() < deadline, f"nothing listens on {endpoint}"
            time.sleep(0.1)  # the world is still starting: nothing to wait on yet
    with session:
        while not [r for r in session.liveliness().get(key, timeout=0.5) if r.ok]:
            assert time.monotonic() < deadline, f"no token {key}"
