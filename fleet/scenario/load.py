"""Loading a scenario: the file (text, YAML), ``--set`` overrides, expressions, the model
(`fleet.scenario.model`), the rules across fields, paths and endpoints; then the checks
that need knowledge from the layers above, injected by the caller (`load_checked`).

Every failure is one `ConfigError` line: ``<file>: <key>: <rule>, got <value>``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import msgspec
import yaml

from fleet.scenario import model, typed
from fleet.scenario.constraints import wheel_constraint
from fleet.scenario.errors import ConfigError, got
from fleet.scenario.expr import parse_number, shorten
from fleet.scenario.faultspec import FaultPlan, FaultsFile
from fleet.scenario.network import path_in_scenario, zenoh_spec
from fleet.scenario.runtime import (
    CanSpec,
    ControllerSpec,
    Feasibility,
    NoiseSpec,
    RobotSpec,
    SafetySpec,
    ScenarioConfig,
    WheelSpec,
)
from fleet.scenario.world_spec import WorldSpec, WorldSpecError, read_world

MAX_FILE_BYTES = 4 * 2**20  # a scenario is a page of YAML; far more is a wrong file
FeasibilityFn = Callable[[float, float, float, float], Feasibility]
_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


# --- the file ----------------------------------------------------------------------------


def _yaml_problem(exc: yaml.YAMLError) -> str:
    if isinstance(exc, yaml.MarkedYAMLError) and exc.problem_mark is not None:
        mark = exc.problem_mark
        return (f"{exc.problem or exc.context} (line {mark.line + 1}, "
                f"column {mark.column + 1})")
    return str(exc)


def read_document(path: str | Path) -> Any:
    """The YAML document in `path`; ConfigError (key ``<file>``) if it cannot be read as
    one: missing, a folder, too large, binary, not UTF-8, not YAML."""
    path = Path(path)
    source = str(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(source, "<file>", f"too large for a scenario: {size} bytes, "
                                                f"at most {MAX_FILE_BYTES}")
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(source, "<file>", f"cannot read: {exc.strerror}") from None
    nul = data.find(b"\x00")
    if nul >= 0:
        raise ConfigError(source, "<file>", f"not a text file (a NUL byte at offset {nul})")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(source, "<file>", f"not a text file (byte 0x{data[exc.start]:02x} "
                                            f"at offset {exc.start} is not UTF-8)") from None
    try:
        return yaml.load(text, Loader=_LOADER)  # noqa: S506 - a safe loader
    except yaml.YAMLError as exc:
        raise ConfigError(source, "<file>", f"not valid YAML: {_yaml_problem(exc)}") from None
    except RecursionError:
        raise ConfigError(source, "<file>", "not valid YAML: nested too deeply") from None


def parse_set(items: Iterable[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs; the value is read as YAML (numbers, lists, strings)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            shown = item if len(item) <= 60 else f"{item[:60]}..."
            raise ConfigError("--set", shown, "expected KEY=VALUE, e.g. robots[1].d=1.5")
        try:
            out[key] = yaml.load(value, Loader=_LOADER)  # noqa: S506 - a safe loader
        except (yaml.YAMLError, RecursionError) as exc:
            problem = _yaml_problem(exc) if isinstance(exc, yaml.YAMLError) else "too deep"
            raise ConfigError("--set", key, f"the value {shorten(value)} is not valid YAML: "
                                            f"{problem}") from None
    return out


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
        except (IndexError, TypeError, AttributeError, KeyError):
            raise ConfigError(source, dotted, f"no such key in the config ({here!r})") from None
    try:
        node[steps[-1]] = value
    except (IndexError, TypeError, KeyError):
        raise ConfigError(source, dotted, "no such key in the config") from None


# --- model -> runtime --------------------------------------------------------------------


def _world(value: str | dict[str, Any] | None, source: str) -> WorldSpec:
    try:
        return read_world(value)
    except WorldSpecError as exc:
        raise ConfigError(source, exc.key, exc.rule) from None


def _controller(value: str | model.Controller | None, default: ControllerSpec, key: str,
                source: str) -> ControllerSpec:
    if value is None:
        return default
    if isinstance(value, str):  # a name, or the shorthand of kind python: 'module:function'
        value = model.Controller(kind="python", entry=value) if ":" in value \
            else model.Controller(kind=value)
    params = {**default.params, **value.params}
    for legacy in ("k1", "k2"):  # the gains of linear and l-psi, before params existed
        if getattr(value, legacy) is not None:
            params[legacy] = getattr(value, legacy)
    for gain in ("k1", "k2"):
        if gain in params:
            try:
                number = parse_number(params[gain])
            except ValueError as exc:
                raise ConfigError(source, f"{key}.params.{gain}", str(exc)) from None
            if not number > 0:
                raise ConfigError(source, f"{key}.params.{gain}",
                                  f"must be > 0, {got(params[gain])}")
            params[gain] = number
    kind = value.kind if value.kind is not None else default.kind
    entry = value.entry if value.entry is not None else (
        default.entry if kind == default.kind else None)
    if kind == "python" and entry is None:
        raise ConfigError(source, f"{key}.entry", "required key missing: kind python loads "
                                                  "a module:function")
    return ControllerSpec(kind, entry, params)


def _noise(value: model.Noise | None, default: NoiseSpec) -> NoiseSpec:
    if value is None:
        return default
    return NoiseSpec(*(getattr(default, q) if getattr(value, q) is None else getattr(value, q)
                       for q in ("l", "psi", "beta")))


def _constraint(r: model.Robot, key: str, source: str) -> tuple[float, float]:
    if r.a is not None or r.b is not None:
        if r.a is None or r.b is None:
            raise ConfigError(source, f"{key}.{'b' if r.a is not None else 'a'}",
                              "missing: give both a and b, or wheels {V, L}")
        return r.a, r.b
    if r.wheels is not None:
        return wheel_constraint(r.wheels.V, r.wheels.L)
    raise ConfigError(source, f"{key}.a",
                      "missing: every robot needs its constraint (a, b) or wheels {V, L}")


def _can_nodes(r: model.Robot, key: str, source: str) -> tuple[int, int]:
    left, right = 2 * (r.id - 1), 2 * (r.id - 1) + 1
    if r.can is not None:
        left = left if r.can.left is None else r.can.left
        right = right if r.can.right is None else r.can.right
    if left == right:
        raise ConfigError(source, f"{key}.can.right", f"must differ from the left axis "
                                                      f"(both {left})")
    return left, right


def _robot(r: model.Robot, n: int, defaults: tuple[ControllerSpec, NoiseSpec],
           source: str) -> RobotSpec:
    key = f"robots[{n}]"
    if r.id != n + 1:
        raise ConfigError(source, f"{key}.id", f"robots are numbered 1..N from the head in "
                                               f"order: expected {n + 1}, got {r.id!r} (is "
                                               f"robot {n + 1} missing?)")
    a, b = _constraint(r, key, source)
    head = n == 0
    if head:
        for follower_only in ("d", "noise", "controller"):
            if getattr(r, follower_only) is not None:
                raise ConfigError(source, f"{key}.{follower_only}",
                                  "the head (robot 1) follows no one")
    else:
        if r.d is None:
            raise ConfigError(source, f"{key}.d", "missing: the desired separation from "
                                                  f"robot {r.id - 1}, in m")
        if r.trajectory is not None:
            raise ConfigError(source, f"{key}.trajectory",
                              "only the head (robot 1) drives a trajectory")
    trajectory = msgspec.to_builtins(r.trajectory or model.PaperTrajectory()) if head else None
    return RobotSpec(
        id=r.id, pose=r.pose, a=a, b=b, d=r.d,
        noise=_noise(r.noise, defaults[1]),
        controller=_controller(r.controller, defaults[0], f"{key}.controller", source),
        trajectory=trajectory,
        wheels=None if r.wheels is None else WheelSpec(r.wheels.V, r.wheels.L, r.wheels.r),
        can_nodes=_can_nodes(r, key, source),
        zenoh_config=path_in_scenario(r.zenoh_config, f"{key}.zenoh_config", source))


def _can(c: model.Can, robots: tuple[RobotSpec, ...], source: str) -> CanSpec:
    if c.enabled:
        for n, robot in enumerate(robots):
            if robot.wheels is None:
                raise ConfigError(source, f"robots[{n}].wheels",
                                  "missing: CAN needs every robot's wheels {V, L, r}")
        for n, robot in enumerate(robots):
            if max(robot.can_nodes) > 63:
                raise ConfigError(source, f"robots[{n}].can",
                                  f"the default ODrive node ids {robot.can_nodes} pass 63: "
                                  "give left and right ids in 0..63")
        nodes = [node for robot in robots for node in robot.can_nodes]
        if len(set(nodes)) != len(nodes):
            raise ConfigError(source, "can", f"two axes share an ODrive node id: {nodes}")
    return CanSpec(c.enabled, c.watchdog_timeout, c.lag_tau, c.quantum, c.heartbeat_period,
                   c.log, c.arm_timeout)


def _faults(f: FaultsFile, n_robots: int, source: str) -> FaultPlan:
    plan = FaultPlan.from_file(f)
    for n, (robot, _) in enumerate(plan.sensors):
        if robot != "*" and isinstance(robot, int) and robot > n_robots:
            raise ConfigError(source, f"faults.sensors[{n}].robot",
                              f"no robot {robot} in this scenario (robots 1..{n_robots})")
    for n, fault in enumerate(plan.processes):
        if fault.robot_id is not None and fault.robot_id > n_robots:
            raise ConfigError(source, f"faults.processes[{n}].target",
                              f"no {fault.target} in this scenario (robots 1..{n_robots})")
    for n, driver in enumerate(plan.drivers):
        if driver.robot > n_robots:
            raise ConfigError(source, f"faults.drivers[{n}].robot",
                              f"no robot {driver.robot} in this scenario (robots 1..{n_robots})")
    return plan


def _plugin_trajectory(value: dict[str, Any], key: str, source: str) -> dict[str, Any]:
    """A trajectory kind of a plugin: ``python`` (with entry) or an entry point of
    column_fleet.trajectories. Its keys are its own; the registry builds it in the loading
    step."""
    from importlib.metadata import entry_points  # only for a kind not built in (issue 14)

    kind = value.get("kind")
    plugins = sorted(ep.name for ep in entry_points(group="column_fleet.trajectories"))
    if kind == "python" or kind in plugins:
        return copy.deepcopy(value)
    raise ConfigError(source, f"{key}.kind",
                      f"must be one of {', '.join(model.TRAJECTORY_KINDS)}, an entry point in "
                      f"column_fleet.trajectories ({', '.join(plugins) or 'none installed'}) "
                      f"or python with entry: 'module:function', {got(kind)}")


def _split_trajectories(raw: dict[str, Any], source: str
                        ) -> tuple[dict[str, Any], dict[int, dict[str, Any]]]:
    """A trajectory mapping without `kind` is the paper's (the tag msgspec needs); one of a
    plugin's kind is taken out of the model and kept as written."""
    robots = raw.get("robots")
    if not isinstance(robots, list):
        return raw, {}
    fixed, plugins = [], {}
    for n, robot in enumerate(robots):
        trajectory = robot.get("trajectory") if isinstance(robot, dict) else None
        if isinstance(trajectory, dict):
            if "kind" not in trajectory:
                robot = {**robot, "trajectory": {"kind": "paper", **trajectory}}
            elif trajectory["kind"] not in model.TRAJECTORY_KINDS:
                plugins[n] = _plugin_trajectory(trajectory, f"robots[{n}].trajectory", source)
                robot = {k: v for k, v in robot.items() if k != "trajectory"}
        fixed.append(robot)
    return {**raw, "robots": fixed}, plugins


