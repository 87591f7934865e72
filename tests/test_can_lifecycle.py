"""The ODrive lifecycle end to end: real `fleet run` processes against the driver model.

A driver that reports an error mid-run (a scenario's ``faults.drivers``): its robot commands
a stop within one tick, logs the error's DBC name and reports it in `fleet status` and the
summary. A driver that never reaches closed loop: a clear error, a non-zero exit, no hang.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import yaml
from fleet_helpers import (
    ROOT,
    children_of,
    kill_all,
    read_rows,
    run_fleet,
    start_run,
    wait_for_ticks,
)

from fleet.wire.can_codec import CMD_HEARTBEAT, CMD_SET_INPUT_VEL, decode_frame, read_can_log
from fleet.wire.dbc import error_bit

PAPER_CAN = ROOT / "configs" / "paper_can.yaml"
DT = 0.01


def scenario(tmp_path: Path, **changes: object) -> Path:
    raw = yaml.safe_load(PAPER_CAN.read_text())
    for key, value in changes.items():
        section, _, name = key.partition(".")
        raw.setdefault(section, {})[name] = value
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_a_driver_error_mid_run_stops_the_robot_within_a_tick_and_is_named(
        tmp_path: Path) -> None:
    config = scenario(tmp_path, **{"faults.drivers": [
        {"robot": 2, "at": 10.0, "error": "MOTOR_OVER_TEMP", "axis": "left"}]})
    out = tmp_path / "run"
    parent = start_run(config, out, "--duration", "60")
    pids: list[int] = []
    status = ""
    try:
        wait_for_ticks(out, 400_000, timeout=120)  # well past t = 10 s
        deadline = time.monotonic() + 20
        while "MOTOR_OVER_TEMP" not in status and time.monotonic() < deadline:
            status = run_fleet("status", str(out)).stdout
        pids = children_of(parent.pid)
        parent.wait(timeout=180)
    finally:
        kill_all([parent.pid, *pids])
    assert "axis 2 reports IDLE with MOTOR_OVER_TEMP" in status, status
    assert parent.returncode == 0  # the run itself went on to its end
    log = (out / "logs" / "robot-2.log").read_text()
    assert "robot 2: axis 2 reports IDLE with MOTOR_OVER_TEMP at t=10.000 s: commanding a stop" \
        in log
    summary = json.loads((out / "summary.json").read_text())
    assert "MOTOR_OVER_TEMP" in summary["robot_errors"]["2"]
    assert summary["world"]["wheels"]["2"]["axes"] == {
        "2": "IDLE with MOTOR_OVER_TEMP", "3": "IDLE"}  # 3: disarmed on the way out
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert {"t": 10.0, "kind": "driver_fault", "target": "robot:2",
            "params": {"error": "MOTOR_OVER_TEMP", "axis": "left"}} in [
        {k: e[k] for k in ("t", "kind", "target", "params")} for e in events]

    frames = read_can_log(out / "can.log")
    faulted = next(f for f in frames if f.channel == "robot2" and f.is_rx
                   and decode_frame(f).cmd_id == CMD_HEARTBEAT
                   and decode_frame(f).signals["Axis_Error"] == error_bit("MOTOR_OVER_TEMP"))
    t_heard = faulted.timestamp
    assert 10.0 <= t_heard <= 10.1 + 1e-9  # the next cyclic heartbeat after the fault
    vel = [(f.timestamp, decode_frame(f)) for f in frames if f.channel == "robot2"
           and decode_frame(f).cmd_id == CMD_SET_INPUT_VEL]
    before = [d.signals["Input_Vel"] for t, d in vel if t < t_heard - 1e-9]
    after = [d.signals["Input_Vel"] for t, d in vel if t > t_heard + DT - 1e-9]
    assert any(v != 0.0 for v in before[-10:])  # it was driving
    assert after and all(v == 0.0 for v in after)  # from the next tick on: a stop
    sent = [r for r in read_rows(out / "commands.csv") if r["robot"] == "2"
            and float(r["t"]) > t_heard + DT - 1e-9]
    assert all(float(r["v"]) == 0.0 and float(r["w"]) == 0.0 for r in sent)


def test_an_axis_that_never_reaches_closed_loop_is_a_clear_error_and_a_non_zero_exit(
        tmp_path: Path) -> None:
    config = scenario(tmp_path, **{"faults.drivers": [{"robot": 2, "at": 0.0,
                                                       "error": "DRV_FAULT"}],
                                   "can.arm_timeout": 1.0})
    out = tmp_path / "run"
    started = time.monotonic()
    result = run_fleet("run", str(config), "--out", str(out), "--quiet", "--no-figures",
                       timeout=60)
    took = time.monotonic() - started
    assert result.returncode == 1
    assert took < 30  # not the 60 s start-up time-out: the world heard the robot give up
    error = ("robot 2: axes not in CLOSED_LOOP_CONTROL after 1 s: axis 2 reports IDLE with "
             "DRV_FAULT; axis 3 reports IDLE with DRV_FAULT; not joining the fleet")
    robot_log = (out / "logs" / "robot-2.log").read_text()
    assert f"error: {error}" in robot_log and "Traceback" not in robot_log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "start_failed" and summary["error"] == error
    assert summary["ticks_completed"] == 0
    assert not (out / "states.csv").exists() or len(read_rows(out / "states.csv")) == 0
