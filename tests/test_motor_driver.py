"""Tests for sim_world.motor_driver and sim_world.driver_config: the pure ODrive axis and
differential-drive models."""

from __future__ import annotations

import math
import struct

import can
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fleet.wire import can_codec as cc
from fleet.wire import wheels
from sim_world.drive import DifferentialDrive
from sim_world.driver_config import DriverConfig, addressed_node
from sim_world.motor_driver import MotorDriver

LIMIT = 2.0  # rev/s


def arm(driver: MotorDriver, now: float = 0.0) -> None:
    """The host's start-up, as the robots send it: clear, velocity mode, closed loop."""
    node = driver.node_id
    for msg in (cc.encode_clear_errors(node),
                cc.encode_set_controller_mode(node, cc.CONTROL_MODE_VELOCITY,
                                              cc.INPUT_MODE_PASSTHROUGH),
                cc.encode_set_axis_state(node, cc.AXIS_STATE_CLOSED_LOOP_CONTROL)):
        assert driver.handle(msg, now) is None


def make(armed: bool = True, **kw: object) -> MotorDriver:
    """An axis; ``armed`` puts it in closed loop the way a host does, with frames."""
    params: dict[str, object] = {"node_id": 1, "vel_limit_rev_s": LIMIT}
    params.update(kw)
    driver = MotorDriver(DriverConfig(**params))  # type: ignore[arg-type]
    if armed:
        arm(driver)
    return driver


def vel(node: int, value: float) -> can.Message:
    return cc.encode_set_input_vel(node, value)


def raw(arb: int, data: bytes, **kw: object) -> can.Message:
    return can.Message(arbitration_id=arb, is_extended_id=False, data=data, **kw)


def heartbeat_signals(driver: MotorDriver, now: float) -> dict[str, float | int]:
    return cc.decode_frame(cc.unpack_frame(cc.pack_frame(driver.heartbeat(now)))).signals


# -- configuration -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"node_id": 64}, "64"),
        ({"node_id": -1}, "-1"),
        ({"vel_limit_rev_s": 0.0}, "vel_limit_rev_s"),
        ({"vel_limit_rev_s": math.nan}, "vel_limit_rev_s"),
        ({"watchdog_timeout": 0.0}, "watchdog_timeout"),
        ({"lag_tau": -0.1}, "lag_tau"),
        ({"quantum_rev_s": -1.0}, "quantum_rev_s"),
        ({"quantum_rev_s": 3.0}, "quantum_rev_s"),
        ({"heartbeat_period": 0.0}, "heartbeat_period"),
        ({"reject_factor": 0.5}, "0.5"),
    ],
)
def test_config_validation_names_the_value(kw: dict[str, object], needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        make(**kw)


def test_advance_validates_time() -> None:
    d = make()
    with pytest.raises(ValueError, match="dt"):
        d.advance(0.0, 0.0)
    with pytest.raises(ValueError, match="now"):
        d.advance(math.nan, 0.01)


# -- accepting and refusing frames ------------------------------------------------------------


def test_accepts_and_applies_a_velocity_command() -> None:
    d = make()
    assert d.handle(vel(1, 1.5), 0.0) is None
    assert d.accepted == 1
    assert d.advance(0.0, 0.1) == 1.5
    assert d.pos_rev == pytest.approx(0.15)
    enc = cc.decode_frame(d.encoder_estimates(0.1)).signals
    assert enc["Pos_Estimate"] == pytest.approx(0.15, rel=1e-6)
    assert enc["Vel_Estimate"] == 1.5


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (raw(0x02D, bytes(7)), "wrong_dlc"),  # node 1, Set_Input_Vel, 7 bytes
        (raw(0x023, bytes(8)), "unknown_id"),  # node 1, cmd 3 (not in DBC)
        (raw(0x02D, struct.pack("<ff", math.nan, 0.0)), "not_finite"),
        (raw(0x02D, struct.pack("<ff", 1.0, math.inf)), "not_finite"),
        (can.Message(arbitration_id=0x02D, data=bytes(8)), "extended_id"),
        (raw(0x02D, b"", is_remote_frame=True, dlc=8), "remote_frame"),
        (raw(0x02D, bytes(8), is_error_frame=True), "error_frame"),
        (cc.encode_heartbeat(1, 0, 8), "not_a_command"),
        (vel(1, 2.0 * LIMIT * 1.001), "velocity_out_of_range"),
        (vel(1, -1e30), "velocity_out_of_range"),
    ],
)
def test_bad_frames_are_refused_counted_and_harmless(msg: can.Message, reason: str) -> None:
    d = make()
    assert d.handle(vel(1, 1.0), 0.0) is None
    assert d.advance(0.0, 0.05) == 1.0
    assert d.handle(msg, 0.05) == reason
    assert d.rejected == {reason: 1}
    # The set-point survives the bad frame and the driver keeps working.
    assert d.advance(0.05, 0.05) == 1.0
    assert d.handle(vel(1, -0.5), 0.1) is None
    assert d.advance(0.1, 0.05) == -0.5
    assert d.accepted == 2
    assert d.axis_error == 0


