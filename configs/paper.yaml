# Section V of Chen, Jia, Du, Yu, "Column Formation Control of Multi-robot Systems with Input
# Constraints", with ERRATA.md applied: three robots, v^2/2 + w^2/32 <= 1 for each, d = 1 m,
# controller (24)-(25), noise off.
name: paper-section-v
seed: 0
clock: lockstep
dt: 0.01          # s, one tick
duration: 30.0    # s
controller: paper # (24)-(25); also: sign (16)-(17), linear (11)-(12) with k1, k2
robots:
  - id: 1          # the head: v1 = 0.5 sin t + 0.5, w1 = +-v1/2 (switching at 7.5 s)
    pose: [0.0, 0.0, pi/2]
    a: sqrt(2)
    b: sqrt(32)
    trajectory: {kind: paper}
  - id: 2          # follows robot 1
    pose: [-1.5, -1.5, 0.0]
    a: sqrt(2)
    b: sqrt(32)
    d: 1.0
    noise: {l: 0.0, psi: 0.0, beta: 0.0}
  - id: 3          # follows robot 2
    pose: [-3.0, -0.5, -pi/2]
    a: sqrt(2)
    b: sqrt(32)
    d: 1.0
    noise: {l: 0.0, psi: 0.0, beta: 0.0}
