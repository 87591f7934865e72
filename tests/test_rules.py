"""The freshness rules' one-pass check (`fleet.wire.rules.all_fresh`) says what the rules
say: every message a receiver takes goes through it, and only a refused one through the
rules that name the broken one."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.wire.messages import Command
from fleet.wire.rules import all_fresh, envelope_rule, replace_rule

DT = 0.01
ticks = st.integers(min_value=0, max_value=40)
# Mostly on the tick grid, sometimes off it by a little or a lot.
offsets = st.sampled_from([0.0, 0.0, 0.0, 1e-12, -1e-12, 1e-6, -0.004, 3.0, 1e300])


@st.composite
def messages(draw: st.DrawFn) -> tuple[int, float, tuple[Command, ...]]:
    tick = draw(ticks)
    items = tuple(Command(k, k * DT + draw(offsets), 0.1, 0.0)
                  for k in draw(st.lists(ticks, max_size=4)))
    return tick, tick * DT + draw(offsets), items


@settings(max_examples=3000, deadline=None)
@given(messages(), st.integers(0, 6), st.none() | ticks, st.integers(0, 3),
       st.integers(-1, 45))
def test_all_fresh_is_true_exactly_where_no_rule_is_broken(
        message: tuple[int, float, tuple[Command, ...]], window: int, clock: int | None,
        ahead: int, held: int) -> None:
    tick, t, items = message
    broken = envelope_rule(tick, t, items, DT, window, clock, ahead)
    if broken is None and items:
        broken = replace_rule(max(item.tick for item in items), held, window)
    assert all_fresh(tick, t, items, DT, window, clock, ahead, held) == (broken is None), broken


def test_a_refused_message_still_names_its_rule() -> None:
    from fleet.node.freshness import Freshness
    fresh = Freshness(DT, window=2, ahead=1, clock=10)
    assert fresh.rule(11, 0.11, ()) is None
    assert fresh.rule(12, 0.12, ()) == "tick 12 is ahead of the receiver's tick 10 by more than 1"
    assert fresh.rule(11, 0.11, (Command(7, 0.07, 0.0, 0.0),)) == (
        "item 0: item of tick 7 is older than its message's tick 11 by more than the reorder "
        "window of 2 ticks")
