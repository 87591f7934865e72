"""The world's ground truth on the wire (`world/truth`, once per tick): what only a world
with ground truth knows, for the recorder and the live viewer; nothing in the control loop
reads it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from fleet.wire.fields import MessageError, finite_field, int_field, items_field, pack, unpack
from fleet.wire.messages import MAX_ITEMS


class TruthRobot(NamedTuple):
    """One robot in a `TruthMsg`: its pose at t, the command the world applied over the tick,
    the command as the robot sent it (None: none arrived), and its limits (a, b) and d."""

    robot: int
    x: float
    y: float
    theta: float
    v: float
    w: float
    sent: tuple[float, float] | None
    a: float
    b: float
    d: float  # the desired distance behind its leader (0 for the head)


class TruthError(NamedTuple):
    """The ground-truth formation error (x_ij, y_ij) of one leader -> follower pair at t."""

    leader: int
    follower: int
    x_err: float
    y_err: float


@dataclass(frozen=True)
class TruthMsg:
    """World -> observers, once per tick: what only a world with ground truth knows. Nothing
    in the control loop reads it; the recorder and the live viewer draw it."""

    tick: int
    t: float
    robots: tuple[TruthRobot, ...]
    errors: tuple[TruthError, ...]
    events: tuple[str, ...] = ()  # events.jsonl lines written since the previous tick


def encode_truth(msg: TruthMsg) -> bytes:
    return pack({"tick": msg.tick, "t": msg.t,
                 "robots": [[r.robot, r.x, r.y, r.theta, r.v, r.w,
                             None if r.sent is None else list(r.sent), r.a, r.b, r.d]
                            for r in msg.robots],
                 "errors": [list(e) for e in msg.errors], "events": list(msg.events)})


def decode_truth(topic: str, payload: bytes) -> TruthMsg:
    body = unpack(topic, payload)
    robots = []
    for n, item in enumerate(items_field(topic, body, "robots", 10)):
        where = f"robots[{n}]"
        sent = item[6]
        if sent is not None:
            if not isinstance(sent, list) or len(sent) != 2:
                raise MessageError(topic, f"{where}[6]", f"expected [v, w] or nil, got {sent!r}")
            sent = (finite_field(topic, sent[0], f"{where}[6][0]"),
                    finite_field(topic, sent[1], f"{where}[6][1]"))
        x, y, theta, v, w = (finite_field(topic, item[i], f"{where}[{i}]") for i in range(1, 6))
        a, b, d = (finite_field(topic, item[i], f"{where}[{i}]") for i in range(7, 10))
        robots.append(TruthRobot(int_field(topic, item[0], f"{where}[0]"), x, y, theta, v, w,
                                 sent, a, b, d))
    errors = []
    for n, item in enumerate(items_field(topic, body, "errors", 4)):
        where = f"errors[{n}]"
        errors.append(TruthError(int_field(topic, item[0], f"{where}[0]"),
                                 int_field(topic, item[1], f"{where}[1]"),
                                 finite_field(topic, item[2], f"{where}[2]"),
                                 finite_field(topic, item[3], f"{where}[3]")))
    events = body.get("events", [])
    if not isinstance(events, list) or len(events) > MAX_ITEMS or not all(
            isinstance(e, str) for e in events):
        raise MessageError(topic, "events", f"expected at most {MAX_ITEMS} strings")
    return TruthMsg(int_field(topic, body.get("tick"), "tick"),
                    finite_field(topic, body.get("t"), "t"),
                    tuple(robots), tuple(errors), tuple(events))
