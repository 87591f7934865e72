"""The input constraint (3) and its wheel form (1): the one definition of each.

Pure arithmetic that works on floats and on numpy arrays alike, so that the controller, the
world shell, the simulator and the run-folder metrics all read the same formula.
"""

from __future__ import annotations

import math
from typing import TypeVar

T = TypeVar("T")


def ellipse_value(v: T, w: T, a: T, b: T) -> T:
    """Left-hand side of the input constraint (3): v^2/a^2 + w^2/b^2 (<= 1 is admissible)."""
    return (v / a) ** 2 + (w / b) ** 2  # type: ignore[operator,no-any-return]


def wheel_constraint(wheel_speed_limit: float, track: float) -> tuple[float, float]:
    """Eq. (1): the inscribed ellipse of a differential drive, a = V/sqrt(2), b = sqrt(2) V / L."""
    if not (wheel_speed_limit > 0.0 and track > 0.0):
        raise ValueError(
            f"wheel constraint: V and L must be > 0, got V={wheel_speed_limit!r}, L={track!r}"
        )
    return wheel_speed_limit / math.sqrt(2.0), math.sqrt(2.0) * wheel_speed_limit / track
