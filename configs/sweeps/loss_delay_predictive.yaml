# Does predicting the relative pose forward by the age of the reading let the column converge
# under delay? paper (24)-(25) against paper-predictive (robots/predictive.py), Section V
# (configs/paper.yaml) with Bernoulli loss and a fixed extra delay on every link: 2 x 3 x 3
# points, one seed, 30 s simulated each (docs/controllers.md shows both heatmaps).
#   fleet sweep configs/sweeps/loss_delay_predictive.yaml
# Results in runs/sweep-loss-delay-predictive-<time>/: results.csv, results.md,
# figures/heatmap_paper.png, figures/heatmap_paper-predictive.png.
name: loss-delay-predictive
base: ../paper.yaml
duration: 30.0
set:
  faults: {links: [{match: "*"}]}
grid:
  controller: [paper, paper-predictive]
  faults.links[0].loss: [0.0, 0.3, 0.6]      # probability that a message is lost
  faults.links[0].delay: [0.0, 0.1, 0.25]    # s added to every message
seeds: 1
converged_below: 0.01   # max over the pairs of final E
