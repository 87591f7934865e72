"""The elliptic input constraint (3) of the paper, v^2/a^2 + w^2/b^2 <= 1: its one definition.

It sits in the lowest layer because every layer needs it: the robots' controllers
(`robots.control`), the world's saturation (`sim_world.kinematics`), the world shell's
``ellipse`` column and the run folder's metrics (`fleet.runfolder.metrics`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    import numpy as np

# A float in, a float out; an array in (one value per robot), an array out.
Value = TypeVar("Value", float, "np.ndarray")


def ellipse_value(v: Value, w: Value, a: Value | float, b: Value | float) -> Value:
    """Left-hand side of the input constraint (3): v^2/a^2 + w^2/b^2 (<= 1 is admissible)."""
    return (v / a) ** 2 + (w / b) ** 2