def test_frames_for_other_nodes_are_ignored_not_errors() -> None:
    d = make()
    assert d.handle(vel(2, 1.0), 0.0) == "other_node"
    assert d.handle(raw(0x04D, bytes(3)), 0.0) == "other_node"  # malformed, but not ours
    assert d.other_node == 2
    assert not d.rejected and d.accepted == 0
    assert d.advance(0.0, 0.1) == 0.0


def test_addressed_node() -> None:
    assert addressed_node(vel(5, 0.0)) == 5
    assert addressed_node(can.Message(arbitration_id=0x0AD, data=bytes(8))) is None  # 29-bit
    assert addressed_node(raw(0x0AD, bytes(8), is_error_frame=True)) is None


def test_saturation_is_counted_and_clipped() -> None:
    d = make()
    assert d.handle(vel(1, 1.5 * LIMIT), 0.0) is None
    assert d.advance(0.0, 0.01) == LIMIT
    assert d.handle(vel(1, -1.9 * LIMIT), 0.01) is None
    assert d.advance(0.01, 0.01) == -LIMIT
    assert d.handle(vel(1, 0.5 * LIMIT), 0.02) is None
    assert d.saturations == 2 and d.accepted == 3
    assert d.max_command_ratio == pytest.approx(1.9)


def test_reject_factor_sets_the_hard_bound() -> None:
    d = make(reject_factor=1.0)
    assert d.handle(vel(1, LIMIT * 1.01), 0.0) == "velocity_out_of_range"
    assert d.handle(vel(1, LIMIT), 0.0) is None
    assert d.saturations == 0


# -- Estop ---------------------------------------------------------------------------------


def test_estop_latches() -> None:
    d = make()
    d.handle(vel(1, 1.0), 0.0)
    assert d.advance(0.0, 0.01) == 1.0
    assert d.handle(cc.encode_estop(1), 0.01) is None
    assert d.estopped
    assert d.advance(0.01, 0.01) == 0.0
    hb = heartbeat_signals(d, 0.02)
    assert hb["Axis_Error"] & cc.ESTOP_REQUESTED
    assert hb["Axis_State"] == cc.AXIS_STATE_IDLE
    for k in range(5):
        assert d.handle(vel(1, 1.0), 0.02 + k * 0.01) == "estopped"
        assert d.advance(0.02 + k * 0.01, 0.01) == 0.0
    assert d.rejected == {"estopped": 5}
    d.clear_errors()
    assert d.axis_error == 0 and d.axis_state == cc.AXIS_STATE_CLOSED_LOOP_CONTROL
    assert d.handle(vel(1, 0.5), 0.1) is None
    assert d.advance(0.1, 0.01) == 0.5


# -- watchdog --------------------------------------------------------------------------------


