# PPO and co-optimisation settings (docs/spec/tasks.md). Deviations from SB3 defaults
# are marked; they trade nothing from the paper's settings for wall-clock on 2 CPU cores.
# origami-train passes every `ppo` entry to SB3's PPO by name (checked against its signature);
# `origami-train --set SECTION.KEY=VALUE` overrides any entry for one run.
n_envs: 64                    # batched envs, one solve_batch per step
ppo:
  learning_rate: [2.5e-4, 0.0]  # linear decay start -> end over the run's budget
  ent_coef: [0.02, 0.001]       # linear decay (EntropySchedule); two_obstacles overrides below
  clip_range: 0.2
  n_steps: 128                # per env per rollout (SB3 default 2048): 8192 steps/rollout, so the
                              #   design distribution gets ~490 updates in 4 M steps
  batch_size: 512             # SB3 default 64; fewer, larger minibatches are much faster on CPU
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  vf_coef: 0.5
  max_grad_norm: 0.5
policy:
  net_arch: [64, 64]          # policy and value MLPs
  activation: ReLU
  # Bounded exploration: SB3's state-independent log std grew to std 2-3.4 under the
  # entropy bonus while actions are clipped to [-1, 1]. It starts at std 0.5 and is clamped to
  # [0.05, 0.6] after every update (LogStdBound); null = unbounded (SB3's behaviour).
  log_std_init: -0.693
  log_std_bounds: [-3.0, -0.51]
normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
task_overrides:               # merged into `ppo` for that task
  two_obstacles: {ent_coef: [0.03, 0.001]}
coopt:                        # the paper's co-optimisation (--design coopt)
  mean0: 0.0                  # normalised coordinate, centre of [0.4, 2.5]
  std0: 0.577                 # that of a uniform over the range
  lr: 1.0e-3                  # Adam
coopt_mb:                     # the improved variant (--design coopt_mb): coopt, with these changes
  lr: 2.0e-3                  # design step; the warm-started distribution is already narrow
  warm_start: &warm_start     # model-based search for reaching designs (origami_ros.coopt.warm_start)
    population: 512           # (design, displacement) pairs per generation
    generations: 20
    elite_frac: 0.1
    std_floor: 0.1            # smallest design std after the search (normalised units)
    waypoints: 4              # path points solved and collision-checked per pair
    demo_max_mm: 5.0          # elite pairs kept as demonstrations when they score below this
  demo_start: &demo_start     # fit the policy's mean to the scripted demonstrations first
    epochs: 30
    lr: 1.0e-3
coopt_mb_steady:              # coopt_mb that keeps what the demo start gave (measured
                              #   on two_obstacles only, docs/sweep/results.md, tools/diag_demo_start.py)
  lr: 5.0e-5                  # 40x smaller design step: the policy is fitted to the warm-start
                              #   designs, and the drift of the design's mode alone took the
                              #   cloned policy from 0.6 to 9 mm in 0.3 M steps at 2e-3 (seed 1),
                              #   and from 0.5 to 3.0 mm in 1.2 M steps at 2e-4 (seed 4; 0.52 mm
                              #   on the warm-start design at that point)
  warm_start: *warm_start
  demo_start:
    <<: *demo_start
    freeze_obs_norm: true     # observation statistics frozen at the demonstrations' (running
                              #   ones drift, and the cloned network then sees other inputs)
    anchor:                   # DAPG-style: cloning steps on the demonstrations after every PPO
      lr: 1.0e-3              #   update (coopt.callbacks.DemoAnchor), Adam lr decaying
      decay: 1.0              #   linearly to 0 over this fraction of the budget
      epochs: 1               #   passes over the demonstrations per update
coopt_ws:                     # ablation: the design warm start only (no demonstrations)
  lr: 2.0e-3
  warm_start: *warm_start
library:                      # the any-goal controller (--design library --goal-library FILE)
  demo_start:                 # fit the policy's mean to scripted plan-following episodes first
    episodes: 512             # drawn from the goal library
    epochs: 30
    lr: 1.0e-3
# Domain randomisation: per episode the simulated arm differs from the design the
# policy observes. Half-widths of uniform errors. enabled: false = the exact design.
randomisation:
  enabled: true
  stiffness_abs: 0.05         # 2.5x the stiffness scheduler's default tolerance (0.02)
  stiffness_rel: 0.10         # fraction, per VSJ
  force_limit_rel: 0.05       # fraction, per arm
  kappa_rel: 0.05             # fraction, per arm (spherical-joint stiffness)
  tendon_offset_mm: 0.5       # tendon zero offset, per tendon
# Safety margin: a training step whose arm comes closer than margin_mm to an obstacle
# costs `cost` (reward units; a collision costs r_c = 10 and ends the episode). The success and
# collision rules keep the 1 mm clearance. cost: 0 switches it off.
safety:
  margin_mm: 3.0
  cost: 1.0
evaluation:                   # deterministic evaluation during training, kept in evals.csv
  every: 100000               # env steps between evaluations (0 = none)
  randomised_episodes: 16     # plus this many on randomised arms (when randomisation is on)
  seed: 1000                  # seed of those arms (the same arms at every evaluation)
  snapshot_every: 500000      # keep a policy snapshot in history/ this often (0 = never)
checkpoint_every: 200000      # env steps between periodic (atomic) checkpoints
