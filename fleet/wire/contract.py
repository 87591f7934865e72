"""The topic contract between a world and the robots: the messages, their encoders and
decoders.

A world is anything that honours this contract (docs/contract.md says it in prose). Every
key lives under a per-run prefix ``fleet/<run_id>`` (`fleet.wire.keys`). Messages are
msgpack maps carrying a ``schema`` version; every received message is validated here and a
bad one raises `MessageError`, which the receiver counts and drops. The messages are msgspec
Structs (`fleet.wire.messages`): a good message is decoded and checked in C; a bad one is
read again, slowly, by `fleet.wire.fields` to name the field and the rule it breaks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from fleet.wire.fields import (
    QUOTE_CHARS,
    MessageError,
    check_can,
    check_command,
    check_sensor,
    check_size,
    int_field,
    pack,
    quote,
    refuse,
    unpack,
)
from fleet.wire.keys import (
    robot_links,
)
from fleet.wire.messages import (
    MAX_ITEMS,
    CanMsg,
    Command,
    CommandMsg,
    Reading,
    SensorMsg,
    encode,
    fast_can,
    fast_command,
    fast_sensor,
)

# The message API in one place: the Structs (`fleet.wire.messages`) and the error a decoder
# raises (`fleet.wire.fields`) are imported from here. The keys and link names are
# `fleet.wire.keys`'s.
__all__ = ["CanMsg", "Command", "CommandMsg", "MessageError", "Reading", "SensorMsg"]


# --- message schemas --------------------------------------------------------------------
#
# Each message has two parts. The envelope (`tick`, `t`, and for the world's flags) is the
# simulator's control plane: in lockstep it is what lets a tick end, and it always arrives.
# The data (`readings`, `commands`) is what crosses the link as a robot would see it: zero,
# one or several items per tick once faults delay, drop, duplicate or reorder them. A
# receiver uses the newest item it has (largest `t`).

# Reading, Command, SensorMsg, CommandMsg, CanMsg: `fleet.wire.messages`.


@dataclass(frozen=True)
class ControlMsg:
    kind: str  # "end": the run is over, send stats
    tick: int


def encode_sensor(msg: SensorMsg) -> bytes:
    return encode(msg)


def encode_command(msg: CommandMsg) -> bytes:
    return encode(msg)


def encode_can(msg: CanMsg) -> bytes:
    return encode(msg)


def encode_control(msg: ControlMsg) -> bytes:
    return pack({"kind": msg.kind, "tick": msg.tick})


def encode_stats(robot: int, counters: dict[str, dict[str, int]], last_error: str, *,
                 controller_errors: int = 0) -> bytes:
    """`controller_errors`: ticks on which the robot's controller failed (robots.api)."""
    return pack({"robot": robot, "links": counters, "last_error": last_error,
                 "controller_errors": controller_errors})


_M = TypeVar("_M", CanMsg, SensorMsg, CommandMsg)


def _decode(topic: str, payload: bytes, cls: type[_M], fast: Callable[[bytes], _M | None],
            check: Callable[[str, bytes], None]) -> _M:
    """The Struct decode is the check (in C); only a refused message is read again by the
    field-by-field `check`, which raises the `MessageError` that names the field."""
    check_size(topic, payload)
    msg = fast(payload)
    if msg is not None:
        return msg
    check(topic, payload)
    refuse(topic, cls, payload)


def decode_can(topic: str, payload: bytes) -> CanMsg:
    """The envelope only: each frame is checked by the driver that takes it."""
    return _decode(topic, payload, CanMsg, fast_can, check_can)


def decode_sensor(topic: str, payload: bytes) -> SensorMsg:
    return _decode(topic, payload, SensorMsg, fast_sensor, check_sensor)


def decode_command(topic: str, payload: bytes) -> CommandMsg:
    return _decode(topic, payload, CommandMsg, fast_command, check_command)


def decode_control(topic: str, payload: bytes) -> ControlMsg:
    body = unpack(topic, payload)
    kind = body.get("kind")
    if kind not in ("end",):
        raise MessageError(topic, "kind", f"expected 'end', got {quote(kind)}")
    return ControlMsg(kind, int_field(topic, body.get("tick"), "tick"))


def decode_stats(topic: str, payload: bytes, robot: int) -> tuple[dict[str, dict[str, int]], str]:
    """A robot's counters, from the key of robot `robot`: the key (which the ACL protects)
    says who speaks, the body must agree and may count only that robot's own links."""
    body = unpack(topic, payload)
    named = body.get("robot")
    if named != robot or type(named) is not int:
        raise MessageError(topic, "robot", f"the key is robot {robot}'s, the body names "
                                           f"{quote(named)}")
    links = body.get("links")
    if not isinstance(links, dict) or len(links) > MAX_ITEMS:
        raise MessageError(topic, "links", "expected {link: {counter: int}}")
    own = robot_links(robot)
    for name, counts in links.items():
        if name not in own:
            raise MessageError(topic, "links", f"robot {robot} may count only its own links, "
                                               f"got {quote(name)}")
        if not isinstance(counts, dict) or len(counts) > MAX_ITEMS or not all(
                isinstance(k, str) and len(k) <= QUOTE_CHARS and type(n) is int and n >= 0
                for k, n in counts.items()):
            raise MessageError(topic, f"links[{name}]", "expected {counter: integer >= 0}")
    last_error = body.get("last_error", "")
    if not isinstance(last_error, str):
        raise MessageError(topic, "last_error", f"expected a string, got {quote(last_error)}")
    return links, last_error[:4 * QUOTE_CHARS]


def decode_controller_errors(topic: str, payload: bytes) -> int:
    """The `controller_errors` count of a stats message (0 from a sender without it)."""
    body = unpack(topic, payload)
    return int_field(topic, body.get("controller_errors", 0), "controller_errors")


def newest(items: tuple[Any, ...]) -> Any:
    """The item with the largest t (the freshest data), or None."""
    if len(items) == 1:  # nearly every message: one item, no key function to call
        return items[0]
    return max(items, key=lambda item: item.t) if items else None

