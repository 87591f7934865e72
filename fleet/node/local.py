"""An in-process stand-in for a Zenoh session, for unit tests of node logic only.

The world shell and the robot node take a session and use a small part of it: publishers
with matching listeners, callback subscribers, liveliness tokens and subscribers, a
queryable and `put`. `LocalBus` gives those semantics inside one process (key expressions
with `*` and `**`, history for liveliness, DELETE samples when a token goes), delivering
every callback in order on one dispatcher thread, as Zenoh delivers on its own threads, so a
callback never runs inside the `put` that caused it. Like dora's MockNode, it lets a test
drive a node without the network; the real-Zenoh tests stay beside it.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh


def key_matches(pattern: str, key: str) -> bool:
    """Whether key expression `pattern` (chunks, `*` one chunk, `**` any number) covers the
    concrete `key`."""
    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])
    return match(pattern.split("/"), key.split("/"))


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data

    def to_string(self) -> str:
        return self._data.decode()


@dataclass(frozen=True)
class LocalSample:
    key_expr: str
    payload: _Payload
    kind: zenoh.SampleKind


@dataclass(frozen=True)
class LocalMatchingStatus:
    matching: bool


class _Declaration(contextlib.AbstractContextManager["_Declaration"]):
    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare: Callable[[], None] | None = undeclare

    def undeclare(self) -> None:
        undo, self._undeclare = self._undeclare, None
        if undo is not None:
            undo()

    def __exit__(self, *exc: object) -> None:
        self.undeclare()


class LocalPublisher(_Declaration):
    def __init__(self, bus: LocalBus, key: str) -> None:
        super().__init__(lambda: bus._drop_publisher(self))
        self.bus, self.key = bus, key
        self.listeners: list[Callable[[Any], None]] = []
        self.last_status = bus._has_subscriber(key)

    @property
    def matching_status(self) -> LocalMatchingStatus:
        return LocalMatchingStatus(self.bus._has_subscriber(self.key))

    def put(self, payload: bytes | str) -> None:
        self.bus.put(self.key, payload)

    def declare_matching_listener(self, callback: Callable[[Any], None]) -> _Declaration:
        # As Zenoh does, a listener declared while subscribers exist hears so at once.
        self.listeners.append(callback)
        if self.matching_status.matching:
            self.bus._post(callback, LocalMatchingStatus(True))
        return _Declaration(lambda: self.listeners.remove(callback))


class LocalQuery:
    def __init__(self, key: str, replies: list[tuple[str, bytes]]) -> None:
        self.key_expr, self._replies = key, replies

    def reply(self, key: str, payload: bytes | str, **_options: Any) -> None:
        self._replies.append((key, payload.encode() if isinstance(payload, str) else payload))


class LocalBus:
    """What every `LocalSession` of one test shares: declarations and one delivery thread."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.subscribers: list[tuple[str, Callable[[Any], None]]] = []
        self.publishers: list[LocalPublisher] = []
        self.tokens: list[str] = []
        self.token_subscribers: list[tuple[str, Callable[[Any], None]]] = []
        self.queryables: list[tuple[str, Callable[[Any], None]]] = []
        self._jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._deliver, name="local-bus", daemon=True)
        self._thread.start()

    def _deliver(self) -> None:
        while (job := self._jobs.get()) is not None:
            job()

    def close(self) -> None:
        self._jobs.put(None)
        self._thread.join(timeout=5.0)

    def session(self) -> LocalSession:
        return LocalSession(self)

    # --- data -----------------------------------------------------------------------------

    def put(self, key: str, payload: bytes | str) -> None:
        data = payload.encode() if isinstance(payload, str) else bytes(payload)
        sample = LocalSample(key, _Payload(data), zenoh.SampleKind.PUT)
        with self.lock:
            targets = [cb for pattern, cb in self.subscribers if key_matches(pattern, key)]
        for callback in targets:
            self._post(callback, sample)

    def _post(self, callback: Callable[[Any], None], arg: Any) -> None:
        """Deliver `callback(arg)` on the dispatcher thread, after what is queued before it."""
        self._jobs.put(lambda: callback(arg))

    def _has_subscriber(self, key: str) -> bool:
        with self.lock:
            return any(key_matches(pattern, key) for pattern, _ in self.subscribers)

    def subscribe(self, pattern: str, callback: Callable[[Any], None]) -> _Declaration:
        entry = (pattern, callback)
        with self.lock:
            self.subscribers.append(entry)
        self._matching_changed()

        def undo() -> None:
            with self.lock:
                self.subscribers.remove(entry)
            self._matching_changed()
        return _Declaration(undo)

    def _matching_changed(self) -> None:
        with self.lock:
            changed: list[tuple[Callable[[Any], None], bool]] = []
            for pub in self.publishers:
                now = self._has_subscriber(pub.key)
                if now != pub.last_status:
                    pub.last_status = now
                    changed.extend((cb, now) for cb in pub.listeners)
        for callback, status in changed:
            self._post(callback, LocalMatchingStatus(status))

    def _drop_publisher(self, pub: LocalPublisher) -> None:
        with self.lock:
            self.publishers.remove(pub)

    # --- liveliness -----------------------------------------------------------------------

    def declare_token(self, key: str) -> _Declaration:
        with self.lock:
            self.tokens.append(key)
        self._token_event(key, zenoh.SampleKind.PUT)

        def undo() -> None:
            with self.lock:
                self.tokens.remove(key)
            self._token_event(key, zenoh.SampleKind.DELETE)
        return _Declaration(undo)

    def _token_event(self, key: str, kind: zenoh.SampleKind) -> None:
        sample = LocalSample(key, _Payload(b""), kind)
        with self.lock:
            targets = [cb for p, cb in self.token_subscribers if key_matches(p, key)]
        for callback in targets:
            self._post(callback, sample)

    def subscribe_tokens(self, pattern: str, callback: Callable[[Any], None],
                         history: bool) -> _Declaration:
        entry = (pattern, callback)
        with self.lock:
            self.token_subscribers.append(entry)
            present = [k for k in self.tokens if key_matches(pattern, k)] if history else []
        for key in present:
            sample = LocalSample(key, _Payload(b""), zenoh.SampleKind.PUT)
            self._post(callback, sample)

        def undo() -> None:
            with self.lock:
                self.token_subscribers.remove(entry)
        return _Declaration(undo)


