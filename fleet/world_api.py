"""The one interface a world implements, so that a hardware gateway can replace `sim_world`.

Like python-can's `BusABC`, a backend overrides two methods, `sense` and `actuate`; the
protocol shell (`fleet.world_node`: Zenoh, the clocks, liveliness, validation, recording) is
written once and drives any backend.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any

import can
import numpy as np

from fleet.contract import Reading


class WorldBackend(ABC):
    """A world: it produces each follower's reading and takes each robot's command."""

    #: Robot ids 1..N in column order.
    robot_ids: tuple[int, ...]

    @abstractmethod
    def sense(self, tick: int, t: float) -> Mapping[int, Reading | None]:
        """The reading of each robot's leader at time t (None for the head, or no reading)."""

    @abstractmethod
    def actuate(self, commands: Mapping[int, tuple[float, float]], dt: float
                ) -> Mapping[int, tuple[float, float]]:
        """Apply each robot's (v, w) for one step of dt seconds; return what was applied
        (after the robot's physical limits)."""

    def truth(self) -> np.ndarray | None:
        """Ground-truth poses (N, 3) if the world knows them (a simulator does)."""
        return None

    def deliver_frames(self, robot: int, frames: list[can.Message], now: float
                       ) -> list[str | None]:
        """CAN frames for a robot's motor drivers; per frame None (taken) or why refused.

        A world with CAN wheels overrides this and `driver_frames`; its `actuate` then moves
        those robots by what their drivers apply, not by the (v, w) it is given.
        """
        raise NotImplementedError(f"{type(self).__name__} has no CAN motor drivers")

    def driver_frames(self, robot: int, now: float) -> list[can.Message]:
        """Frames the robot's drivers send now (heartbeat, encoder estimates)."""
        raise NotImplementedError(f"{type(self).__name__} has no CAN motor drivers")

    #: True if the drivers answer a lifecycle request at once (a simulated driver: its clock
    #: is the world's); False for hardware behind a gateway, whose frames come on their own
    #: cycle, so the world forwards them while its clock stands.
    drivers_answer_at_once: bool = True

    def lifecycle_frames(self, robot: int, frames: list[can.Message], now: float
                         ) -> list[can.Message]:
        """A robot's drive start-up or shutdown frames while the world's clock stands:
        deliver them and return the drivers' answer (their heartbeats)."""
        self.deliver_frames(robot, frames, now)
        return self.driver_frames(robot, now)

    def wheel_report(self) -> Mapping[int, dict[str, Any]]:
        """Per robot: largest |wheel speed| / V, refusals by reason, watchdog trips."""
        return {}

    def restore(self, poses: np.ndarray) -> None:
        """Resume from recorded poses after a world restart; a world that cannot says so."""
        raise NotImplementedError(f"{type(self).__name__} cannot resume from a recording")

    def saturations(self) -> Mapping[int, int]:
        """How many commands of each robot the physical limit cut, so far."""
        return {}

    def close(self) -> None:  # noqa: B027 - optional hook, most worlds hold nothing
        """Release hardware; called once on the way out."""
