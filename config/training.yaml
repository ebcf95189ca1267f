# PPO and co-optimisation settings (../shared/spec/tasks.md). Deviations from SB3 defaults
# are marked; they trade nothing from the paper's settings for wall-clock on 2 CPU cores.
ppo:
  net_arch: [64, 64]          # policy and value MLPs, ReLU
  clip_range: 0.2
  learning_rate: [2.5e-4, 0.0]  # linear decay start -> end
  ent_coef: [0.02, 0.001]       # linear decay; two_obstacles overrides below
  n_envs: 32                  # batched envs, one solve_batch per step
  n_steps: 256                # per env per rollout (SB3 default 2048): 8192 steps/rollout, so the
                              #   design distribution gets ~500 updates in 4 M steps
  batch_size: 512             # SB3 default 64; fewer, larger minibatches are much faster on CPU
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  vf_coef: 0.5
  max_grad_norm: 0.5
normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0}
task_overrides:
  two_obstacles: {ent_coef: [0.03, 0.001]}
coopt:
  mean0: 0.0                  # normalised coordinate, centre of [0.4, 2.5]
  std0: 0.577                 # that of a uniform over the range
  lr: 1.0e-3                  # Adam
checkpoint_every: 200000      # env steps between periodic (atomic) checkpoints
