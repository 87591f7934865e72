"""Which world a scenario runs on: the tool layer picks the backend, the shell drives it.

The world shell (`fleet.world`) imports no world; this module maps a scenario's world kind to
a backend factory. Another world registers here (or, for an installed package, through the
`column_fleet.worlds` entry-point group).
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points

from fleet.scenario.config import ScenarioConfig
from fleet.world.backend import WorldBackend

WorldFactory = Callable[[ScenarioConfig], WorldBackend]


def _kinematic(config: ScenarioConfig) -> WorldBackend:
    from sim_world.backend import SimWorld

    return SimWorld(config)


def _mujoco(config: ScenarioConfig) -> WorldBackend:
    # Imported only here: the kinematic world runs without MuJoCo installed.
    from sim_world.mujoco_world import MujocoWorld

    return MujocoWorld(config)


WORLDS: dict[str, WorldFactory] = {"kinematic": _kinematic, "mujoco": _mujoco}


def world_kind(config: ScenarioConfig) -> str:
    world = getattr(config, "world", None)
    return str(getattr(world, "kind", "kinematic")) if world is not None else "kinematic"


def create_backend(config: ScenarioConfig) -> WorldBackend:
    """The backend of the scenario's world kind (the simulator unless it names another)."""
    kind = world_kind(config)
    factory = WORLDS.get(kind) or _installed(kind)
    if factory is None:
        raise ValueError(f"world.kind: unknown world {kind!r}; known: "
                         f"{', '.join(sorted(WORLDS))} and the entry points in "
                         "column_fleet.worlds")
    return factory(config)


def _installed(kind: str) -> WorldFactory | None:
    """An installed package's world (entry-point group column_fleet.worlds)."""
    for ep in entry_points(group="column_fleet.worlds"):
        if ep.name == kind:
            factory: WorldFactory = ep.load()
            return factory
    return None
