"""The scenario file as msgspec Structs: what a YAML scenario may say, declaratively.

Every field's type and `Meta` are the rule; `fleet.scenario.typed` turns a broken value
into ``<file>: <key>: <rule>, got <value>``. Rules across fields (robot ids in order, the
head follows no one, CAN node ids) are in `fleet.scenario.load`. The JSON Schema
(docs/scenario.schema.json) is generated from these classes.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta, Struct, field

from fleet.scenario.faultspec import FaultsFile

Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]
Path_ = Annotated[str, Meta(min_length=1, extra={"rule": "must be a path"},
                            description="relative to the scenario file")]
Endpoints = Annotated[str, Meta(min_length=1)] | list[Annotated[str, Meta(min_length=1)]]
Entry = Annotated[str, Meta(pattern=r"^[A-Za-z_][A-Za-z0-9_.]*:[A-Za-z_][A-Za-z0-9_]*$",
                            extra={"rule": "must be module:function, e.g. "
                                           "my_pkg.control:create"})]
NodeId = Annotated[int, Meta(ge=0, le=63, extra={"rule": "must be an ODrive node id 0..63"})]


class _Strict(Struct, forbid_unknown_fields=True):
    pass


class Noise(_Strict):
    """Standard deviations of the Gaussian sensor noise: l in m, psi and beta in rad; a
    missing one takes the scenario's top-level `noise`."""

    l: NonNegative | None = None
    psi: NonNegative | None = None
    beta: NonNegative | None = None


class Controller(_Strict):
    """A follower's controller. `kind` names a registered controller (robots.registry:
    built-ins, entry points of column_fleet.controllers), or `python` with `entry`
    (a string "module:function" is short for that). `params` go to its factory; the legacy
    `k1`, `k2` land in them and must be > 0 there."""

    kind: str | None = None
    entry: Entry | None = None
    params: dict[str, Any] = field(default_factory=dict)
    k1: float | None = None
    k2: float | None = None


class Wheels(_Strict):
    """A differential drive: wheel-speed limit V (m/s at the rim), track L (m), radius r (m);
    gives the constraint (a, b) by eq. (1) when a and b are not given."""

    V: Positive
    L: Positive
    r: Positive = 0.1


class CanNodes(_Strict):
    left: NodeId | None = None
    right: NodeId | None = None


class PaperTrajectory(_Strict, tag="paper", tag_field="kind"):
    """Section V with ERRATA 1."""


class ConstantTrajectory(_Strict, tag="constant", tag_field="kind"):
    v: float = 0.0
    w: float = 0.0


class SinusoidTrajectory(_Strict, tag="sinusoid", tag_field="kind"):
    """v = v0 + a_v sin(f_v t + phi_v), w = w0 + a_w sin(f_w t + phi_w); f in rad/s."""

    v0: float = 0.0
    a_v: float = 0.0
    f_v: float = 0.0
    phi_v: float = 0.0
    w0: float = 0.0
    a_w: float = 0.0
    f_w: float = 0.0
    phi_w: float = 0.0


class Segment(_Strict):
    t: float = 0.0
    v: float = 0.0
    w: float = 0.0


class SegmentsTrajectory(_Strict, tag="segments", tag_field="kind"):
    """Piecewise constant inputs, each (t, v, w) from its start time t on."""

    segments: Annotated[list[Segment], Meta(min_length=1, extra={
        "rule": "must be a non-empty list of {t, v, w}"})]

    def __post_init__(self) -> None:
        starts = [s.t for s in self.segments]
        if any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError(f"segments: start times must increase, got {starts}")


Trajectory = PaperTrajectory | ConstantTrajectory | SinusoidTrajectory | SegmentsTrajectory
TRAJECTORY_KINDS = ("paper", "constant", "sinusoid", "segments")


class Robot(_Strict):
    """One robot; robots are numbered 1..N from the head (robot 1) in order."""

    id: int
    pose: Annotated[tuple[float, float, float],
                    Meta(extra={"rule": "must be [x, y, theta] (m, m, rad)"})]
    a: Positive | None = None
    b: Positive | None = None
    wheels: Wheels | None = None
    d: Positive | None = None
    noise: Noise | None = None
    controller: str | Controller | None = None
    trajectory: Trajectory | None = None
    can: CanNodes | None = None
    zenoh_config: Path_ | None = None


class Zenoh(_Strict):
    """How the processes are linked. `topology` (for `fleet run`): `mesh`, the world
    listening and gossip linking every pair of peers; `router`, every process a client of
    one router; `chain`, each robot linked to the world, its leader and its follower only;
    `auto` picks by the number of robots and the clock
    (fleet.scenario.network.resolve_topology)."""

    mode: Literal["auto", "peer", "client"] = "auto"
    topology: Literal["auto", "mesh", "router", "chain"] = "auto"
    world_endpoint: Annotated[str, Meta(min_length=1)] | None = None
    connect: Endpoints | None = None
    listen: Endpoints | None = None
    config_file: Path_ | None = None
    router_config: Path_ | None = None
    world_config: Path_ | None = None


class Safety(_Strict):
    max_reading_age: Positive = 0.5
    max_leader_age: Positive = 0.5


class Can(_Strict):
    """Wheel commands as ODrive CAN Simple frames (docs/contract.md)."""

    enabled: bool = False
    watchdog_timeout: Positive = 0.2
    lag_tau: NonNegative = 0.0
    quantum: NonNegative = 0.0
    heartbeat_period: Positive = 0.1
    log: Literal["candump", "blf"] = "candump"
    arm_timeout: Positive = 5.0  # s (wall) a robot waits for its axes to report closed loop


class Scenario(_Strict):
    """A column-formation scenario (configs/paper.yaml is Section V of the paper)."""

    robots: Annotated[list[Robot], Meta(min_length=2, extra={
        "rule": "must list at least two robots (a head and a follower)",
        "missing": "the column, head first"})]
    name: Annotated[str, Meta(min_length=1)] | None = None
    seed: Annotated[int, Meta(ge=0, extra={"rule": "must be an integer >= 0"})] = 0
    clock: Literal["lockstep", "realtime"] = "lockstep"
    dt: Positive = 0.01
    duration: Positive = 30.0
    tick_timeout: Positive = 5.0
    allow_infeasible: bool = False
    controller: str | Controller | None = None
    noise: Noise | None = None
    zenoh: Zenoh = field(default_factory=Zenoh)
    safety: Safety = field(default_factory=Safety)
    faults: FaultsFile = field(default_factory=FaultsFile)
    can: Can = field(default_factory=Can)
    # {kind: kinematic} (the default) or {kind: mujoco, <physics>}: fleet.scenario.world_spec
    # reads it, the kind a name or a mapping.
    world: str | dict[str, Any] | None = None


def json_schema() -> dict[str, Any]:
    """The scenario's JSON Schema, numbers also as expression strings (``sqrt(2)``)."""
    schema: dict[str, Any] = _expressions_allowed(msgspec.json.schema(Scenario))
    return schema


def _expressions_allowed(node: Any) -> Any:
    if isinstance(node, dict):
        node = {k: _expressions_allowed(v) for k, v in node.items()}
        if node.get("type") == "number":
            number = {k: v for k, v in node.items() if k != "default"}
            out: dict[str, Any] = {"anyOf": [number, {
                "type": "string", "description": "an expression such as pi/2 or sqrt(32)"}]}
            if "default" in node:
                out["default"] = node["default"]
            return out
        return node
    if isinstance(node, list):
        return [_expressions_allowed(v) for v in node]
    return node