def test_watchdog_stops_the_wheel_and_reports_it() -> None:
    d = make(watchdog_timeout=0.2)
    dt = 0.01
    d.handle(vel(1, 1.0), 0.0)
    speeds = [d.advance(k * dt, dt) for k in range(40)]
    moving = [k for k, s in enumerate(speeds) if s != 0.0]
    # Steps [0, 0.01) ... [0.19, 0.2) move; the step that would end past 0.2 s is stopped.
    assert moving == list(range(20))
    assert d.pos_rev == pytest.approx(0.2)  # never more than vel * watchdog_timeout
    assert d.watchdog_trips == 1
    hb = heartbeat_signals(d, 0.4)
    assert hb["Axis_Error"] == cc.WATCHDOG_TIMER_EXPIRED
    assert hb["Axis_State"] == cc.AXIS_STATE_IDLE
    # A transient outage: the next valid command clears the bit and resumes.
    assert d.handle(vel(1, 0.7), 0.4) is None
    assert d.advance(0.4, dt) == pytest.approx(0.7, rel=1e-7)
    assert heartbeat_signals(d, 0.41)["Axis_Error"] == 0


def test_watchdog_is_fed_by_valid_commands_only() -> None:
    d = make(watchdog_timeout=0.1)
    d.handle(vel(1, 1.0), 0.0)
    t = 0.0
    for _ in range(30):  # a stream of refused frames does not feed the watchdog
        d.handle(raw(0x02D, bytes(3)), t)
        d.advance(t, 0.01)
        t += 0.01
    assert d.axis_error & cc.WATCHDOG_TIMER_EXPIRED
    d2 = make(watchdog_timeout=0.1)
    t = 0.0
    for _ in range(30):  # regular valid commands keep it alive
        d2.handle(vel(1, 1.0), t)
        assert d2.advance(t, 0.01) == 1.0
        t += 0.01
    assert d2.axis_error == 0 and d2.watchdog_trips == 0


def test_watchdog_latch_mode() -> None:
    d = make(watchdog_timeout=0.05, watchdog_latch=True)
    d.handle(vel(1, 1.0), 0.0)
    for k in range(10):
        d.advance(k * 0.01, 0.01)
    assert d.handle(vel(1, 1.0), 0.1) == "watchdog_latched"
    assert d.advance(0.1, 0.01) == 0.0
    d.clear_errors()
    assert d.handle(vel(1, 1.0), 0.11) is None
    assert d.advance(0.11, 0.01) == 1.0


def test_unfed_driver_does_not_trip() -> None:
    d = make()
    for k in range(100):
        assert d.advance(k * 0.01, 0.01) == 0.0
    assert d.axis_error == 0


@settings(max_examples=100)
@given(
    timeout=st.floats(0.02, 0.5),
    dt=st.floats(0.001, 0.05),
    t_cmd=st.floats(0.0, 1.0),
    speed=st.floats(-LIMIT, LIMIT).filter(lambda x: abs(x) > 1e-3),
)
def test_wheel_never_turns_past_the_watchdog_deadline(
    timeout: float, dt: float, t_cmd: float, speed: float
) -> None:
    assume(dt <= timeout)  # a step longer than the timeout can never move the wheel
    d = make(watchdog_timeout=timeout)
    k0 = math.ceil(t_cmd / dt)
    d.handle(vel(1, speed), k0 * dt)
    last_moving_end = None
    for k in range(k0, k0 + int((timeout + 3 * dt) / dt) + 2):
        if d.advance(k * dt, dt) != 0.0:
            last_moving_end = (k + 1) * dt
    assert last_moving_end is not None
    assert last_moving_end - k0 * dt <= timeout + 1e-9
    assert last_moving_end - k0 * dt > timeout - dt - 1e-9  # and it ran until then
    assert d.axis_error & cc.WATCHDOG_TIMER_EXPIRED


# -- lag and quantisation ----------------------------------------------------------------------


def test_first_order_lag() -> None:
    tau, dt, u = 0.1, 0.01, 1.0
    d = make(lag_tau=tau, watchdog_timeout=10.0)
    d.handle(vel(1, u), 0.0)
    speeds = [d.advance(k * dt, dt) for k in range(100)]
    assert speeds[0] < 0.1 * u
    assert all(a < b for a, b in zip(speeds, speeds[1:], strict=False))
    # Step averages of u (1 - exp(-t / tau)); position is its exact integral.
    t = 10 * dt
    assert sum(speeds[:10]) * dt == pytest.approx(u * (t - tau * (1 - math.exp(-t / tau))))
    assert d.pos_rev == pytest.approx(u * (1.0 - tau * (1 - math.exp(-1.0 / tau))))
    assert speeds[-1] == pytest.approx(u, abs=1e-3)