def parse_config(raw: Any, source: str = "<config>", *,
                 allow_infeasible: bool | None = None) -> ScenarioConfig:
    """Validate a scenario mapping; `source` names it in every error (and its folder is
    where relative paths start)."""
    if not isinstance(raw, dict):
        raise ConfigError(source, "<top level>", f"must be a mapping of scenario keys, "
                                                 f"{got(raw)}")
    model_raw, plugin_trajectories = _split_trajectories(raw, source)
    scenario = typed.convert(model_raw, model.Scenario, source)
    if plugin_trajectories and set(plugin_trajectories) != {0}:
        n = min(set(plugin_trajectories) - {0})
        raise ConfigError(source, f"robots[{n}].trajectory",
                          "only the head (robot 1) drives a trajectory")
    defaults = (_controller(scenario.controller, ControllerSpec(), "controller", source),
                _noise(scenario.noise, NoiseSpec()))
    robots = tuple(_robot(r, n, defaults, source) for n, r in enumerate(scenario.robots))
    if 0 in plugin_trajectories:
        robots = (dataclasses.replace(robots[0], trajectory=plugin_trajectories[0]), *robots[1:])
    if scenario.duration < scenario.dt:
        raise ConfigError(source, "duration", f"must be at least one tick "
                                              f"(dt={scenario.dt}), got {scenario.duration}")
    return ScenarioConfig(
        source=source, name=scenario.name or Path(source).stem, seed=scenario.seed,
        clock=scenario.clock, dt=scenario.dt, duration=scenario.duration,
        tick_timeout=scenario.tick_timeout, robots=robots,
        zenoh=zenoh_spec(scenario.zenoh, source),
        allow_infeasible=scenario.allow_infeasible if allow_infeasible is None
        else allow_infeasible,
        safety=SafetySpec(scenario.safety.max_reading_age, scenario.safety.max_leader_age),
        faults=_faults(scenario.faults, len(robots), source),
        can=_can(scenario.can, robots, source),
        raw=copy.deepcopy(raw),
        world=_world(scenario.world, source),
    )


