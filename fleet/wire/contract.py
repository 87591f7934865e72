"""The topic contract between a world and the robots: key expressions and message schemas.

A world is anything that honours this module (docs/contract.md says it in prose). Every key
lives under a per-run prefix ``fleet/<run_id>``. Messages are msgpack maps carrying a
``schema`` version; every received message is validated here and a bad one raises
`MessageError`, which the receiver counts and drops. The messages are msgspec Structs
(`fleet.wire.messages`): a good message is decoded and checked in C; a bad one is read again
here, slowly, to name the field and the rule it breaks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NoReturn

import msgpack

from fleet.wire.messages import (
    MAX_FRAME_BYTES,
    MAX_ITEMS,
    SCHEMA_VERSION,
    CanMsg,
    Command,
    CommandMsg,
    Reading,
    SensorMsg,
    encode,
    fast_can,
    fast_command,
    fast_sensor,
    refusal,
)

__all__ = ["MAX_FRAME_BYTES", "MAX_ITEMS", "SCHEMA_VERSION", "CanMsg", "Command", "CommandMsg",
           "Reading", "SensorMsg"]

ROOT = "fleet"
# A message's size on receipt: the largest legal one (MAX_ITEMS readings, or a robot's
# stats) is a few KiB; more is refused before it is unpacked.
MAX_PAYLOAD_BYTES = 64 * 1024
QUOTE_CHARS = 48  # an error quotes at most this much of an offending value or key
T_EPS = 1e-9  # s: t and tick*dt are computed the same way on both sides, this is float slack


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


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run."""

    run_id: str

    def __post_init__(self) -> None:
        if not self.run_id or any(c in self.run_id for c in "/*$?#"):
            raise ValueError(f"run id must be a non-empty key chunk, got {quote(self.run_id)}")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run_id}"

    def sensor(self, robot: int) -> str:
        """World -> robot: the reading of the robot's leader (head: the clock only)."""
        return f"{self.prefix}/world/sensor/{robot}"

    def control(self) -> str:
        """World -> all: run control (end of run)."""
        return f"{self.prefix}/world/control"

    def command(self, robot: int) -> str:
        """Robot -> world and robot -> its follower (issue 14: one publication per tick):
        the (v, w) command the robot sends to its wheels, its follower's v_i."""
        return f"{self.prefix}/robot/{robot}/cmd"

    def all_commands(self) -> str:
        return f"{self.prefix}/robot/*/cmd"

    def leader_velocity(self, leader: int, can: bool) -> str:
        """What a follower of `leader` subscribes to: the leader's one publication per tick
        (its `cmd`, or its `can/tx` whose `sent` is the (v, w) it applies)."""
        return self.can_tx(leader) if can else self.command(leader)

    def can_tx(self, robot: int) -> str:
        """Robot -> its motor drivers (and its follower): CAN frames (Set_Input_Vel per
        wheel axis)."""
        return f"{self.prefix}/robot/{robot}/can/tx"

    def all_can_tx(self) -> str:
        return f"{self.prefix}/robot/*/can/tx"

    def can_rx(self, robot: int) -> str:
        """Motor drivers -> robot: CAN frames (Heartbeat, Get_Encoder_Estimates)."""
        return f"{self.prefix}/robot/{robot}/can/rx"

    def stats(self, robot: int) -> str:
        """Robot -> world: the robot's link counters, at the end of a run."""
        return f"{self.prefix}/robot/{robot}/stats"

    def all_stats(self) -> str:
        return f"{self.prefix}/robot/*/stats"

    def truth(self) -> str:
        """World -> observers (recorder, viewer): the ground truth of each tick, once per tick."""
        return f"{self.prefix}/world/truth"

    def status(self) -> str:
        """World queryable: the run's state (tick, robots' last tick, errors, link counters)."""
        return f"{self.prefix}/world/status"

    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    def alive_robot(self, robot: int) -> str:
        return f"{self.prefix}/alive/robot/{robot}"

    def alive_robots(self) -> str:
        return f"{self.prefix}/alive/robot/*"

    def alive_world(self) -> str:
        return f"{self.prefix}/alive/world"

    def alive_bridge(self, robot: int) -> str:
        """A CAN bridge's token: declared once it carries the robot's frames to its bus."""
        return f"{self.prefix}/alive/bridge/{robot}"

    def robot_of(self, key: str) -> int:
        """The robot id in a key under ``<prefix>/robot/<id>/...`` or ``alive/robot/<id>``."""
        parts = key.split("/")
        try:
            return int(parts[parts.index("robot") + 1])
        except (ValueError, IndexError) as exc:
            raise MessageError(key, "key", "expected .../robot/<integer id>/...") from exc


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


