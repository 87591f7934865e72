"""The wire messages as msgspec Structs (issue 14): encoding and decoding at C speed.

The wire is what it was: msgpack maps with ``schema: 1`` (msgspec's tag field, which it
writes first and checks on decode), the same field names, items as arrays. Decoding into
these types *is* the type and shape check (required fields, ints, floats, booleans, list
lengths), and the range check too: every float is finite (`Finite`: a NaN fails a bound, an
infinity the bound it passes), a range l >= 0. `fleet.wire.contract` turns a refusal into a
`MessageError` naming the field.
"""

from __future__ import annotations

import sys
from typing import Annotated, Any, NamedTuple

import msgspec
from msgspec import Meta

SCHEMA_VERSION = 1
MAX_ITEMS = 64  # data items in one message: more is a broken or hostile sender
MAX_FRAME_BYTES = 80  # a packed CAN FD frame with its envelope fits well within this

Count = Annotated[int, Meta(ge=0)]  # a tick: an integer >= 0 (a bool is no integer here)
_MAX = sys.float_info.max
# A finite float, checked in C as the message is decoded (issue 14: a Python pass over the
# items cost more than the decode itself): NaN fails every bound, +-inf one of these.
Finite = Annotated[float, Meta(ge=-_MAX, le=_MAX)]
Range = Annotated[float, Meta(ge=0.0, le=_MAX)]  # a finite distance, >= 0


class Reading(NamedTuple):  # a tuple: made once per follower per tick, it must be cheap
    """Range l_ij (m), bearing psi_ij (rad, from the follower's heading) and relative
    heading beta_ij = theta_i - theta_j (rad) of a follower's leader, measured at t."""

    tick: Count
    t: Finite
    l: Range
    psi: Finite
    beta: Finite


class Command(NamedTuple):
    """A (v, w) command computed at tick `tick` (time t): v in m/s, w in rad/s."""

    tick: Count
    t: Finite
    v: Finite
    w: Finite


_WIRE: dict[str, Any] = {"frozen": True, "gc": False, "omit_defaults": True,
                         "tag_field": "schema", "tag": SCHEMA_VERSION}


class SensorMsg(msgspec.Struct, **_WIRE):
    """World -> robot, once per tick."""

    tick: Count
    t: Finite  # simulated time of the tick, s
    readings: Annotated[tuple[Reading, ...], Meta(max_length=MAX_ITEMS)]  # none for the head
    lead_expected: bool  # lockstep: the leader takes part in this tick, wait for its command


class CommandMsg(msgspec.Struct, **_WIRE):
    """Robot -> world and its follower (`cmd`), once per answered tick. Link faults act
    where it is received (issue 14), so on the wire `commands` is what the robot sent."""

    tick: Count  # the sensor tick this message answers
    t: Finite
    commands: Annotated[tuple[Command, ...], Meta(max_length=MAX_ITEMS)]
    sent: tuple[Finite, Finite] | None = None  # the command as sent, for recording
    # The robot's own stop (silence): straight to the wheels past the link's faults; a
    # follower does not take it as its leader's velocity.
    stop: bool = False


Frame = Annotated[bytes, Meta(max_length=MAX_FRAME_BYTES)]


class CanMsg(msgspec.Struct, **_WIRE):
    """CAN frames on ``robot/<id>/can/tx`` (robot -> drivers) or ``.../can/rx`` (drivers ->
    robot), each frame in the compact binary form of `fleet.wire.can_codec.pack_frame`."""

    tick: Count
    t: Finite
    frames: Annotated[tuple[Frame, ...], Meta(max_length=MAX_ITEMS)]
    sent: tuple[Finite, Finite] | None = None  # tx only: (v, w) as sent, for recording
    # Drive start-up/shutdown frames, outside the tick clock: the world's drivers take them
    # at once and answer with their heartbeats (docs/contract.md, "CAN lifecycle").
    lifecycle: bool = False
    stop: bool = False  # tx only: the robot's own stop, as in `CommandMsg`


class _OtherSchema(msgspec.Struct, tag_field="schema", tag=-1):
    """Never sent: with it the decoders take a union, and a union needs the tag, so a
    message without ``schema`` is refused (a lone tagged Struct would let it pass)."""


def _plain_number(value: Any) -> Any:
    """A numpy scalar (a world's arithmetic) goes on the wire as the number it is."""
    item = getattr(value, "item", None)
    if item is not None and getattr(value, "shape", None) == ():
        return item()
    raise TypeError(f"no wire form for {type(value).__name__}")


_encoder = msgspec.msgpack.Encoder(enc_hook=_plain_number)
encode = _encoder.encode  # any of the messages above, to msgpack bytes
_decoders: dict[type, msgspec.msgpack.Decoder[Any]] = {
    cls: msgspec.msgpack.Decoder(cls | _OtherSchema) for cls in (SensorMsg, CommandMsg, CanMsg)}


def fast_sensor(payload: bytes) -> SensorMsg | None:
    """The message if it keeps the contract, else None (the caller says why)."""
    try:
        msg = _decoders[SensorMsg].decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    return msg if type(msg) is SensorMsg else None


def fast_command(payload: bytes) -> CommandMsg | None:
    try:
        msg = _decoders[CommandMsg].decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    return msg if type(msg) is CommandMsg else None


def fast_can(payload: bytes) -> CanMsg | None:
    try:
        msg = _decoders[CanMsg].decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    return msg if type(msg) is CanMsg else None


def refusal(cls: type, payload: bytes) -> str:
    """msgspec's own words for why `payload` is no `cls` (when the slow check found none)."""
    try:
        _decoders[cls].decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        return str(exc)
    return f"not a {cls.__name__}"
