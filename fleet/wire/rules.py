"""Freshness: an item's tick and t against its message and the receiver's clock.

Pure rules (issue 15): a receiver keeps the item with the largest t, so one item with
t = 1e300 would win forever. Each returns the rule broken, or None; `fleet.node.freshness`
applies them where messages are received.
"""

from __future__ import annotations

from typing import Any

from fleet.wire.fields import quote

T_EPS = 1e-9  # s: t and tick*dt are computed the same way on both sides, this is float slack


def time_rule(tick: int, t: float, dt: float) -> str | None:
    """Every t on the wire is its tick's time, tick * dt (both clocks tick on this grid)."""
    if abs(t - tick * dt) > T_EPS * max(1.0, abs(t)):
        return f"t {quote(t)} is not tick {tick} x dt {dt:g}"
    return None


def item_rule(tick: int, t: float, envelope_tick: int, dt: float, window: int) -> str | None:
    """An item rides in the envelope of the tick it is delivered at: never after it, never
    before it by more than the reorder window (the largest delay the link's faults add)."""
    broken = time_rule(tick, t, dt)
    if broken is None and tick > envelope_tick:
        broken = f"item of tick {tick} in the message of the earlier tick {envelope_tick}"
    if broken is None and tick < envelope_tick - window:
        broken = (f"item of tick {tick} is older than its message's tick {envelope_tick} by "
                  f"more than the reorder window of {window} ticks")
    return broken


def clock_rule(tick: int, clock: int | None, ahead: int) -> str | None:
    """A message's tick against the receiver's clock (the newest tick it knows of): never
    ahead of it by more than `ahead` ticks."""
    if clock is not None and tick > clock + ahead:
        return f"tick {tick} is ahead of the receiver's tick {clock} by more than {ahead}"
    return None


def replace_rule(tick: int, held_tick: int, window: int) -> str | None:
    """An item older than the one it would replace by more than the window is no reordered
    copy: it is refused, not silently ignored."""
    if held_tick >= 0 and tick < held_tick - window:
        return (f"item of tick {tick} is older than the held item of tick {held_tick} by "
                f"more than the reorder window of {window} ticks")
    return None


def envelope_rule(tick: int, t: float, items: tuple[Any, ...], dt: float, window: int,
                  clock: int | None, ahead: int) -> str | None:
    """All of the above for one message: its envelope, then each of its items."""
    broken = time_rule(tick, t, dt) or clock_rule(tick, clock, ahead)
    for n, item in enumerate(items):
        if broken is not None:
            break
        rule = item_rule(item.tick, item.t, tick, dt, window)
        broken = None if rule is None else f"item {n}: {rule}"
    return broken


def all_fresh(tick: int, t: float, items: tuple[Any, ...], dt: float, window: int,
              clock: int | None, ahead: int, held_tick: int = -1) -> bool:
    """True where `envelope_rule` and `replace_rule` (on the newest item) find nothing: the
    same tests in one pass, with no message built. Every answer and reading takes this
    path (issue 14: the rules' calls cost more per message than its decode); a False sends
    the caller to the rules for the one that is broken."""
    if abs(t - tick * dt) > T_EPS * max(1.0, abs(t)):
        return False
    if clock is not None and tick > clock + ahead:
        return False
    newest = -1
    for item in items:
        k, t_k = item.tick, item.t
        if k > tick or k < tick - window or abs(t_k - k * dt) > T_EPS * max(1.0, abs(t_k)):
            return False
        if k > newest:
            newest = k
    return newest < 0 or held_tick < 0 or newest >= held_tick - window
