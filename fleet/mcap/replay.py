"""`fleet replay`: publish a recorded run's Zenoh messages again, byte for byte, at their pace.

Every Zenoh put (and delete) of an MCAP recording (`fleet record`) is published again
with its ORIGINAL msgpack bytes, on its recorded key or, with `run_id`, on the same key under
``fleet/<run_id>/...``. The pace follows the recorded receive times (`speed` 1), N times
faster (`speed` N) or as fast as possible (`speed` 0). Liveliness changes are not replayed:
they are sessions coming and going, not messages.

Nothing is lost to a late subscriber: one publisher per key is declared up front and the first
put waits until every key has a matching subscriber (`pub.declare_matching_listener`), at most
`match_timeout` s. When some keys are still unmatched then, the replay goes on without
waiting for them (and says which); when none is matched it fails with exit code 4. Puts block
rather than drop under congestion, so "as fast as possible" loses nothing either.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import queue
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from fleet.mcap.format import SOURCE_DELETE, ZENOH_SOURCES, Record, iter_records
from fleet.node.inbox import stoppable_session
from fleet.node.session import (
    OBSERVER_OPEN_S,
    SessionOptions,
    make_config,
    options_from_args,
)
from fleet.node.stop import install_stop_handlers
from fleet.node.wait import get_until
from fleet.wire.keys import ROOT, Keys

log = logging.getLogger("fleet.mcap.replay")

EXIT_OK = 0
EXIT_NO_SUBSCRIBER = 4
EXIT_STOPPED = 130
LINGER_S = 0.5  # after the last put: Zenoh sends asynchronously, closing at once may cut it


def load(mcap_path: Path | str, run_id: str | None = None) -> list[tuple[str, str, int, bytes]]:
    """(source, key, log_time_ns, payload) of every recorded Zenoh sample, in file order,
    with keys moved under ``fleet/<run_id>`` if `run_id` is given."""
    prefix = Keys(run_id).prefix if run_id is not None else None
    out = []
    for record in iter_records(mcap_path):
        if isinstance(record, Record) and record.source in ZENOH_SOURCES:
            key = record.topic
            parts = key.split("/", 2)
            if prefix is not None and len(parts) == 3 and parts[0] == ROOT:
                key = f"{prefix}/{parts[2]}"
            out.append((record.source, key, record.log_time_ns, record.payload))
    return out


def main(mcap_path: Path | str, options: SessionOptions, *, run_id: str | None = None,
         speed: float = 1.0, handle_signals: bool = True, match_timeout: float = 10.0,
         ready: Callable[[], None] | None = None, linger: float = LINGER_S) -> int:
    """Replay a recording; returns 0 when all was published, 4 if no subscriber matched any
    key within `match_timeout` s, 130 if a signal stopped it. `ready` is called once the
    publishers are declared (a subscriber can be started then)."""
    if not (speed >= 0 and math.isfinite(speed)):
        raise ValueError(f"speed must be a finite number >= 0, got {speed!r}")
    messages = load(mcap_path, run_id)
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    if handle_signals:
        # SimpleQueue.put is reentrant: safe from a signal handler.
        install_stop_handlers(lambda name: inbox.put(("stop", name)))
    if not messages:
        log.warning("%s: no Zenoh message recorded: nothing to replay", mcap_path)
        return EXIT_OK
    keys = list(dict.fromkeys(key for _, key, _, _ in messages))

    def on_match(key: str) -> Callable[[zenoh.MatchingStatus], None]:
        def callback(status: zenoh.MatchingStatus) -> None:
            inbox.put(("matched" if status.matching else "unmatched", key))
        return callback

    with stoppable_session(inbox, make_config(options), OBSERVER_OPEN_S) as session, \
            contextlib.ExitStack() as stack:
        enter = stack.enter_context
        publishers: dict[str, zenoh.Publisher] = {}
        matched: set[str] = set()
        for key in keys:
            # BLOCK: a replay at speed 0 outruns the link; dropping would break the byte
            # for byte promise.
            pub = enter(session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE))
            enter(pub.declare_matching_listener(on_match(key)))
            # zenoh's stub types matching_status as bool; 1.x returns a MatchingStatus.
            if pub.matching_status.matching:  # type: ignore[attr-defined]
                matched.add(key)
            publishers[key] = pub
        if ready is not None:
            ready()
        waited = _wait_matches(inbox, matched, set(keys), match_timeout)
        if waited is None:
            return EXIT_STOPPED
        if not matched:
            log.error("no subscriber for any of the %d keys after %g s", len(keys),
                      match_timeout)
            return EXIT_NO_SUBSCRIBER
        if len(matched) < len(keys):
            log.warning("replaying without subscribers for %s", sorted(set(keys) - matched))
        log.info("replaying %d messages on %d keys at speed %g", len(messages), len(keys),
                 speed)
        if not _publish_all(inbox, publishers, messages, speed):
            return EXIT_STOPPED
        if not _sleep(inbox, linger):
            return EXIT_STOPPED
    log.info("replayed %d messages", len(messages))
    return EXIT_OK


def _wait_matches(inbox: queue.SimpleQueue, matched: set[str], wanted: set[str],
                  timeout: float) -> bool | None:
    """Track match events until every wanted key is matched (True) or `timeout` (False);
    None on a stop signal."""
    deadline = time.monotonic() + timeout
    while not matched >= wanted:
        item = get_until(inbox, deadline)
        if item is None:
            return False
        kind, key = item
        if kind == "stop":
            return None
        (matched.add if kind == "matched" else matched.discard)(key)
    return True


def _sleep(inbox: queue.SimpleQueue, seconds: float) -> bool:
    """Wait `seconds` while still hearing a stop signal; False if one came."""
    deadline = time.monotonic() + seconds
    while True:
        item = get_until(inbox, deadline)
        if item is None:
            return True
        if item[0] == "stop":
            return False


def _publish_all(inbox: queue.SimpleQueue, publishers: dict[str, zenoh.Publisher],
                 messages: list[tuple[str, str, int, bytes]], speed: float) -> bool:
    start_wall = time.monotonic()
    first_log = messages[0][2]
    latest = first_log  # receive times from several callback threads can step back a little
    for n, (source, key, log_time, payload) in enumerate(messages):
        if speed > 0:
            latest = max(latest, log_time)
            due = start_wall + (latest - first_log) / 1e9 / speed
            if not _sleep(inbox, due - time.monotonic()):
                return False
        elif n % 256 == 0 and not _sleep(inbox, 0.0):
            return False
        if source == SOURCE_DELETE:
            publishers[key].delete()
        else:
            publishers[key].put(payload)
    return True


# --- command line ---------------------------------------------------------------------------


def run_from_args(args: argparse.Namespace) -> int:
    return main(args.mcap, options_from_args(args), run_id=args.run_id,
                speed=args.speed, match_timeout=args.match_timeout)
