# Where does the column stop converging under a bad network? Section V (configs/paper.yaml)
# with Bernoulli loss and a fixed extra delay on every link (sensor readings, commands and
# leader velocities alike), 4 x 4 points, one seed: 16 runs of 30 s simulated.
#   fleet sweep configs/sweeps/loss_delay.yaml
# Results in runs/sweep-loss-delay-<time>/: results.csv, results.md, figures/heatmap.png.
name: loss-delay
base: ../paper.yaml
duration: 30.0
set:
  # One link rule matching every link, so that the grid below has keys to set.
  faults: {links: [{match: "*"}]}
grid:
  faults.links[0].loss: [0.0, 0.3, 0.6, 0.9]     # probability that a message is lost
  faults.links[0].delay: [0.0, 0.1, 0.25, 0.5]   # s added to every message
seeds: 1
converged_below: 0.01   # max over the pairs of final E
