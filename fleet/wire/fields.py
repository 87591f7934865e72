"""A message read field by field: the slow path that names what is wrong.

A good message is decoded and checked in C (`fleet.wire.messages`); a refused one is read
again here, as a plain msgpack map, to raise the `MessageError` that names the field and
the rule it breaks. The maps the world sends without a Struct (control, stats, truth) are
packed and read with the same helpers.
"""

from __future__ import annotations

import math
from typing import Any, NoReturn

import msgpack

from fleet.wire.messages import (
    MAX_FRAME_BYTES,
    MAX_ITEMS,
    SCHEMA_VERSION,
    Command,
    Reading,
    refusal,
)

# A message's size on receipt: the largest legal one (MAX_ITEMS readings, or a robot's
# stats) is a few KiB; more is refused before it is unpacked.
MAX_PAYLOAD_BYTES = 64 * 1024
QUOTE_CHARS = 48  # an error quotes at most this much of an offending value or key


def quote(value: Any, limit: int = QUOTE_CHARS) -> str:
    """`repr(value)` cut to `limit` characters: an error line must not carry a hostile
    megabyte (issue 15: 200 such messages made 210 MB of logs)."""
    if isinstance(value, (str, bytes, bytearray, list, tuple)) and len(value) > limit:
        shown = repr(value[:limit])
        return f"{shown[:limit]}... ({len(value)} long)"
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} chars)"


class MessageError(ValueError):
    """A message that breaks the contract: names the topic and the field."""

    def __init__(self, topic: str, field: str, rule: str) -> None:
        topic = topic if len(topic) <= 2 * QUOTE_CHARS else quote(topic, 2 * QUOTE_CHARS)
        super().__init__(f"{topic}: field {field!r}: {rule}")
        self.topic = topic
        self.field = field
        self.rule = rule


def pack(body: dict[str, Any]) -> bytes:
    packed: bytes = msgpack.packb({"schema": SCHEMA_VERSION, **body}, use_bin_type=True)
    return packed


def refuse(topic: str, cls: type, payload: bytes) -> NoReturn:
    """The slow check found nothing that msgspec refused: say it in msgspec's words."""
    raise MessageError(topic, "<payload>", quote(refusal(cls, payload), 2 * QUOTE_CHARS))


def check_size(topic: str, payload: bytes) -> None:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MessageError(topic, "<payload>", f"{len(payload)} bytes, more than the "
                                               f"{MAX_PAYLOAD_BYTES} a message may have")


def unpack(topic: str, payload: bytes) -> dict[str, Any]:
    check_size(topic, payload)
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise MessageError(topic, "<payload>", f"not msgpack ({type(exc).__name__})") from exc
    if not isinstance(body, dict):
        raise MessageError(topic, "<payload>", f"expected a map, got {type(body).__name__}")
    if body.get("schema") != SCHEMA_VERSION:
        raise MessageError(topic, "schema",
                           f"expected {SCHEMA_VERSION}, got {quote(body.get('schema'))}")
    return body


def int_field(topic: str, value: Any, field: str) -> int:
    if type(value) is not int or value < 0:
        raise MessageError(topic, field, f"expected an integer >= 0, got {quote(value)}")
    return value


def finite_field(topic: str, value: Any, field: str) -> float:
    if type(value) not in (float, int) or not math.isfinite(value):
        raise MessageError(topic, field, f"expected a finite number, got {quote(value)}")
    return float(value)


def items_field(topic: str, body: dict[str, Any], field: str, width: int) -> list[list[Any]]:
    items = body.get(field)
    if not isinstance(items, list) or len(items) > MAX_ITEMS:
        raise MessageError(topic, field, f"expected a list of at most {MAX_ITEMS} items, "
                                         f"got {type(items).__name__}")
    for n, item in enumerate(items):
        if not isinstance(item, list) or len(item) != width:
            raise MessageError(topic, f"{field}[{n}]", f"expected a list of {width} numbers, "
                                                       f"got {quote(item)}")
    return items


def flag_field(topic: str, body: dict[str, Any], field: str) -> bool:
    value = body.get(field, False)
    if type(value) is not bool:
        raise MessageError(topic, field, f"expected true or false, got {quote(value)}")
    return value


def check_can(topic: str, payload: bytes) -> None:
    body = unpack(topic, payload)
    frames = body.get("frames")
    if not isinstance(frames, list) or len(frames) > MAX_ITEMS or not all(
            isinstance(f, bytes) and len(f) <= MAX_FRAME_BYTES for f in frames):
        raise MessageError(topic, "frames", f"expected a list of at most {MAX_ITEMS} byte "
                                            "strings")
    sent = body.get("sent")
    if sent is not None:
        if not isinstance(sent, list) or len(sent) != 2:
            raise MessageError(topic, "sent", f"expected [v, w], got {quote(sent)}")
        sent = (finite_field(topic, sent[0], "sent[0]"), finite_field(topic, sent[1], "sent[1]"))
    flag_field(topic, body, "lifecycle")
    flag_field(topic, body, "stop")
    int_field(topic, body.get("tick"), "tick")
    finite_field(topic, body.get("t"), "t")


def check_sensor(topic: str, payload: bytes) -> None:
    """Raise the `MessageError` that names what is wrong with a refused sensor message."""
    body = unpack(topic, payload)
    readings = []
    for n, item in enumerate(items_field(topic, body, "readings", 5)):
        where = f"readings[{n}]"
        tick = int_field(topic, item[0], f"{where}[0]")
        t, l_ij, psi, beta = (finite_field(topic, x, f"{where}[{i + 1}]")
                              for i, x in enumerate(item[1:]))
        if l_ij < 0:
            raise MessageError(topic, f"{where}[2]", f"range must be >= 0, got {quote(l_ij)}")
        readings.append(Reading(tick, t, l_ij, psi, beta))
    lead_expected = body.get("lead_expected")
    if not isinstance(lead_expected, bool):
        raise MessageError(topic, "lead_expected",
                           f"expected true/false, got {quote(lead_expected)}")
    int_field(topic, body.get("tick"), "tick")
    finite_field(topic, body.get("t"), "t")


def check_command(topic: str, payload: bytes) -> None:
    body = unpack(topic, payload)
    commands = []
    for n, item in enumerate(items_field(topic, body, "commands", 4)):
        where = f"commands[{n}]"
        tick = int_field(topic, item[0], f"{where}[0]")
        t, v, w = (finite_field(topic, x, f"{where}[{i + 1}]") for i, x in enumerate(item[1:]))
        commands.append(Command(tick, t, v, w))
    sent = body.get("sent")
    if sent is not None:
        if not isinstance(sent, list) or len(sent) != 2:
            raise MessageError(topic, "sent", f"expected [v, w], got {quote(sent)}")
        sent = (finite_field(topic, sent[0], "sent[0]"), finite_field(topic, sent[1], "sent[1]"))
    flag_field(topic, body, "stop")
    int_field(topic, body.get("tick"), "tick")
    finite_field(topic, body.get("t"), "t")

