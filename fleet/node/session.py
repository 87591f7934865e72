"""Zenoh session configuration for the fleet's processes.

Default: peer mode on loopback, explicit endpoints, multicast scouting off, so that parallel
runs on one machine never discover each other. The world listens on one endpoint; every
robot connects there and listens on an ephemeral loopback port, so that gossip can mesh the
robots directly (a leader's velocity goes straight to its follower).
"""

from __future__ import annotations

import argparse
import json
import random
import re
import socket
from dataclasses import dataclass
from pathlib import Path

import zenoh

DEFAULT_WORLD_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class SessionOptions:
    """How one process joins the Zenoh network (from the CLI, else the scenario config)."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    # False in a chain (`zenoh.topology: chain`): a peer then keeps only the links it opens
    # and accepts, instead of meshing with every peer gossip tells it of.
    gossip: bool = True


ZENOH_MODES = ("peer", "client")
# Every payload says what it is (docs/contract.md): the data messages are msgpack maps, the
# status and id-claim replies JSON, so that a client the project did not write can decode.
MSGPACK = zenoh.Encoding("application/msgpack")
JSON = zenoh.Encoding.APPLICATION_JSON


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """The Zenoh option group every process shares: --mode, --connect, --listen,
    --zenoh-config. No defaults here: `options_from_args` (or the scenario) fills them."""
    parser.add_argument("--mode", choices=ZENOH_MODES,
                        help="Zenoh mode (default: the scenario's, else peer)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file")


def options_from_args(args: argparse.Namespace, fallback: SessionOptions = SessionOptions()
                      ) -> SessionOptions:
    """The options the user gave (`add_zenoh_arguments`), each else `fallback`'s."""
    return SessionOptions(mode=args.mode or fallback.mode,
                          connect=tuple(args.connect) or fallback.connect,
                          listen=tuple(args.listen) or fallback.listen,
                          config_file=args.zenoh_config or fallback.config_file,
                          gossip=fallback.gossip)


def add_run_id_argument(parser: argparse.ArgumentParser, *, default: str | None = "default",
                        required: bool = False,
                        help: str = "the run's key prefix fleet/<run-id>") -> None:
    """--run-id: which run's keys ``fleet/<run-id>/...`` a process works on."""
    parser.add_argument("--run-id", default=None if required else default,
                        required=required, help=help)


def zenoh_problem(exc: Exception) -> str:
    """Zenoh's own words for a session it refused (a listener's port in use, a malformed
    endpoint), without the Rust source locations it appends to them."""
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc)).strip()


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now, for one run's world endpoint."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


LISTEN_PORTS = range(20000, 32768)  # below Linux's default ephemeral range (32768-60999)
PORT_TRIES = 200
# The ports handed out by this process: a port is free when drawn, but nobody holds it until
# its process listens, so a chain's N + 1 draws could give one port twice (seen in a bench
# run: the world found its port taken by a robot of the same run).
_handed_out: set[int] = set()


def free_listen_port() -> int:
    """A free TCP port on 127.0.0.1 for a process that will listen on it later (a chain's
    robots: every port is chosen before any process starts). Taken from below the
    ephemeral range, because a port that `bind(0)` handed out is also what the kernel hands
    to the next outgoing connection's source port, and a run of N processes opens many: the
    listener would find its port taken."""
    low = _ephemeral_low()
    ports = range(LISTEN_PORTS.start, min(LISTEN_PORTS.stop, low))
    if len(_handed_out) > len(ports) // 2:  # a long-lived process: forget the oldest runs'
        _handed_out.clear()
    draw = random.SystemRandom()  # not a simulation draw: nothing of the run depends on it
    for _ in range(PORT_TRIES):
        port = draw.choice(ports) if ports else free_loopback_port()
        if port in _handed_out:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                continue
        _handed_out.add(port)
        return port
    return free_loopback_port()


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return LISTEN_PORTS.stop


# File paths inside a Zenoh config that Zenoh resolves against the working directory.
CONFIG_FILE_PATHS = (
    "transport/auth/usrpwd/dictionary_file",
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
)


def make_config(options: SessionOptions) -> zenoh.Config:
    """A zenoh.Config: from the given file if any, then the options on top of it. Relative
    file paths in the file (credentials, certificates) are taken from the file's folder."""
    conf = zenoh.Config.from_file(options.config_file) if options.config_file else zenoh.Config()
    if options.config_file:
        folder = Path(options.config_file).resolve().parent
        for key in CONFIG_FILE_PATHS:
            value = json.loads(conf.get_json(key))
            if isinstance(value, str) and value and not Path(value).is_absolute():
                conf.insert_json5(key, json.dumps(str(folder / value)))
    conf.insert_json5("mode", json.dumps(options.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if options.mode == "router" or not options.gossip:
        # A router must not mesh with the peers of another run that it might hear of; a
        # peer of a chain links to its neighbours only. (Zenoh 1.x: gossip is both the
        # hearing of other peers and the autoconnect to them.)
        conf.insert_json5("scouting/gossip/enabled", "false")
    if options.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
        # The fleet starts all its processes at once: the first try often comes before the
        # world listens, and Zenoh's default retry waits a full second after it. Forked
        # robots are up before the world (its imports): with retries every 50 ms doubling,
        # they joined 170-200 ms after it listened, with at most 50 ms between tries
        # 32-44 ms (a refused connect on loopback costs next to nothing).
        conf.insert_json5("connect/retry", json.dumps(
            {"period_init_ms": 10, "period_max_ms": 50, "period_increase_factor": 1.5}))
    if options.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    elif options.mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    return conf


OBSERVER_CONNECT_S = 20.0  # how long a recorder or viewer waits for the world to listen
# s an observer's session may take to open (`fleet.node.inbox.stoppable_session`): past
# Zenoh's own connect time-out and one handshake (10 s), so that Zenoh's error, which
# names the endpoint, is the one the user sees.
OBSERVER_OPEN_S = OBSERVER_CONNECT_S + 10.0


def wait_for_endpoints(conf: zenoh.Config, timeout_s: float) -> zenoh.Config:
    """`conf`, retrying its connect endpoints for up to `timeout_s` before zenoh.open fails.
    A client tries once by default: an observer (recorder, viewer) that a launcher starts
    beside a world that does not listen yet must wait for it instead."""
    conf.insert_json5("connect/timeout_ms", json.dumps(int(timeout_s * 1000)))
    return conf


def world_options(world_endpoint: str | None, base: SessionOptions) -> SessionOptions:
    """A peer world listens on the run's endpoint (plus anything the user asked for); a
    client world connects to its router."""
    endpoint = world_endpoint or DEFAULT_WORLD_ENDPOINT
    if base.mode == "client":
        return SessionOptions("client", base.connect or (endpoint,), (), base.config_file,
                              base.gossip)
    listen = base.listen or (endpoint,)
    return SessionOptions(base.mode, base.connect, listen, base.config_file, base.gossip)


def robot_options(world_endpoint: str | None, base: SessionOptions) -> SessionOptions:
    """A robot connects to the world's endpoint (peer) or the router (client) unless told
    where to connect."""
    connect = base.connect or (world_endpoint or DEFAULT_WORLD_ENDPOINT,)
    return SessionOptions(base.mode, connect, base.listen, base.config_file, base.gossip)
