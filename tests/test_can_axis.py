"""The robot's side of the ODrive lifecycle (robots.can_axis) and the run DBC (fleet.wire.dbc):
pure logic, beside the real runs of tests/test_can_lifecycle.py and tests/test_can_run.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet.scenario.config import load_config
from fleet.wire import can_codec as cc
from fleet.wire.dbc import (
    error_bit,
    error_names,
    load_run_dbc,
    run_database,
    state_name,
    write_run_dbc,
)
from robots.can_axis import FAULTED, RUNNING, STOPPING, AxisLifecycle

ROOT = Path(__file__).resolve().parent.parent
CLOSED, IDLE = cc.AXIS_STATE_CLOSED_LOOP_CONTROL, cc.AXIS_STATE_IDLE


def test_startup_frames_are_what_an_odrive_needs_per_axis() -> None:
    axes = AxisLifecycle(2, (2, 3))
    frames = [cc.decode_frame(f) for f in axes.startup_frames(0.0)]
    assert [(f.node_id, f.name) for f in frames] == [
        (n, name) for n in (2, 3)
        for name in ("Clear_Errors", "Set_Controller_Mode", "Set_Axis_State")]
    assert frames[1].signals == {"Control_Mode": cc.CONTROL_MODE_VELOCITY,
                                 "Input_Mode": cc.INPUT_MODE_PASSTHROUGH}
    assert frames[2].signals == {"Axis_Requested_State": CLOSED}
    assert axes.must_stop and not axes.armed


def test_armed_only_when_every_axis_reports_closed_loop_without_error() -> None:
    axes = AxisLifecycle(2, (2, 3))
    axes.startup_frames(0.0)
    assert axes.on_heartbeat(2, 0, CLOSED, 0.0) is None
    assert not axes.armed and axes.not_ready() == "axis 3 sent no heartbeat"
    axes.on_heartbeat(3, error_bit("DRV_FAULT"), IDLE, 0.0)
    assert axes.not_ready() == "axis 3 reports IDLE with DRV_FAULT"
    axes.on_heartbeat(9, 0, CLOSED, 0.0)  # another robot's axis changes nothing
    axes.on_heartbeat(3, 0, CLOSED, 0.0)
    assert axes.armed and axes.phase == RUNNING and not axes.must_stop


def test_a_dropped_axis_stops_the_robot_once_and_it_drives_on_when_back() -> None:
    axes = AxisLifecycle(2, (2, 3))
    axes.startup_frames(0.0)
    axes.on_heartbeat(2, 0, CLOSED, 0.0)
    axes.on_heartbeat(3, 0, CLOSED, 0.0)
    bits = error_bit("WATCHDOG_TIMER_EXPIRED") | error_bit("MOTOR_OVER_TEMP")
    event = axes.on_heartbeat(3, bits, IDLE, 10.1)
    assert event == ("robot 2: axis 3 reports IDLE with MOTOR_OVER_TEMP|WATCHDOG_TIMER_EXPIRED"
                     " at t=10.100 s: commanding a stop")
    assert axes.phase == FAULTED and axes.must_stop and axes.faults == 1
    assert axes.on_heartbeat(3, bits, IDLE, 10.2) is None  # said once
    assert axes.on_heartbeat(3, 0, CLOSED, 10.3) is not None
    assert axes.phase == RUNNING
    axes.on_heartbeat(2, 0, 3, 11.0)  # leaving closed loop without an error stops it too
    assert axes.phase == FAULTED


def test_shutdown_requests_idle_and_an_idle_answer_is_no_fault() -> None:
    axes = AxisLifecycle(1, (0, 1))
    axes.startup_frames(0.0)
    axes.on_heartbeat(0, 0, CLOSED, 0.0)
    axes.on_heartbeat(1, 0, CLOSED, 0.0)
    frames = [cc.decode_frame(f) for f in axes.shutdown_frames(30.0)]
    assert [(f.node_id, f.signals["Axis_Requested_State"]) for f in frames] == [
        (0, IDLE), (1, IDLE)]
    assert axes.phase == STOPPING
    assert axes.on_heartbeat(0, 0, IDLE, 30.0) is None and not axes.idle
    axes.on_heartbeat(1, 0, IDLE, 30.0)
    assert axes.idle


def test_names_come_from_the_dbc_value_tables() -> None:
    assert state_name(CLOSED) == "CLOSED_LOOP_CONTROL" and state_name(99) == "STATE_99"
    assert error_names(0) == []
    assert error_names(cc.ESTOP_REQUESTED | 0x80) == ["0x80", "ESTOP_REQUESTED"]
    with pytest.raises(ValueError, match="unknown ODrive error 'MOTOR_FAILED'.*DRV_FAULT"):
        error_bit("MOTOR_FAILED")


def test_the_run_dbc_has_every_node_of_the_run_and_round_trips(tmp_path: Path) -> None:
    config = load_config(ROOT / "configs" / "paper_can.yaml", {})
    nodes = [n for r in config.robots for n in r.can_nodes]
    db = load_run_dbc(write_run_dbc(tmp_path / "can.dbc", nodes))
    template = cc.load_database()
    assert len(db.messages) == len(nodes) * len(template.messages)
    for node in nodes:
        for msg in template.messages:
            mine = db.get_message_by_name(f"Axis{node}_{msg.name}")
            assert mine.frame_id == cc.arbitration_id(node, msg.frame_id)
            assert mine.length == msg.length
            assert [s.name for s in mine.signals] == [s.name for s in msg.signals]
    hb = db.get_message_by_frame_id(cc.arbitration_id(5, cc.CMD_HEARTBEAT))
    assert hb.senders == ["ODrive_Axis5"]
    frame = cc.encode_heartbeat(5, error_bit("DRV_FAULT"), IDLE)
    assert db.decode_message(frame.arbitration_id, frame.data)["Axis_Error"] == "DRV_FAULT"
    vel = cc.encode_set_input_vel(4, -1.25)
    assert db.decode_message(vel.arbitration_id, vel.data)["Input_Vel"] == -1.25
    with pytest.raises(ValueError, match="64"):
        run_database([64])
