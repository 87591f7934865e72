"""Controllers, head trajectories and worlds by name: the built-ins, the installed plugins
(entry points) and ``module:function`` entries (docs/controllers.md).

A scenario names a controller by its `kind`:

- a built-in: ``paper`` (24)-(25), ``sign`` (16)-(17), ``linear`` (11)-(12), ``l-psi``
  (Das et al.), ``paper-predictive`` (`robots.predictive`);
- an installed package's entry point in the group ``column_fleet.controllers``
  (``pip install my-controller`` makes ``controller: my-controller`` selectable);
- ``kind: python`` with ``entry: "my_pkg.my_mod:make_controller"``, imported from the Python
  path without installing anything.

Head trajectories (group ``column_fleet.trajectories``: a factory of the trajectory's mapping
returning ``t -> (v, w)``) are found the same way; worlds (group ``column_fleet.worlds``: a
factory of the ScenarioConfig returning a `fleet.world.backend.WorldBackend`) are built by the
tool layer, `fleet/worlds.py`, and `known_names("world")` lists them.

The scenario model does not check names against a fixed list; `check_plugins`, called where
the CLI loads a scenario, does, raising `PluginError` with the rule and the value.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from robots.api import ControllerFactory, FollowerSpec, GuardedLaw
from robots.control import BUILTIN_FACTORIES
from robots.predictive import create_predictive_controller
from robots.trajectory import TRAJECTORY_KINDS, Trajectory, create_trajectory

if TYPE_CHECKING:
    from importlib.metadata import EntryPoint

GROUPS = {"controller": "column_fleet.controllers", "trajectory": "column_fleet.trajectories",
          "world": "column_fleet.worlds"}
PYTHON = "python"  # the kind of a `module:function` entry

BUILTIN_CONTROLLERS: dict[str, ControllerFactory] = {
    **BUILTIN_FACTORIES, "paper-predictive": create_predictive_controller}


class PluginError(ValueError):
    """A plugin that cannot be found or loaded: `key` is where in the scenario, `rule` what
    is wrong (with the offending value and the names that do exist)."""

    def __init__(self, key: str, rule: str) -> None:
        super().__init__(f"{key}: {rule}")
        self.key = key
        self.rule = rule


def _entry_points(what: str) -> dict[str, EntryPoint]:
    # Imported here: importlib.metadata costs every robot process ~4.6 MiB (issue 14), and a
    # robot of built-in names never looks a plugin up.
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=GROUPS[what])}


def _builtins(what: str) -> tuple[str, ...]:
    if what == "controller":
        return tuple(BUILTIN_CONTROLLERS)
    if what == "trajectory":
        return TRAJECTORY_KINDS
    return ("kinematic", "mujoco")  # fleet/worlds.py builds them


def known_names(what: str = "controller") -> dict[str, str]:
    """Every selectable name of `what` (controller, trajectory, world) -> where it is from:
    'built-in' or the entry point's ``module:attr`` (and distribution)."""
    out = dict.fromkeys(_builtins(what), "built-in")
    for name, ep in _entry_points(what).items():
        dist = getattr(ep, "dist", None)
        out.setdefault(name, f"{ep.value}" + (f" ({dist.name})" if dist is not None else ""))
    return out


def _listing(what: str) -> str:
    names = known_names(what)
    plugins = [n for n, src in names.items() if src != "built-in"]
    return (f"must be one of {', '.join(n for n in names if names[n] == 'built-in')} "
            f"(built-in), an entry point in {GROUPS[what]} "
            f"({', '.join(plugins) if plugins else 'none installed'}), or kind: {PYTHON} with "
            "entry: 'module:function'")


def load_entry(entry: Any, key: str) -> Callable[..., Any]:
    """Import ``module:function`` (a dotted attribute path after the colon)."""
    if not isinstance(entry, str) or entry.count(":") != 1:
        raise PluginError(key, f"expected 'module:function', got {entry!r}")
    module_name, _, attr = entry.partition(":")
    if not module_name or not attr:
        raise PluginError(key, f"expected 'module:function', got {entry!r}")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise PluginError(key, f"cannot import {module_name!r} of {entry!r}: {exc}") from exc
    except Exception as exc:  # a plugin module may fail any way on import
        raise PluginError(key, f"importing {module_name!r} of {entry!r} raised "
                               f"{type(exc).__name__}: {exc}") from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PluginError(key, f"{module_name!r} has no {attr!r} (in {entry!r})")
        obj = getattr(obj, part)
    if not callable(obj):
        raise PluginError(key, f"{entry!r} is not callable: {type(obj).__name__}")
    return obj


