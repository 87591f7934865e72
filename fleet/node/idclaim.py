"""`fleet robot --id auto`: a robot claims its id from the world.

Replicas of one compose service start from one command line, so none of them knows its id.
Each asks the world's queryable ``fleet/<run>/world/claim`` with a claim key that survives
its restarts (default: the host name, which is a container's id); the world hands out the
lowest free id of the scenario, once, to one key. The same key asking again gets the same id
back (a killed container started again is the same robot); a robot that leaves frees nothing
mid-run; with every id taken the answer is a refusal that names the run and its ids.

The world answers from Zenoh's callback threads, so the allocator takes a lock: two robots
asking at the same moment never get one id.
"""

from __future__ import annotations

import json
import queue
import socket
import threading
import time
from collections.abc import Callable, Sequence

import zenoh

from fleet.node.inbox import stoppable_session
from fleet.node.session import JSON, SessionOptions, make_config
from fleet.wire.keys import Keys

QUERY_TIMEOUT_S = 2.0  # one get, once the world is seen
MAX_ATTEMPTS = 3  # gets: a world seen alive answers the first unless it just went
CLAIM_KEY_MAX = 200  # characters: a claim key is a name, not a payload


class ClaimRefused(Exception):
    """The world answered no: every id is taken, or the claim key is malformed."""


class ClaimTimeout(TimeoutError):
    """No world answered within the start-up time."""


def claim_key_expr(keys: Keys) -> str:
    return f"{keys.prefix}/world/claim"


def default_claim_key() -> str:
    """The host name: in a container its id, kept when the container is started again."""
    return socket.gethostname()


class IdAllocator:
    """Ids of one run, each handed to one claim key, lowest free first; thread-safe."""

    def __init__(self, ids: Sequence[int]) -> None:
        self.ids = sorted(ids)
        self.by_key: dict[str, int] = {}
        self.lock = threading.Lock()

    def claim(self, key: str) -> tuple[int, bool]:
        """(id, is_new) for `key`; raises ClaimRefused when no id is left or the key is bad."""
        if not key or len(key) > CLAIM_KEY_MAX or not key.isprintable():
            raise ClaimRefused(f"claim key {key[:40]!r}: must be 1..{CLAIM_KEY_MAX} "
                               "printable characters")
        with self.lock:
            if key in self.by_key:
                return self.by_key[key], False
            taken = set(self.by_key.values())
            free = [i for i in self.ids if i not in taken]
            if not free:
                raise ClaimRefused(f"every robot id of the run ({self.ids[0]}..{self.ids[-1]}) "
                                   f"is taken: {len(self.ids)} robots already claimed theirs")
            self.by_key[key] = free[0]
            return free[0], True


def serve_claims(session: zenoh.Session, keys: Keys, allocator: IdAllocator,
                 on_claim: Callable[[str, int | None, str], None]) -> zenoh.Queryable:
    """The world's side: a queryable answering each claim; `on_claim(key, id or None,
    refusal)` is told of every new claim and every refusal (from Zenoh's thread). The
    caller undeclares it (it is a context manager)."""
    def answer(query: zenoh.Query) -> None:
        key = query.payload.to_string() if query.payload is not None else ""
        try:
            robot, is_new = allocator.claim(key)
        except ClaimRefused as exc:
            on_claim(key, None, str(exc))
            query.reply_err(json.dumps({"refused": str(exc)}))
            return
        if is_new:
            on_claim(key, robot, "")
        query.reply(claim_key_expr(keys), json.dumps({"id": robot}), encoding=JSON)
    return session.declare_queryable(claim_key_expr(keys), answer)


def claim_id(session: zenoh.Session, keys: Keys, claim_key: str, timeout: float) -> int:
    """The robot's side: wait for the world's liveliness token (the world may start after
    us; it declares the queryable before its token), then ask; at most `timeout` s.
    Raises ClaimRefused or ClaimTimeout."""
    deadline = time.monotonic() + timeout
    world_up = threading.Event()
    with session.liveliness().declare_subscriber(
            keys.alive_world(), lambda sample: world_up.set()
            if sample.kind == zenoh.SampleKind.PUT else None, history=True):
        for _attempt in range(MAX_ATTEMPTS):
            if not world_up.wait(max(0.0, deadline - time.monotonic())):
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            for reply in session.get(claim_key_expr(keys), payload=claim_key,
                                     timeout=min(QUERY_TIMEOUT_S, remaining)):
                if reply.ok is not None:
                    return int(json.loads(reply.ok.payload.to_string())["id"])
                if reply.err is not None:
                    refusal = json.loads(reply.err.payload.to_string()).get("refused", "?")
                    raise ClaimRefused(f"run {keys.run_id}: {refusal}")
    raise ClaimTimeout(f"run {keys.run_id}: no world answered the id claim within "
                       f"{timeout:g} s (is the world running?)")


def claim_over(options: SessionOptions, run_id: str, claim_key: str, timeout: float) -> int:
    """`claim_id` in a session of its own, closed before the robot opens its own."""
    with stoppable_session(queue.SimpleQueue(), make_config(options), timeout) as session:
        return claim_id(session, Keys(run_id), claim_key, timeout)
