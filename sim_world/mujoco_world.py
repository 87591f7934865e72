"""The physics world: a `WorldBackend` whose robots are MuJoCo rigid-body differential drives.

The robots cannot tell it from the kinematic world by its interface: the same readings
(relative measurements of the true poses plus the same seeded noise), the same CAN frames.
What differs is the motion: a wheel-speed set-point is reached through each motor's velocity
loop and torque limit, and the chassis moves by what the wheels' friction on the ground makes
of it (inertia, lag, slip), integrated at dt / substeps.

Wheel set-points: with CAN off, the (v, w) command through the differential-drive model,
each wheel clipped at its limit V / r (as the drivers clip); with CAN on, the set-point of
each MotorDriver (its Set_Input_Vel after its own limits, zero torque when the axis is not in
closed loop), and the drivers' encoder estimates are read back from the wheel joints.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np

from fleet.faults import rng_for
from fleet.scenario.config import RobotSpec, ScenarioConfig
from fleet.scenario.world_spec import MujocoSpec
from fleet.wire.can_codec import AXIS_STATE_CLOSED_LOOP_CONTROL
from fleet.wire.contract import Reading
from fleet.world.backend import WorldBackend, WorldKind
from sim_world.backend import _drive
from sim_world.drive import DifferentialDrive
from sim_world.driven import DrivenWorld
from sim_world.kinematics import (
    formation_errors_truth,
    noisy_measurements,
    relative_measurements,
    wrap_angle,
)
from sim_world.mujoco_model import RobotBody, build_mjcf, yaw_quat

TWO_PI = 2.0 * math.pi
DEFAULT_WHEEL_RADIUS = 0.1  # m, as WheelSpec's default


def robot_body(robot: RobotSpec) -> RobotBody:
    """The robot's wheels, or the differential drive its ellipse implies by eq. (1):
    V = sqrt(2) a, L = 2 a / b (ERRATA 7), with the default wheel radius."""
    if robot.wheels is not None:
        w = robot.wheels
        return RobotBody(robot.id, robot.pose, w.V, w.L, w.r)
    return RobotBody(robot.id, robot.pose, math.sqrt(2.0) * robot.a, 2.0 * robot.a / robot.b,
                     DEFAULT_WHEEL_RADIUS)


class MujocoWorld(DrivenWorld, WorldBackend):
    """N differential drives on one ground plane, stepped `substeps` times per tick."""

    def __init__(self, config: ScenarioConfig, spec: MujocoSpec | None = None) -> None:
        spec = spec or config.world.mujoco or MujocoSpec()
        self.spec = spec
        robots = config.robots
        self.robot_ids = tuple(r.id for r in robots)
        self.bodies = [robot_body(r) for r in robots]
        self.xml = build_mjcf(self.bodies, spec, config.dt)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        joint = mujoco.mjtObj.mjOBJ_JOINT
        free = [m.jnt_qposadr[mujoco.mj_name2id(m, joint, f"r{r}")] for r in self.robot_ids]
        # qpos slices per robot: x y z, then the quaternion w x y z.
        self._pos = np.array(free)[:, None] + np.arange(3)
        self._quat = np.array(free)[:, None] + 3 + np.arange(4)
        self._free_dof = np.array([m.jnt_dofadr[mujoco.mj_name2id(m, joint, f"r{r}")]
                                   for r in self.robot_ids])
        wheel_joints = [[mujoco.mj_name2id(m, joint, f"r{r}_{s}") for s in ("left", "right")]
                        for r in self.robot_ids]
        self._wheel_q = m.jnt_qposadr[np.array(wheel_joints)]  # (N, 2)
        self._wheel_dof = m.jnt_dofadr[np.array(wheel_joints)]
        act = mujoco.mjtObj.mjOBJ_ACTUATOR
        self._act = np.array([[mujoco.mj_name2id(m, act, f"r{r}_{s}") for s in ("left", "right")]
                              for r in self.robot_ids])
        # The integral halves of the PI loops (none when vel_integrator_gain is 0).
        self._act_i = np.array([[mujoco.mj_name2id(m, act, f"r{r}_{s}_i")
                                 for s in ("left", "right")] for r in self.robot_ids])
        self._integral = m.actuator_actadr[self._act_i] if spec.vel_integrator_gain else None
        self.radius = np.array([b.r for b in self.bodies])
        self.track = np.array([b.L for b in self.bodies])
        self.limit = np.array([b.V / b.r for b in self.bodies])  # rad/s at each wheel
        self._settle(spec.settle_time)
        self.poses = self._read_poses()
        # The sensor exactly as in SimWorld: the column's pairs, the same noise stream.
        self.followers = slice(1, len(robots))
        self.leaders = slice(0, len(robots) - 1)
        self.noise_std = np.array([[r.noise.l, r.noise.psi, r.noise.beta] for r in robots[1:]])
        self.noisy = bool(self.noise_std.any())
        self.rng = rng_for(config.seed, "sensor-noise")
        self.t = 0.0
        self.drives: dict[int, DifferentialDrive] = (
            {r.id: _drive(r, config) for r in robots} if config.can.enabled else {})
        n = len(robots)
        self.saturation_counts = np.zeros(n, dtype=int)
        self.max_command_ratio = np.zeros(n)
        self.max_achieved_ratio = np.zeros(n)
        self.max_slip = np.zeros(n)  # m/s: chassis speed the wheels' rolling does not explain
        self._closed = np.ones((n, 2), dtype=bool)
        self.kind = WorldKind("mujoco", can_wheels=bool(self.drives), ground_truth=True,
                              any_thread=True)
        self._d = np.array([r.d for r in robots[1:]])

    # --- state ------------------------------------------------------------------------

    def _settle(self, seconds: float) -> None:
        """Let the contacts settle at rest, then put every robot exactly at its pose."""
        mujoco.mj_forward(self.model, self.data)
        steps = int(round(seconds / self.model.opt.timestep))
        if steps:
            mujoco.mj_step(self.model, self.data, nstep=steps)
        self._place(np.array([b.pose for b in self.bodies], dtype=float))

    def _place(self, poses: np.ndarray) -> None:
        """Robots at (x, y, theta) at rest, keeping the settled height and tilt."""
        qpos = self.data.qpos
        turn = np.asarray(wrap_angle(poses[:, 2] - self._read_poses()[:, 2]))
        qpos[self._pos[:, 0]] = poses[:, 0]
        qpos[self._pos[:, 1]] = poses[:, 1]
        for n, dtheta in enumerate(turn):
            # A turn about the vertical keeps the settled pitch and roll on the casters.
            quat = np.empty(4)
            mujoco.mju_mulQuat(quat, np.array(yaw_quat(float(dtheta))), qpos[self._quat[n]])
            qpos[self._quat[n]] = quat
        self.data.qvel[:] = 0.0
        self.data.qacc_warmstart[:] = 0.0
        self._reset_integrals(np.ones(self._wheel_q.shape, dtype=bool))
        mujoco.mj_forward(self.model, self.data)

    def _reset_integrals(self, which: np.ndarray) -> None:
        """Zero the integral term of the wheels picked: its state a follows the joint q."""
        if self._integral is not None:
            self.data.act[self._integral[which]] = self.data.qpos[self._wheel_q[which]]

    def _integral_error(self) -> np.ndarray:
        """Per wheel: the integral term's state less the joint, the integrated speed error."""
        assert self._integral is not None
        return self.data.act[self._integral] - self.data.qpos[self._wheel_q]

    def _hold_saturated_integrals(self, before: np.ndarray) -> None:
        """Anti-windup by conditional integration, per tick: a wheel whose loop ends the tick
        at its torque limit keeps the integrated error it had (ODrive stops integrating when
        the torque saturates), so a spin-up does not overshoot by the error it stored."""
        qfrc = self.data.qfrc_actuator[self._wheel_dof]
        saturated = np.abs(qfrc) >= self.spec.torque_limit * (1.0 - 1e-9)
        if saturated.any():
            assert self._integral is not None
            self.data.act[self._integral[saturated]] = (
                self.data.qpos[self._wheel_q[saturated]] + before[saturated])

    def _read_poses(self) -> np.ndarray:
        qpos = self.data.qpos
        w, x, y, z = (qpos[self._quat[:, i]] for i in range(4))
        # Heading: the chassis' x axis projected on the ground, whatever its pitch and roll.
        theta = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        return np.column_stack([qpos[self._pos[:, 0]], qpos[self._pos[:, 1]], theta])

    def truth(self) -> np.ndarray:
        return self.poses.copy()

    def formation_errors(self) -> tuple[np.ndarray, np.ndarray]:
        return formation_errors_truth(self.poses, self.leaders, self.followers, self._d)

    def restore(self, poses: np.ndarray) -> None:
        """Resume from recorded poses: the robots at rest there (speeds are not recorded)."""
        self._place(np.array(poses, dtype=float))
        self.poses = self._read_poses()

    # --- the sensor: SimWorld's, line for line ----------------------------------------

    def sense(self, tick: int, t: float) -> dict[int, Reading | None]:
        self.t = t
        true = relative_measurements(self.poses, self.leaders, self.followers)
        l_ij, psi, beta = noisy_measurements(self.rng, true, self.noise_std) if self.noisy else true
        readings: dict[int, Reading | None] = {self.robot_ids[0]: None}
        for robot, l_n, psi_n, beta_n in zip(self.robot_ids[1:], l_ij.tolist(), psi.tolist(),
                                             beta.tolist()):
            readings[robot] = Reading(tick, t, l_n, psi_n, beta_n)
        return readings

    # --- the wheels ---------------------------------------------------------------------

    def _setpoints_from_commands(self, commands: Mapping[int, tuple[float, float]]
                                 ) -> np.ndarray:
        vw = np.array([commands[r] for r in self.robot_ids], dtype=float)
        half = 0.5 * vw[:, 1] * self.track
        wheels = np.column_stack([vw[:, 0] - half, vw[:, 0] + half]) / self.radius[:, None]
        ratio = np.abs(wheels) / self.limit[:, None]
        self.max_command_ratio = np.maximum(self.max_command_ratio, ratio.max(axis=1))
        self.saturation_counts += (ratio > 1.0).sum(axis=1)
        return np.clip(wheels, -self.limit[:, None], self.limit[:, None])

    def _setpoints_from_drivers(self, dt: float) -> np.ndarray:
        out = np.zeros((len(self.robot_ids), 2))
        for n, robot in enumerate(self.robot_ids):
            drive = self.drives[robot]
            for side, axis in enumerate((drive.left, drive.right)):
                # The driver's own logic (watchdog, state) runs as in the kinematic world;
                # its lag model is replaced by the physics.
                axis.advance(self.t, dt)
                self._closed[n, side] = axis.axis_state == AXIS_STATE_CLOSED_LOOP_CONTROL
                out[n, side] = axis.target_rev_s * TWO_PI if self._closed[n, side] else 0.0
        return out

    def _enable_loops(self) -> None:
        """A driver out of closed loop puts no torque on its wheel: it coasts."""
        closed = self._closed.astype(float)
        self.model.actuator_gainprm[self._act, 0] = self.spec.vel_gain * closed
        self.model.actuator_biasprm[self._act, 2] = -self.spec.vel_gain * closed
        if self._integral is not None:
            ki = self.spec.vel_integrator_gain * closed
            self.model.actuator_gainprm[self._act_i, 0] = ki
            self.model.actuator_biasprm[self._act_i, 1] = -ki
            self._reset_integrals(~self._closed)

    def actuate(self, commands: Mapping[int, tuple[float, float]], dt: float
                ) -> dict[int, tuple[float, float]]:
        self.check_commands(commands)
        if self.drives:
            setpoints = self._setpoints_from_drivers(dt)
            self._enable_loops()
        else:
            setpoints = self._setpoints_from_commands(commands)
        self.data.ctrl[self._act] = setpoints
        if self._integral is not None:
            self.data.ctrl[self._act_i] = setpoints
            stored = self._integral_error()
        before = self.data.qpos[self._wheel_q].copy()
        previous = self.poses
        mujoco.mj_step(self.model, self.data, nstep=self.spec.substeps)
        if self._integral is not None:
            self._hold_saturated_integrals(stored)
        # What the wheels achieved over the tick: their mean speed, as encoders would say.
        omega = (self.data.qpos[self._wheel_q] - before) / dt
        v = 0.5 * (omega[:, 0] + omega[:, 1]) * self.radius
        w = (omega[:, 1] - omega[:, 0]) * self.radius / self.track
        self.poses = self._read_poses()
        self.max_achieved_ratio = np.maximum(
            self.max_achieved_ratio, np.abs(omega).max(axis=1) / self.limit)
        self._track_slip(previous, v, w, dt)
        if self.drives:
            self._report_encoders()
        return dict(zip(self.robot_ids, zip(v.tolist(), w.tolist())))

    def _track_slip(self, previous: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float
                    ) -> None:
        dx = self.poses[:, 0] - previous[:, 0]
        dy = self.poses[:, 1] - previous[:, 1]
        mid = previous[:, 2] + 0.5 * wrap_angle(self.poses[:, 2] - previous[:, 2])
        forward = (dx * np.cos(mid) + dy * np.sin(mid)) / dt
        sideways = (-dx * np.sin(mid) + dy * np.cos(mid)) / dt
        self.max_slip = np.maximum(self.max_slip, np.hypot(forward - v, sideways))

    def _report_encoders(self) -> None:
        """The drivers' Get_Encoder_Estimates: position and velocity of the wheel joints."""
        qpos, qvel = self.data.qpos, self.data.qvel
        for n, robot in enumerate(self.robot_ids):
            drive = self.drives[robot]
            for side, axis in enumerate((drive.left, drive.right)):
                axis.pos_rev = float(qpos[self._wheel_q[n, side]]) / TWO_PI
                axis.applied_rev_s = float(qvel[self._wheel_dof[n, side]]) / TWO_PI

    # --- CAN and reports ----------------------------------------------------------------



    def saturations(self) -> dict[int, int]:
        if self.drives:
            return {r: d.saturations for r, d in self.drives.items()}
        return {r: int(self.saturation_counts[n]) for n, r in enumerate(self.robot_ids)}

    def wheel_report(self) -> dict[int, dict[str, Any]]:
        out: dict[int, dict[str, Any]] = {}
        for n, robot in enumerate(self.robot_ids):
            physics = {"max_achieved_wheel_speed_over_V": float(self.max_achieved_ratio[n]),
                       "max_slip_m_s": float(self.max_slip[n])}
            drive = self.drives.get(robot)
            if drive is None:
                out[robot] = {"max_wheel_speed_over_V": float(self.max_command_ratio[n]),
                              "saturations": int(self.saturation_counts[n]), **physics}
            else:
                out[robot] = {"max_wheel_speed_over_V": drive.max_wheel_ratio,
                              "saturations": drive.saturations, "accepted": drive.accepted,
                              "rejected": dict(drive.rejected),
                              "watchdog_trips": drive.left.watchdog_trips
                              + drive.right.watchdog_trips, **physics}
        return out