def test_quantisation() -> None:
    d = make(quantum_rev_s=0.1, watchdog_timeout=10.0)
    for t, command, expected in [(0.0, 0.26, 0.3), (0.01, -0.24, -0.2), (0.02, 0.04, 0.0)]:
        d.handle(vel(1, command), t)
        assert d.advance(t, 0.01) == pytest.approx(expected)
    d2 = make(quantum_rev_s=0.3, vel_limit_rev_s=1.0)
    d2.handle(vel(1, 1.0), 0.0)  # 1.0 rounds to 0.9 (1.2 would exceed the limit)
    assert d2.advance(0.0, 0.01) == pytest.approx(0.9)


@given(st.floats(-1.5 * LIMIT, 1.5 * LIMIT), st.sampled_from([0.01, 0.07, 0.3]))
def test_quantised_output_on_grid_and_within_limit(command: float, q: float) -> None:
    d = make(quantum_rev_s=q)
    d.handle(vel(1, command), 0.0)
    out = d.advance(0.0, 0.01)
    assert abs(out) <= LIMIT + 1e-12
    assert abs(out / q - round(out / q)) < 1e-9
    assert abs(out - max(-LIMIT, min(LIMIT, command))) <= q


# -- heartbeat -------------------------------------------------------------------------------


def test_heartbeat_schedule() -> None:
    d = make(heartbeat_period=0.1)
    assert d.heartbeat_due(0.0)
    msg = d.heartbeat(0.0)
    assert msg.arbitration_id == cc.arbitration_id(1, cc.CMD_HEARTBEAT)
    assert not msg.is_extended_id
    assert not d.heartbeat_due(0.05)
    assert d.heartbeat_due(0.1)
    assert heartbeat_signals(d, 0.1)["Axis_State"] == cc.AXIS_STATE_CLOSED_LOOP_CONTROL


# -- differential drive ----------------------------------------------------------------------


def make_drive(limit: float = LIMIT) -> DifferentialDrive:
    left = MotorDriver(DriverConfig(node_id=0, vel_limit_rev_s=limit))
    right = MotorDriver(DriverConfig(node_id=1, vel_limit_rev_s=limit))
    arm(left)
    arm(right)
    return DifferentialDrive(left, right, wheel_radius=0.05, track=0.3)


@settings(max_examples=100)
@given(st.floats(-0.4, 0.4), st.floats(-1.0, 1.0))  # wheels stay below the limit
def test_drive_reproduces_body_velocity_through_the_wire(v: float, w: float) -> None:
    drive = make_drive()
    for msg in drive.command_frames(v, w, now=0.0):
        assert drive.handle(cc.unpack_frame(cc.pack_frame(msg)), 0.0) is None
    v2, w2 = drive.advance(0.0, 0.01)
    # float32 wheel speeds: error relative to the wheel speeds, not to v or w themselves.
    omega_l, omega_r = wheels.wheel_speeds(v, w, drive.wheel_radius, drive.track)
    scale = (abs(omega_l) + abs(omega_r)) * drive.wheel_radius * 2.0**-22 + 1e-40
    assert abs(v2 - v) <= scale
    assert abs(w2 - w) <= scale / drive.track
    assert drive.max_wheel_ratio < 1.0
    assert drive.saturations == 0


def test_drive_saturation_and_ratio() -> None:
    drive = make_drive(limit=1.0)
    omega = wheels.rev_s_to_rad_s(1.5)  # 1.5 rev/s on both wheels: 1.5x the limit
    v = omega * drive.wheel_radius
    for msg in drive.command_frames(v, 0.0):
        assert drive.handle(msg, 0.0) is None
    assert drive.max_wheel_ratio == pytest.approx(1.5, rel=1e-6)
    assert drive.saturations == 2
    v2, w2 = drive.advance(0.0, 0.01)
    assert v2 == pytest.approx(wheels.rev_s_to_rad_s(1.0) * drive.wheel_radius)
    assert w2 == pytest.approx(0.0)


