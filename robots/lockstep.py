"""Which tick a follower may answer in lockstep: pure bookkeeping, no Zenoh, no lock.

In lockstep a follower answers tick k with its leader's command of tick k (the tick resolves
down the column, head first), which keeps the paper's zero-delay assumption. So a reading
waits here until its tick's lead is in, or until that lead will never come: the world says
no lead is expected, a lead of a later tick came (one publisher's messages arrive in order),
or the leader went (its ticks are abandoned, after a grace period when the world still
expects the lead). The owner (`robots.logic.RobotLogic`) holds its lock around every call.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

from fleet.wire.contract import SensorMsg

LEAD_GRACE_S = 0.5  # s of wall time to wait for the lead of a leader seen to go


class LockstepQueue:
    """The readings not yet answered, the leads heard, the ticks given up on."""

    def __init__(self, is_head: bool) -> None:
        self.is_head = is_head
        self.readings: dict[int, SensorMsg] = {}
        self.lead_ticks: set[int] = set()
        self.abandoned: set[int] = set()  # the leader died before its lead came
        self.grace_until: float | None = None  # monotonic time the grace for a lead ends

    def add_reading(self, msg: SensorMsg) -> None:
        self.readings[msg.tick] = msg

    def add_lead(self, tick: int) -> None:
        self.lead_ticks.add(tick)

    def abandon_waiting(self) -> None:
        """The leader is gone: whatever tick waits on its lead is answered without it."""
        self.abandoned |= set(self.readings)

    def grace_over(self, now: float) -> bool:
        """Whether the grace for a lead ended by `now`; if so, its ticks are abandoned."""
        if self.grace_until is None or now < self.grace_until:
            return False
        self.abandon_waiting()
        self.grace_until = None
        return True

    def ready(self, leader_gone: bool) -> Iterator[SensorMsg]:
        """The readings that may be answered now, oldest first; each leaves the queue as it
        is yielded, so the caller answers it before the next is judged."""
        while self.readings:
            tick = min(self.readings)
            msg = self.readings[tick]
            # A lead of a later tick means this tick's lead will never come (one publisher's
            # messages arrive in order): answer with what we have rather than stall.
            lead_passed = any(k > tick for k in self.lead_ticks)
            if (msg.lead_expected and not self.is_head and tick not in self.lead_ticks
                    and tick not in self.abandoned and not lead_passed):
                if leader_gone and self.grace_until is None:
                    # The world expects the lead but we saw the leader go: either it died
                    # after the world sent this tick (the lead never comes) or it came back
                    # and its token has not reached us yet (the lead comes). Wait a grace
                    # period for the lead: both cases then end the same way in every run.
                    self.grace_until = time.monotonic() + LEAD_GRACE_S
                return
            self.grace_until = None
            del self.readings[tick]
            self.lead_ticks = {k for k in self.lead_ticks if k > tick}
            self.abandoned = {k for k in self.abandoned if k > tick}
            yield msg
