"""Link counters and the two ends of a link.

Each process counts its own side of every link it uses: the sender counts `sent`, the
receiver counts `received`, `invalid` (failed validation, dropped) and `late` (arrived after
its tick was closed). The world merges both sides into the run summary; `dropped` is what was
sent but never received.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from typing import Any, Protocol

from fleet.faults import FaultyLink

COUNTERS = ("sent", "received", "invalid", "late")


class LinkCounters:
    """Per-link message counters of one process."""

    def __init__(self) -> None:
        self._counts: defaultdict[str, dict[str, int]] = defaultdict(
            lambda: dict.fromkeys(COUNTERS, 0))

    def add(self, link: str, counter: str, n: int = 1) -> None:
        counts = self._counts[link]
        counts[counter] = counts.get(counter, 0) + n

    def get(self, link: str, counter: str) -> int:
        return self._counts[link].get(counter, 0) if link in self._counts else 0

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {link: dict(c) for link, c in sorted(self._counts.items())}


def merge_link_counts(*sides: dict[str, dict[str, int]]) -> dict[str, dict[str, int]]:
    """Add the counters of several processes, then derive `dropped = sent - received - invalid`."""
    merged: dict[str, dict[str, int]] = {}
    for side in sides:
        for link, counts in side.items():
            into = merged.setdefault(link, dict.fromkeys(COUNTERS, 0))
            for name, n in counts.items():
                into[name] = into.get(name, 0) + n
    for counts in merged.values():
        counts["dropped"] = max(0, counts["sent"] - counts["received"] - counts["invalid"])
    return merged


class Publisher(Protocol):
    def put(self, payload: bytes) -> None: ...


class OutLink:
    """The sending end of one named link: data items go through the link's faults (if any)
    and leave inside the envelope that the sender publishes every tick.

    Faults act on the data only, never on the envelope: in lockstep the envelope is what lets
    a tick end, so a lossy link neither stalls the run nor waits on a wall-clock timeout.
    """

    def __init__(self, name: str, publisher: Publisher, counters: LinkCounters,
                 fault: FaultyLink | None = None) -> None:
        self.name = name
        self._publisher = publisher
        self._counters = counters
        self.fault = fault

    def send(self, item: Any, now: float, envelope: Callable[[tuple[Any, ...]], bytes]) -> None:
        """Offer `item` (None: nothing new) at time `now`, publish what is due now."""
        self.send_all(() if item is None else (item,), now, envelope)

    def send_all(self, items: tuple[Any, ...], now: float,
                 envelope: Callable[[tuple[Any, ...]], bytes]) -> None:
        """Offer several items at `now` (CAN frames of one tick), publish what is due."""
        if items:
            self._counters.add(self.name, "sent", len(items))
        if self.fault is None:
            due = items
        else:
            for item in items:
                self.fault.offer(item, now)
            due = tuple(self.fault.due(now))
        self._publisher.put(envelope(due))

    def send_unfaulted(self, payload: bytes) -> None:
        """Publish a ready envelope past the faults (a robot's own emergency stop)."""
        self._counters.add(self.name, "sent")
        self._publisher.put(payload)

    def fault_stats(self) -> dict[str, int]:
        return {} if self.fault is None else self.fault.stats()


class InLink:
    """The receiving end of one named link whose faults act where it is received (issue 14:
    one publication per robot per tick, heard by the world and the follower, each through
    its own faults, which is also how real loss behaves).

    The receiver offers each item at the message's own time and takes what is due then,
    which are the calls a sender makes: one seeded stream per (seed, link name) gives the
    same draws on either side.
    """

    def __init__(self, name: str, fault: FaultyLink | None = None) -> None:
        self.name = name
        self.fault = fault

    def receive(self, items: tuple[Any, ...], now: float) -> tuple[Any, ...]:
        """The items delivered at `now`, once `items` (sent at `now`) went through."""
        if self.fault is None:
            return items
        for item in items:
            self.fault.offer(item, now)
        return tuple(self.fault.due(now))

    def fault_stats(self) -> dict[str, int]:
        return {} if self.fault is None else self.fault.stats()
