# Section V with 30 % Bernoulli loss on every link (sensor, command, leader velocity).
# Start from here: `fleet run configs/faults/loss30.yaml`.
name: paper-loss30
seed: 1
dt: 0.01
duration: 30.0
robots:
  - {id: 1, pose: [0.0, 0.0, pi/2], a: sqrt(2), b: sqrt(32), trajectory: {kind: paper}}
  - {id: 2, pose: [-1.5, -1.5, 0.0], a: sqrt(2), b: sqrt(32), d: 1.0}
  - {id: 3, pose: [-3.0, -0.5, -pi/2], a: sqrt(2), b: sqrt(32), d: 1.0}
safety:
  max_reading_age: 0.5   # s: older reading -> stop
  max_leader_age: 0.5    # s: older leader velocity -> assume the leader stopped
faults:
  links:
    - {match: "*", loss: 0.3}
