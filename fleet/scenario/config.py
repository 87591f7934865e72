"""Scenario configuration: YAML in, validated frozen dataclasses out.

Every error names the file, the key and the rule (`ConfigError`). Numbers may be written as
small expressions (``pi/2``, ``sqrt(32)``), since the paper states its constants that way.
"""

from __future__ import annotations

import ast
import copy
import math
import operator
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import yaml

from fleet.faults import FaultPlan
from fleet.scenario.world_spec import WorldSpec, WorldSpecError, read_world
from robots.control import Feasibility, theorem1_feasibility, wheel_constraint
from robots.trajectory import TRAJECTORY_KINDS, create_trajectory

CLOCKS = ("lockstep", "realtime")
ZENOH_MODES = ("auto", "peer", "client")
# With `zenoh.mode: auto`, `fleet run` puts a fleet larger than this behind a router: a peer
# mesh grows as N^2 links (measured: 50 robots at 50 Hz, 4-10 % late as peers, 1 % as
# clients of a router, on 2 vCPUs).
AUTO_ROUTER_ABOVE = 10


class ConfigError(ValueError):
    """A config value that breaks a rule: names the file, the key and the rule."""

    def __init__(self, source: str, key: str, rule: str) -> None:
        super().__init__(f"{source}: {key}: {rule}")
        self.source = source
        self.key = key
        self.rule = rule


# --- numbers written as expressions ------------------------------------------------------

_NAMES = {"pi": math.pi, "e": math.e}
_FUNCS = {"sqrt": math.sqrt, "sin": math.sin, "cos": math.cos, "radians": math.radians}
_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}


def _eval_node(node: ast.AST) -> float:
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id in _NAMES:
        return _NAMES[node.id]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _eval_node(node.operand)
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_eval_node(node.left), _eval_node(node.right))
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
            and node.func.id in _FUNCS and len(node.args) == 1 and not node.keywords):
        return _FUNCS[node.func.id](_eval_node(node.args[0]))
    raise ValueError("only numbers, + - * / **, pi, e, sqrt, sin, cos, radians are allowed")


