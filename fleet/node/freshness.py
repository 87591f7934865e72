"""The receive side's freshness check: one rule set (`fleet.wire.contract`) with one run's
numbers, the reorder window and how far ahead of its clock a receiver accepts a message.

The window is what the scenario's link faults can legitimately do to an item (delay, eight
sigmas of jitter, reorder delay) plus a margin; anything outside it is no late copy but a
broken or hostile sender, counted invalid and dropped (issue 15).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fleet.node.ratelog import RateLimitedLog
from fleet.wire.contract import MessageError
from fleet.wire.rules import all_fresh, clock_rule, envelope_rule, replace_rule

if TYPE_CHECKING:  # for the annotations only
    from fleet.scenario.runtime import ScenarioConfig

JITTER_SIGMAS = 8.0  # half-normal jitter beyond 8 sigma: probability ~1e-15 per message
MARGIN_S = 0.1  # s on top of the faults' worst delay (lockstep: no wall-clock lateness)
REALTIME_S = 1.0  # s of margin in realtime, where a loaded machine delays messages too


def reorder_window(config: ScenarioConfig) -> int:
    """Ticks an item may lag its message's tick: the worst delay the link faults add."""
    worst = max((spec.delay + JITTER_SIGMAS * spec.jitter + spec.reorder_delay
                 for _, spec in config.faults.links), default=0.0)
    margin = MARGIN_S if config.clock == "lockstep" else REALTIME_S
    return math.ceil((worst + margin) / config.dt - 1e-9)


def ahead_bound(config: ScenarioConfig, lead: bool = False) -> int:
    """Ticks a message may be ahead of the receiver's clock. In lockstep a tick opens only
    once every robot answered the previous one, so one tick is the exact bound; but the
    head's next tick opens as soon as the head answered (`fleet.world.lockstep`), so the
    head's follower can hear its leader's `lead` of tick k + 2 before its own reading of
    k + 1: two ticks for a leader's velocity. A pipelined column (`fleet.world.skew`) keeps
    both bounds: in the step where robot j answers k + 1 its leader answers k + 2, so that
    lead may come before j's reading of k + 1 (two ahead of j's newest, k), and the
    leader's k + 3 waits for that step to end, which waits for j's answer."""
    if config.clock == "lockstep":
        return 2 if lead else 1
    return math.ceil(REALTIME_S / config.dt)


@dataclass
class Freshness:
    """One receiver's clock (the newest tick it accepted from its clock source) and the
    rules of its run."""

    dt: float
    window: int
    ahead: int
    clock: int | None = None

    @classmethod
    def for_run(cls, config: ScenarioConfig, ahead: int | None = None) -> Freshness:
        return cls(config.dt, reorder_window(config),
                   ahead_bound(config) if ahead is None else ahead)

    def rule(self, tick: int, t: float, items: tuple[Any, ...], held_tick: int = -1,
             clock: int | None = None) -> str | None:
        """The rule a message breaks, or None. `held_tick`: the tick of the item that the
        newest of `items` would replace; `clock`: the receiver's clock if not our own."""
        clock = self.clock if clock is None else clock
        if all_fresh(tick, t, items, self.dt, self.window, clock, self.ahead, held_tick):
            return None
        broken = envelope_rule(tick, t, items, self.dt, self.window, clock, self.ahead)
        if broken is None and items:
            broken = replace_rule(max(item.tick for item in items), held_tick, self.window)
        return broken

    def advance(self, tick: int) -> None:
        """The clock source's message of `tick` was accepted."""
        self.clock = tick if self.clock is None else max(self.clock, tick)


class ReceiveGuard:
    """A robot's side: its clock is the newest sensor tick it accepted; readings, leader
    velocities and control are checked against it, refusals logged rate-limited."""

    def __init__(self, config: ScenarioConfig, logger: logging.Logger) -> None:
        self.fresh = Freshness.for_run(config)
        self.lead_fresh = Freshness.for_run(config, ahead_bound(config, lead=True))
        self.log = RateLimitedLog(logger)

    def check(self, key: str, tick: int, t: float, items: tuple[Any, ...], held: Any,
              advance: bool = False, lead: bool = False) -> None:
        """Raise `MessageError` if the message breaks a freshness rule; else, if it comes
        from the clock source (`advance`), move the clock to its tick. `lead`: a leader's
        velocity, under its own bound ahead of the clock (`ahead_bound`)."""
        fresh = self.lead_fresh if lead else self.fresh
        rule = fresh.rule(tick, t, items, -1 if held is None else held.tick, self.fresh.clock)
        if rule is not None:
            raise MessageError(key, "tick/t", rule)
        if advance:
            self.fresh.advance(tick)

    def check_control(self, key: str, tick: int) -> None:
        """The world ends the run at its newest tick, which is ours give or take the window:
        a control message far off our clock is no message of this world."""
        clock, window = self.fresh.clock, self.fresh.window
        rule = clock_rule(tick, clock, self.fresh.ahead)
        if rule is None and clock is not None and tick < clock - window:
            rule = f"tick {tick} is behind the receiver's tick {clock} by more than {window}"
        if rule is not None:
            raise MessageError(key, "tick", rule)

    def refused(self, kind: str, exc: Exception) -> None:
        self.log.warning(kind, "dropped %s: %s", kind, exc)
