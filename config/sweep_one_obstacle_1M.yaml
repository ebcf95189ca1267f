# one_obstacle coopt_mb at a quarter of the paper's budget (1 M steps), seeds 0-4: the session
# could not afford five 4 M runs; the paper's budget is an upper bound, so success here is
# success within it. Run: origami-sweep config/sweep_one_obstacle_1M.yaml --workers 2
out: runs/sweep_1M
results: docs/sweep_one_obstacle_1M
workers: 2
tasks:
  one_obstacle: {timesteps: 1000000}
methods:
  coopt_mb: {seeds: [0, 1, 2, 3, 4]}
grid: {}
train_args: []
env: {}
