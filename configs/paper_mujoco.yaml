# Section V on the physics world: the robots of configs/paper_can.yaml (differential drives,
# V = 2 m/s, L = 0.5 m, r = 0.1 m, so v^2/2 + w^2/32 <= 1 by eq. (1)) as MuJoCo rigid bodies.
# A wheel-speed set-point is reached through each motor's velocity loop and torque limit, the
# chassis moves by the wheels' friction on the ground. docs/physics.md has the results.
name: paper-mujoco
seed: 0
dt: 0.01
duration: 30.0
world:
  kind: mujoco
  substeps: 10          # physics timestep dt / 10 = 1 ms
  chassis_mass: 5.0     # kg; box 0.5 m x (L - 0.06) m x 0.08 m, inertia of a solid box
  wheel_mass: 0.3       # kg each, solid disc of radius r
  friction: 1.0         # rubber on a hard floor; ball casters frictionless
  torque_limit: 1.5     # N m per wheel
  vel_gain: 0.3         # N m per rad/s: the drives' PI velocity loop ...
  vel_integrator_gain: 0.6  # N m per rad: ... its integral term (ODrive's default ratio 2 /s)
robots:
  - id: 1
    pose: [0.0, 0.0, pi/2]
    wheels: {V: 2.0, L: 0.5, r: 0.1}
    trajectory: {kind: paper}
  - id: 2
    pose: [-1.5, -1.5, 0.0]
    wheels: {V: 2.0, L: 0.5, r: 0.1}
    d: 1.0
  - id: 3
    pose: [-3.0, -0.5, -pi/2]
    wheels: {V: 2.0, L: 0.5, r: 0.1}
    d: 1.0
