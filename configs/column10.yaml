# A 10-robot column in the paper's shape (a = sqrt(2), b = sqrt(32), d = 1 m, so Theorem 1
# holds for every pair), robot k behind robot k-1; for the compose run with --scale robot=10
# (tests/test_compose_run.py kills one robot container mid-run and starts it again).
name: column-10
seed: 0
dt: 0.01
duration: 80.0  # long enough that a restarted container rejoins on a loaded machine
robots:
- id: 1
  pose: [0.0, 0.0, pi/2]
  a: sqrt(2)
  b: sqrt(32)
  trajectory: {kind: paper}
- id: 2
  pose: [-1.5, -1.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
- id: 3
  pose: [-3.0, -0.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
- id: 4
  pose: [-4.5, -1.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
- id: 5
  pose: [-6.0, -0.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
- id: 6
  pose: [-7.5, -1.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
- id: 7
  pose: [-9.0, -0.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
- id: 8
  pose: [-10.5, -1.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
- id: 9
  pose: [-12.0, -0.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
- id: 10
  pose: [-13.5, -1.5, 0.0]
  a: sqrt(2)
  b: sqrt(32)
  d: 1.0