def test_drive_routing_and_counters() -> None:
    drive = make_drive()
    assert drive.handle(vel(9, 1.0), 0.0) == "other_node"
    assert drive.handle(can.Message(arbitration_id=0x00D, data=bytes(8)), 0.0) == "extended_id"
    assert drive.handle(raw(0x02D, bytes(8), is_error_frame=True), 0.0) == "error_frame"
    assert drive.handle(raw(0x00D, bytes(2)), 0.0) == "wrong_dlc"
    assert drive.handle(cc.encode_estop(1), 0.0) is None
    assert drive.handle(vel(1, 0.5), 0.0) == "estopped"
    assert drive.rejected == {"extended_id": 1, "error_frame": 1, "wrong_dlc": 1, "estopped": 1}
    assert drive.other_node == 1 and drive.accepted == 1
    assert drive.right.estopped and not drive.left.estopped
    frames = drive.due_frames(0.0)
    assert [cc.decode_frame(f).name for f in frames] == [
        "Heartbeat",
        "Get_Encoder_Estimates",
        "Heartbeat",
        "Get_Encoder_Estimates",
    ]
    assert cc.decode_frame(frames[2]).signals["Axis_Error"] == cc.ESTOP_REQUESTED
    assert drive.due_frames(0.05) == []


def test_drive_rejects_shared_node() -> None:
    axis = MotorDriver(DriverConfig(node_id=3, vel_limit_rev_s=1.0))
    with pytest.raises(ValueError, match="3"):
        DifferentialDrive(
            axis, MotorDriver(DriverConfig(node_id=3, vel_limit_rev_s=1.0)), 0.05, 0.3
        )
    with pytest.raises(ValueError, match="track"):
        DifferentialDrive(axis, MotorDriver(DriverConfig(node_id=4, vel_limit_rev_s=1.0)), 0.05, 0)


# -- lifecycle (ODrive firmware 0.6) ---------------------------------------------------------


def test_boots_idle_and_moves_only_after_the_hosts_requests() -> None:
    d = make(armed=False)
    assert heartbeat_signals(d, 0.0)["Axis_State"] == cc.AXIS_STATE_IDLE
    assert d.handle(vel(1, 1.0), 0.0) == "axis_idle"  # ignored, as the hardware does
    assert d.advance(0.0, 0.01) == 0.0 and d.pos_rev == 0.0
    assert d.handle(cc.encode_clear_errors(1), 0.01) is None
    assert d.handle(cc.encode_set_controller_mode(1, cc.CONTROL_MODE_VELOCITY,
                                                  cc.INPUT_MODE_PASSTHROUGH), 0.01) is None
    assert d.handle(vel(1, 1.0), 0.01) == "axis_idle"  # still IDLE: not requested yet
    assert d.advance(0.01, 0.01) == 0.0
    assert d.handle(cc.encode_set_axis_state(1, cc.AXIS_STATE_CLOSED_LOOP_CONTROL), 0.02) is None
    assert heartbeat_signals(d, 0.02)["Axis_State"] == cc.AXIS_STATE_CLOSED_LOOP_CONTROL
    assert d.advance(0.02, 0.01) == 0.0  # armed with a zero set-point, not the ignored one
    assert d.handle(vel(1, 1.0), 0.03) is None
    assert d.advance(0.03, 0.01) == 1.0
    assert d.lifecycle == 3 and d.accepted == 1 and d.rejected == {"axis_idle": 2}


def test_idle_request_disarms_without_error() -> None:
    d = make()
    d.handle(vel(1, 1.0), 0.0)
    assert d.handle(cc.encode_set_axis_state(1, cc.AXIS_STATE_IDLE), 0.0) is None
    assert d.advance(0.0, 0.01) == 0.0
    hb = heartbeat_signals(d, 0.01)
    assert (hb["Axis_State"], hb["Axis_Error"]) == (cc.AXIS_STATE_IDLE, 0)
    for k in range(50):  # a disarmed axis has no watchdog to trip
        d.advance(0.01 * k, 0.01)
    assert d.watchdog_trips == 0


