"""The realtime clock: ticks at the wall-clock period dt. The answers to tick k that are in
by the next tick boundary apply over it; a late or missing one is counted, and the wheels
keep the last command they hold (`fleet.world.tick.HeldCommands`)."""

from __future__ import annotations

import time
from collections.abc import Callable

from fleet.world.lockstep import WorldNode
from fleet.world.sensing import SensorSide


class RealtimeClock:
    """`run()` in the main thread drives the ticks from the node's first to its last."""

    def __init__(self, node: WorldNode, sensors: SensorSide) -> None:
        self.node, self.sensors = node, sensors
        # Tick k - 1's rows, written once tick k's readings are out, while the robots
        # compute, as the lockstep clock does: the readings wait for the step only (issue
        # 14; at 50 and 100 robots the gain was within the noise, docs/performance.md).
        self.record: Callable[[], None] | None = None

    def run(self) -> None:
        node, dt = self.node, self.node.config.dt
        start = time.monotonic() - node.first_tick * dt
        robots = node.backend.robot_ids
        try:
            for k in range(node.first_tick, node.config.n_ticks):
                t = k * dt
                node.answers.open(k)
                if not node.faults.quiet_at(t):
                    self._write_rows()  # a process fault may end the world here: rows first
                node.faults.at(t, 0.0)
                self.sensors.publish(node.backend.sense_arrays(k, t), k, t,
                                     node.roster.active)
                self._write_rows()
                node.wait(lambda: False, max(0.0, start + (k + 1) * dt - time.monotonic()))
                pending = node.answers.close()
                for robot in robots:
                    msg = pending.get(robot)
                    if msg is None or msg.tick < k:
                        node.stats.bump(node.stats.missing_commands, robot)
                self.record = node.step.advance(k, t, pending, node.answers.take_frames())
                node.ticks_done = k + 1
        finally:
            self._write_rows()  # the last tick's, or the one before a stop or a failure

    def _write_rows(self) -> None:
        """The pending tick's rows, once: a failure while writing them does not write again."""
        rows, self.record = self.record, None
        if rows is not None:
            rows()
