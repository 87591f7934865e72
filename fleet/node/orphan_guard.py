"""``python -m fleet.node.orphan_guard PARENT_PID -- COMMAND...``: become COMMAND, set to
get SIGTERM when PARENT_PID dies (see `fleet.node.children`). Exit status 1 if the parent
is already gone, 127 if COMMAND cannot be run."""

from __future__ import annotations

import os
import sys

from fleet.node.children import die_with_parent

USAGE = "usage: python -m fleet.node.orphan_guard PARENT_PID -- COMMAND..."


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[1] != "--" or not argv[0].isdigit():
        print(USAGE, file=sys.stderr)
        return 2
    if not die_with_parent(int(argv[0])):
        return 1
    command = argv[2:]
    try:
        os.execvp(command[0], command)
    except OSError as exc:
        print(f"orphan_guard: cannot run {command[0]}: {exc.strerror}", file=sys.stderr)
    return 127


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
