"""`fleet router`: a Zenoh router run from Python (the router mode of the Python package).

With many robots, or across hosts, the fleet's processes run as clients of a router: a peer
mesh grows as N^2 links. A router config file (JSON5) may add authentication and access
control (configs/security/).
"""

from __future__ import annotations

import json
import logging
import os
import sys
from typing import TextIO

import zenoh

from fleet.node.inbox import Inbox
from fleet.node.session import SessionOptions, make_config

log = logging.getLogger("fleet.router")

OPEN_TIMEOUT_S = 60.0  # a router listens and connects to nothing unless told: ms, normally


def _init_zenoh_log(ready: TextIO | None) -> TextIO | None:
    """With RUST_LOG set, Zenoh's own (Rust) log goes to stderr, the router's log file under
    `fleet run`; e.g. RUST_LOG=zenoh::net::routing::interceptor::access_control=trace shows
    every access-control decision. Zenoh writes it to fd 1, so fd 1 becomes stderr and the
    ready line keeps the original stdout. Returns where to write the ready line."""
    if not os.environ.get("RUST_LOG"):
        return ready
    sys.stdout.flush()
    if ready is not None and ready is sys.stdout:
        ready = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    os.dup2(sys.stderr.fileno(), 1)
    zenoh.try_init_log_from_env()
    return ready


def main(options: SessionOptions, *, ready: TextIO | None = None,
         handle_signals: bool = True) -> int:
    """Route until SIGINT/SIGTERM; writes one JSON line to `ready` once it listens."""
    ready = _init_zenoh_log(ready)
    inbox = Inbox()  # nothing but the stop signals comes in
    if handle_signals:
        inbox.stop_on_signals()
    router = SessionOptions("router", options.connect, options.listen, options.config_file)
    with inbox.session(make_config(router), OPEN_TIMEOUT_S) as session:
        zid = str(session.zid())
        log.info("router %s listening on %s", zid, list(options.listen) or "its config")
        if ready is not None:
            ready.write(json.dumps({"ready": True, "zid": zid,
                                    "listen": list(options.listen)}) + "\n")
            ready.flush()
        while (item := inbox.queue.get())[0] != "stop":  # serves until told to stop
            pass
        log.info("router stopping on %s", item[1])
    return 0


if __name__ == "__main__":
    sys.exit(main(SessionOptions(listen=tuple(sys.argv[1:]))))
