"""The hardware-gateway world drives unchanged robot processes; their frames reach the bus."""

from __future__ import annotations

import subprocess
import threading
from pathlib import Path

import can
from fleet_helpers import ROOT, fleet_cmd, read_rows, wait_until

from fleet.node.session import SessionOptions, free_loopback_port
from fleet.scenario.config import load_config
from fleet.wire.can_codec import (
    CMD_SET_AXIS_STATE,
    CMD_SET_INPUT_VEL,
    decode_frame,
    encode_heartbeat,
)
from fleet.world import shell as world_node
from fleet.world.gateway import GatewayWorld, ScriptedReadings

PAPER_CAN = ROOT / "configs" / "paper_can.yaml"


def test_gateway_world_drives_unchanged_robots_and_forwards_their_frames(
        tmp_path: Path) -> None:
    port = free_loopback_port()
    run_id, endpoint = f"gateway{port}", f"tcp/127.0.0.1:{port}"
    config = load_config(PAPER_CAN, {"duration": 2.0})
    readings = tmp_path / "readings.csv"
    readings.write_text("t,robot,l,psi,beta\n0,2,1.5,0.3,0.1\n0,3,1.2,-0.2,0.0\n")
    channel = f"gateway-test-{port}"
    world_bus = can.Bus(interface="virtual", channel=channel)
    test_bus = can.Bus(interface="virtual", channel=channel)
    backend = GatewayWorld(config, ScriptedReadings(readings), world_bus)
    summary: dict = {}
    world = threading.Thread(target=lambda: summary.update(world_node.main(
        config, run_id=run_id, out_dir=tmp_path / "run", options=SessionOptions(
            "peer", (), (endpoint,)), backend=backend, handle_signals=False)), daemon=True)
    world.start()
    logs = [open(tmp_path / f"robot-{k}.log", "wb") for k in (1, 2, 3)]
    robots = [subprocess.Popen(fleet_cmd("robot", str(PAPER_CAN), "--id", str(k), "--run-id",
                                         run_id, "--connect", endpoint, "--duration", "2"),
                               cwd=ROOT, stderr=logs[k - 1]) for k in (1, 2, 3)]
    try:
        frames = []
        armed = set()
        while len(frames) < 60:
            frame = test_bus.recv(timeout=30)
            assert frame is not None, "no frame from the robots on the bus"
            request = decode_frame(frame)
            if request.cmd_id == CMD_SET_AXIS_STATE:
                # The test is the ODrives: an axis answers a state request in its heartbeat.
                state = int(request.signals["Axis_Requested_State"])
                test_bus.send(encode_heartbeat(request.node_id, axis_error=0, axis_state=state))
                armed.add(request.node_id)
            if request.cmd_id != CMD_SET_INPUT_VEL:
                continue
            assert request.node_id in armed  # no set-point before its axis is armed
            frames.append(frame)
            if len(frames) == 10:
                # A driver on the bus reports an error to robot 2 (its left axis is node 2).
                test_bus.send(encode_heartbeat(2, axis_error=0x1, axis_state=1))
        decoded = [decode_frame(f) for f in frames]
        assert {d.cmd_id for d in decoded} == {CMD_SET_INPUT_VEL}
        assert {d.node_id for d in decoded} == {0, 1, 2, 3, 4, 5}
        for robot in robots:
            assert robot.wait(timeout=60) == 0
        world.join(timeout=30)
    finally:
        for robot in robots:
            if robot.poll() is None:
                robot.kill()
        for f in logs:
            f.close()
        world_bus.shutdown()
        test_bus.shutdown()
    assert summary["outcome"] == "completed"
    assert summary["ticks_completed"] == 200
    assert summary["links"]["can/2"]["received"] == 400  # 2 frames a tick reached the world
    log2 = (tmp_path / "robot-2.log").read_text()
    wait_until(lambda: "axis 2 heartbeat: axis_error 0x1" in log2, 1, "robot 2's log")
    sent = read_rows(tmp_path / "run" / "commands.csv")
    assert len(sent) == 3 * 200
    # Robot 2 saw its leader 1.5 m away, 0.3 rad left: it drove forward and turned left.
    first = next(r for r in sent if r["robot"] == "2")
    assert float(first["v"]) > 0 and float(first["w"]) > 0
