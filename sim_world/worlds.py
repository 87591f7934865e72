"""The one place that turns a scenario's `world.kind` into a world backend."""

from __future__ import annotations

from fleet.config import ScenarioConfig
from fleet.world_api import WorldBackend


def create_world(config: ScenarioConfig) -> WorldBackend:
    """The simulated world the scenario asks for: kinematic (default) or mujoco."""
    if config.world.kind == "mujoco":
        # Imported only here: the kinematic world runs without MuJoCo installed.
        from sim_world.mujoco_world import MujocoWorld

        return MujocoWorld(config)
    from sim_world.backend import SimWorld

    return SimWorld(config)