def parse_number(value: Any) -> float:
    """A YAML number, or a string expression such as 'pi/2' or 'sqrt(2)'."""
    if isinstance(value, bool):
        raise ValueError(f"expected a number, got {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(_eval_node(ast.parse(value, mode="eval").body))
        except (SyntaxError, ValueError, ZeroDivisionError, OverflowError) as exc:
            raise ValueError(f"cannot read {value!r} as a number ({exc})") from exc
    raise ValueError(f"expected a number, got {value!r}")


# --- the dataclasses ---------------------------------------------------------------------


@dataclass(frozen=True)
class NoiseSpec:
    """Standard deviations of the Gaussian sensor noise: l in m, psi and beta in rad."""

    l: float = 0.0
    psi: float = 0.0
    beta: float = 0.0


@dataclass(frozen=True)
class ControllerSpec:
    """A follower's controller: a name the registry resolves (robots.registry; not checked
    here), or kind python with entry 'module:function'; params go to its factory."""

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
    mode: str = "auto"  # auto: peer up to AUTO_ROUTER_ABOVE robots, a router above
    world_endpoint: str | None = None  # where the world listens; peers connect there
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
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
    feasibility: tuple[tuple[int, int, Feasibility], ...]
    safety: SafetySpec
    faults: FaultPlan
    can: CanSpec
    raw: dict[str, Any] = field(repr=False)
    world: WorldSpec = field(default_factory=WorldSpec)  # fleet/scenario/world_spec.py

    @property
    def n_ticks(self) -> int:
        """Ticks k = 0 .. n_ticks - 1 cover t in [0, duration)."""
        return int(round(self.duration / self.dt))

    def robot(self, robot_id: int) -> RobotSpec:
        return self.robots[robot_id - 1]

    def to_mapping(self) -> dict[str, Any]:
        """The resolved config, every default filled in and every expression evaluated."""
        return {
            "name": self.name,
            "seed": self.seed,
            "clock": self.clock,
            "dt": self.dt,
            "duration": self.duration,
            "tick_timeout": self.tick_timeout,
            "allow_infeasible": self.allow_infeasible,
            "zenoh": {
                "mode": self.zenoh.mode, "world_endpoint": self.zenoh.world_endpoint,
                "connect": list(self.zenoh.connect), "listen": list(self.zenoh.listen),
                "config_file": self.zenoh.config_file,
                "router_config": self.zenoh.router_config,
                "world_config": self.zenoh.world_config,
            },
            "safety": {"max_reading_age": self.safety.max_reading_age,
                       "max_leader_age": self.safety.max_leader_age},
            "faults": copy.deepcopy(self.raw.get("faults") or {}),
            "can": dict(vars(self.can)),
            "world": self.world.to_mapping(),
            "robots": [_robot_mapping(r) for r in self.robots],
        }


def _robot_mapping(robot: RobotSpec) -> dict[str, Any]:
    out: dict[str, Any] = {"id": robot.id, "pose": list(robot.pose), "a": robot.a, "b": robot.b}
    if robot.d is not None:
        out["d"] = robot.d
        out["noise"] = {"l": robot.noise.l, "psi": robot.noise.psi, "beta": robot.noise.beta}
        c = robot.controller
        out["controller"] = {"kind": c.kind, **({"entry": c.entry} if c.entry else {}),
                             "params": copy.deepcopy(c.params)}
    if robot.trajectory is not None:
        out["trajectory"] = robot.trajectory
    if robot.wheels is not None:
        out["wheels"] = dict(vars(robot.wheels))
        out["can"] = {"left": robot.can_nodes[0], "right": robot.can_nodes[1]}
    if robot.zenoh_config is not None:
        out["zenoh_config"] = robot.zenoh_config
    return out


# --- reading -----------------------------------------------------------------------------


class _Reader:
    """Reads typed values out of nested mappings, naming the key on every error."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, rule: str) -> ConfigError:
        return ConfigError(self.source, key, rule)

    def mapping(self, value: Any, key: str) -> Mapping[str, Any]:
        if value is None:
            return {}
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a mapping, got {value!r}")
        return value

    def known(self, value: Mapping[str, Any], key: str, allowed: set[str]) -> None:
        unknown = sorted(set(value) - allowed)
        if unknown:
            raise self.fail(f"{key}.{unknown[0]}" if key else unknown[0],
                            f"unknown key; expected one of {', '.join(sorted(allowed))}")

    def number(self, value: Any, key: str, *, positive: bool = False,
               non_negative: bool = False) -> float:
        try:
            number = parse_number(value)
        except ValueError as exc:
            raise self.fail(key, str(exc)) from exc
        if not math.isfinite(number):
            raise self.fail(key, f"must be finite, got {value!r}")
        if positive and number <= 0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        if non_negative and number < 0:
            raise self.fail(key, f"must be >= 0, got {value!r}")
        return number

    def choice(self, value: Any, key: str, options: tuple[str, ...]) -> str:
        if value not in options:
            raise self.fail(key, f"must be one of {', '.join(options)}, got {value!r}")
        return value

    def endpoints(self, value: Any, key: str) -> tuple[str, ...]:
        if value is None:
            return ()
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(key, f"must be a list of Zenoh endpoints, got {value!r}")
        return tuple(value)


ROBOT_KEYS = {"id", "pose", "a", "b", "wheels", "d", "noise", "controller", "trajectory", "can",
              "zenoh_config"}
TOP_KEYS = {"name", "seed", "clock", "dt", "duration", "tick_timeout", "controller", "robots",
            "zenoh", "allow_infeasible", "noise", "safety", "faults", "can", "world"}


def _read_controller(rd: _Reader, value: Any, key: str, default: ControllerSpec) -> ControllerSpec:
    if value is None:
        return default
    if isinstance(value, str):  # a name, or the shorthand of kind python: 'module:function'
        value = {"kind": "python", "entry": value} if ":" in value else {"kind": value}
    spec = rd.mapping(value, key)
    rd.known(spec, key, {"kind", "entry", "params", "k1", "k2"})
    kind = spec.get("kind", default.kind)
    if not isinstance(kind, str) or not kind:
        raise rd.fail(f"{key}.kind", f"must be a controller name, got {kind!r}")
    entry = spec.get("entry")
    if entry is not None and not isinstance(entry, str):
        raise rd.fail(f"{key}.entry", f"must be 'module:function', got {entry!r}")
    params = dict(rd.mapping(spec.get("params"), f"{key}.params"))
    for legacy in ("k1", "k2"):  # the gains of linear and l-psi, before params existed
        if legacy in spec:
            params[legacy] = spec[legacy]
    for gain in ("k1", "k2"):
        if gain in params:
            params[gain] = rd.number(params[gain], f"{key}.params.{gain}", positive=True)
    return ControllerSpec(kind, entry, params)


def _read_noise(rd: _Reader, value: Any, key: str, default: NoiseSpec) -> NoiseSpec:
    spec = rd.mapping(value, key)
    rd.known(spec, key, {"l", "psi", "beta"})
    return NoiseSpec(*(rd.number(spec.get(q, getattr(default, q)), f"{key}.{q}",
                                 non_negative=True) for q in ("l", "psi", "beta")))


def _read_wheels(rd: _Reader, spec: Mapping[str, Any], key: str) -> WheelSpec | None:
    if "wheels" not in spec:
        return None
    wheels = rd.mapping(spec["wheels"], f"{key}.wheels")
    rd.known(wheels, f"{key}.wheels", {"V", "L", "r"})
    for needed in ("V", "L"):
        if needed not in wheels:
            raise rd.fail(f"{key}.wheels.{needed}", "missing")
    return WheelSpec(rd.number(wheels["V"], f"{key}.wheels.V", positive=True),
                     rd.number(wheels["L"], f"{key}.wheels.L", positive=True),
                     rd.number(wheels.get("r", 0.1), f"{key}.wheels.r", positive=True))


def _read_can_nodes(rd: _Reader, spec: Mapping[str, Any], key: str, robot_id: int
                    ) -> tuple[int, int]:
    nodes = rd.mapping(spec.get("can"), f"{key}.can")
    rd.known(nodes, f"{key}.can", {"left", "right"})
    default = (2 * (robot_id - 1), 2 * (robot_id - 1) + 1)
    out = []
    for side, fallback in zip(("left", "right"), default):
        node = nodes.get(side, fallback)
        # Defaults past 63 (robot 33 on) matter only with CAN on, where _read_can says so.
        if side in nodes and (type(node) is not int or not 0 <= node <= 63):
            raise rd.fail(f"{key}.can.{side}", f"must be an ODrive node id 0..63, got {node!r}")
        out.append(node)
    if out[0] == out[1]:
        raise rd.fail(f"{key}.can.right", f"must differ from the left axis (both {out[0]})")
    return out[0], out[1]


def _read_can(rd: _Reader, value: Any, robots: tuple[RobotSpec, ...]) -> CanSpec:
    spec = rd.mapping(value, "can")
    rd.known(spec, "can", {"enabled", *vars(CanSpec()).keys()})
    default = CanSpec()
    enabled = spec.get("enabled", False)
    if not isinstance(enabled, bool):
        raise rd.fail("can.enabled", f"must be true or false, got {enabled!r}")
    log = rd.choice(spec.get("log", default.log), "can.log", ("candump", "blf"))
    can = CanSpec(enabled,
                  rd.number(spec.get("watchdog_timeout", default.watchdog_timeout),
                            "can.watchdog_timeout", positive=True),
                  rd.number(spec.get("lag_tau", 0.0), "can.lag_tau", non_negative=True),
                  rd.number(spec.get("quantum", 0.0), "can.quantum", non_negative=True),
                  rd.number(spec.get("heartbeat_period", default.heartbeat_period),
                            "can.heartbeat_period", positive=True),
                  log,
                  rd.number(spec.get("arm_timeout", default.arm_timeout), "can.arm_timeout",
                            positive=True))
    if enabled:
        for n, robot in enumerate(robots):
            if robot.wheels is None:
                raise rd.fail(f"robots[{n}].wheels", "missing: CAN needs every robot's wheels "
                                                     "{V, L, r}")
        for n, robot in enumerate(robots):
            if max(robot.can_nodes) > 63:
                raise rd.fail(f"robots[{n}].can", f"the default ODrive node ids "
                                                  f"{robot.can_nodes} pass 63: give left and "
                                                  "right ids in 0..63")
        nodes = [node for robot in robots for node in robot.can_nodes]
        if len(set(nodes)) != len(nodes):
            raise rd.fail("can", f"two axes share an ODrive node id: {nodes}")
    return can


def _read_constraint(rd: _Reader, spec: Mapping[str, Any], key: str) -> tuple[float, float]:
    if "a" in spec or "b" in spec:
        if not ("a" in spec and "b" in spec):
            raise rd.fail(f"{key}.{'b' if 'a' in spec else 'a'}",
                          "missing: give both a and b, or wheels {V, L}")
        return (rd.number(spec["a"], f"{key}.a", positive=True),
                rd.number(spec["b"], f"{key}.b", positive=True))
    wheels = _read_wheels(rd, spec, key)
    if wheels is not None:
        return wheel_constraint(wheels.V, wheels.L)
    raise rd.fail(f"{key}.a", "missing: every robot needs its constraint (a, b) or wheels {V, L}")


def _read_trajectory(rd: _Reader, value: Any, key: str) -> dict[str, Any]:
    spec = dict(rd.mapping(value if value is not None else {"kind": "paper"}, key))
    kind = spec.get("kind", "paper")
    if kind not in TRAJECTORY_KINDS:
        # A plugin's: robots.registry builds it where the CLI loads the scenario.
        plugins = sorted(ep.name for ep in entry_points(group="column_fleet.trajectories"))
        if kind == "python" or kind in plugins:
            return spec
        raise rd.fail(f"{key}.kind", f"must be one of {', '.join(TRAJECTORY_KINDS)}, an entry "
                                     f"point in column_fleet.trajectories "
                                     f"({', '.join(plugins) or 'none installed'}) or python "
                                     f"with entry: 'module:function', got {kind!r}")
    allowed = {"paper": {"kind"}, "constant": {"kind", "v", "w"},
               "sinusoid": {"kind", "v0", "a_v", "f_v", "phi_v", "w0", "a_w", "f_w", "phi_w"},
               "segments": {"kind", "segments"}}[kind]
    rd.known(spec, key, allowed)
    out: dict[str, Any] = {"kind": kind}
    for name in sorted(allowed - {"kind", "segments"}):
        if name in spec:
            out[name] = rd.number(spec[name], f"{key}.{name}")
    if kind == "segments":
        segments = spec.get("segments")
        if not isinstance(segments, list) or not segments:
            raise rd.fail(f"{key}.segments", "must be a non-empty list of {t, v, w}")
        out["segments"] = []
        for n, seg in enumerate(segments):
            seg = rd.mapping(seg, f"{key}.segments[{n}]")
            rd.known(seg, f"{key}.segments[{n}]", {"t", "v", "w"})
            out["segments"].append({q: rd.number(seg.get(q, 0.0), f"{key}.segments[{n}].{q}")
                                    for q in ("t", "v", "w")})
    try:
        create_trajectory(out)
    except ValueError as exc:
        raise rd.fail(key, str(exc)) from exc
    return out


def _read_robot(rd: _Reader, value: Any, n: int, defaults: tuple[ControllerSpec, NoiseSpec]
                ) -> RobotSpec:
    key = f"robots[{n}]"
    spec = rd.mapping(value, key)
    rd.known(spec, key, ROBOT_KEYS)
    if "id" not in spec:
        raise rd.fail(f"{key}.id", "missing")
    robot_id = spec["id"]
    if type(robot_id) is not int or robot_id != n + 1:
        raise rd.fail(f"{key}.id", f"robots are numbered 1..N from the head in order: expected "
                                   f"{n + 1}, got {robot_id!r} (is robot {n + 1} missing?)")
    pose = spec.get("pose")
    if not isinstance(pose, list) or len(pose) != 3:
        raise rd.fail(f"{key}.pose", f"must be [x, y, theta] (m, m, rad), got {pose!r}")
    a, b = _read_constraint(rd, spec, key)
    is_head = n == 0
    if is_head:
        for follower_only in ("d", "noise", "controller"):
            if follower_only in spec:
                raise rd.fail(f"{key}.{follower_only}", "the head (robot 1) follows no one")
        d = None
    else:
        if "d" not in spec:
            raise rd.fail(f"{key}.d", "missing: the desired separation from robot "
                                      f"{robot_id - 1}, in m")
        d = rd.number(spec["d"], f"{key}.d", positive=True)
        if "trajectory" in spec:
            raise rd.fail(f"{key}.trajectory", "only the head (robot 1) drives a trajectory")
    return RobotSpec(
        id=robot_id,
        pose=tuple(rd.number(p, f"{key}.pose[{i}]") for i, p in enumerate(pose)),  # type: ignore[arg-type]
        a=a, b=b, d=d,
        noise=_read_noise(rd, spec.get("noise"), f"{key}.noise", defaults[1]),
        controller=_read_controller(rd, spec.get("controller"), f"{key}.controller", defaults[0]),
        trajectory=_read_trajectory(rd, spec.get("trajectory"), f"{key}.trajectory")
        if is_head else None,
        wheels=_read_wheels(rd, spec, key),
        can_nodes=_read_can_nodes(rd, spec, key, robot_id),
        zenoh_config=_read_file(rd, spec.get("zenoh_config"), f"{key}.zenoh_config"),
    )


def _read_file(rd: _Reader, value: Any, key: str) -> str | None:
    """A file named in the scenario, relative to the scenario's folder: an absolute path."""
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise rd.fail(key, f"must be a path, got {value!r}")
    return str((Path(rd.source).parent / value).resolve())


def _read_zenoh(rd: _Reader, value: Any) -> ZenohSpec:
    spec = rd.mapping(value, "zenoh")
    rd.known(spec, "zenoh", {"mode", "world_endpoint", "connect", "listen", "config_file",
                             "router_config", "world_config"})
    endpoint = spec.get("world_endpoint")
    if endpoint is not None and not (isinstance(endpoint, str)
                                     and re.match(r"^[a-z]+/.+:\d+$", endpoint)):
        raise rd.fail("zenoh.world_endpoint",
                      f"must look like tcp/127.0.0.1:7447, got {endpoint!r}")
    config_file = spec.get("config_file")
    if config_file is not None and not isinstance(config_file, str):
        raise rd.fail("zenoh.config_file", f"must be a path, got {config_file!r}")
    return ZenohSpec(
        mode=rd.choice(spec.get("mode", "auto"), "zenoh.mode", ZENOH_MODES),
        world_endpoint=endpoint,
        connect=rd.endpoints(spec.get("connect"), "zenoh.connect"),
        listen=rd.endpoints(spec.get("listen"), "zenoh.listen"),
        config_file=config_file,
        router_config=_read_file(rd, spec.get("router_config"), "zenoh.router_config"),
        world_config=_read_file(rd, spec.get("world_config"), "zenoh.world_config"),
    )


def _read_safety(rd: _Reader, value: Any) -> SafetySpec:
    spec = rd.mapping(value, "safety")
    rd.known(spec, "safety", {"max_reading_age", "max_leader_age"})
    default = SafetySpec()
    return SafetySpec(*(rd.number(spec.get(k, getattr(default, k)), f"safety.{k}", positive=True)
                        for k in ("max_reading_age", "max_leader_age")))


def _read_faults(rd: _Reader, value: Any, n_robots: int) -> FaultPlan:
    try:
        plan = FaultPlan.from_mapping(value or {}, rd.source)
    except ValueError as exc:
        # FaultPlan words its errors "<file>: faults.<key>: <rule>"; keep the key for callers.
        text = str(exc).removeprefix(f"{rd.source}: ")
        key, _, rule = text.partition(": ")
        raise rd.fail(key, rule or text) from exc
    for n, (robot, _) in enumerate(plan.sensors):
        if robot != "*" and robot > n_robots:
            raise rd.fail(f"faults.sensors[{n}].robot", f"no robot {robot} in this scenario")
    for n, fault in enumerate(plan.processes):
        if fault.robot_id is not None and fault.robot_id > n_robots:
            raise rd.fail(f"faults.processes[{n}].target", f"no {fault.target} in this scenario")
    for n, driver in enumerate(plan.drivers):
        if driver.robot > n_robots:
            raise rd.fail(f"faults.drivers[{n}].robot", f"no robot {driver.robot} in this scenario")
    return plan


def parse_config(raw: Any, source: str = "<config>", *,
                 allow_infeasible: bool | None = None) -> ScenarioConfig:
    """Validate a scenario mapping; `source` names it in every error."""
    rd = _Reader(source)
    top = rd.mapping(raw, "<top level>")
    rd.known(top, "", TOP_KEYS)
    robots_raw = top.get("robots")
    if not isinstance(robots_raw, list) or len(robots_raw) < 2:
        raise rd.fail("robots", "must list at least two robots (a head and a follower)")
    seed = top.get("seed", 0)
    if type(seed) is not int or seed < 0:
        raise rd.fail("seed", f"must be an integer >= 0, got {seed!r}")
    dt = rd.number(top.get("dt", 0.01), "dt", positive=True)
    duration = rd.number(top.get("duration", 30.0), "duration", positive=True)
    if duration < dt:
        raise rd.fail("duration", f"must be at least one tick (dt={dt}), got {duration}")
    defaults = (_read_controller(rd, top.get("controller"), "controller", ControllerSpec()),
                _read_noise(rd, top.get("noise"), "noise", NoiseSpec()))
    robots = tuple(_read_robot(rd, r, n, defaults) for n, r in enumerate(robots_raw))
    allow = top.get("allow_infeasible", False) if allow_infeasible is None else allow_infeasible
    if not isinstance(allow, bool):
        raise rd.fail("allow_infeasible", f"must be true or false, got {allow!r}")
    feasibility = tuple(
        (leader.id, follower.id,
         theorem1_feasibility(leader.a, follower.a, follower.b, follower.d))  # type: ignore[arg-type]
        for leader, follower in zip(robots, robots[1:])
    )
    if not allow:
        for n, (leader_id, follower_id, result) in enumerate(feasibility):
            if not result.feasible:
                raise rd.fail(
                    f"robots[{n + 1}]",
                    f"pair {leader_id}->{follower_id} fails Theorem 1 "
                    f"(a_i < min{{a_j, d_j b_j}}): {result.reason}, margin {result.margin:.6g}; "
                    "pass --allow-infeasible to run it anyway")
    name = top.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise rd.fail("name", f"must be a string, got {name!r}")
    return ScenarioConfig(
        source=source, name=name, seed=seed,
        clock=rd.choice(top.get("clock", "lockstep"), "clock", CLOCKS),
        dt=dt, duration=duration,
        tick_timeout=rd.number(top.get("tick_timeout", 5.0), "tick_timeout", positive=True),
        robots=robots, zenoh=_read_zenoh(rd, top.get("zenoh")),
        allow_infeasible=allow, feasibility=feasibility,
        safety=_read_safety(rd, top.get("safety")),
        faults=_read_faults(rd, top.get("faults"), len(robots)),
        can=_read_can(rd, top.get("can"), robots),
        raw=copy.deepcopy(dict(top)),
        world=_read_world(rd, top.get("world")),
    )


def _read_world(rd: _Reader, value: Any) -> WorldSpec:
    try:
        return read_world(value)
    except WorldSpecError as exc:
        raise rd.fail(exc.key, exc.rule) from exc


def load_config(path: str | Path, overrides: Mapping[str, Any] | None = None, *,
                allow_infeasible: bool | None = None) -> ScenarioConfig:
    """Read a YAML scenario, apply dotted-key overrides (``robots[1].d``), validate."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), "<file>", f"cannot read: {exc.strerror}") from exc
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), "<file>", f"not valid YAML: {exc}") from exc
    raw = copy.deepcopy(raw) if isinstance(raw, dict) else raw
    for key, value in (overrides or {}).items():
        if not isinstance(raw, dict):
            break
        set_dotted(raw, key, value, source=str(path))
    return parse_config(raw, str(path), allow_infeasible=allow_infeasible)


_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def set_dotted(mapping: dict[str, Any], dotted: str, value: Any, source: str = "<override>"
               ) -> None:
    """Set ``a.b[2].c`` in nested dicts and lists, creating mappings where absent."""
    steps: list[str | int] = []
    for part in dotted.split("."):
        match = _PART.fullmatch(part)
        if not match:
            raise ConfigError(source, dotted, "override keys look like robots[1].noise.l")
        steps.append(match.group(1))
        steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", match.group(2)))
    node: Any = mapping
    for here, nxt in zip(steps, steps[1:]):
        try:
            if isinstance(here, int):
                node = node[here]
            else:
                node = node.setdefault(here, [] if isinstance(nxt, int) else {})
        except (IndexError, TypeError, AttributeError) as exc:
            raise ConfigError(source, dotted, f"no such key in the config ({here!r})") from exc
    try:
        node[steps[-1]] = value
    except (IndexError, TypeError) as exc:
        raise ConfigError(source, dotted, "no such key in the config") from exc