class _Liveliness:
    def __init__(self, bus: LocalBus) -> None:
        self.bus = bus

    def declare_token(self, key: str) -> _Declaration:
        return self.bus.declare_token(key)

    def declare_subscriber(self, key: str, handler: Callable[[Any], None],
                           history: bool = False) -> _Declaration:
        return self.bus.subscribe_tokens(key, handler, history)


class LocalSession(contextlib.AbstractContextManager["LocalSession"]):
    """The part of `zenoh.Session` that the nodes use, over a `LocalBus`."""

    def __init__(self, bus: LocalBus) -> None:
        self.bus = bus

    def declare_subscriber(self, key: str, handler: Callable[[Any], None]) -> _Declaration:
        return self.bus.subscribe(key, handler)

    def declare_publisher(self, key: str, **_options: Any) -> LocalPublisher:
        pub = LocalPublisher(self.bus, key)
        with self.bus.lock:
            self.bus.publishers.append(pub)
        return pub

    def put(self, key: str, payload: bytes | str, **_options: Any) -> None:
        self.bus.put(key, payload)

    def liveliness(self) -> _Liveliness:
        return _Liveliness(self.bus)

    def declare_queryable(self, key: str, handler: Callable[[Any], None]) -> _Declaration:
        entry = (key, handler)
        with self.bus.lock:
            self.bus.queryables.append(entry)
        return _Declaration(lambda: self.bus.queryables.remove(entry))

    def get(self, key: str) -> list[tuple[str, bytes]]:
        """Ask every matching queryable, in this thread; (key, payload) per reply."""
        replies: list[tuple[str, bytes]] = []
        with self.bus.lock:
            handlers = [h for p, h in self.bus.queryables if key_matches(p, key)]
        for handler in handlers:
            handler(LocalQuery(key, replies))
        return replies

    def __exit__(self, *exc: object) -> None:
        return None
