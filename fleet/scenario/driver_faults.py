"""Scheduled motor-driver faults (``faults.drivers`` of a scenario): pure data.

``{robot: 2, at: 10.0, error: DRV_FAULT, axis: left}``: from simulated time ``at`` on, the
robot's axis (``left``, ``right`` or ``both``, default ``both``) reports the ODrive 0.6 error
``error`` (a name of the DBC's Axis_Error value table) and drops to IDLE; the cause persists,
so Clear_Errors cannot clear it and a closed-loop request is refused. ``at: 0`` is a drive
that is broken from boot: its robot never gets it into closed loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

AXES = ("left", "right", "both")
KEYS = ("robot", "at", "error", "axis")


@dataclass(frozen=True)
class DriverFault:
    robot: int
    at: float
    error: str
    axis: str = "both"

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], where: str, path: str) -> DriverFault:
        def fail(key: str, rule: str, value: Any) -> ValueError:
            return ValueError(f"{where}: {path}.{key}: {rule}, got {value!r}")

        unknown = sorted(set(raw) - set(KEYS))
        if unknown:
            raise ValueError(f"{where}: {path}: unknown key {unknown[0]!r} "
                             f"(known: {', '.join(KEYS)})")
        robot: Any = raw.get("robot")
        at: Any = raw.get("at")
        error: Any = raw.get("error")
        axis: Any = raw.get("axis", "both")
        if type(robot) is not int or robot < 1:
            raise fail("robot", "must be a robot id >= 1", robot)
        if type(at) not in (int, float) or not math.isfinite(at) or at < 0:
            raise fail("at", "must be a time >= 0 (s)", at)
        if not isinstance(error, str):
            raise fail("error", "must be an ODrive error name such as DRV_FAULT", error)
        from fleet.wire.dbc import error_bit  # cantools only when a scenario has driver faults

        try:
            error_bit(error)
        except ValueError as exc:
            raise ValueError(f"{where}: {path}.error: {exc}") from None
        if axis not in AXES:
            raise fail("axis", f"must be one of {', '.join(AXES)}", axis)
        return cls(robot, float(at), error, axis)

    def bits_for(self, nodes: tuple[int, int]) -> dict[int, tuple[float, int]]:
        """node id -> (at, error bit) for the axes this fault strikes."""
        from fleet.wire.dbc import error_bit

        chosen = {"left": nodes[:1], "right": nodes[1:], "both": nodes}[self.axis]
        return {node: (self.at, error_bit(self.error)) for node in chosen}
