"""The message contract: round trips, and every malformed message raises MessageError."""

from __future__ import annotations

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet.wire.contract import (
    Command,
    CommandMsg,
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
from fleet.wire.keys import Keys

TOPIC = "fleet/test/robot/2/cmd"


def test_round_trips() -> None:
    sensor = SensorMsg(7, 0.07, (Reading(7, 0.07, 1.2, -0.1, 0.3),), True)
    assert decode_sensor(TOPIC, encode_sensor(sensor)) == sensor
    head = SensorMsg(0, 0.0, (), False)
    assert decode_sensor(TOPIC, encode_sensor(head)) == head
    cmd = CommandMsg(3, 0.03, (Command(3, 0.03, 0.5, -0.25), Command(1, 0.01, 0.1, 0.0)),
                     (0.5, -0.25))
    assert decode_command(TOPIC, encode_command(cmd)) == cmd
    empty = CommandMsg(4, 0.04, ())
    assert decode_command(TOPIC, encode_command(empty)) == empty


def cmd_body(**changes: object) -> dict:
    body = {"schema": 1, "tick": 0, "t": 0.0, "commands": [[0, 0.0, 0.1, 0.2]]}
    body.update(changes)
    return body


@pytest.mark.parametrize(("body", "field"), [
    (cmd_body(schema=2), "schema"),
    (cmd_body(tick=-1), "tick"),
    (cmd_body(tick=True), "tick"),
    (cmd_body(commands=[[0, 0.0, float("nan"), 0.0]]), "commands[0][2]"),
    (cmd_body(commands=[[0, 0.0, 0.0, "fast"]]), "commands[0][3]"),
    (cmd_body(commands=[[0, 0.0, 0.0]]), "commands[0]"),
    (cmd_body(commands=None), "commands"),
    (cmd_body(commands=[[0, 0.0, 0.0, 0.0]] * 65), "commands"),
    (cmd_body(sent=[1.0]), "sent"),
    # Every float finite, the envelope's too (checked by msgspec as it decodes, issue 14)
    (cmd_body(t=float("nan")), "t"),
    (cmd_body(t=float("-inf")), "t"),
    (cmd_body(commands=[[0, float("inf"), 0.0, 0.0]]), "commands[0][1]"),
    (cmd_body(sent=[1.0, float("inf")]), "sent[1]"),
])
def test_bad_commands_name_the_field(body: dict, field: str) -> None:
    with pytest.raises(MessageError) as info:
        decode_command(TOPIC, msgpack.packb(body))
    assert info.value.field == field and info.value.topic == TOPIC


def test_bad_readings_name_the_field() -> None:
    body = {"schema": 1, "tick": 0, "t": 0.0, "lead_expected": True,
            "readings": [[0, 0.0, 1.0, float("inf"), 0.0]]}
    with pytest.raises(MessageError, match=r"readings\[0\]\[3\]"):
        decode_sensor(TOPIC, msgpack.packb(body))
    body["readings"] = [[0, 0.0, -1.0, 0.0, 0.0]]
    with pytest.raises(MessageError, match="range must be >= 0"):
        decode_sensor(TOPIC, msgpack.packb(body))
    body["readings"], body["t"] = [], float("nan")
    with pytest.raises(MessageError, match="field 't': expected a finite number, got nan"):
        decode_sensor(TOPIC, msgpack.packb(body))
    body["t"] = 0.0
    body["readings"], body["lead_expected"] = [], 1
    with pytest.raises(MessageError, match="lead_expected"):
        decode_sensor(TOPIC, msgpack.packb(body))


@given(st.binary(max_size=64))
def test_any_bytes_either_decode_or_raise_message_error(data: bytes) -> None:
    def stats_of_robot_1(topic: str, payload: bytes) -> object:
        return decode_stats(topic, payload, 1)

    for decode in (decode_command, decode_sensor, decode_control, stats_of_robot_1):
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
