"""The world's receive-side guard: what it refuses and how it says so (issue 15).

- Robots' answers: `tick`/`t` of the message and of every item against the world's own
  clock (`fleet.node.freshness`); a violating message is counted invalid and dropped.
- Stats: the robot is the one named by the key (which the ACL protects), never by the body.
- Control: a control message the world did not send is counted; in non-secure mode it still
  stops the robots (docs/security.md: that is what secure mode is for).
- The router: in client mode, robots' tokens all vanishing is a lost router, not lost robots.
- Log lines about refused messages are rate-limited; the summary counts every refusal.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any

import zenoh

from fleet.node.freshness import Freshness
from fleet.node.ratelog import RateLimitedLog
from fleet.wire.contract import CanMsg, CommandMsg, MessageError, decode_control, decode_stats
from fleet.wire.keys import Keys

if TYPE_CHECKING:  # for the annotations only
    from fleet.scenario.config import ScenarioConfig

log = logging.getLogger("fleet.world")

ROUTER_SETTLE_S = 0.3  # a client's router leaves its list ~50 ms after its tokens vanish


class RouterLost(Exception):
    """The world's session lost its router: every robot seems to leave at once."""


class RouterWatch:
    """Whether a client session still has its router. In peer mode there is none to lose."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        info = getattr(session, "info", None)  # an in-process session has no routers
        self.had_router = info is not None and bool(list(info.routers_zid()))

    def lost(self, settle: float = ROUTER_SETTLE_S) -> bool:
        """True once the router is gone. The tokens' DELETEs reach us before the router
        leaves the session's list, so a robot's leaving waits `settle` s for the verdict."""
        if not self.had_router:
            return False
        deadline = time.monotonic() + settle
        while True:
            if not list(self.session.info.routers_zid()):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)


class WorldGuard:
    def __init__(self, config: ScenarioConfig, keys: Keys, robot_ids: list[int]) -> None:
        # A robot answers a tick the world has opened: never ahead of the world's tick.
        self.fresh = Freshness.for_run(config, ahead=0)
        self.keys = keys
        self.robot_ids = set(robot_ids)
        self.log = RateLimitedLog(log)
        self.invalid: dict[str, int] = {"stats": 0, "control": 0}
        self.forged_control = 0
        self.sent_end = False
        self.router: RouterWatch | None = None

    # --- answers -------------------------------------------------------------------------

    def answer_rule(self, msg: CommandMsg | CanMsg, clock: int, held_tick: int) -> str | None:
        """The rule a robot's answer breaks, or None (CAN frames carry no tick of their own)."""
        items = msg.commands if isinstance(msg, CommandMsg) else ()
        return self.fresh.rule(msg.tick, msg.t, items, held_tick, clock)

    def refused(self, kind: str, exc: Exception | str) -> None:
        self.log.warning(kind, "dropped %s: %s", kind, exc)

    # --- stats ---------------------------------------------------------------------------

    def stats(self, key: str, payload: bytes) -> tuple[int, dict[str, dict[str, int]], str] | None:
        """A robot's stats, identity from the key; None (counted) if refused."""
        try:
            robot = self.keys.robot_of(key)
            if robot not in self.robot_ids:
                raise MessageError(key, "key", f"robot {robot} is not in this run")
            links, last_error = decode_stats(key, payload, robot)
        except MessageError as exc:
            self.invalid["stats"] += 1
            self.refused("invalid stats", exc)
            return None
        return robot, links, last_error

    # --- control -------------------------------------------------------------------------

    def on_control(self, sample: zenoh.Sample) -> None:
        """Zenoh callback on the control key: the world hears its own `end` too."""
        if self.sent_end:
            return
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        try:
            decode_control(key, payload)
        except MessageError as exc:
            self.invalid["control"] += 1
            self.refused("invalid control", exc)
            return
        self.forged_control += 1
        self.log.warning("forged control", "a control message the world did not send: %s "
                         "(non-secure mode: it stops the robots; docs/security.md)", key)

    # --- the end -------------------------------------------------------------------------

    def verdict(self, outcome: str, error: str | None) -> tuple[str, str | None]:
        if self.forged_control and outcome != "completed":
            note = (f"{self.forged_control} control message(s) the world did not send "
                    "(non-secure mode: anyone on the network may end the run)")
            error = f"{error}; {note}" if error else note
        return outcome, error

    def summary(self, links: dict[str, dict[str, int]]) -> dict[str, Any]:
        """What was refused, per link (both sides) and per control-plane key."""
        self.log.close()
        refused = {name: c["invalid"] for name, c in links.items() if c.get("invalid")}
        return {
            "data_refused": bool(refused) or any(self.invalid.values())
            or bool(self.forged_control),
            "refused": refused,
            "invalid_messages": {**self.invalid, "control_forged": self.forged_control},
        }