@pytest.mark.parametrize(("msg", "reason"), [
    (cc.encode_set_controller_mode(1, 3, cc.INPUT_MODE_PASSTHROUGH), "unsupported_mode"),
    (cc.encode_set_controller_mode(1, cc.CONTROL_MODE_VELOCITY, 5), "unsupported_mode"),
    (cc.encode_set_axis_state(1, 3), "unsupported_state"),
    (cc.encode_message(1, cc.CMD_SET_LIMITS, {"Velocity_Limit": 0.0, "Current_Limit": 5.0}),
     "bad_limits"),
])
def test_unsupported_lifecycle_requests_are_refused(msg: can.Message, reason: str) -> None:
    d = make(armed=False)
    assert d.handle(msg, 0.0) == reason
    assert d.axis_state == cc.AXIS_STATE_IDLE


def test_set_limits_lowers_the_saturation() -> None:
    d = make()
    limits = {"Velocity_Limit": 0.5, "Current_Limit": 8.0}
    assert d.handle(cc.encode_message(1, cc.CMD_SET_LIMITS, limits), 0.0) is None
    assert d.handle(vel(1, 0.9), 0.0) is None
    assert d.saturations == 1
    assert d.advance(0.0, 0.01) == 0.5
    assert d.current_limit == 8.0


def test_vel_ramp_input_mode_ramps_the_set_point() -> None:
    d = make(vel_ramp_rate=10.0)
    assert d.handle(cc.encode_set_controller_mode(1, cc.CONTROL_MODE_VELOCITY,
                                                  cc.INPUT_MODE_VEL_RAMP), 0.0) is None
    d.handle(vel(1, 1.0), 0.0)
    speeds = [d.advance(0.01 * k, 0.01) for k in range(15)]
    # 10 rev/s^2: 0.1 rev/s more each 10 ms step (step averages), then the set-point.
    assert speeds[:3] == pytest.approx([0.05, 0.15, 0.25])
    assert speeds[9] == pytest.approx(0.95) and speeds[12] == pytest.approx(1.0)


def test_a_fault_drops_the_axis_to_idle_and_persists_through_clear_errors() -> None:
    bit = 0x20  # DRV_FAULT
    d = make(faults=((0.05, bit),))
    t = 0.0
    for _ in range(5):
        d.handle(vel(1, 1.0), t)
        assert d.advance(t, 0.01) == 1.0
        t += 0.01
    d.handle(vel(1, 1.0), t)
    assert d.advance(t, 0.01) == 0.0  # the step at t = 0.05 already stopped
    hb = heartbeat_signals(d, t)
    assert (hb["Axis_State"], hb["Axis_Error"]) == (cc.AXIS_STATE_IDLE, bit)
    assert d.handle(cc.encode_clear_errors(1), t) is None
    assert d.handle(cc.encode_set_axis_state(1, cc.AXIS_STATE_CLOSED_LOOP_CONTROL), t) \
        == "arm_refused"
    assert heartbeat_signals(d, t)["Axis_Error"] == bit


def test_a_fault_at_boot_never_lets_the_axis_arm() -> None:
    d = make(armed=False, faults=((0.0, 0x2000),))
    d.handle(cc.encode_clear_errors(1), 0.0)
    assert d.handle(cc.encode_set_axis_state(1, cc.AXIS_STATE_CLOSED_LOOP_CONTROL), 0.0) \
        == "arm_refused"
    assert heartbeat_signals(d, 0.0)["Axis_State"] == cc.AXIS_STATE_IDLE


def test_status_frames_answer_at_once_and_restart_the_cycle() -> None:
    drive = make_drive()
    assert drive.due_frames(0.0) != []
    frames = drive.status_frames(0.0)
    assert [cc.decode_frame(f).name for f in frames] == [
        "Heartbeat", "Get_Encoder_Estimates", "Heartbeat", "Get_Encoder_Estimates"]
    assert drive.due_frames(0.05) == [] and len(drive.due_frames(0.1)) == 4
