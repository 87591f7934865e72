"""ODrive "CAN Simple" frames for the emulated wheel drives: pure, I/O-free codec.

Why this module exists: the robots talk to their (emulated) ODrive axes with the same frames
a real ODrive accepts, so the controller code, the logs and any bus tooling stay valid when
the emulator is swapped for hardware. Payloads are laid out by ``fleet/wire/odrive.dbc`` and
encoded/decoded by cantools only, so the DBC is the single source of truth for the layout.

Identifiers are 11-bit standard ids ``node_id << 5 | cmd_id`` (node 0..63, cmd 0..31). The DBC
is the template for node 0; frames for other nodes reuse its layout selected by ``cmd_id``
(``fleet.wire.dbc`` writes a run's DBC with every node's messages, for tools that need no mask).

Error bits follow ODrive firmware 0.6 (``ODriveError``, the ``Axis_Error`` field of the 0.6
heartbeat whose layout, with Procedure_Result and Trajectory_Done_Flag, the DBC mirrors):
``WATCHDOG_TIMER_EXPIRED = 0x01000000`` and ``ESTOP_REQUESTED = 0x02000000``. (Firmware 0.5
used a different ``AxisError`` numbering: 0x800 and 0x4000.)

Frames crossing Zenoh use a small binary envelope (:func:`pack_frame`/:func:`unpack_frame`)
so that a receiver gets back a :class:`can.Message` with the same flags, id and data.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from os import PathLike

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

CMD_HEARTBEAT = 0x001
CMD_ESTOP = 0x002
CMD_SET_AXIS_STATE = 0x007
CMD_GET_ENCODER_ESTIMATES = 0x009
CMD_SET_CONTROLLER_MODE = 0x00B
CMD_SET_INPUT_VEL = 0x00D
CMD_SET_LIMITS = 0x00F
CMD_CLEAR_ERRORS = 0x018

MAX_NODE_ID = 0x3F
MAX_CMD_ID = 0x1F
MAX_STANDARD_ID = 0x7FF
CLASSIC_MAX_DLC = 8

# ODrive firmware 0.6 ODriveError bits carried in Heartbeat.Axis_Error.
WATCHDOG_TIMER_EXPIRED = 0x01000000
ESTOP_REQUESTED = 0x02000000

# ODrive AxisState values used by the emulator.
AXIS_STATE_UNDEFINED = 0
AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP_CONTROL = 8

# ODrive ControlMode / InputMode values (Set_Controller_Mode).
CONTROL_MODE_VELOCITY = 2
INPUT_MODE_PASSTHROUGH = 1
INPUT_MODE_VEL_RAMP = 2

FLOAT32_MAX = 3.4028234663852886e38

# Short, machine-usable reasons a frame is refused (FrameError.reason).
REASON_EXTENDED_ID = "extended_id"
REASON_UNKNOWN_ID = "unknown_id"
REASON_WRONG_DLC = "wrong_dlc"
REASON_NOT_FINITE = "not_finite"
REASON_REMOTE_FRAME = "remote_frame"
REASON_ERROR_FRAME = "error_frame"
REASON_FD_FRAME = "fd_frame"
REASON_BAD_PAYLOAD = "bad_payload"
REASON_BAD_ENVELOPE = "bad_envelope"

DBC_RESOURCE = "odrive.dbc"


class FrameError(ValueError):
    """A frame (or its Zenoh envelope) that must be refused.

    ``reason`` is a short stable token (see the ``REASON_*`` constants) so that callers can
    count rejections by kind; ``detail`` is for humans. Subclasses ValueError so generic
    bad-input handling also catches it.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class DecodedFrame:
    """A validated CAN Simple frame: who it is for, what it is, and its physical values."""

    node_id: int
    cmd_id: int
    name: str
    signals: dict[str, float | int] = field(default_factory=dict)


@lru_cache(maxsize=1)
def load_database() -> Database:
    """The ODrive DBC, read as package data so it also works from an installed wheel/zip."""
    text = resources.files("fleet.wire").joinpath(DBC_RESOURCE).read_text(encoding="utf-8")
    db = cantools.database.load_string(text, database_format="dbc")
    assert isinstance(db, Database)  # a DBC loads as a CAN database, never a diagnostics one
    return db


def _message_for_cmd(cmd_id: int) -> DbcMessage | None:
    try:
        return load_database().get_message_by_frame_id(cmd_id)
    except KeyError:
        return None


