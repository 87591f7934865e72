# Section V; the world process is SIGKILLed at t = 8 s and restarted 2 s (wall) later. While
# it is down no simulated time passes (the world is the clock); every robot commands a stop
# within safety.max_reading_age of wall time and says so in its log; the restarted world
# resumes from the last tick recorded in states.csv.
name: paper-world-restart
seed: 0
dt: 0.01
duration: 30.0
robots:
  - {id: 1, pose: [0.0, 0.0, pi/2], a: sqrt(2), b: sqrt(32), trajectory: {kind: paper}}
  - {id: 2, pose: [-1.5, -1.5, 0.0], a: sqrt(2), b: sqrt(32), d: 1.0}
  - {id: 3, pose: [-3.0, -0.5, -pi/2], a: sqrt(2), b: sqrt(32), d: 1.0}
safety: {max_reading_age: 0.5, max_leader_age: 0.5}
faults:
  processes:
    - {target: world, kill_at: 8.0, restart_at: 10.0}
