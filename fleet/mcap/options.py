"""The command-line options of `fleet view`, `fleet record` and `fleet replay`, declared once.

They live apart from the modules that do the work so that building the `fleet` parser, which
every process of a run does (a robot too), imports neither foxglove-sdk, python-can nor the
MCAP writer: a robot's memory is the interpreter and what it uses (issue 14).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fleet.node.session import add_run_id_argument, add_zenoh_arguments

DEFAULT_PORT = 8765
HOST = "127.0.0.1"  # loopback only: a viewer on another host connects through an SSH tunnel


def port_number(text: str) -> int:
    """A TCP port, 0 for any free one (an argparse type: a bad one is a usage error)."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port 0..65535, got {text!r}")
    return port


def _add_duration(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=None,
                        help="stop after this many s of wall time (default: at SIGINT/SIGTERM)")


def _add_ready_line(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--ready-line", action="store_true",
                        help=f"print {what} as one JSON line on stdout once ready")


def add_live_arguments(parser: argparse.ArgumentParser) -> None:
    """`fleet view`'s options."""
    add_run_id_argument(parser, required=True)
    parser.add_argument("--port", type=port_number, default=DEFAULT_PORT,
                        help=f"WebSocket port on {HOST} (default {DEFAULT_PORT}; 0: any free)")
    _add_duration(parser)
    _add_ready_line(parser, '{"ready": URL, "port": N}')
    add_zenoh_arguments(parser)


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """`fleet record`'s options."""
    add_run_id_argument(parser, required=True)
    parser.add_argument("--out", type=Path, required=True, help="the MCAP file to write")
    _add_duration(parser)
    parser.add_argument("--wait-for", action="append", default=[], metavar="KEY",
                        help="liveliness token to see before recording counts as ready, "
                             "relative to fleet/<run-id>, e.g. alive/world (repeatable)")
    parser.add_argument("--ready-file", type=Path, default=None,
                        help="touch this file once recording (for a launcher without Zenoh)")
    _add_ready_line(parser, '{"ready": ...}')
    add_zenoh_arguments(parser)


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    """`fleet replay`'s options."""
    parser.add_argument("mcap", type=Path, help="the recording, e.g. runs/x/run.mcap")
    add_run_id_argument(parser, default=None,
                        help="publish under fleet/<run-id>/... (default: the recorded keys)")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="1 = recorded pace, N = N times faster, 0 = as fast as possible")
    parser.add_argument("--match-timeout", type=float, default=10.0,
                        help="s to wait for subscribers before the first message")
    add_zenoh_arguments(parser)
