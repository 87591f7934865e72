"""The `fleet` command's exit codes, distinct and documented in README.md ("Exit codes"):
scripts tell a usage mistake from a broken scenario from a failed run from an interrupted one.
"""

EXIT_OK = 0
EXIT_FAILED = 1  # the run failed (a process died, outcome not completed), a check violated
EXIT_CONFIG = 2  # a bad scenario, path or value: one line naming the file and the key
EXIT_WORLD = 3  # `fleet world` / `fleet gateway`: the run did not complete
EXIT_UNREACHABLE = 4  # nobody answered in time (no world, no router, axes never armed)
EXIT_REFUSED = 5  # --id auto: the world has no id left for this robot
EXIT_NETWORK = 6  # Zenoh refused the session: an endpoint in use or malformed, one line
EXIT_USAGE = 64  # a bad flag or argument (sysexits' EX_USAGE)
EXIT_INTERRUPTED = 130  # SIGINT/SIGTERM
