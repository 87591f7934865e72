"""The world's Zenoh declarations, in the order a robot relies on: every subscriber before
the publishers, the world's liveliness token last, so that a robot that sees the token
finds the world listening. Each is undeclared by the caller's `ExitStack` on the way out."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from fleet.node.idclaim import IdAllocator, serve_claims
from fleet.node.inbox import Inbox
from fleet.node.links import LinkCounters
from fleet.node.session import JSON, MSGPACK
from fleet.scenario.config import ScenarioConfig
from fleet.wire.keys import Keys
from fleet.world.answers import Answers
from fleet.world.backend import WorldBackend
from fleet.world.guard import WorldGuard
from fleet.world.sensing import SensorSide

if TYPE_CHECKING:  # python-can and cantools only in a run with CAN on
    from fleet.world.can_side import CanSide


@dataclass
class Declared:
    """What the shell uses of its declarations per tick."""

    sensors: SensorSide
    control: Any  # zenoh.Publisher of the control messages (the run's end)
    truth: Any  # zenoh.Publisher of the ground truth, one message per tick
    can: CanSide | None  # with CAN wheels only


def declare_world(session: zenoh.Session, stack: contextlib.ExitStack, *,
                  config: ScenarioConfig, backend: WorldBackend, keys: Keys,
                  counters: LinkCounters, inbox: Inbox, answers: Answers, guard: WorldGuard,
                  out_dir: Path, resume: bool,
                  status: Callable[[], dict[str, Any]]) -> Declared:
    enter = stack.enter_context
    robot_ids = backend.robot_ids
    enter(session.declare_subscriber(keys.control(), guard.on_control))
    enter(session.declare_subscriber(keys.all_commands(), answers.callback("cmd")))
    can = None
    if backend.kind.can_wheels:
        enter(session.declare_subscriber(keys.all_can_tx(), answers.callback("can")))
        from fleet.world.can_side import CanSide  # python-can: with CAN on only

        can = CanSide(config, backend, keys, counters, out_dir, resume, stack, session)
    enter(session.declare_subscriber(keys.all_stats(), inbox.samples("stats")))
    enter(session.liveliness().declare_subscriber(
        keys.alive_robots(), inbox.tokens("joined", "left"), history=True))
    sensors = SensorSide(config, robot_ids, keys, counters, inbox, stack, session)
    control = enter(session.declare_publisher(keys.control(), encoding=MSGPACK))
    truth = enter(session.declare_publisher(keys.truth(), encoding=MSGPACK))
    enter(session.declare_queryable(keys.status(), status_replier(keys, status)))
    enter(serve_claims(session, keys, IdAllocator(robot_ids),
                       lambda key, robot, refusal: inbox.put(
                           "claim", key, json.dumps([robot, refusal]).encode())))
    enter(session.liveliness().declare_token(keys.alive_world()))
    return Declared(sensors, control, truth, can)


def status_replier(keys: Keys, status: Callable[[], dict[str, Any]]
                   ) -> Callable[[zenoh.Query], None]:
    """The `fleet status` queryable's callback: the snapshot as JSON (Zenoh's thread)."""
    def on_query(query: zenoh.Query) -> None:
        try:
            payload = json.dumps(status())
        except RuntimeError:  # a dict changed size under us: the next query gets it
            payload = json.dumps({"run_id": keys.run_id, "busy": True})
        query.reply(keys.status(), payload, encoding=JSON)
    return on_query
