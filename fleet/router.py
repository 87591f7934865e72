"""`fleet router`: a Zenoh router run from Python (the router mode of the Python package).

With many robots, or across hosts, the fleet's processes run as clients of a router: a peer
mesh grows as N^2 links. A router config file (JSON5) may add authentication and access
control (configs/security/).
"""

from __future__ import annotations

import json
import logging
import queue
import signal
import sys
from typing import TextIO

import zenoh

from fleet.zenoh_conf import SessionOptions, make_config

log = logging.getLogger("fleet.router")


def main(options: SessionOptions, *, ready: TextIO | None = None,
         handle_signals: bool = True) -> int:
    """Route until SIGINT/SIGTERM; writes one JSON line to `ready` once it listens."""
    stop: queue.SimpleQueue = queue.SimpleQueue()
    if handle_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, _frame: stop.put(signum))
    router = SessionOptions("router", options.connect, options.listen, options.config_file)
    with zenoh.open(make_config(router)) as session:
        zid = str(session.zid())
        log.info("router %s listening on %s", zid, list(options.listen) or "its config")
        if ready is not None:
            ready.write(json.dumps({"ready": True, "zid": zid,
                                    "listen": list(options.listen)}) + "\n")
            ready.flush()
        signum = stop.get()
        log.info("router stopping on %s", signal.Signals(signum).name)
    return 0


if __name__ == "__main__":
    sys.exit(main(SessionOptions(listen=tuple(sys.argv[1:]))))
