"""The world's ground truth of one tick as a `TruthMsg` (``<prefix>/world/truth``).

The poses live only in the world; observers (the MCAP recorder, the live Foxglove viewer)
read them from this one message per tick instead of the run folder, so a run can be drawn
while it goes and from another host. Nothing in the control loop subscribes to it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from fleet.scenario.config import ScenarioConfig
from fleet.wire.truth_msg import TruthError, TruthMsg, TruthRobot


def truth_message(config: ScenarioConfig, tick: int, t: float, poses: np.ndarray,
                  applied: Mapping[int, tuple[float, float]],
                  sent: Mapping[int, tuple[float, float]],
                  errors: tuple[np.ndarray, np.ndarray], events: Sequence[str] = ()
                  ) -> TruthMsg:
    """Poses (N, 3) at t in column order, the applied and the sent commands, the pairs'
    ground-truth (x_ij, y_ij) in column order (as `WorldBackend.formation_errors`)."""
    robots = []
    for n, spec in enumerate(config.robots):
        x, y, theta = (float(q) for q in poses[n])
        v, w = applied[spec.id]
        robots.append(TruthRobot(spec.id, x, y, theta, float(v), float(w),
                                 sent.get(spec.id), float(spec.a), float(spec.b),
                                 float(spec.d or 0.0)))
    x_err, y_err = errors
    pairs = tuple(TruthError(spec.id - 1, spec.id, float(x_err[n]), float(y_err[n]))
                  for n, spec in enumerate(config.robots[1:]))
    return TruthMsg(tick, round(t, 9), tuple(robots), pairs, tuple(events))
