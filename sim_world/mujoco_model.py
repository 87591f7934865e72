"""The MJCF of the physics world: a ground plane and one differential drive per robot.

Each robot is a free-floating chassis whose frame sits at the midpoint of its wheel axle (the
point the unicycle model (2) moves), with two hinged wheels of radius r at +-L/2 on its y
axis, a ball caster at each end (frictionless unless configured) and a motor per wheel.
The ODrive's PI velocity loop is two MuJoCo `general` actuators on each wheel joint, both fed
the set-point u: kv (u - qdot), and ki (a - q) with a = integral of u (an integrator
actuator), which is ki times the integral of (u - qdot). The joint clamps their sum at the
torque limit; the integrator evaluates them at every physics step.

Pure text generation: no MuJoCo import, so the model can be read and tested on its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleet.scenario.world_spec import MujocoSpec

CASTER_RADIUS = 0.03  # m
# The casters hang this far above the ground: the chassis rests on the wheels and the
# caster on the side of its centre of mass, the other catches it when it pitches.
CASTER_GAP = 0.002  # m


@dataclass(frozen=True)
class RobotBody:
    """What the model needs of one robot: id, initial pose and its wheels."""

    id: int
    pose: tuple[float, float, float]  # x, y, theta
    V: float  # wheel-speed limit at the rim, m/s
    L: float  # track, m
    r: float  # wheel radius, m


def chassis_inertia(mass: float, length: float, width: float, height: float
                    ) -> tuple[float, float, float]:
    """Principal moments of a solid box (kg m^2)."""
    return (mass * (width ** 2 + height ** 2) / 12.0,
            mass * (length ** 2 + height ** 2) / 12.0,
            mass * (length ** 2 + width ** 2) / 12.0)


def yaw_quat(theta: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation by theta about z."""
    return math.cos(theta / 2.0), 0.0, 0.0, math.sin(theta / 2.0)


def _f(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def _robot_xml(body: RobotBody, spec: MujocoSpec) -> str:
    n, r, half_track = body.id, body.r, body.L / 2.0
    length, height = spec.chassis_size
    width = body.L - 1.5 * spec.wheel_width  # the chassis sits between the wheels
    if width <= 0:
        raise ValueError(f"robot {n}: track L={body.L} leaves no room between wheels "
                         f"{spec.wheel_width} m wide")
    inertia = chassis_inertia(spec.chassis_mass, length, width, height)
    # Box bottom above the ground: the chassis is centred on the axle height r.
    if r - height / 2.0 <= CASTER_GAP:
        raise ValueError(f"robot {n}: wheel radius r={r} m is too small for a chassis "
                         f"{height} m high")
    caster_x = 0.4 * length
    caster_z = -(r - CASTER_RADIUS) + CASTER_GAP
    x, y, theta = body.pose
    wheels = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        wheels.append(
            f'      <body name="r{n}_{side}" pos="{_f(0, sign * half_track, 0)}">\n'
            f'        <joint name="r{n}_{side}" type="hinge" axis="0 1 0" damping="0.001" '
            f'actuatorfrcrange="{_f(-spec.torque_limit, spec.torque_limit)}"/>\n'
            f'        <geom type="cylinder" size="{_f(r, spec.wheel_width / 2)}" '
            f'zaxis="0 1 0" mass="{spec.wheel_mass!r}" friction="{_f(spec.friction)} 0.005 '
            f'0.0001" condim="3"/>\n'
            f'      </body>')
    casters = "\n".join(
        f'      <geom name="r{n}_caster_{end}" type="sphere" size="{CASTER_RADIUS!r}" '
        f'pos="{_f(sign * caster_x, 0, caster_z)}" mass="0.05" priority="1" '
        f'condim="{1 if spec.caster_friction == 0 else 3}" '
        f'friction="{_f(spec.caster_friction)} 0 0"/>'
        for end, sign in (("front", 1.0), ("rear", -1.0)))
    return (
        f'    <body name="r{n}" pos="{_f(x, y, r)}" quat="{_f(*yaw_quat(theta))}">\n'
        f'      <freejoint name="r{n}"/>\n'
        f'      <inertial pos="{_f(spec.com_offset, 0, 0)}" mass="{spec.chassis_mass!r}" '
        f'diaginertia="{_f(*inertia)}"/>\n'
        f'      <geom type="box" size="{_f(length / 2, width / 2, height / 2)}" mass="0" '
        f'contype="2" conaffinity="2"/>\n'
        f'{casters}\n' + "\n".join(wheels) + "\n    </body>")


def build_mjcf(bodies: list[RobotBody], spec: MujocoSpec, dt: float) -> str:
    """The whole world, physics timestep dt / substeps."""
    timestep = dt / spec.substeps
    robots = "\n".join(_robot_xml(b, spec) for b in bodies)
    actuators: list[str] = []
    for b in bodies:
        for side in ("left", "right"):
            joint = f"r{b.id}_{side}"
            actuators.append(
                f'    <general name="{joint}" joint="{joint}" gaintype="fixed" '
                f'biastype="affine" gainprm="{spec.vel_gain!r}" '
                f'biasprm="0 0 {-spec.vel_gain!r}"/>')
            if spec.vel_integrator_gain > 0:
                actuators.append(
                    f'    <general name="{joint}_i" joint="{joint}" dyntype="integrator" '
                    f'gaintype="fixed" biastype="affine" '
                    f'gainprm="{spec.vel_integrator_gain!r}" '
                    f'biasprm="0 {-spec.vel_integrator_gain!r} 0"/>')
    return f"""<mujoco model="column-fleet">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep!r}" integrator="implicitfast"/>
  <worldbody>
    <geom name="ground" type="plane" size="0 0 1" friction="{_f(spec.friction)} 0.005 0.0001"
          contype="1" conaffinity="3"/>
{robots}
  </worldbody>
  <actuator>
{chr(10).join(actuators)}
  </actuator>
</mujoco>
"""
