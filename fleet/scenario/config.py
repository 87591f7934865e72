"""The scenario API in one import (the names callers used before the split into model,
expressions, loading and runtime types)."""

from __future__ import annotations

from fleet.scenario.constraints import wheel_constraint
from fleet.scenario.errors import ConfigError
from fleet.scenario.expr import ExpressionError, parse_number
from fleet.scenario.load import (
    load_checked,
    load_config,
    parse_config,
    parse_set,
    read_document,
    set_dotted,
    theorem1,
)
from fleet.scenario.network import endpoint_problem
from fleet.scenario.runtime import (
    AUTO_ROUTER_ABOVE,
    CLOCKS,
    ZENOH_MODES,
    CanSpec,
    ControllerSpec,
    Feasibility,
    NoiseSpec,
    RobotSpec,
    SafetySpec,
    ScenarioConfig,
    WheelSpec,
    ZenohSpec,
)
from fleet.scenario.world_spec import WorldSpec

__all__ = [
    "AUTO_ROUTER_ABOVE", "CLOCKS", "ZENOH_MODES", "CanSpec", "ConfigError", "ControllerSpec",
    "ExpressionError", "Feasibility", "NoiseSpec", "RobotSpec", "SafetySpec", "ScenarioConfig",
    "WheelSpec", "WorldSpec", "ZenohSpec", "endpoint_problem", "load_checked", "load_config",
    "parse_config", "parse_number", "parse_set", "read_document", "set_dotted", "theorem1",
    "wheel_constraint",
]