def _resolve(what: str, kind: Any, entry: Any, key: str,
             builtins: Mapping[str, Callable[..., Any]] | None) -> Callable[..., Any] | None:
    """The factory of `kind`; None for a built-in without a factory table (trajectories)."""
    if not isinstance(kind, str) or not kind:
        raise PluginError(f"{key}.kind", f"must be a name, got {kind!r}")
    if kind == PYTHON:
        if entry is None:
            raise PluginError(f"{key}.entry", f"missing: kind {PYTHON} needs "
                                              "entry: 'module:function'")
        return load_entry(entry, f"{key}.entry")
    if entry is not None:
        raise PluginError(f"{key}.entry", f"only kind {PYTHON} takes an entry, "
                                          f"not kind {kind!r}")
    if builtins is not None and kind in builtins:
        return builtins[kind]
    if kind in _builtins(what):
        return None
    eps = _entry_points(what)
    if kind not in eps:
        raise PluginError(f"{key}.kind", f"unknown {what} {kind!r}: {_listing(what)}")
    try:
        factory = eps[kind].load()
    except Exception as exc:  # the plugin's own import
        raise PluginError(f"{key}.kind", f"entry point {kind!r} ({eps[kind].value}) failed "
                                         f"to load: {type(exc).__name__}: {exc}") from exc
    if not callable(factory):
        raise PluginError(f"{key}.kind", f"entry point {kind!r} ({eps[kind].value}) is not "
                                         f"callable")
    return factory


# --- controllers -------------------------------------------------------------------------


def controller_label(spec: Any) -> str:
    """How a ControllerSpec is named in logs and tables: its kind, or its entry."""
    return str(spec.entry) if spec.kind == PYTHON else str(spec.kind)


def resolve_controller(spec: Any, key: str = "controller") -> ControllerFactory:
    """The factory of a ControllerSpec (kind, entry, params)."""
    factory = _resolve("controller", spec.kind, spec.entry, key, BUILTIN_CONTROLLERS)
    assert factory is not None
    return factory


def make_law(spec: Any, follower: FollowerSpec, key: str = "controller") -> GuardedLaw:
    """Resolve, build and guard the controller of one follower. A factory that raises or
    returns something that is not a law is a PluginError (the robot cannot start)."""
    factory = resolve_controller(spec, key)
    name = controller_label(spec)
    try:
        law = factory(follower)
    except Exception as exc:
        raise PluginError(f"{key}.params", f"controller {name!r}: the factory raised "
                                           f"{type(exc).__name__}: {exc}") from exc
    try:
        return GuardedLaw(name, law)
    except ValueError as exc:
        raise PluginError(key, str(exc)) from exc


def follower_spec(robot: Any) -> FollowerSpec:
    """The FollowerSpec of a scenario's RobotSpec."""
    return FollowerSpec(robot.id, robot.a, robot.b, robot.d, dict(robot.controller.params))


# --- trajectories -------------------------------------------------------------


def make_trajectory(spec: Mapping[str, Any] | None, key: str = "trajectory") -> Trajectory:
    """The head's trajectory: a built-in kind, an entry point, or kind python + entry; a
    plugin's factory gets the whole mapping (its own keys beside kind and entry)."""
    spec = dict(spec or {"kind": "paper"})
    kind = spec.get("kind", "paper")
    factory = _resolve("trajectory", kind, spec.get("entry"), key, None)
    if factory is None:
        return create_trajectory(spec)
    try:
        trajectory = factory(spec)
    except Exception as exc:
        raise PluginError(key, f"trajectory {kind!r}: the factory raised "
                               f"{type(exc).__name__}: {exc}") from exc
    if not callable(trajectory):
        raise PluginError(key, f"trajectory {kind!r}: the factory must return t -> (v, w)")
    return trajectory


# --- the loading step --------------------------------------------------------------------


def check_plugins(config: Any) -> None:
    """Resolve every controller and the head's trajectory of a loaded scenario, and build
    each follower's law: a PluginError names the first that fails (the world is checked
    by the model, fleet/scenario/world_spec.py)."""
    for n, robot in enumerate(config.robots):
        if robot.d is None:
            make_trajectory(robot.trajectory, f"robots[{n}].trajectory")
        else:
            make_law(robot.controller, follower_spec(robot), f"robots[{n}].controller")
