# Section V; robot 2's process is SIGKILLed at t = 10 s and restarted at t = 12 s.
# While it is down the world keeps its last pose and robot 3 uses robot 2's last velocity
# up to safety.max_leader_age, then assumes it stopped.
name: paper-robot2-restart
seed: 0
dt: 0.01
duration: 30.0
robots:
  - {id: 1, pose: [0.0, 0.0, pi/2], a: sqrt(2), b: sqrt(32), trajectory: {kind: paper}}
  - {id: 2, pose: [-1.5, -1.5, 0.0], a: sqrt(2), b: sqrt(32), d: 1.0}
  - {id: 3, pose: [-3.0, -0.5, -pi/2], a: sqrt(2), b: sqrt(32), d: 1.0}
faults:
  processes:
    - {target: "robot:2", kill_at: 10.0, restart_at: 12.0}
