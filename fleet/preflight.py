"""The loading step the CLI calls: the scenario layer's parsing plus what only the layers
above know (the controller names, Theorem 1), and, before a run, the resource pre-flight."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fleet.scenario.config import ScenarioConfig, load_checked
from fleet.scenario.resources import preflight
from fleet.worlds import WORLDS as _WORLD_FACTORIES
from robots.control import CONTROLLERS, theorem1_feasibility

# The worlds `fleet world` can drive (fleet.worlds registers them).
WORLDS = tuple(_WORLD_FACTORIES)


def known_controllers() -> tuple[str, ...]:
    """The controller kinds a scenario may name."""
    return tuple(CONTROLLERS)


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None, *,
                  allow_infeasible: bool | None = None, resources: bool = False,
                  force_resources: bool = False) -> ScenarioConfig:
    """Load and check a scenario as `fleet run` does: ConfigError if a value is broken, a
    name is unknown, a pair fails Theorem 1 (unless allowed) or, with `resources`, the
    fleet is far beyond this machine (unless forced). An allowed infeasible pair and a
    tight machine are logged as warnings."""
    log = logging.getLogger("fleet")
    config = load_checked(path, overrides, allow_infeasible=allow_infeasible,
                          feasibility=theorem1_feasibility,
                          known_controllers=known_controllers(), known_worlds=WORLDS)
    for leader, follower, result in config.feasibility:
        if not result.feasible:
            log.warning("pair %d->%d fails Theorem 1 (%s): running anyway "
                        "(--allow-infeasible)", leader, follower, result.reason)
    if resources:
        preflight(config, force=force_resources, warn=log.warning)
    return config
