"""Tests for fleet.wire.can_codec: DBC, cantools encode/decode, Zenoh envelope, logs, kinematics."""

from __future__ import annotations

import math
import struct
import uuid
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.wire import can_codec as cc
from fleet.wire import wheels

NODE = st.integers(min_value=0, max_value=cc.MAX_NODE_ID)
F64_IN_F32_RANGE = st.floats(
    min_value=-cc.FLOAT32_MAX, max_value=cc.FLOAT32_MAX, allow_nan=False, allow_infinity=False
)


def _f32(x: float) -> float:
    return float(np.float32(x))


def _within_f32(decoded: float, x: float) -> bool:
    """Half an ulp of float32 (2**-24 relative), or the subnormal spacing near zero."""
    return decoded == _f32(x) and abs(decoded - x) <= abs(x) * 2.0**-24 + 2.0**-149


def _raw(arb: int, data: bytes, **kw: object) -> can.Message:
    return can.Message(arbitration_id=arb, is_extended_id=False, data=data, **kw)


# -- DBC -----------------------------------------------------------------------------------


def test_dbc_loads_from_file_and_as_package_data() -> None:
    path = Path(cc.__file__).with_name("odrive.dbc")
    db = cantools.database.load_file(path)
    layout = {m.name: (m.frame_id, m.length, m.is_extended_frame) for m in db.messages}
    assert layout == {
        "Heartbeat": (0x001, 8, False),
        "Estop": (0x002, 0, False),
        "Set_Axis_State": (0x007, 8, False),
        "Get_Encoder_Estimates": (0x009, 8, False),
        "Set_Controller_Mode": (0x00B, 8, False),
        "Set_Input_Vel": (0x00D, 8, False),
        "Set_Limits": (0x00F, 8, False),
        "Clear_Errors": (0x018, 1, False),
    }
    vel = db.get_message_by_name("Set_Input_Vel")
    assert all(
        s.is_float and s.length == 32 and s.byte_order == "little_endian" for s in vel.signals
    )
    enc = db.get_message_by_name("Get_Encoder_Estimates")
    assert [s.name for s in enc.signals] == ["Pos_Estimate", "Vel_Estimate"]
    assert all(s.is_float for s in enc.signals)
    hb = db.get_message_by_name("Heartbeat")
    assert [(s.name, s.start, s.length) for s in hb.signals][:2] == [
        ("Axis_Error", 0, 32),
        ("Axis_State", 32, 8),
    ]
    assert len(cc.load_database().messages) == 8


def test_set_input_vel_payload_is_little_endian_float32() -> None:
    # Cross-check the DBC against the ODrive documentation's byte layout.
    msg = cc.encode_set_input_vel(0, 1.5, -0.25)
    assert bytes(msg.data) == struct.pack("<ff", 1.5, -0.25)
    assert msg.arbitration_id == 0x00D and msg.dlc == 8 and not msg.is_extended_id


# -- ids -----------------------------------------------------------------------------------


@given(NODE, st.integers(min_value=0, max_value=cc.MAX_CMD_ID))
def test_ids_round_trip(node: int, cmd: int) -> None:
    arb = cc.arbitration_id(node, cmd)
    assert arb <= cc.MAX_STANDARD_ID
    assert cc.split_id(arb) == (node, cmd)


@pytest.mark.parametrize("bad", [-1, 64, 1000, 1.0, True, "3"])
def test_bad_node_id_is_named(bad: object) -> None:
    with pytest.raises(ValueError, match=repr(bad).replace(".", r"\.")):
        cc.arbitration_id(bad, cc.CMD_SET_INPUT_VEL)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="node_id"):
        cc.encode_set_input_vel(bad, 0.0)  # type: ignore[arg-type]


def test_bad_cmd_and_split_id() -> None:
    with pytest.raises(ValueError, match="32"):
        cc.arbitration_id(0, 32)
    with pytest.raises(ValueError, match="2048"):
        cc.split_id(0x800)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e39, "fast"])
def test_encoders_refuse_values_float32_cannot_carry(bad: object) -> None:
    with pytest.raises(ValueError, match="vel_rev_s"):
        cc.encode_set_input_vel(0, bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="pos_rev"):
        cc.encode_encoder_estimates(0, bad, 0.0)  # type: ignore[arg-type]


def test_heartbeat_field_ranges() -> None:
    with pytest.raises(ValueError, match="4294967296"):
        cc.encode_heartbeat(0, 1 << 32, 1)
    with pytest.raises(ValueError, match="256"):
        cc.encode_heartbeat(0, 0, 256)


