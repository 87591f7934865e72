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
    from fleet.node.stop import end_process

    end_process(code)
sys.exit(code)
