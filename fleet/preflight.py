"""The loading step the CLI calls: the scenario layer's parsing plus what only the layers
above know (the controller and trajectory registry, Theorem 1), and, before a run, the
resource pre-flight."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fleet.scenario.config import ConfigError, ScenarioConfig, load_checked
from fleet.scenario.resources import preflight
from robots.control import theorem1_feasibility
from robots.registry import PluginError


def check_plugins(config: ScenarioConfig) -> None:
    """Every controller, trajectory and world the scenario names resolves and builds (the
    scenario model does not know the registry); a failure is a ConfigError of the file."""
    from robots.registry import check_plugins as check

    try:
        check(config)
    except PluginError as exc:
        raise ConfigError(config.source, exc.key, exc.rule) from None


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None, *,
                  allow_infeasible: bool | None = None, resources: bool = False,
                  force_resources: bool = False) -> ScenarioConfig:
    """Load and check a scenario as `fleet run` does: ConfigError if a value is broken, a
    name is unknown to the registry, a pair fails Theorem 1 (unless allowed) or, with
    `resources`, the fleet is far beyond this machine (unless forced). An allowed infeasible
    pair and a tight machine are logged as warnings."""
    log = logging.getLogger("fleet")
    config = load_checked(path, overrides, allow_infeasible=allow_infeasible,
                          feasibility=theorem1_feasibility, check=check_plugins)
    for leader, follower, result in config.feasibility:
        if not result.feasible:
            log.warning("pair %d->%d fails Theorem 1 (%s): running anyway "
                        "(--allow-infeasible)", leader, follower, result.reason)
    if resources:
        preflight(config, force=force_resources, warn=log.warning)
    return config
