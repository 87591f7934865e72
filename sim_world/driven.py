"""The CAN methods of `WorldBackend` for a world that keeps one `DifferentialDrive` per robot.

Apart from `sim_world.drive` so that a world without CAN wheels loads neither python-can
nor cantools (~90 ms of the world's start-up, which the whole run waits for): the drives
are made, and their modules imported, only when the scenario has CAN on."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import can

    from sim_world.drive import DifferentialDrive


class DrivenWorld:
    """What a world with CAN wheels does with the frames (`WorldBackend`'s CAN methods), for
    any world that keeps one `DifferentialDrive` per robot in `drives`."""

    drives: dict[int, DifferentialDrive]

    def deliver_frames(self, robot: int, frames: list[can.Message], now: float
                       ) -> list[str | None]:
        drive = self.drives[robot]
        return [drive.handle(frame, now) for frame in frames]

    def driver_frames(self, robot: int, now: float) -> list[can.Message]:
        return self.drives[robot].due_frames(now)

    def lifecycle_frames(self, robot: int, frames: list[can.Message], now: float
                         ) -> list[can.Message]:
        """Start-up or shutdown frames while the clock stands: the drives answer at once."""
        self.deliver_frames(robot, frames, now)
        return self.drives[robot].status_frames(now)
