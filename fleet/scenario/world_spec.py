"""The scenario's `world:` key: which world integrates the robots, and its physics.

`world: {kind: kinematic}` (the default) is the paper's ideal unicycle (2); `world: {kind:
mujoco, ...}` is a rigid-body differential drive per robot (sim_world/mujoco_world.py), with
the physical parameters below. Kept apart from fleet/config.py so that the physics' knobs
are read and documented in one place.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

WORLD_KINDS = ("kinematic", "mujoco")


class WorldSpecError(ValueError):
    """A `world:` value that breaks a rule; `key` is the dotted key under the top level."""

    def __init__(self, key: str, rule: str) -> None:
        super().__init__(f"{key}: {rule}")
        self.key = key
        self.rule = rule


@dataclass(frozen=True)
class MujocoSpec:
    """Physical parameters of every robot in the MuJoCo world (SI units).

    Defaults describe a small indoor differential drive: a 5 kg chassis, 0.3 kg wheels,
    rubber on a hard floor, hub motors limited to 1.5 N m with an ODrive-like PI velocity
    loop (vel_gain in N m per rad/s; vel_integrator_gain in N m per rad, at ODrive's default
    ratio of 2 /s), stepped `substeps` times per control tick.
    """

    substeps: int = 10  # physics steps per tick: timestep = dt / substeps
    chassis_mass: float = 5.0  # kg
    chassis_size: tuple[float, float] = (0.5, 0.08)  # m: length, height (width = L - 0.06)
    com_offset: float = -0.02  # m along the heading from the axle: rests on the rear caster
    wheel_mass: float = 0.3  # kg each, a solid disc of the robot's radius r
    wheel_width: float = 0.04  # m
    friction: float = 1.0  # sliding friction of wheel on ground
    caster_friction: float = 0.0  # the casters' sliding friction (0: ideal ball casters)
    torque_limit: float = 1.5  # N m at each wheel
    vel_gain: float = 0.3  # N m per rad/s of wheel-speed error
    vel_integrator_gain: float = 0.6  # N m per rad of integrated error (0: a P loop)
    settle_time: float = 0.2  # s of physics before t = 0, to let the contacts settle


@dataclass(frozen=True)
class WorldSpec:
    kind: str = "kinematic"
    mujoco: MujocoSpec | None = None  # set when kind is mujoco

    def to_mapping(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind}
        if self.mujoco is not None:
            out.update({k: list(v) if isinstance(v, tuple) else v
                        for k, v in asdict(self.mujoco).items()})
        return out


def _number(value: Any, key: str, *, positive: bool = False, non_negative: bool = False
            ) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise WorldSpecError(key, f"must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise WorldSpecError(key, f"must be > 0, got {value!r}")
    if non_negative and value < 0:
        raise WorldSpecError(key, f"must be >= 0, got {value!r}")
    return float(value)


def read_world(value: Any) -> WorldSpec:
    """Validate the `world:` mapping (None: the kinematic world)."""
    if value is None:
        return WorldSpec()
    if isinstance(value, str):
        value = {"kind": value}
    if not isinstance(value, Mapping):
        raise WorldSpecError("world", f"must be a mapping such as {{kind: mujoco}}, got {value!r}")
    from importlib.metadata import entry_points  # here: ~4.6 MiB in each robot (issue 14)

    kind = value.get("kind", "kinematic")
    plugins = sorted(ep.name for ep in entry_points(group="column_fleet.worlds"))
    if kind in plugins and kind not in WORLD_KINDS:  # an installed world (fleet/worlds.py)
        if set(value) - {"kind"}:
            raise WorldSpecError(f"world.{sorted(set(value) - {'kind'})[0]}",
                                 f"world {kind!r} is a plugin: only world.kind is read")
        return WorldSpec(kind)
    if kind not in WORLD_KINDS:
        raise WorldSpecError("world.kind", f"must be one of {', '.join(WORLD_KINDS)} or an entry "
                                           f"point in column_fleet.worlds "
                                           f"({', '.join(plugins) or 'none installed'}), "
                                           f"got {kind!r}")
    defaults = MujocoSpec()
    allowed = {"kind"} | (set(asdict(defaults)) if kind == "mujoco" else set())
    unknown = sorted(set(value) - allowed)
    if unknown:
        rule = (f"unknown key; expected one of {', '.join(sorted(allowed))}" if kind == "mujoco"
                else "physics parameters need world.kind: mujoco")
        raise WorldSpecError(f"world.{unknown[0]}", rule)
    if kind == "kinematic":
        return WorldSpec()
    if importlib.util.find_spec("mujoco") is None:
        raise WorldSpecError("world.kind", "mujoco is not installed: pip install "
                                           "'column-fleet[mujoco]'")
    substeps = value.get("substeps", defaults.substeps)
    if type(substeps) is not int or not 1 <= substeps <= 1000:
        raise WorldSpecError("world.substeps", f"must be an integer 1..1000, got {substeps!r}")
    size = value.get("chassis_size", list(defaults.chassis_size))
    if not isinstance(size, (list, tuple)) or len(size) != 2:
        raise WorldSpecError("world.chassis_size", f"must be [length, height] in m, got {size!r}")
    positive = ("chassis_mass", "wheel_mass", "wheel_width", "torque_limit", "vel_gain")
    non_negative = ("friction", "caster_friction", "settle_time", "vel_integrator_gain")
    numbers = {k: _number(value.get(k, getattr(defaults, k)), f"world.{k}", positive=True)
               for k in positive}
    numbers |= {k: _number(value.get(k, getattr(defaults, k)), f"world.{k}", non_negative=True)
                for k in non_negative}
    if numbers["friction"] <= 0:
        raise WorldSpecError("world.friction", "must be > 0: the wheels drive by friction")
    spec = MujocoSpec(
        substeps=substeps,
        chassis_size=tuple(_number(s, f"world.chassis_size[{n}]", positive=True)  # type: ignore[arg-type]
                           for n, s in enumerate(size)),
        com_offset=_number(value.get("com_offset", defaults.com_offset), "world.com_offset"),
        **numbers)
    if abs(spec.com_offset) >= 0.4 * spec.chassis_size[0]:
        raise WorldSpecError("world.com_offset", f"must lie between the casters "
                                                 f"(|offset| < {0.4 * spec.chassis_size[0]:g} m), "
                                                 f"got {spec.com_offset!r}")
    return WorldSpec("mujoco", spec)