def _pack(body: dict[str, Any]) -> bytes:
    packed: bytes = msgpack.packb({"schema": SCHEMA_VERSION, **body}, use_bin_type=True)
    return packed


def encode_sensor(msg: SensorMsg) -> bytes:
    return encode(msg)


def encode_command(msg: CommandMsg) -> bytes:
    return encode(msg)


def encode_can(msg: CanMsg) -> bytes:
    return encode(msg)


def _refuse(topic: str, cls: type, payload: bytes) -> NoReturn:
    """The slow check found nothing that msgspec refused: say it in msgspec's words."""
    raise MessageError(topic, "<payload>", quote(refusal(cls, payload), 2 * QUOTE_CHARS))


def _size(topic: str, payload: bytes) -> None:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MessageError(topic, "<payload>", f"{len(payload)} bytes, more than the "
                                               f"{MAX_PAYLOAD_BYTES} a message may have")


def decode_can(topic: str, payload: bytes) -> CanMsg:
    """The envelope only: each frame is checked by the driver that takes it."""
    _size(topic, payload)
    msg = fast_can(payload)
    if msg is not None:
        return msg
    _check_can(topic, payload)
    _refuse(topic, CanMsg, payload)


def _check_can(topic: str, payload: bytes) -> None:
    body = _unpack(topic, payload)
    frames = body.get("frames")
    if not isinstance(frames, list) or len(frames) > MAX_ITEMS or not all(
            isinstance(f, bytes) and len(f) <= MAX_FRAME_BYTES for f in frames):
        raise MessageError(topic, "frames", f"expected a list of at most {MAX_ITEMS} byte "
                                            "strings")
    sent = body.get("sent")
    if sent is not None:
        if not isinstance(sent, list) or len(sent) != 2:
            raise MessageError(topic, "sent", f"expected [v, w], got {quote(sent)}")
        sent = (_finite(topic, sent[0], "sent[0]"), _finite(topic, sent[1], "sent[1]"))
    _flag(topic, body, "lifecycle")
    _flag(topic, body, "stop")
    _int(topic, body.get("tick"), "tick")
    _finite(topic, body.get("t"), "t")


def _flag(topic: str, body: dict[str, Any], field: str) -> bool:
    value = body.get(field, False)
    if type(value) is not bool:
        raise MessageError(topic, field, f"expected true or false, got {quote(value)}")
    return value


def encode_control(msg: ControlMsg) -> bytes:
    return _pack({"kind": msg.kind, "tick": msg.tick})


def encode_stats(robot: int, counters: dict[str, dict[str, int]], last_error: str, *,
                 controller_errors: int = 0) -> bytes:
    """`controller_errors`: ticks on which the robot's controller failed (robots.api)."""
    return _pack({"robot": robot, "links": counters, "last_error": last_error,
                  "controller_errors": controller_errors})


def _unpack(topic: str, payload: bytes) -> dict[str, Any]:
    _size(topic, payload)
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


def _int(topic: str, value: Any, field: str) -> int:
    if type(value) is not int or value < 0:
        raise MessageError(topic, field, f"expected an integer >= 0, got {quote(value)}")
    return value


def _finite(topic: str, value: Any, field: str) -> float:
    if type(value) not in (float, int) or not math.isfinite(value):
        raise MessageError(topic, field, f"expected a finite number, got {quote(value)}")
    return float(value)


def _items(topic: str, body: dict[str, Any], field: str, width: int) -> list[list[Any]]:
    items = body.get(field)
    if not isinstance(items, list) or len(items) > MAX_ITEMS:
        raise MessageError(topic, field, f"expected a list of at most {MAX_ITEMS} items, "
                                         f"got {type(items).__name__}")
    for n, item in enumerate(items):
        if not isinstance(item, list) or len(item) != width:
            raise MessageError(topic, f"{field}[{n}]", f"expected a list of {width} numbers, "
                                                       f"got {quote(item)}")
    return items


