# The multi-seed sweep behind the results table of docs/learning.md (origami-sweep config/sweep.yaml).
# Trials are queued methods-first (as listed), then seed, then task; one training per trial.
out: runs/sweep               # trial checkpoints: <out>/<task>/<method>/seed<k>/
results: docs/sweep           # docs/sweep/results.md, results.json, img/sweep_<task>.png
workers: 1                    # concurrent trials on local Ray (2 shared cores here)
tasks:
  two_obstacles: {timesteps: 2000000}   # the paper's budgets
  one_obstacle: {timesteps: 4000000}
methods:
  coopt_mb: {seeds: [0, 1, 2, 3, 4]}    # improved co-optimisation, domain randomisation on
  coopt: {seeds: [0, 1, 2]}             # the paper's co-optimisation (baseline), same randomisation
  coopt_lr1e-2:                         # the same with the design lr of the shipped paper run
    design: coopt                       #   (its command.txt: --design-lr 0.01; spec default 1e-3)
    set: {coopt.lr: 0.01}
    seeds: [0, 1, 2]
  coopt_mb_steady: {seeds: [0, 1, 2, 3, 4]}   # coopt_mb keeping its demo start (both tasks)
  S1: {seeds: [0, 1, 2]}                # fixed designs, the same randomisation
  S4: {seeds: [0, 1, 2]}
grid: {}                      # e.g. {coopt_mb.lr: [1.0e-3, 2.0e-3]} -> one trial per value
train_args: []                # extra origami-train arguments for every trial
env: {}                       # extra environment variables for the trials (e.g. PYTHONPATH)
