"""What a scenario says of the network and of files beside it: Zenoh endpoints that parse
(port 1-65535), and paths resolved against the scenario's folder that exist."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

from fleet.scenario.errors import ConfigError, got, join_key
from fleet.scenario.runtime import AUTO_ROUTER_ABOVE, ZenohSpec

if TYPE_CHECKING:  # a robot that `fleet run` started checks endpoints, but has no model
    from fleet.scenario import model

TOPOLOGIES = ("mesh", "router", "chain")  # what `auto` resolves to (`resolve_topology`)


def path_in_scenario(value: str | None, key: str, source: str) -> str | None:
    """A file named in the scenario, relative to the scenario's folder: absolute, existing."""
    if value is None:
        return None
    path = (Path(source).parent / value).resolve()
    if not path.is_file():
        raise ConfigError(source, key, f"no such file: {path} ({got(value)})")
    return str(path)


_ENDPOINT = re.compile(r"(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^#]+)(?:#.*)?")
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "wss")


def endpoint_problem(text: str, *, listen: bool = False, ip: bool = False) -> str | None:
    """Why `text` is not a Zenoh endpoint (``tcp/127.0.0.1:7447``), or None. A listener
    may ask for port 0 (any free port)."""
    match = _ENDPOINT.fullmatch(text)
    if match is None or (ip and match["proto"] not in _IP_PROTOCOLS):
        return "must look like tcp/127.0.0.1:7447"
    if match["proto"] not in _IP_PROTOCOLS:
        return None
    host, sep, port = match["addr"].rpartition(":")
    if not sep or not host or not port.isdigit():
        return f"must be {match['proto']}/<host>:<port>, e.g. tcp/127.0.0.1:7447"
    low = 0 if listen else 1
    if not low <= int(port) <= 65535:
        return f"port must be {low}-65535"
    return None


def _endpoints(value: str | list[str] | None, key: str, source: str, *, listen: bool
               ) -> tuple[str, ...]:
    if value is None:
        return ()
    items = [value] if isinstance(value, str) else value
    for n, item in enumerate(items):
        problem = endpoint_problem(item, listen=listen)
        if problem:
            where = key if isinstance(value, str) else join_key(key, n)
            raise ConfigError(source, where, f"{problem}, {got(item)}")
    return tuple(items)


def topology_problem(topology: str, mode: str, connect: tuple[str, ...]) -> str | None:
    """Why `topology` does not go with the scenario's `zenoh.mode` and `zenoh.connect`."""
    if topology in ("mesh", "chain") and mode == "client":
        return f"{topology} links peers, but zenoh.mode is client"
    if topology == "router" and mode == "peer":
        return "router makes every process a client, but zenoh.mode is peer"
    if topology == "chain" and connect:
        return "chain links the fleet's own processes only, but zenoh.connect names endpoints"
    return None


def resolve_topology(zenoh: ZenohSpec, n_robots: int, chosen: str | None = None,
                     clock: str = "lockstep") -> str:
    """The topology `fleet run` builds: `chosen` (its --topology, --router), else the
    scenario's; `auto` is a router for a client fleet, a mesh for a peer one, and else a
    mesh up to AUTO_ROUTER_ABOVE robots; above, a chain in lockstep (unless
    `zenoh.connect` names endpoints) and a router in realtime. Measured (issue 14,
    docs/performance.md): in lockstep a tick resolves down the column, one hop per robot,
    and a chain has one hop per link where a router has two (16 robots: 4.9-8.2 ms per
    tick against 7.0-10.9; 30: 10.3-11.4 against 14.5-17.5); in realtime the router's
    single fan-out point kept the worst robot's lateness lower."""
    topology = chosen or zenoh.topology
    if topology != "auto":
        return topology
    if zenoh.mode == "client":
        return "router"
    if zenoh.mode == "peer" or n_robots <= AUTO_ROUTER_ABOVE:
        return "mesh"
    # (a chain links the fleet's own processes only: not with endpoints of the user's)
    return "chain" if clock == "lockstep" and not zenoh.connect else "router"


def zenoh_spec(z: model.Zenoh, source: str) -> ZenohSpec:
    if z.world_endpoint is not None:
        problem = endpoint_problem(z.world_endpoint, ip=True)
        if problem:
            raise ConfigError(source, "zenoh.world_endpoint", f"{problem}, "
                                                              f"{got(z.world_endpoint)}")
    connect = _endpoints(z.connect, "zenoh.connect", source, listen=False)
    problem = topology_problem(z.topology, z.mode, connect)
    if problem:
        raise ConfigError(source, "zenoh.topology", f"{problem}, {got(z.topology)}")
    return ZenohSpec(
        mode=z.mode, topology=z.topology, world_endpoint=z.world_endpoint, connect=connect,
        listen=_endpoints(z.listen, "zenoh.listen", source, listen=True),
        config_file=path_in_scenario(z.config_file, "zenoh.config_file", source),
        router_config=path_in_scenario(z.router_config, "zenoh.router_config", source),
        world_config=path_in_scenario(z.world_config, "zenoh.world_config", source))