# -- round trips through the Zenoh envelope --------------------------------------------------


def _through_wire(msg: can.Message) -> cc.DecodedFrame:
    return cc.decode_frame(cc.unpack_frame(cc.pack_frame(msg)))


@given(NODE, F64_IN_F32_RANGE, F64_IN_F32_RANGE, st.floats(0, 1e9))
def test_set_input_vel_round_trip(node: int, vel: float, torque: float, ts: float) -> None:
    msg = cc.encode_set_input_vel(node, vel, torque, timestamp=ts)
    wire = cc.unpack_frame(cc.pack_frame(msg))
    assert wire.timestamp == ts and not wire.is_extended_id
    frame = cc.decode_frame(wire)
    assert (frame.node_id, frame.cmd_id, frame.name) == (
        node,
        cc.CMD_SET_INPUT_VEL,
        "Set_Input_Vel",
    )
    assert _within_f32(frame.signals["Input_Vel"], vel)
    assert _within_f32(frame.signals["Input_Torque_FF"], torque)


@given(NODE, F64_IN_F32_RANGE, F64_IN_F32_RANGE)
def test_encoder_estimates_round_trip(node: int, pos: float, vel: float) -> None:
    frame = _through_wire(cc.encode_encoder_estimates(node, pos, vel))
    assert (frame.node_id, frame.cmd_id) == (node, cc.CMD_GET_ENCODER_ESTIMATES)
    assert _within_f32(frame.signals["Pos_Estimate"], pos)
    assert _within_f32(frame.signals["Vel_Estimate"], vel)


@given(NODE, st.integers(0, 0xFFFFFFFF), st.integers(0, 255), st.integers(0, 255), st.booleans())
def test_heartbeat_round_trip(node: int, err: int, state: int, proc: int, done: bool) -> None:
    msg = cc.encode_heartbeat(node, err, state, procedure_result=proc, trajectory_done=done)
    frame = _through_wire(msg)
    assert (frame.node_id, frame.name) == (node, "Heartbeat")
    assert frame.signals == {
        "Axis_Error": err,
        "Axis_State": state,
        "Procedure_Result": proc,
        "Trajectory_Done_Flag": int(done),
    }


@given(NODE)
def test_estop_round_trip(node: int) -> None:
    msg = cc.encode_estop(node)
    assert msg.dlc == 0 and len(cc.pack_frame(msg)) == cc.ENVELOPE_HEADER_SIZE
    frame = _through_wire(msg)
    assert (frame.node_id, frame.cmd_id, frame.signals) == (node, cc.CMD_ESTOP, {})


@settings(max_examples=200)
@given(
    v=st.floats(-5.0, 5.0),
    w=st.floats(-10.0, 10.0),
    r=st.floats(0.02, 0.5),
    track=st.floats(0.1, 1.0),
    left=NODE,
)
def test_body_velocity_survives_the_bus(
    v: float, w: float, r: float, track: float, left: int
) -> None:
    right = (left + 1) % (cc.MAX_NODE_ID + 1)
    omega_l, omega_r = wheels.wheel_speeds(v, w, r, track)
    frames = [
        cc.encode_set_input_vel(left, wheels.rad_s_to_rev_s(omega_l)),
        cc.encode_set_input_vel(right, wheels.rad_s_to_rev_s(omega_r)),
    ]
    got = [_through_wire(f) for f in frames]
    assert [g.node_id for g in got] == [left, right]
    wl, wr = (wheels.rev_s_to_rad_s(g.signals["Input_Vel"]) for g in got)
    v2, w2 = wheels.body_velocity(wl, wr, r, track)
    # Each wheel carries <= 2**-24 relative float32 error; allow 4x for the double maths.
    # Below float32's normal range the absolute subnormal spacing (2**-149 rev/s) rules.
    scale = (abs(omega_l) + abs(omega_r)) * r * 2.0**-22 + 2 * math.pi * r * 2.0**-148
    assert abs(v2 - v) <= scale
    assert abs(w2 - w) <= scale / track


# -- envelope robustness ----------------------------------------------------------------------


@settings(max_examples=500)
@given(st.binary(max_size=40))
def test_unpack_random_bytes_only_raises_frame_error(data: bytes) -> None:
    try:
        msg = cc.unpack_frame(data)
    except cc.FrameError as exc:
        assert exc.reason == "bad_envelope"
    else:
        assert isinstance(msg, can.Message)


