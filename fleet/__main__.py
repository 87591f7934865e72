import sys

try:
    from fleet.cli import main
except KeyboardInterrupt:  # Ctrl+C during the imports: nothing started, nothing to say
    sys.exit(130)

code = main()
inbox = sys.modules.get("fleet.node.inbox")  # loaded by the processes that open Zenoh
if inbox is not None and inbox.zenoh_left_behind():
    # A Zenoh open or close still waits in its thread (a stop came first): the
    # interpreter's shutdown would abort the process if it returned meanwhile. Everything
    # is written already; end here, as a forked robot does (fleet.forkserver).
    import logging
    import os

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)
sys.exit(code)
