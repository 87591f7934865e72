"""One process's inbox: every Zenoh callback and signal becomes an item in one queue, so
the process's state is touched by its main thread only.

Items are ``(kind, key, payload)``. `queue.SimpleQueue.put` is reentrant, which makes it
safe from a signal handler and from Zenoh's callback threads alike.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator

import zenoh

from fleet.node.stop import install_stop_handlers

Item = tuple[str, str, bytes]

log = logging.getLogger("fleet.node")

# s a session's close may take before the process goes on without it: below `fleet run`'s
# grace between SIGTERM and SIGKILL (3 s), far above a close on loopback (milliseconds).
CLOSE_GRACE_S = 2.0

# Set once an open or a close was left waiting inside Zenoh: the process must then end
# without the interpreter's shutdown, which aborts it ("FATAL: exception not rethrown") if
# that call returns into Python meanwhile (`fleet/__main__.py`).
_left_behind = threading.Event()


def zenoh_left_behind() -> bool:
    """Whether a Zenoh open or close of this process is still waiting in its thread."""
    return _left_behind.is_set()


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

    def session(self, conf: zenoh.Config, timeout: float
                ) -> contextlib.AbstractContextManager[zenoh.Session]:
        """`stoppable_session` over this inbox's queue."""
        return stoppable_session(self.queue, conf, timeout)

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


@contextlib.contextmanager
def stoppable_session(items: queue.SimpleQueue, conf: zenoh.Config, timeout: float
                      ) -> Iterator[zenoh.Session]:
    """A Zenoh session that neither its opening nor its closing keeps from a stop: the one
    way every process of the fleet opens Zenoh (world, robots, router, recorder, viewer,
    replay, status, CAN bridge, id claim). Zenoh waits for a handshake inside Rust, where a
    signal cannot reach Python: while it opens (a client whose router is not there yet),
    and while it closes with a connect still in its handshake (a listener that is no Zenoh
    holds the endpoint: the close waited for the handshake's 10 s time-out, and `fleet run`
    SIGKILLed the robots). So `open_stoppable` hears the stops, and the close is bounded by
    CLOSE_GRACE_S."""
    session = open_stoppable(items, conf, timeout)
    try:
        yield session
    finally:
        close_within(session, CLOSE_GRACE_S)


def open_stoppable(items: queue.SimpleQueue, conf: zenoh.Config, timeout: float
                   ) -> zenoh.Session:
    """`zenoh.open(conf)`, with the stops heard while it waits. Zenoh waits for a handshake
    inside Rust, up to its connect timeout (a listener that is no Zenoh holds the
    endpoint), and a signal reaches Python only once it returns; so it runs in a thread of
    its own while this one waits on `items`, the process's queue of tuples whose first
    element is their kind: KeyboardInterrupt on a ``("stop", ...)`` item (or from a signal
    handler that raises it, `fleet.node.stop.interrupt`), TimeoutError after `timeout` s,
    Zenoh's own error re-raised here. The other items that come meanwhile are put back, in
    order. A session opened after a stop is closed at once; an open still waiting is left
    to the process's end (a daemon thread: the process does not wait for it)."""
    done: list[zenoh.Session | BaseException] = []
    lock = threading.Lock()
    stopped = False

    def opener() -> None:
        try:
            result: zenoh.Session | BaseException = zenoh.open(conf)
        except BaseException as exc:  # raised in the waiting thread instead
            result = exc
        with lock:
            if stopped and isinstance(result, zenoh.Session):
                result.close()
                return
            done.append(result)
        items.put(("opened", "", b""))

    threading.Thread(target=opener, name="zenoh-open", daemon=True).start()
    early: list[tuple[object, ...]] = []
    deadline = time.monotonic() + timeout
    try:
        while True:  # until the opener's item: it comes once `done` holds the result
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no Zenoh session after {timeout:g} s")
            try:
                item = items.get(timeout=remaining)
            except queue.Empty:
                continue
            if item[0] == "stop":
                raise KeyboardInterrupt
            if item[0] == "opened":
                break
            early.append(item)
    except BaseException:
        with lock:
            stopped = True
            if not done:
                _left_behind.set()
            for result in done:
                if isinstance(result, zenoh.Session):
                    close_within(result, CLOSE_GRACE_S)
        raise
    finally:
        for item in early:  # a signal's item, say: kept for the caller, in order
            items.put(item)
    result = done[0]
    if isinstance(result, BaseException):
        raise result
    return result


def close_within(session: zenoh.Session, grace: float) -> bool:
    """`session.close()`, in a thread of its own, waited for `grace` s at most; False (and
    a warning) if it was still closing then: the process goes on to its end, and the OS
    closes the session's sockets (its peers see the link drop, as after a kill)."""
    closed = threading.Event()

    def closer() -> None:
        try:
            session.close()
        finally:
            closed.set()

    threading.Thread(target=closer, name="zenoh-close", daemon=True).start()
    if closed.wait(grace):
        return True
    _left_behind.set()
    log.warning("the Zenoh session was still closing after %g s (a link in its handshake?): "
                "left to the process's end", grace)
    return False
