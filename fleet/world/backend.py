"""The one interface a world implements, so that a hardware gateway can replace `sim_world`.

Like python-can's `BusABC`, a backend overrides two methods, `sense` and `actuate`; the
protocol shell (`fleet.world.shell`: Zenoh, the clocks, liveliness, validation, recording) is
written once and drives any backend. The shell calls their array forms, `sense_arrays` and
`actuate_arrays` (issue 14: no Python object per robot where an array row will do), whose
defaults wrap the two; a world that computes all robots at once overrides the array forms
instead and defines the two by them.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from fleet.wire.contract import Reading

if TYPE_CHECKING:  # frames are python-can's; a world without CAN wheels never loads it
    import can


@dataclass(frozen=True)
class WorldKind:
    """What a world is, said in one place: the shell and the summary read it from here."""

    name: str  # "kinematic", "physics", "hardware", ...
    can_wheels: bool  # robots drive it by CAN frames to motor drivers, not by (v, w)
    ground_truth: bool  # it knows the true poses (a simulator does, hardware does not)
    #: Its sense/actuate may be called from any thread, one at a time: a lockstep tick may
    #: then end in the Zenoh callback that completes its barrier (`fleet.world.lockstep`).
    any_thread: bool = False
    #: Each robot's motion depends on its own pose and command only (no contact, no shared
    #: body): robots may then be stepped at different ticks, and a lockstep run pipelined
    #: down the column (`fleet.world.skew`). Such a world implements `SkewedWorld`.
    separable: bool = False


@dataclass(frozen=True)
class Sensed:
    """Every follower's reading of its leader at one tick, as arrays in column order
    (`robot_ids[1:]`): what a world computes for all robots at once, with no Python object
    per robot; the sensor side makes each robot's message from the rows."""

    l: np.ndarray  # (N-1,) m
    psi: np.ndarray  # (N-1,) rad
    beta: np.ndarray  # (N-1,) rad
    #: (N-1,) bool: False where a follower has no reading (its values are then NaN);
    #: None when every follower has one.
    present: np.ndarray | None = None


#: Each robot's applied (v, w) after its physical limits, as arrays in column order.
Applied = tuple[np.ndarray, np.ndarray]


class SkewedWorld(Protocol):
    """What a `separable` world adds, so that each robot can be at its own tick: robot n
    steps from its tick to the next while its leader is a tick ahead (`fleet.world.skew`)."""

    def sense_rows(self, rows: np.ndarray, ticks: np.ndarray, leaders: np.ndarray
                   ) -> tuple[Sensed, tuple[np.ndarray, np.ndarray]]:
        """The readings of followers `rows` (column indices >= 1), each at its own tick
        `ticks`, of its leader at that tick, whose pose then was `leaders` (M, 3); and the
        ground-truth (x_ij, y_ij) of those pairs at those ticks."""
        ...

    def step_rows(self, rows: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float
                  ) -> Applied:
        """Robots `rows` (column indices) move on by dt under (v, w), each from its own
        tick; the others stay where they are. Returns the applied (v, w) of `rows`."""
        ...


def readings_of(sensed: Sensed, robot_ids: tuple[int, ...], tick: int, t: float
                ) -> dict[int, Reading | None]:
    """The `sense` form of `Sensed`: one `Reading` per follower, None for the head."""
    readings: dict[int, Reading | None] = {robot_ids[0]: None}
    present = None if sensed.present is None else sensed.present.tolist()
    for n, (robot, l_n, psi_n, beta_n) in enumerate(zip(
            robot_ids[1:], sensed.l.tolist(), sensed.psi.tolist(), sensed.beta.tolist())):
        readings[robot] = None if present is not None and not present[n] else Reading(
            tick, t, l_n, psi_n, beta_n)
    return readings


class WorldBackend(ABC):
    """A world: it produces each follower's reading and takes each robot's command."""

    #: Robot ids 1..N in column order.
    robot_ids: tuple[int, ...]
    #: What this world is; set by each backend (an instance attribute where it depends on
    #: the scenario, e.g. CAN wheels on or off).
    kind: WorldKind

    @abstractmethod
    def sense(self, tick: int, t: float) -> Mapping[int, Reading | None]:
        """The reading of each robot's leader at time t (None for the head, or no reading)."""

    @abstractmethod
    def actuate(self, commands: Mapping[int, tuple[float, float]], dt: float
                ) -> Mapping[int, tuple[float, float]]:
        """Step dt seconds; return each robot's applied (v, w) after its physical limits.

        `commands` holds a (v, w) for every robot that is driven by velocity commands and for
        no other: with `kind.can_wheels` it is empty, the wheels move by what the drivers took
        through `deliver_frames`, and a backend given a command anyway refuses it
        (`check_commands`), so that no argument is ever silently ignored."""

    def sense_arrays(self, tick: int, t: float) -> Sensed:
        """`sense` as arrays: what the shell calls each tick. This default wraps `sense` (a
        world that reads its robots one by one, e.g. hardware); a world that computes all
        of them at once overrides it and defines `sense` by `readings_of`. The readings
        are of tick `tick` at time `t`."""
        readings = self.sense(tick, t)
        got = [readings.get(r) for r in self.robot_ids[1:]]
        values = np.array([(math.nan,) * 3 if g is None else (g.l, g.psi, g.beta) for g in got],
                          dtype=float).reshape(len(got), 3)
        present = np.array([g is not None for g in got], dtype=bool)
        return Sensed(values[:, 0], values[:, 1], values[:, 2],
                      None if present.all() else present)

    def actuate_arrays(self, v: np.ndarray | None, w: np.ndarray | None, dt: float
                       ) -> Applied | None:
        """`actuate` as arrays in column order: what the shell calls each tick. v, w are
        None with `kind.can_wheels` (the drivers move the wheels), else every robot's
        command (read only). Returns the applied (v, w), or None if the world does not say
        it for every robot (a gateway without ground truth). This default wraps `actuate`;
        a world that steps all robots at once overrides it and defines `actuate` by it."""
        commands = {} if v is None or w is None else dict(
            zip(self.robot_ids, zip(v.tolist(), w.tolist())))
        applied = self.actuate(commands, dt)
        if not all(r in applied for r in self.robot_ids):
            return None
        rows = np.array([applied[r] for r in self.robot_ids], dtype=float)
        return rows[:, 0].copy(), rows[:, 1].copy()

    def truth(self) -> np.ndarray | None:
        """Ground-truth poses (N, 3) if the world knows them (a simulator does)."""
        return None

    def formation_errors(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Ground-truth (x_ij, y_ij) of each follower, if the world knows them."""
        return None

    def check_commands(self, commands: Mapping[int, tuple[float, float]]) -> None:
        """Refuse (v, w) commands where this world takes none (CAN wheels)."""
        if self.kind.can_wheels and commands:
            raise ValueError(f"{type(self).__name__} drives its wheels by CAN frames; "
                             f"got (v, w) commands for robots {sorted(commands)}")

    def deliver_frames(self, robot: int, frames: list[can.Message], now: float
                       ) -> list[str | None]:
        """CAN frames for a robot's motor drivers; per frame None (taken) or why refused.

        A world with CAN wheels (`kind.can_wheels`) overrides this and `driver_frames`.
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
