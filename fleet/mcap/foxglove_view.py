"""A run as Foxglove's well-known messages: what its 3D, Plot and Log panels show as they are.

One converter for both paths, the recording (`fleet.mcap.foxglove_file`) and the live
WebSocket server (`fleet.mcap.live`): it turns the run's wire messages (the world's
`TruthMsg` each tick, the CAN frames, the events) into `ViewMessage`s, each a topic, a
schema and the encoded bytes, and a sink writes them to an MCAP channel or a live channel.

Topics (stable across runs: the run id is in the file's metadata, never in a topic):

* ``/tf`` (foxglove.FrameTransforms): ``world`` -> ``robot_<k>`` for every robot, and
  ``world`` -> ``ellipses``, the frame where the constraint ellipses are drawn.
* ``/scene`` (foxglove.SceneUpdate): each robot's body and heading arrow, the
  leader -> follower links, the desired position ``d`` behind each leader.
* ``/ellipses`` (foxglove.SceneUpdate): each follower's constraint v^2/a^2 + w^2/b^2 = 1 in
  its (v, w) plane, with the command it sent as a point (axes: v along x, w along y).
* ``/errors/<leader>_<follower>`` (JSON): t, x_err, y_err, E -- plottable.
* ``/commands/<robot>`` (JSON): t, the command as sent and as applied, its ellipse value.
* ``/can/<node>/<message>`` (JSON): the decoded signals of each ODrive frame, per CAN node.
* ``/events`` (foxglove.Log): the run's events (faults, robots lost and back, the end).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from foxglove import messages as fg

from fleet.wire import can_codec
from fleet.wire.truth_msg import TruthMsg

WORLD_FRAME = "world"
ELLIPSE_FRAME = "ellipses"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
ELLIPSES_TOPIC = "/ellipses"
EVENTS_TOPIC = "/events"
ELLIPSE_POINTS = 64
ELLIPSE_ORIGIN = (0.0, -12.0)  # m in the world: beside the column, not on it
ELLIPSE_GAP = 1.0  # between two followers' ellipses, in units of v (m/s)
BODY_RADIUS = 0.15  # m: how big a robot is drawn
WARNING_EVENTS = ("robot_lost", "robot_killed", "world_killed", "process_fault",
                  "partition", "robot_left")


@dataclass(frozen=True)
class SchemaDef:
    """What a channel needs: the schema's name, encoding and bytes, the message encoding."""

    name: str
    encoding: str  # "protobuf" or "jsonschema"
    data: bytes
    message_encoding: str  # "protobuf" or "json"


@dataclass(frozen=True)
class ViewMessage:
    topic: str
    schema: SchemaDef
    data: bytes
    log_time_ns: int


def _json_schema(title: str, fields: dict[str, str]) -> SchemaDef:
    properties = {name: {"type": kind} for name, kind in fields.items()}
    body = {"title": title, "type": "object", "properties": properties}
    return SchemaDef(title, "jsonschema", json.dumps(body).encode(), "json")


def _well_known(cls: Any) -> SchemaDef:
    schema = cls.get_schema()
    return SchemaDef(schema.name, schema.encoding, bytes(schema.data), "protobuf")


FRAME_TRANSFORMS = _well_known(fg.FrameTransforms)
SCENE_UPDATE = _well_known(fg.SceneUpdate)
LOG = _well_known(fg.Log)
PAIR_ERROR = _json_schema("fleet.PairError", {"t": "number", "leader": "integer",
                                              "follower": "integer", "x_err": "number",
                                              "y_err": "number", "E": "number"})
COMMAND = _json_schema("fleet.RobotCommand", {
    "t": "number", "robot": "integer", "v_sent": "number", "w_sent": "number",
    "v": "number", "w": "number", "ellipse": "number"})
CAN_SIGNALS = _json_schema("fleet.CanSignals", {
    "t": "number", "robot": "integer", "node": "integer", "direction": "string",
    "message": "string", "error": "string"})

#: The well-known schemas a recording holds (the test and the layout rely on these names).
WELL_KNOWN = (FRAME_TRANSFORMS.name, SCENE_UPDATE.name, LOG.name)


def _stamp(ns: int) -> fg.Timestamp:
    return fg.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _yaw(theta: float) -> fg.Quaternion:
    return fg.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))


def _pose(x: float, y: float, theta: float = 0.0) -> fg.Pose:
    return fg.Pose(position=fg.Vector3(x=x, y=y, z=0.0), orientation=_yaw(theta))


def _color(r: float, g: float, b: float, a: float = 1.0) -> fg.Color:
    return fg.Color(r=r, g=g, b=b, a=a)


_COLORS = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5))


def _palette(n: int, alpha: float = 1.0) -> fg.Color:
    return _color(*_COLORS[n % len(_COLORS)], alpha)


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def frame_of(robot: int) -> str:
    return f"robot_{robot}"