@settings(max_examples=500)
@given(
    ts=st.floats(allow_nan=True, allow_infinity=True),
    arb=st.integers(0, 0xFFFFFFFF),
    flags=st.integers(0, 255),
    dlc=st.integers(0, 255),
    tail=st.binary(max_size=12),
)
def test_unpack_structured_garbage_only_raises_frame_error(
    ts: float, arb: int, flags: int, dlc: int, tail: bytes
) -> None:
    data = struct.pack("<dIBB", ts, arb, flags, dlc) + tail
    try:
        msg = cc.unpack_frame(data)
    except cc.FrameError as exc:
        assert exc.reason == "bad_envelope"
    else:
        assert msg.dlc <= 8 and math.isfinite(msg.timestamp)
        assert cc.pack_frame(msg) == data  # anything accepted re-packs bit for bit


@given(
    ext=st.booleans(),
    remote=st.booleans(),
    error=st.booleans(),
    data=st.binary(max_size=8),
    dlc=st.integers(0, 8),
    ts=st.floats(0, 1e12),
    arb=st.integers(0, 0x1FFFFFFF),
)
def test_pack_unpack_preserves_flags(
    ext: bool, remote: bool, error: bool, data: bytes, dlc: int, ts: float, arb: int
) -> None:
    if remote and error:
        error = False
    arb = arb if ext else arb & 0x7FF
    msg = can.Message(
        timestamp=ts,
        arbitration_id=arb,
        is_extended_id=ext,
        is_remote_frame=remote,
        is_error_frame=error,
        dlc=dlc if remote else len(data),
        data=None if remote else data,
        check=True,
    )
    back = cc.unpack_frame(cc.pack_frame(msg))
    assert back.equals(msg, timestamp_delta=0.0, check_channel=False, check_direction=False)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        bytes(13),
        struct.pack("<dIBB", 0.0, 0x0D, 0, 8) + bytes(7),  # truncated payload
        struct.pack("<dIBB", 0.0, 0x0D, 0, 8) + bytes(9),  # oversized
        struct.pack("<dIBB", 0.0, 0x0D, 0, 9) + bytes(9),  # dlc > 8
        struct.pack("<dIBB", 0.0, 0x0D, 0x10, 0),  # unknown flag
        struct.pack("<dIBB", 0.0, 0x800, 0, 0),  # 12-bit id without extended flag
        struct.pack("<dIBB", math.nan, 0x0D, 0, 0),
        struct.pack("<dIBB", -1.0, 0x0D, 0, 0),
        struct.pack("<dIBB", 0.0, 0x0D, cc.FLAG_REMOTE | cc.FLAG_ERROR, 0),
        struct.pack("<dIBB", 0.0, 0x0D, cc.FLAG_REMOTE, 8) + bytes(8),  # RTR with data
    ],
)
def test_unpack_rejects_bad_envelopes(data: bytes) -> None:
    with pytest.raises(cc.FrameError) as info:
        cc.unpack_frame(data)
    assert info.value.reason == "bad_envelope"


def test_pack_refuses_inconsistent_message() -> None:
    msg = can.Message(arbitration_id=0x0D, is_extended_id=False, data=bytes(8))
    msg.dlc = 5
    with pytest.raises(ValueError, match="dlc 5"):
        cc.pack_frame(msg)


# -- decode rejections --------------------------------------------------------------------------


NAN_VEL = struct.pack("<ff", math.nan, 0.0)


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (_raw(0x00D, bytes(7)), "wrong_dlc"),
        (_raw(0x00D, bytes(8), dlc=8), None),
        (_raw(0x002, bytes(1)), "wrong_dlc"),
        (_raw(0x003, bytes(8)), "unknown_id"),
        (_raw(0x01F, bytes(8)), "unknown_id"),
        (_raw(0x00D, NAN_VEL), "not_finite"),
        (_raw(0x00D, struct.pack("<ff", 0.0, math.inf)), "not_finite"),
        (_raw(0x009, struct.pack("<ff", -math.inf, 0.0)), "not_finite"),
        (can.Message(arbitration_id=0x00D, data=bytes(8)), "extended_id"),  # default: 29-bit
        (_raw(0x00D, b"", is_remote_frame=True, dlc=8), "remote_frame"),
        (_raw(0x00D, bytes(8), is_error_frame=True), "error_frame"),
        (_raw(0x00D, bytes(8), is_fd=True), "fd_frame"),
        (_raw(0x900, bytes(8)), "unknown_id"),
    ],
)
def test_decode_rejects_with_reason(msg: can.Message, reason: str | None) -> None:
    if reason is None:
        assert cc.decode_frame(msg).name == "Set_Input_Vel"
        return
    with pytest.raises(cc.FrameError) as info:
        cc.decode_frame(msg)
    assert info.value.reason == reason
    assert isinstance(info.value, ValueError)


