"""The simulated world: a `WorldBackend` over the pure kinematics and sensor model."""

from __future__ import annotations

from collections.abc import Mapping
from itertools import chain
from typing import TYPE_CHECKING, Any

import numpy as np

from fleet.faults import rng_for
from fleet.scenario.config import RobotSpec, ScenarioConfig
from fleet.wire.contract import Reading
from fleet.wire.wheels import rad_s_to_rev_s
from fleet.world.backend import Applied, Sensed, WorldBackend, WorldKind, readings_of
from sim_world.driven import DrivenWorld
from sim_world.kinematics import (
    errors_from_measurements,
    formation_errors_truth,
    noise_draws,
    relative_between,
    relative_measurements,
    saturate_to_ellipse,
    unicycle_step,
    with_noise,
)

if TYPE_CHECKING:
    from sim_world.drive import DifferentialDrive
    from sim_world.motor_driver import MotorDriver


class SimWorld(DrivenWorld, WorldBackend):
    """Integrates (2) for all robots; each follower sees its leader through a noisy sensor."""

    def __init__(self, config: ScenarioConfig) -> None:
        robots = config.robots
        self.robot_ids = tuple(r.id for r in robots)
        self.poses = np.array([r.pose for r in robots], dtype=float)
        self.a = np.array([r.a for r in robots])
        self.b = np.array([r.b for r in robots])
        # A column: robot k follows k-1, so slices (views, no copies) pick the pairs.
        self.followers = slice(1, len(robots))
        self.leaders = slice(0, len(robots) - 1)
        self.noise_std = np.array([[r.noise.l, r.noise.psi, r.noise.beta] for r in robots[1:]])
        self.noisy = bool(self.noise_std.any())
        self.rng = rng_for(config.seed, "sensor-noise")
        self.saturation_counts = np.zeros(len(robots), dtype=int)
        self.t = 0.0
        self.drives = {r.id: _drive(r, config) for r in robots} if config.can.enabled else {}
        self.kind = WorldKind("kinematic", can_wheels=bool(self.drives), ground_truth=True,
                              any_thread=True, separable=not self.drives)
        self._d = np.array([r.d for r in robots[1:]])
        # The true (l, psi, beta) of the poses they were measured on (`sense_arrays`).
        self._true: tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        # Each tick's noise, drawn for all followers when the first of them reads that tick
        # (in tick order, whichever robot reads first), until the last has read it.
        self._draws: dict[int, np.ndarray] = {}
        self._drawn_to = -1

    def _noise(self, tick: int) -> np.ndarray:
        draws = self._draws.get(tick)
        if draws is not None:
            return draws
        if tick <= self._drawn_to:
            raise ValueError(f"the noise of tick {tick} was drawn and used up already")
        while self._drawn_to < tick:  # in tick order, whichever tick is asked first
            self._drawn_to += 1
            self._draws[self._drawn_to] = noise_draws(self.rng, self.noise_std)
        return self._draws[tick]

    def sense_arrays(self, tick: int, t: float) -> Sensed:
        self.t = t
        true = relative_measurements(self.poses, self.leaders, self.followers)
        # The shell asks for the errors of these same poses before it actuates: kept, they
        # cost no second pass over the column (`formation_errors`).
        self._true = (self.poses, true)
        if self.noisy:
            true_or_noisy = with_noise(true, self._noise(tick))
            # Every follower has read tick `tick`; a resumed world drew the ticks before it
            # (the same draws as the run it resumes) and needs them no more.
            self._draws = {} if len(self._draws) == 1 else {
                k: d for k, d in self._draws.items() if k > tick}
        else:
            true_or_noisy = true
        return Sensed(*true_or_noisy)

    def sense_rows(self, rows: np.ndarray, ticks: np.ndarray, leaders: np.ndarray
                   ) -> tuple[Sensed, tuple[np.ndarray, np.ndarray]]:
        m = len(rows)
        every = m == len(self.robot_ids) - 1  # every follower: slices, no gathers
        true = relative_between(leaders, self.poses[self.followers] if every
                                else self.poses[rows])
        errors = errors_from_measurements(true[0], true[1], self._d if every
                                          else self._d[rows - 1])
        if not self.noisy:
            return Sensed(*true), errors
        draws = np.array([self._noise(k)[n - 1] for n, k in zip(rows.tolist(), ticks.tolist())])
        for n, k in zip(rows.tolist(), ticks.tolist()):
            if n == len(self.robot_ids) - 1:  # the tail reads each tick last
                del self._draws[k]
        return Sensed(*with_noise(true, draws.reshape(m, 3))), errors

    def step_rows(self, rows: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float
                  ) -> Applied:
        if len(rows) == len(self.robot_ids):  # every robot: the whole-array step
            return self.actuate_arrays(v, w, dt)
        v_out, w_out, cut = saturate_to_ellipse(v, w, self.a[rows], self.b[rows])
        self.saturation_counts[rows] += cut
        poses = self.poses.copy()  # a new array: `formation_errors` keys its cache on it
        poses[rows] = unicycle_step(self.poses[rows], v_out, w_out, dt)
        self.poses = poses
        return v_out, w_out

    def sense(self, tick: int, t: float) -> dict[int, Reading | None]:
        return readings_of(self.sense_arrays(tick, t), self.robot_ids, tick, t)

    def restore(self, poses: np.ndarray) -> None:
        """Resume from recorded poses (a restarted world). The drives are hardware of their
        own: they stayed armed while the world was down."""
        self.poses = np.array(poses, dtype=float)
        for drive in self.drives.values():
            drive.left.clear_errors()
            drive.right.clear_errors()

    def actuate_arrays(self, v: np.ndarray | None, w: np.ndarray | None, dt: float
                       ) -> Applied:
        if self.drives:
            if v is not None or w is not None:
                raise ValueError("SimWorld drives its wheels by CAN frames; got (v, w) arrays")
            # The wheels' limit V is the physical one: the drivers saturate, not the ellipse.
            body = [self.drives[r].advance(self.t, dt) for r in self.robot_ids]
            v_out = np.array([b[0] for b in body])
            w_out = np.array([b[1] for b in body])
        else:
            if v is None or w is None:
                raise ValueError("SimWorld is driven by (v, w) commands; got none")
            v_out, w_out, cut = saturate_to_ellipse(v, w, self.a, self.b)
            self.saturation_counts += cut
        self.poses = unicycle_step(self.poses, v_out, w_out, dt)
        return v_out, w_out

    def actuate(self, commands: Mapping[int, tuple[float, float]], dt: float
                ) -> dict[int, tuple[float, float]]:
        self.check_commands(commands)
        if self.drives:
            v, w = self.actuate_arrays(None, None, dt)
        else:
            m = len(self.robot_ids)
            vw = np.fromiter(chain.from_iterable(map(commands.__getitem__, self.robot_ids)),
                             float, count=2 * m).reshape(m, 2)
            v, w = self.actuate_arrays(vw[:, 0], vw[:, 1], dt)
        return dict(zip(self.robot_ids, zip(v.tolist(), w.tolist())))

    def wheel_report(self) -> dict[int, dict[str, Any]]:
        return {r: {"max_wheel_speed_over_V": d.max_wheel_ratio,
                    "saturations": d.saturations, "accepted": d.accepted,
                    "lifecycle": d.lifecycle, "rejected": dict(d.rejected),
                    "axes": {str(a.node_id): _axis_status(a) for a in (d.left, d.right)},
                    "watchdog_trips": d.left.watchdog_trips + d.right.watchdog_trips}
                for r, d in self.drives.items()}

    def truth(self) -> np.ndarray:
        return self.poses.copy()

    def formation_errors(self) -> tuple[np.ndarray, np.ndarray]:
        kept = self._true
        if kept is not None and kept[0] is self.poses:  # not stepped or restored since
            return errors_from_measurements(kept[1][0], kept[1][1], self._d)
        return formation_errors_truth(self.poses, self.leaders, self.followers, self._d)

    def saturations(self) -> dict[int, int]:
        if self.drives:
            return {r: d.saturations for r, d in self.drives.items()}
        return {r: int(self.saturation_counts[n]) for n, r in enumerate(self.robot_ids)}