def decode_sensor(topic: str, payload: bytes) -> SensorMsg:
    _size(topic, payload)
    msg = fast_sensor(payload)
    if msg is not None:
        return msg
    _check_sensor(topic, payload)
    _refuse(topic, SensorMsg, payload)


def _check_sensor(topic: str, payload: bytes) -> None:
    """Raise the `MessageError` that names what is wrong with a refused sensor message."""
    body = _unpack(topic, payload)
    readings = []
    for n, item in enumerate(_items(topic, body, "readings", 5)):
        where = f"readings[{n}]"
        tick = _int(topic, item[0], f"{where}[0]")
        t, l_ij, psi, beta = (_finite(topic, x, f"{where}[{i + 1}]")
                              for i, x in enumerate(item[1:]))
        if l_ij < 0:
            raise MessageError(topic, f"{where}[2]", f"range must be >= 0, got {quote(l_ij)}")
        readings.append(Reading(tick, t, l_ij, psi, beta))
    lead_expected = body.get("lead_expected")
    if not isinstance(lead_expected, bool):
        raise MessageError(topic, "lead_expected",
                           f"expected true/false, got {quote(lead_expected)}")
    _int(topic, body.get("tick"), "tick")
    _finite(topic, body.get("t"), "t")


def decode_command(topic: str, payload: bytes) -> CommandMsg:
    _size(topic, payload)
    msg = fast_command(payload)
    if msg is not None:
        return msg
    _check_command(topic, payload)
    _refuse(topic, CommandMsg, payload)


def _check_command(topic: str, payload: bytes) -> None:
    body = _unpack(topic, payload)
    commands = []
    for n, item in enumerate(_items(topic, body, "commands", 4)):
        where = f"commands[{n}]"
        tick = _int(topic, item[0], f"{where}[0]")
        t, v, w = (_finite(topic, x, f"{where}[{i + 1}]") for i, x in enumerate(item[1:]))
        commands.append(Command(tick, t, v, w))
    sent = body.get("sent")
    if sent is not None:
        if not isinstance(sent, list) or len(sent) != 2:
            raise MessageError(topic, "sent", f"expected [v, w], got {quote(sent)}")
        sent = (_finite(topic, sent[0], "sent[0]"), _finite(topic, sent[1], "sent[1]"))
    _flag(topic, body, "stop")
    _int(topic, body.get("tick"), "tick")
    _finite(topic, body.get("t"), "t")


def decode_control(topic: str, payload: bytes) -> ControlMsg:
    body = _unpack(topic, payload)
    kind = body.get("kind")
    if kind not in ("end",):
        raise MessageError(topic, "kind", f"expected 'end', got {quote(kind)}")
    return ControlMsg(kind, _int(topic, body.get("tick"), "tick"))


def decode_stats(topic: str, payload: bytes, robot: int) -> tuple[dict[str, dict[str, int]], str]:
    """A robot's counters, from the key of robot `robot`: the key (which the ACL protects)
    says who speaks, the body must agree and may count only that robot's own links."""
    body = _unpack(topic, payload)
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
    return _int(topic, _unpack(topic, payload).get("controller_errors", 0), "controller_errors")


def newest(items: tuple[Any, ...]) -> Any:
    """The item with the largest t (the freshest data), or None."""
    return max(items, key=lambda item: item.t) if items else None


# --- link names, as counted and as fault patterns match them -----------------------------


def sensor_link(robot: int) -> str:
    return f"sensor/{robot}"


def command_link(robot: int) -> str:
    return f"cmd/{robot}"


def lead_link(leader: int, follower: int) -> str:
    return f"lead/{leader}->{follower}"


def can_tx_link(robot: int) -> str:
    return f"can/{robot}"


def can_rx_link(robot: int) -> str:
    return f"can/{robot}/rx"


def control_link(robot: int) -> str:
    """The world's control messages as robot `robot` receives them."""
    return f"control/{robot}"


def robot_links(robot: int) -> frozenset[str]:
    """The links robot `robot` has a side of, the only ones its stats may count."""
    return frozenset({sensor_link(robot), command_link(robot), can_tx_link(robot),
                      can_rx_link(robot), lead_link(robot - 1, robot),
                      lead_link(robot, robot + 1), control_link(robot)})
