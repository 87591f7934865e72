"""The world's ground truth of one tick as a `TruthMsg` (``<prefix>/world/truth``).

The poses live only in the world; observers (the MCAP recorder, the live Foxglove viewer)
read them from this one message per tick instead of the run folder, so a run can be drawn
while it goes and from another host. Nothing in the control loop subscribes to it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from fleet.runfolder.writer import TickRows
from fleet.scenario.config import ScenarioConfig
from fleet.wire.truth_msg import TruthError, TruthMsg, TruthRobot


def truth_message(config: ScenarioConfig, tick: int, t: float, rows: TickRows,
                  sent: Mapping[int, tuple[float, float]], events: Sequence[str] = ()
                  ) -> TruthMsg:
    """The poses at t, the applied commands, the pairs' ground-truth (x_ij, y_ij) (the rows
    the run folder is written from), and the sent commands by robot."""
    robots = tuple(
        TruthRobot(spec.id, x, y, theta, v_n, w_n, sent.get(spec.id), float(spec.a),
                   float(spec.b), float(spec.d or 0.0))
        for spec, (x, y, theta), v_n, w_n in zip(config.robots, rows.poses, rows.v, rows.w))
    pairs = tuple(TruthError(spec.id - 1, spec.id, x_n, y_n) for spec, x_n, y_n in zip(
        config.robots[1:], rows.x_err, rows.y_err))
    return TruthMsg(tick, round(t, 9), robots, pairs, tuple(events))