def error_topic(leader: int, follower: int) -> str:
    return f"/errors/{leader}_{follower}"


def command_topic(robot: int) -> str:
    return f"/commands/{robot}"


def can_topic(node: int, message: str) -> str:
    return f"/can/{node}/{message}"


def _json(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


# What does not change from tick to tick is built once: a tick costs what moves.


@lru_cache(maxsize=256)
def _body(n: int, robot: int
          ) -> tuple[list[fg.CylinderPrimitive], list[fg.ArrowPrimitive], list[fg.TextPrimitive]]:
    """A robot's disc, its heading arrow (along the frame's x: the robot's heading), its id."""
    color = _palette(n)
    return ([fg.CylinderPrimitive(
                pose=_pose(0.0, 0.0), size=fg.Vector3(x=2 * BODY_RADIUS, y=2 * BODY_RADIUS,
                                                      z=0.05),
                bottom_scale=1.0, top_scale=1.0, color=color)],
            [fg.ArrowPrimitive(pose=_pose(0.0, 0.0), shaft_length=2 * BODY_RADIUS,
                               shaft_diameter=0.04, head_length=0.12, head_diameter=0.1,
                               color=color)],
            [fg.TextPrimitive(pose=_pose(0.0, BODY_RADIUS + 0.1), billboard=True,
                              font_size=14.0, scale_invariant=True, color=color,
                              text=str(robot))])


@lru_cache(maxsize=256)
def _ellipse_lines(n: int, cx: float, a: float, b: float) -> list[fg.LinePrimitive]:
    """The constraint v^2/a^2 + w^2/b^2 = 1 around (cx, 0), and its axes."""
    outline = [fg.Point3(x=cx + a * math.cos(2 * math.pi * i / ELLIPSE_POINTS),
                         y=b * math.sin(2 * math.pi * i / ELLIPSE_POINTS), z=0.0)
               for i in range(ELLIPSE_POINTS + 1)]
    axes = [fg.Point3(x=cx - a, y=0.0, z=0.0), fg.Point3(x=cx + a, y=0.0, z=0.0),
            fg.Point3(x=cx, y=-b, z=0.0), fg.Point3(x=cx, y=b, z=0.0)]
    return [fg.LinePrimitive(type=fg.LinePrimitiveLineType.LineStrip, thickness=0.03,
                             points=outline, color=_palette(n)),
            fg.LinePrimitive(type=fg.LinePrimitiveLineType.LineList, thickness=0.01,
                             points=axes, color=_color(0.5, 0.5, 0.5, 0.6))]


@lru_cache(maxsize=256)
def _ellipse_label(n: int, robot: int, cx: float, b: float) -> list[fg.TextPrimitive]:
    return [fg.TextPrimitive(pose=_pose(cx, b + 0.4), billboard=True, font_size=14.0,
                             scale_invariant=True, color=_palette(n),
                             text=f"robot {robot}: (v, w)")]


def view_truth(msg: TruthMsg, log_time_ns: int) -> list[ViewMessage]:
    """The /tf, /scene, /ellipses, /errors/* and /commands/* messages of one tick."""
    stamp = _stamp(log_time_ns)
    out: list[ViewMessage] = []

    def emit(topic: str, schema: SchemaDef, data: bytes) -> None:
        out.append(ViewMessage(topic, schema, data, log_time_ns))

    transforms = [fg.FrameTransform(timestamp=stamp, parent_frame_id=WORLD_FRAME,
                                    child_frame_id=frame_of(r.robot),
                                    translation=fg.Vector3(x=r.x, y=r.y, z=0.0),
                                    rotation=_yaw(r.theta)) for r in msg.robots]
    transforms.append(fg.FrameTransform(
        timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=ELLIPSE_FRAME,
        translation=fg.Vector3(x=ELLIPSE_ORIGIN[0], y=ELLIPSE_ORIGIN[1], z=0.0),
        rotation=_yaw(0.0)))
    emit(TF_TOPIC, FRAME_TRANSFORMS, fg.FrameTransforms(transforms=transforms).encode())

    entities = []
    by_id = {r.robot: r for r in msg.robots}
    for n, r in enumerate(msg.robots):
        cylinders, arrows, texts = _body(n, r.robot)
        entities.append(fg.SceneEntity(
            timestamp=stamp, frame_id=frame_of(r.robot), id=f"robot/{r.robot}",
            frame_locked=True, cylinders=cylinders, arrows=arrows, texts=texts))
        leader = by_id.get(r.robot - 1)
        if leader is None:
            continue
        # The desired position of this follower: d behind its leader, on the leader's heading.
        gx = leader.x - r.d * math.cos(leader.theta)
        gy = leader.y - r.d * math.sin(leader.theta)
        entities.append(fg.SceneEntity(
            timestamp=stamp, frame_id=WORLD_FRAME, id=f"link/{leader.robot}_{r.robot}",
            lines=[fg.LinePrimitive(
                type=fg.LinePrimitiveLineType.LineStrip, thickness=0.02,
                points=[fg.Point3(x=leader.x, y=leader.y, z=0.0),
                        fg.Point3(x=r.x, y=r.y, z=0.0)],
                color=_color(0.6, 0.6, 0.6, 0.8))],
            spheres=[fg.SpherePrimitive(pose=_pose(gx, gy),
                                        size=fg.Vector3(x=0.12, y=0.12, z=0.12),
                                        color=_palette(n, 0.4))]))
    emit(SCENE_TOPIC, SCENE_UPDATE, fg.SceneUpdate(entities=entities).encode())

    ellipses = []
    offset = 0.0
    for n, r in enumerate(msg.robots):
        if r.robot == msg.robots[0].robot:
            continue  # the head follows its trajectory, not a command in an ellipse
        color = _palette(n)
        cx = offset + r.a
        offset += 2 * r.a + ELLIPSE_GAP
        spheres = []
        if r.sent is not None:
            spheres.append(fg.SpherePrimitive(pose=_pose(cx + r.sent[0], r.sent[1]),
                                              size=fg.Vector3(x=0.15, y=0.15, z=0.15),
                                              color=color))
        ellipses.append(fg.SceneEntity(
            timestamp=stamp, frame_id=ELLIPSE_FRAME, id=f"ellipse/{r.robot}",
            lines=_ellipse_lines(n, cx, r.a, r.b),
            spheres=spheres,
            texts=_ellipse_label(n, r.robot, cx, r.b)))
    emit(ELLIPSES_TOPIC, SCENE_UPDATE, fg.SceneUpdate(entities=ellipses).encode())

    for e in msg.errors:
        emit(error_topic(e.leader, e.follower), PAIR_ERROR, _json({
            "t": msg.t, "leader": e.leader, "follower": e.follower, "x_err": e.x_err,
            "y_err": e.y_err, "E": math.hypot(e.x_err, e.y_err)}))
    for r in msg.robots:
        v_sent, w_sent = r.sent if r.sent is not None else (None, None)
        ellipse = (v_sent ** 2 / r.a ** 2 + w_sent ** 2 / r.b ** 2
                   if v_sent is not None and w_sent is not None and r.a > 0 and r.b > 0
                   else None)
        emit(command_topic(r.robot), COMMAND, _json({
            "t": msg.t, "robot": r.robot, "v_sent": _finite(v_sent),
            "w_sent": _finite(w_sent), "v": _finite(r.v), "w": _finite(r.w),
            "ellipse": _finite(ellipse)}))
    return out


def view_can(robot: int, direction: str, t: float, frames: Iterable[bytes], log_time_ns: int
             ) -> Iterator[ViewMessage]:
    """The decoded signals of each frame of one `CanMsg` (``tx``: robot -> drivers, ``rx``:
    drivers -> robot); a frame that does not decode is shown with why."""
    for packed in frames:
        try:
            decoded = can_codec.decode_frame(can_codec.unpack_frame(packed))
        except ValueError as exc:  # FrameError is one: the frame is shown with why
            yield ViewMessage(f"/can/robot_{robot}/undecoded", CAN_SIGNALS, _json({
                "t": t, "robot": robot, "node": -1, "direction": direction,
                "message": "", "error": str(exc)}), log_time_ns)
            continue
        yield ViewMessage(can_topic(decoded.node_id, decoded.name), CAN_SIGNALS, _json({
            "t": t, "robot": robot, "node": decoded.node_id, "direction": direction,
            "message": decoded.name,
            **{k: _finite(float(v)) for k, v in decoded.signals.items()}}), log_time_ns)


def view_event(line: str, log_time_ns: int) -> ViewMessage | None:
    """One events.jsonl line as a foxglove.Log; None for a line that is not an event."""
    try:
        event = json.loads(line)
    except ValueError:
        return None
    if not isinstance(event, dict):
        return None
    kind = str(event.get("kind", "event"))
    level = fg.LogLevel.Warning if kind in WARNING_EVENTS else fg.LogLevel.Info
    return view_log(f"{kind} {event.get('target', '')}: "
                    f"{json.dumps({k: v for k, v in event.items() if k != 'wall'})}",
                    log_time_ns, level)


def view_log(text: str, log_time_ns: int, level: Any = None) -> ViewMessage:
    msg = fg.Log(timestamp=_stamp(log_time_ns),
                 level=fg.LogLevel.Info if level is None else level,
                 message=text, name="fleet.world", file="", line=0)
    return ViewMessage(EVENTS_TOPIC, LOG, msg.encode(), log_time_ns)