def test_dlc_field_disagreeing_with_data_is_wrong_dlc() -> None:
    msg = _raw(0x00D, bytes(8))
    msg.dlc = 4
    with pytest.raises(cc.FrameError, match="wrong_dlc"):
        cc.decode_frame(msg)


def test_out_of_range_velocity_is_not_the_codecs_business() -> None:
    assert cc.decode_frame(cc.encode_set_input_vel(5, 1e30)).signals["Input_Vel"] == _f32(1e30)


# -- kinematics ----------------------------------------------------------------------------------


def test_wheel_speeds_formula() -> None:
    omega_l, omega_r = wheels.wheel_speeds(1.0, 2.0, 0.1, 0.5)
    assert omega_l == pytest.approx((1.0 - 2.0 * 0.25) / 0.1)
    assert omega_r == pytest.approx((1.0 + 2.0 * 0.25) / 0.1)
    assert wheels.body_velocity(omega_l, omega_r, 0.1, 0.5) == pytest.approx((1.0, 2.0))
    assert wheels.rev_s_to_rad_s(wheels.rad_s_to_rev_s(3.0)) == pytest.approx(3.0)
    assert wheels.rev_s_to_rad_s(1.0) == pytest.approx(2 * math.pi)


@pytest.mark.parametrize(("r", "track"), [(0.0, 0.5), (-0.1, 0.5), (0.1, 0.0), (math.nan, 0.5)])
def test_kinematics_reject_bad_geometry(r: float, track: float) -> None:
    with pytest.raises(ValueError, match="wheel_radius|track"):
        wheels.wheel_speeds(1.0, 0.0, r, track)
    with pytest.raises(ValueError, match="wheel_radius|track"):
        wheels.body_velocity(1.0, 0.0, r, track)


# -- python-can integration -----------------------------------------------------------------------


def test_virtual_bus_pair_carries_a_frame() -> None:
    channel = f"test-{uuid.uuid4().hex}"
    with (
        can.Bus(interface="virtual", channel=channel) as tx,
        can.Bus(interface="virtual", channel=channel) as rx,
    ):
        tx.send(cc.encode_set_input_vel(7, -2.5, 0.125))
        got = rx.recv(timeout=2.0)
    assert got is not None and not got.is_extended_id
    frame = cc.decode_frame(got)
    assert (frame.node_id, frame.cmd_id) == (7, cc.CMD_SET_INPUT_VEL)
    assert frame.signals == {"Input_Vel": -2.5, "Input_Torque_FF": 0.125}


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_log_write_read_decode(tmp_path: Path, suffix: str) -> None:
    sent = [
        cc.encode_set_input_vel(0, 1.25, timestamp=10.0),
        cc.encode_heartbeat(0, cc.WATCHDOG_TIMER_EXPIRED, cc.AXIS_STATE_IDLE, timestamp=10.1),
        cc.encode_encoder_estimates(0, 12.5, -0.5, timestamp=10.2),
        cc.encode_estop(0, timestamp=10.3),
        cc.encode_set_input_vel(3, -0.75, timestamp=10.4),
    ]
    path = tmp_path / f"frames{suffix}"
    with can.Logger(path) as logger:
        for msg in sent:
            msg.channel = "can0" if suffix == ".log" else 0
            logger.on_message_received(msg)
    got = cc.read_can_log(path)
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got] == [
        (m.arbitration_id, bytes(m.data), False) for m in sent
    ]
    # BLF stores times relative to the file start; compare the spacing, which both keep.
    assert [m.timestamp - got[0].timestamp for m in got] == pytest.approx(
        [m.timestamp - sent[0].timestamp for m in sent], abs=1e-5
    )
    decoded = [cc.decode_frame(m) for m in got]
    assert decoded[0].signals["Input_Vel"] == 1.25
    assert decoded[1].signals["Axis_Error"] == cc.WATCHDOG_TIMER_EXPIRED
    assert decoded[4].node_id == 3 and decoded[4].signals["Input_Vel"] == -0.75
    # Node-0 frames also decode with plain cantools, straight from the DBC.
    db = cantools.database.load_file(Path(cc.__file__).with_name("odrive.dbc"))
    assert db.decode_message(got[2].arbitration_id, got[2].data) == {
        "Pos_Estimate": 12.5,
        "Vel_Estimate": -0.5,
    }
