"""The message contract: round trips, and every malformed message raises MessageError."""

from __future__ import annotations

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet.contract import (
    CommandMsg,
    Keys,
    MessageError,
    Reading,
    SensorMsg,
    decode_command,
    decode_control,
    decode_sensor,
    decode_stats,
    encode_command,
    encode_sensor,
)

TOPIC = "fleet/test/robot/2/cmd"


def test_round_trips() -> None:
    sensor = SensorMsg(7, 0.07, Reading(1.2, -0.1, 0.3))
    assert decode_sensor(TOPIC, encode_sensor(sensor)) == sensor
    head = SensorMsg(0, 0.0, None)
    assert decode_sensor(TOPIC, encode_sensor(head)) == head
    cmd = CommandMsg(3, 0.03, 0.5, -0.25)
    assert decode_command(TOPIC, encode_command(cmd)) == cmd


@pytest.mark.parametrize(("body", "field"), [
    ({"schema": 2, "tick": 0, "t": 0.0, "v": 0.0, "w": 0.0}, "schema"),
    ({"schema": 1, "tick": -1, "t": 0.0, "v": 0.0, "w": 0.0}, "tick"),
    ({"schema": 1, "tick": 0, "t": 0.0, "v": float("nan"), "w": 0.0}, "v"),
    ({"schema": 1, "tick": 0, "t": 0.0, "v": 0.0, "w": "fast"}, "w"),
    ({"schema": 1, "tick": 0, "t": 0.0, "v": 0.0}, "w"),
    ({"schema": 1, "tick": True, "t": 0.0, "v": 0.0, "w": 0.0}, "tick"),
])
def test_bad_commands_name_the_field(body: dict, field: str) -> None:
    with pytest.raises(MessageError) as info:
        decode_command(TOPIC, msgpack.packb(body))
    assert info.value.field == field and info.value.topic == TOPIC


def test_bad_readings_name_the_field() -> None:
    body = {"schema": 1, "tick": 0, "t": 0.0, "reading": [1.0, float("inf"), 0.0]}
    with pytest.raises(MessageError, match=r"reading\[1\]"):
        decode_sensor(TOPIC, msgpack.packb(body))
    body["reading"] = [-1.0, 0.0, 0.0]
    with pytest.raises(MessageError, match="range must be >= 0"):
        decode_sensor(TOPIC, msgpack.packb(body))


@given(st.binary(max_size=64))
def test_any_bytes_either_decode_or_raise_message_error(data: bytes) -> None:
    for decode in (decode_command, decode_sensor, decode_control, decode_stats):
        try:
            decode(TOPIC, data)
        except MessageError:
            pass


def test_keys_live_under_the_run_prefix() -> None:
    keys = Keys("abc")
    assert keys.command(2) == "fleet/abc/robot/2/cmd"
    assert keys.robot_of(keys.alive_robot(5)) == 5
    with pytest.raises(ValueError):
        Keys("a/b")
    with pytest.raises(MessageError):
        keys.robot_of("fleet/abc/robot/x/cmd")