def load_config(path: str | Path, overrides: Mapping[str, Any] | None = None, *,
                allow_infeasible: bool | None = None) -> ScenarioConfig:
    """Read a YAML scenario, apply dotted-key overrides (``robots[1].d``), validate. Plain
    parsing: `load_checked` adds the checks the CLI makes before a run."""
    raw = read_document(path)
    if isinstance(raw, dict) and overrides:
        raw = copy.deepcopy(raw)
        for key, value in overrides.items():
            set_dotted(raw, key, copy.deepcopy(value), source=str(path))
    return parse_config(raw, str(path), allow_infeasible=allow_infeasible)


# --- the checks that need the layers above -----------------------------------------------


def theorem1(config: ScenarioConfig, feasibility: FeasibilityFn) -> ScenarioConfig:
    """`config` with Theorem 1 per pair; refused (ConfigError) at the first infeasible pair
    unless `config.allow_infeasible`."""
    results = tuple(
        (leader.id, follower.id,
         feasibility(leader.a, follower.a, follower.b, follower.d or math.nan))
        for leader, follower in zip(config.robots, config.robots[1:]))
    if not config.allow_infeasible:
        for n, (leader_id, follower_id, result) in enumerate(results):
            if not result.feasible:
                raise ConfigError(
                    config.source, f"robots[{n + 1}]",
                    f"pair {leader_id}->{follower_id} fails Theorem 1 "
                    f"(a_i < min{{a_j, d_j b_j}}): {result.reason}, margin "
                    f"{result.margin:.6g}; pass --allow-infeasible to run it anyway")
    return dataclasses.replace(config, feasibility=results)


def load_checked(path: str | Path, overrides: Mapping[str, Any] | None = None, *,
                 allow_infeasible: bool | None = None,
                 feasibility: FeasibilityFn | None = None,
                 check: Callable[[ScenarioConfig], None] | None = None) -> ScenarioConfig:
    """`load_config`, then `check` (the layers above: the controller and trajectory
    registry, which raises ConfigError), then Theorem 1 with the `feasibility` function
    given (robots.control.theorem1_feasibility)."""
    config = load_config(path, overrides, allow_infeasible=allow_infeasible)
    if check is not None:
        check(config)
    return config if feasibility is None else theorem1(config, feasibility)
