"""The loaded scenario as the processes use it: frozen dataclasses, every default filled in,
every expression evaluated, every path absolute (built by `fleet.scenario.load`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from fleet.scenario.faultspec import FaultPlan
from fleet.scenario.world_spec import WorldSpec

CLOCKS = ("lockstep", "realtime")
ZENOH_MODES = ("auto", "peer", "client")
# With `zenoh.mode: auto`, `fleet run` puts a fleet larger than this behind a router: a peer
# mesh grows as N^2 links (measured: 50 robots at 50 Hz, 4-10 % late as peers, 1 % as
# clients of a router, on 2 vCPUs).
AUTO_ROUTER_ABOVE = 10


class Feasibility(Protocol):
    """Theorem 1's verdict on one pair (robots.control.Feasibility), as the loader sees it."""

    @property
    def feasible(self) -> bool: ...
    @property
    def margin(self) -> float: ...
    @property
    def bound(self) -> float: ...
    @property
    def by_remark_3(self) -> bool: ...
    @property
    def reason(self) -> str: ...


@dataclass(frozen=True)
class NoiseSpec:
    """Standard deviations of the Gaussian sensor noise: l in m, psi and beta in rad."""

    l: float = 0.0
    psi: float = 0.0
    beta: float = 0.0


@dataclass(frozen=True)
class ControllerSpec:
    """`kind` names a registered controller; `entry` ("module:function") is for kind
    "python"; `params` is the controller's own (k1, k2 for linear and l-psi)."""

    kind: str = "paper"
    entry: str | None = None
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def k1(self) -> float:
        return float(self.params.get("k1", 1.0))

    @property
    def k2(self) -> float:
        return float(self.params.get("k2", 1.0))


@dataclass(frozen=True)
class WheelSpec:
    """A differential drive: wheel-speed limit V (m/s at the rim), track L (m), radius r (m)."""

    V: float
    L: float
    r: float = 0.1


@dataclass(frozen=True)
class CanSpec:
    """Wheel commands as ODrive CAN Simple frames (docs/contract.md)."""

    enabled: bool = False
    watchdog_timeout: float = 0.2  # s without a valid Set_Input_Vel -> the wheel stops
    lag_tau: float = 0.0  # s, first-order lag of the wheel velocity (0: none)
    quantum: float = 0.0  # rev/s, velocity quantisation (0: none)
    heartbeat_period: float = 0.1  # s
    log: str = "candump"  # the run's CAN log: candump (.log) or blf
    arm_timeout: float = 5.0  # s (wall) a robot waits for its axes to report closed loop


@dataclass(frozen=True)
class RobotSpec:
    id: int
    pose: tuple[float, float, float]
    a: float
    b: float
    d: float | None  # desired separation from the leader; None for the head
    noise: NoiseSpec
    controller: ControllerSpec
    trajectory: dict[str, Any] | None  # head only
    wheels: WheelSpec | None = None
    can_nodes: tuple[int, int] = (0, 1)  # ODrive node ids of the left and right axes
    zenoh_config: str | None = None  # this robot's Zenoh JSON5 (credentials), absolute


@dataclass(frozen=True)
class SafetySpec:
    """What a robot does when data stops (docs/contract.md), in seconds.

    In lockstep the ages are in simulated time (t of the tick minus t of the data), so a
    fault experiment repeats exactly; a wall-clock watchdog of `max_reading_age` covers a
    world that stops ticking altogether.
    """

    max_reading_age: float = 0.5  # older reading -> command a stop
    max_leader_age: float = 0.5  # older leader velocity -> assume the leader stopped


@dataclass(frozen=True)
class ZenohSpec:
    mode: str = "auto"  # auto: `fleet run` picks the topology (`resolve_topology`)
    topology: str = "auto"  # TOPOLOGIES; `fleet run` resolves auto (`resolve_topology`)
    world_endpoint: str | None = None  # where the world listens; peers connect there
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None  # absolute
    router_config: str | None = None  # JSON5 of the router `fleet run --router` starts
    world_config: str | None = None  # JSON5 of the world process (credentials)


@dataclass(frozen=True)
class ScenarioConfig:
    source: str
    name: str
    seed: int
    clock: str
    dt: float
    duration: float
    tick_timeout: float
    robots: tuple[RobotSpec, ...]
    zenoh: ZenohSpec
    allow_infeasible: bool
    safety: SafetySpec
    faults: FaultPlan
    can: CanSpec
    raw: dict[str, Any] = field(repr=False)
    world: WorldSpec = field(default_factory=WorldSpec)  # fleet/scenario/world_spec.py
    # Theorem 1 per (leader, follower): filled by the loading step that knows the theorem
    # (fleet.preflight), empty from plain parsing.
    feasibility: tuple[tuple[int, int, Feasibility], ...] = ()

    @property
    def n_ticks(self) -> int:
        """Ticks k = 0 .. n_ticks - 1 cover t in [0, duration)."""
        return int(round(self.duration / self.dt))

    def robot(self, robot_id: int) -> RobotSpec:
        return self.robots[robot_id - 1]

    def to_mapping(self) -> dict[str, Any]:
        """The resolved config, every default filled in and every expression evaluated;
        `load_config` reads it back to the same config."""
        return {
            "name": self.name,
            "seed": self.seed,
            "clock": self.clock,
            "dt": self.dt,
            "duration": self.duration,
            "tick_timeout": self.tick_timeout,
            "allow_infeasible": self.allow_infeasible,
            "zenoh": {
                "mode": self.zenoh.mode, "topology": self.zenoh.topology,
                "world_endpoint": self.zenoh.world_endpoint,
                "connect": list(self.zenoh.connect), "listen": list(self.zenoh.listen),
                "config_file": self.zenoh.config_file,
                "router_config": self.zenoh.router_config,
                "world_config": self.zenoh.world_config,
            },
            "safety": {"max_reading_age": self.safety.max_reading_age,
                       "max_leader_age": self.safety.max_leader_age},
            "faults": self.faults.to_mapping(),
            "can": dict(vars(self.can)),
            "world": self.world.to_mapping(),
            "robots": [_robot_mapping(r) for r in self.robots],
        }


def _robot_mapping(robot: RobotSpec) -> dict[str, Any]:
    out: dict[str, Any] = {"id": robot.id, "pose": list(robot.pose), "a": robot.a, "b": robot.b}
    if robot.d is not None:
        out["d"] = robot.d
        out["noise"] = {"l": robot.noise.l, "psi": robot.noise.psi, "beta": robot.noise.beta}
        controller: dict[str, Any] = {"kind": robot.controller.kind,
                                      "params": dict(robot.controller.params)}
        if robot.controller.entry is not None:
            controller["entry"] = robot.controller.entry
        out["controller"] = controller
    if robot.trajectory is not None:
        out["trajectory"] = robot.trajectory
    if robot.wheels is not None:
        out["wheels"] = dict(vars(robot.wheels))
        out["can"] = {"left": robot.can_nodes[0], "right": robot.can_nodes[1]}
    if robot.zenoh_config is not None:
        out["zenoh_config"] = robot.zenoh_config
    return out
