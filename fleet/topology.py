"""How `fleet run` links its processes: who listens where and connects to whom, per topology
(`zenoh.topology`, fleet.scenario.network.resolve_topology).

- mesh: the world listens on the run's endpoint; every robot connects there and gossip links
  every pair of peers (N^2 links; a leader's command reaches its follower in one hop); an
  observer is a client of the world, as in a chain.
- router: the launcher's router listens on the endpoint; every process is its client (N
  links; two hops per message).
- chain: the world listens on the endpoint; robot j listens on a loopback port of its own
  and connects to the world and to its leader's port, gossip off (3 links per robot, one hop
  for each message the column sends). Zenoh peers route in `peer_to_peer` mode: a peer
  delivers to the sessions it is linked to and forwards nothing between two peers, so the
  world hears every command, a follower its leader, and a robot nothing else. An observer
  (recorder, viewer, `fleet status`) is a client of the world, which routes for its clients:
  it gets what the world publishes and what the robots publish to the world.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from fleet.scenario.runtime import ScenarioConfig


@dataclass(frozen=True)
class NetworkPlan:
    """The network arguments of each process of one run."""

    topology: str
    endpoint: str  # the world's (mesh, chain) or the router's (router) endpoint
    start_router: bool  # the launcher runs its own router on `endpoint`
    world: tuple[str, ...]
    observer: tuple[str, ...]  # a recorder's, a viewer's
    robots: Mapping[int, tuple[str, ...]] = field(default_factory=dict)
    robot_default: tuple[str, ...] = ()

    def robot(self, robot_id: int) -> list[str]:
        return list(self.robots.get(robot_id, self.robot_default))


def plan_network(config: ScenarioConfig, topology: str, endpoint: str,
                 free_port: Callable[[], int]) -> NetworkPlan:
    """The plan for `topology` with the world (or router) on `endpoint`; `free_port` gives
    the loopback port a chain's robot listens on."""
    if topology == "router":
        own_router = not config.zenoh.connect  # else the scenario's: every process goes there
        client: tuple[str, ...] = ("--mode", "client", *(("--connect", endpoint)
                                                         if own_router else ()))
        return NetworkPlan(topology, endpoint, own_router, client, client,
                           robot_default=client)
    if topology == "mesh":
        # The observer too is a client of the world, not a peer of the mesh: a peer hears a
        # robot only once gossip has linked the two, which may come after the robot's first
        # command (a recording one command short); the world routes for its clients from
        # the moment they subscribe.
        return NetworkPlan(topology, endpoint, False, ("--listen", endpoint),
                           ("--mode", "client", "--connect", endpoint),
                           robot_default=("--connect", endpoint))
    if topology != "chain":
        raise ValueError(f"unknown topology {topology!r}")
    own = {r.id: f"tcp/127.0.0.1:{free_port()}" for r in config.robots}
    robots = {}
    for r in config.robots:  # a column: robot j follows robot j - 1, the head (1) no one
        leader = ("--connect", own[r.id - 1]) if r.id - 1 in own else ()
        robots[r.id] = ("--listen", own[r.id], "--connect", endpoint, *leader)
    return NetworkPlan(topology, endpoint, False, ("--listen", endpoint),
                       ("--mode", "client", "--connect", endpoint), robots)