# ---------------------------------------------------------------------------------------------
# Identifiers
# ---------------------------------------------------------------------------------------------


def _check_int(name: str, value: object, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= high:
        raise ValueError(f"{name} must be an int in 0..{high}, got {value!r}")
    return value


def arbitration_id(node_id: int, cmd_id: int) -> int:
    """CAN Simple standard id ``node_id << 5 | cmd_id``; validates both so ids never alias."""
    _check_int("node_id", node_id, MAX_NODE_ID)
    _check_int("cmd_id", cmd_id, MAX_CMD_ID)
    return (node_id << 5) | cmd_id


def split_id(arbitration_id: int) -> tuple[int, int]:
    """Inverse of :func:`arbitration_id`: ``(node_id, cmd_id)`` of an 11-bit id."""
    _check_int("arbitration_id", arbitration_id, MAX_STANDARD_ID)
    return arbitration_id >> 5, arbitration_id & MAX_CMD_ID


# ---------------------------------------------------------------------------------------------
# Encoding
# ---------------------------------------------------------------------------------------------


def _check_float32(name: str, value: float) -> float:
    """Reject what float32 cannot carry: cantools would silently turn 1e39 into inf."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(x) or abs(x) > FLOAT32_MAX:
        raise ValueError(f"{name} must be finite and within float32 range, got {value!r}")
    return x


def encode_message(
    node_id: int, cmd_id: int, signals: Mapping[str, float | int], timestamp: float = 0.0
) -> can.Message:
    """Any template message for ``node_id``, its signals by DBC name (cantools, strict)."""
    arb = arbitration_id(node_id, cmd_id)
    db_msg = _message_for_cmd(cmd_id)
    if db_msg is None:
        raise ValueError(f"cmd 0x{cmd_id:02X} is not in the DBC")
    try:
        data = db_msg.encode(dict(signals), scaling=True, strict=True)
    except (cantools.database.EncodeError, ValueError, KeyError) as exc:
        raise ValueError(f"cannot encode {db_msg.name} {signals!r}: {exc}") from exc
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arb,
        is_extended_id=False,
        dlc=db_msg.length,
        data=data,
        check=True,
    )


def encode_set_input_vel(
    node_id: int, vel_rev_s: float, torque_ff: float = 0.0, *, timestamp: float = 0.0
) -> can.Message:
    """Set_Input_Vel: the wheel-speed command (rev/s) plus torque feed-forward (Nm)."""
    signals = {
        "Input_Vel": _check_float32("vel_rev_s", vel_rev_s),
        "Input_Torque_FF": _check_float32("torque_ff", torque_ff),
    }
    return encode_message(node_id, CMD_SET_INPUT_VEL, signals, timestamp)


def encode_heartbeat(
    node_id: int,
    axis_error: int,
    axis_state: int,
    *,
    procedure_result: int = 0,
    trajectory_done: bool = False,
    timestamp: float = 0.0,
) -> can.Message:
    """Heartbeat: the axis' error bit field and state, as an ODrive broadcasts cyclically."""
    signals = {
        "Axis_Error": _check_int("axis_error", axis_error, 0xFFFFFFFF),
        "Axis_State": _check_int("axis_state", axis_state, 0xFF),
        "Procedure_Result": _check_int("procedure_result", procedure_result, 0xFF),
        "Trajectory_Done_Flag": 1 if trajectory_done else 0,
    }
    return encode_message(node_id, CMD_HEARTBEAT, signals, timestamp)


def encode_encoder_estimates(
    node_id: int, pos_rev: float, vel_rev_s: float, *, timestamp: float = 0.0
) -> can.Message:
    """Get_Encoder_Estimates reply: wheel position (rev) and velocity (rev/s)."""
    signals = {
        "Pos_Estimate": _check_float32("pos_rev", pos_rev),
        "Vel_Estimate": _check_float32("vel_rev_s", vel_rev_s),
    }
    return encode_message(node_id, CMD_GET_ENCODER_ESTIMATES, signals, timestamp)


def encode_estop(node_id: int, *, timestamp: float = 0.0) -> can.Message:
    """Estop: zero-length frame that disarms the axis and latches ESTOP_REQUESTED."""
    return encode_message(node_id, CMD_ESTOP, {}, timestamp)


def encode_set_axis_state(node_id: int, state: int, *, timestamp: float = 0.0) -> can.Message:
    """Set_Axis_State: request CLOSED_LOOP_CONTROL (arm) or IDLE (disarm)."""
    signals = {"Axis_Requested_State": _check_int("state", state, 0xFFFFFFFF)}
    return encode_message(node_id, CMD_SET_AXIS_STATE, signals, timestamp)


def encode_set_controller_mode(node_id: int, control_mode: int, input_mode: int, *,
                               timestamp: float = 0.0) -> can.Message:
    """Set_Controller_Mode: control mode (2 = velocity) and input mode (1 passthrough, 2 ramp)."""
    signals = {"Control_Mode": _check_int("control_mode", control_mode, 0xFFFFFFFF),
               "Input_Mode": _check_int("input_mode", input_mode, 0xFFFFFFFF)}
    return encode_message(node_id, CMD_SET_CONTROLLER_MODE, signals, timestamp)


def encode_clear_errors(node_id: int, *, timestamp: float = 0.0) -> can.Message:
    """Clear_Errors: the axis' error bits back to 0 (Identify 0: no LED blinking)."""
    return encode_message(node_id, CMD_CLEAR_ERRORS, {"Identify": 0}, timestamp)


# ---------------------------------------------------------------------------------------------
# Decoding
# ---------------------------------------------------------------------------------------------


def decode_frame(msg: can.Message) -> DecodedFrame:
    """Validate and decode one received frame the way a strict motor driver would.

    Raises FrameError with reason ``error_frame``, ``remote_frame``, ``extended_id``,
    ``fd_frame``, ``unknown_id`` (id above 11 bits or cmd not in the DBC), ``wrong_dlc``
    (dlc or data length differs from the DBC length), ``bad_payload`` (cantools could not
    decode) or ``not_finite`` (a float signal is NaN/inf). Physical range checks (velocity
    limits) are deliberately left to the driver model.
    """
    if msg.is_error_frame:
        raise FrameError(REASON_ERROR_FRAME, f"error frame id=0x{msg.arbitration_id:X}")
    if msg.is_remote_frame:
        raise FrameError(REASON_REMOTE_FRAME, f"remote frame id=0x{msg.arbitration_id:X}")
    if msg.is_extended_id:
        raise FrameError(REASON_EXTENDED_ID, f"29-bit id 0x{msg.arbitration_id:X}")
    if msg.is_fd:
        raise FrameError(REASON_FD_FRAME, f"CAN FD frame id=0x{msg.arbitration_id:X}")
    arb = msg.arbitration_id
    if not isinstance(arb, int) or not 0 <= arb <= MAX_STANDARD_ID:
        raise FrameError(REASON_UNKNOWN_ID, f"id {arb!r} is not an 11-bit standard id")
    node_id, cmd_id = split_id(arb)
    db_msg = _message_for_cmd(cmd_id)
    if db_msg is None:
        raise FrameError(REASON_UNKNOWN_ID, f"cmd 0x{cmd_id:02X} (id 0x{arb:03X}) not in DBC")
    data = bytes(msg.data or b"")
    if msg.dlc != db_msg.length or len(data) != db_msg.length:
        raise FrameError(
            REASON_WRONG_DLC,
            f"{db_msg.name} needs {db_msg.length} bytes, got dlc={msg.dlc} len={len(data)}",
        )
    try:
        signals = db_msg.decode(data, decode_choices=False, scaling=True)
    except (cantools.database.DecodeError, ValueError, KeyError) as exc:
        raise FrameError(REASON_BAD_PAYLOAD, f"{db_msg.name}: {exc}") from exc
    out: dict[str, float | int] = {}
    assert isinstance(signals, dict)  # one frame decodes to one signal mapping
    for name, value in signals.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise FrameError(REASON_NOT_FINITE, f"{db_msg.name}.{name} = {value!r}")
        out[name] = value  # type: ignore[assignment]
    return DecodedFrame(node_id=node_id, cmd_id=cmd_id, name=db_msg.name, signals=out)


# ---------------------------------------------------------------------------------------------
# Zenoh wire envelope
# ---------------------------------------------------------------------------------------------

# timestamp float64, arbitration id u32, flags u8, dlc u8 -- little-endian, no padding.
_ENVELOPE = struct.Struct("<dIBB")
ENVELOPE_HEADER_SIZE = _ENVELOPE.size  # 14
FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
FLAG_FD = 0x08
_KNOWN_FLAGS = FLAG_EXTENDED | FLAG_REMOTE | FLAG_ERROR | FLAG_FD


def pack_frame(msg: can.Message) -> bytes:
    """Serialise a classic CAN frame for Zenoh: 14-byte header then the data bytes.

    Header (little-endian): timestamp f64, arbitration id u32, flags u8 (bit0 extended,
    bit1 remote, bit2 error, bit3 fd), dlc u8 (0..8). Then exactly dlc data bytes, except for
    remote frames which carry a dlc but no data. Raises ValueError for a message that
    :func:`unpack_frame` could not faithfully rebuild.
    """
    data = bytes(msg.data or b"")
    if not 0 <= msg.dlc <= CLASSIC_MAX_DLC:
        raise ValueError(f"dlc must be 0..{CLASSIC_MAX_DLC}, got {msg.dlc!r}")
    if msg.is_remote_frame:
        if data:
            raise ValueError(f"remote frame must carry no data, got {data!r}")
    elif len(data) != msg.dlc:
        raise ValueError(f"data length {len(data)} does not match dlc {msg.dlc}")
    id_limit = 0x1FFFFFFF if msg.is_extended_id else MAX_STANDARD_ID
    if not 0 <= msg.arbitration_id <= id_limit:
        raise ValueError(f"arbitration_id 0x{msg.arbitration_id:X} exceeds 0x{id_limit:X}")
    if not math.isfinite(msg.timestamp) or msg.timestamp < 0:
        raise ValueError(f"timestamp must be finite and >= 0, got {msg.timestamp!r}")
    flags = (
        (FLAG_EXTENDED if msg.is_extended_id else 0)
        | (FLAG_REMOTE if msg.is_remote_frame else 0)
        | (FLAG_ERROR if msg.is_error_frame else 0)
        | (FLAG_FD if msg.is_fd else 0)
    )
    return _ENVELOPE.pack(float(msg.timestamp), msg.arbitration_id, flags, msg.dlc) + data


def unpack_frame(data: bytes) -> can.Message:
    """Rebuild a :class:`can.Message` from :func:`pack_frame` bytes.

    Any malformed input (truncated, oversized, unknown flag bits, dlc > 8, id out of range,
    bad timestamp, inconsistent flags) raises FrameError("bad_envelope", ...) and nothing else,
    because these bytes come from the network.
    """
    try:
        raw = bytes(data)
    except (TypeError, ValueError) as exc:
        raise FrameError(REASON_BAD_ENVELOPE, f"not bytes: {type(data).__name__}") from exc
    if len(raw) < ENVELOPE_HEADER_SIZE:
        raise FrameError(REASON_BAD_ENVELOPE, f"truncated header: {len(raw)} bytes")
    timestamp, arb, flags, dlc = _ENVELOPE.unpack_from(raw)
    if flags & ~_KNOWN_FLAGS:
        raise FrameError(REASON_BAD_ENVELOPE, f"unknown flag bits 0x{flags:02X}")
    if dlc > CLASSIC_MAX_DLC:
        raise FrameError(REASON_BAD_ENVELOPE, f"dlc {dlc} > {CLASSIC_MAX_DLC}")
    remote = bool(flags & FLAG_REMOTE)
    expected = ENVELOPE_HEADER_SIZE + (0 if remote else dlc)
    if len(raw) != expected:
        raise FrameError(REASON_BAD_ENVELOPE, f"length {len(raw)} != {expected} for dlc {dlc}")
    try:
        return can.Message(
            timestamp=timestamp,
            arbitration_id=arb,
            is_extended_id=bool(flags & FLAG_EXTENDED),
            is_remote_frame=remote,
            is_error_frame=bool(flags & FLAG_ERROR),
            is_fd=bool(flags & FLAG_FD),
            dlc=dlc,
            data=None if remote else raw[ENVELOPE_HEADER_SIZE:],
            check=True,
        )
    except (ValueError, TypeError, OverflowError) as exc:
        raise FrameError(REASON_BAD_ENVELOPE, str(exc)) from exc


# ---------------------------------------------------------------------------------------------
# Logs
# ---------------------------------------------------------------------------------------------


def read_can_log(path: str | PathLike[str]) -> list[can.Message]:
    """All frames of a CAN log (candump .log, .blf, .asc, ... by suffix) via can.LogReader."""
    with can.LogReader(path) as reader:
        return list(reader)
