"""Link counters and the sending side of a link.

Each process counts its own side of every link it uses: the sender counts `sent`, the
receiver counts `received`, `invalid` (failed validation, dropped) and `late` (arrived after
its tick was closed). The world merges both sides into the run summary; `dropped` is what was
sent but never received.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Protocol

COUNTERS = ("sent", "received", "invalid", "late")


class LinkCounters:
    """Per-link message counters of one process."""

    def __init__(self) -> None:
        self._counts: defaultdict[str, dict[str, int]] = defaultdict(
            lambda: dict.fromkeys(COUNTERS, 0))

    def add(self, link: str, counter: str, n: int = 1) -> None:
        self._counts[link][counter] += n

    def get(self, link: str, counter: str) -> int:
        return self._counts[link][counter] if link in self._counts else 0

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
    """The sending end of one named link: publishes and counts."""

    def __init__(self, name: str, publisher: Publisher, counters: LinkCounters) -> None:
        self.name = name
        self._publisher = publisher
        self._counters = counters

    def send(self, payload: bytes) -> None:
        self._publisher.put(payload)
        self._counters.add(self.name, "sent")
