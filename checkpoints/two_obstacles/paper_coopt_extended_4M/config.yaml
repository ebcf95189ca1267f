task: two_obstacles
design: coopt
n_modules: 5
seed: 0
timesteps: 4000000
training:
  ppo:
    net_arch:
    - 64
    - 64
    clip_range: 0.2
    learning_rate:
    - 0.00025
    - 0.0
    ent_coef:
    - 0.03
    - 0.001
    n_envs: 64
    n_steps: 128
    batch_size: 512
    n_epochs: 10
    gamma: 0.99
    gae_lambda: 0.95
    vf_coef: 0.5
    max_grad_norm: 0.5
  normalize:
    norm_obs: true
    norm_reward: true
    clip_obs: 10.0
  coopt:
    mean0: 0.0
    std0: 0.577
    lr: 0.01
  checkpoint_every: 100000
model:
  r: 17.8979
  h: 32.0
  phi: 0.17453292519943295
  b_min: 4.0
  plate_thickness: 1.5
  protrusion: 2.0
  outline_margin: 3.0
  kappa: 0.5
  s_min: 0.4
  s_max: 2.5
  force_limit: 0.15
  d_max: 170.0
  clearance: 1.0
