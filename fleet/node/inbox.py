"""One process's inbox: every Zenoh callback and signal becomes an item in one queue, so
the process's state is touched by its main thread only.

Items are ``(kind, key, payload)``. `queue.SimpleQueue.put` is reentrant, which makes it
safe from a signal handler and from Zenoh's callback threads alike.
"""

from __future__ import annotations

import contextlib
import queue
import time
from collections.abc import Callable

import zenoh

from fleet.node.stop import install_stop_handlers

Item = tuple[str, str, bytes]


class Inbox:
    def __init__(self) -> None:
        self.queue: queue.SimpleQueue = queue.SimpleQueue()

    def put(self, kind: str, key: str = "", payload: bytes = b"") -> None:
        self.queue.put((kind, key, payload))

    def get(self, timeout: float) -> Item:
        """The next item; raises queue.Empty after `timeout` s."""
        return self.queue.get(timeout=timeout)

    def samples(self, kind: str) -> Callable[[zenoh.Sample], None]:
        """A subscriber callback: each sample becomes (kind, key, payload bytes)."""
        def callback(sample: zenoh.Sample) -> None:
            self.queue.put((kind, str(sample.key_expr), sample.payload.to_bytes()))
        return callback

    def tokens(self, up: str, down: str, name: str | None = None
               ) -> Callable[[zenoh.Sample], None]:
        """A liveliness callback: a token's PUT becomes `up`, its DELETE `down`; the key is
        the token's, or `name` if given."""
        def callback(sample: zenoh.Sample) -> None:
            kind = up if sample.kind == zenoh.SampleKind.PUT else down
            self.queue.put((kind, name or str(sample.key_expr), b""))
        return callback

    def matching(self, name: str) -> Callable[[zenoh.MatchingStatus], None]:
        """A matching-listener callback: ("matched" | "unmatched", name)."""
        def callback(status: zenoh.MatchingStatus) -> None:
            self.queue.put(("matched" if status.matching else "unmatched", name, b""))
        return callback

    def stop_on_signals(self) -> None:
        """SIGINT/SIGTERM become a ("stop", signal name) item (`fleet.node.stop`)."""
        install_stop_handlers(lambda name: self.queue.put(("stop", name, b"")))

    def await_matches(self, wanted: set[str], timeout: float, who: str) -> list[Item]:
        """Until every name in `wanted` is matched (`matching`/`tokens` items), bounded:
        TimeoutError naming what is missing; KeyboardInterrupt on a stop. Returns the other
        items that arrived meanwhile, in order: the caller handles them before anything
        still queued (put back, they would go behind what came after them)."""
        matched: set[str] = set()
        deadline = time.monotonic() + timeout
        early: list[Item] = []
        while not matched >= wanted:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"{who}: no subscriber for {sorted(wanted - matched)} "
                                   f"after {timeout:g} s (is the world running?)")
            try:
                kind, name, payload = self.get(timeout=remaining)
            except queue.Empty:
                continue
            if kind == "matched":
                matched.add(name)
            elif kind == "unmatched":
                matched.discard(name)
            elif kind == "stop":
                raise KeyboardInterrupt
            else:
                early.append((kind, name, payload))
        return early

    def drain(self) -> list[Item]:
        """Every item queued now, in order, without waiting."""
        items: list[Item] = []
        with contextlib.suppress(queue.Empty):
            while True:
                items.append(self.queue.get_nowait())
        return items

    def await_item(self, match: Callable[[Item], bool], timeout: float) -> bool:
        """Until an item for which `match` holds arrives (True), or `timeout` s (False);
        the items before it are consumed."""
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                if match(self.get(timeout=remaining)):
                    return True
            except queue.Empty:
                break
        return False