def _drive(robot: RobotSpec, config: ScenarioConfig) -> DifferentialDrive:
    """The two ODrive axes of one robot, as configured."""
    from sim_world.drive import DifferentialDrive  # with CAN on only (sim_world.driven)
    from sim_world.driver_config import DriverConfig
    from sim_world.motor_driver import MotorDriver

    wheels = robot.wheels
    if wheels is None:
        raise ValueError(f"robot {robot.id}: CAN needs its wheels {{V, L, r}}")
    limit = rad_s_to_rev_s(wheels.V / wheels.r)
    faults: dict[int, list[tuple[float, int]]] = {}
    for fault in config.faults.drivers:
        if fault.robot == robot.id:
            for node, strike in fault.bits_for(robot.can_nodes).items():
                faults.setdefault(node, []).append(strike)
    axes = [MotorDriver(DriverConfig(node_id=node, vel_limit_rev_s=limit,
                                     watchdog_timeout=config.can.watchdog_timeout,
                                     lag_tau=config.can.lag_tau, quantum_rev_s=config.can.quantum,
                                     heartbeat_period=config.can.heartbeat_period,
                                     faults=tuple(faults.get(node, ()))))
            for node in robot.can_nodes]
    return DifferentialDrive(axes[0], axes[1], wheels.r, wheels.L)


def _axis_status(axis: MotorDriver) -> str:
    """An axis' state and errors by their DBC names, for the summary."""
    from fleet.wire.dbc import error_names, state_name

    names = error_names(axis.axis_error)
    return state_name(axis.axis_state) + (f" with {'|'.join(names)}" if names else "")
