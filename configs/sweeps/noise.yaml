# Sensor noise: Section V with zero-mean Gaussian noise on every follower's readings, std of
# l (m) x std of psi (rad), with beta's std fixed at 0.02 rad; 3 x 3 points x 2 seeds.
# paper.yaml gives each follower noise 0 explicitly, which would shadow the top-level default
# `noise`, so `set` clears the followers' own values first.
#   fleet sweep configs/sweeps/noise.yaml
name: noise
base: ../paper.yaml
duration: 30.0
set:
  robots[1].noise: {}
  robots[2].noise: {}
  noise: {l: 0.0, psi: 0.0, beta: 0.02}
grid:
  noise.l: [0.0, 0.01, 0.05]     # m
  noise.psi: [0.0, 0.02, 0.1]    # rad
seeds: 2
converged_below: 0.01   # max over the pairs of final E; noise leaves a floor under E
