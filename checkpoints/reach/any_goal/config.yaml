task: reach
design: library
n_modules: 5
seed: 0
timesteps: 250000
history: []
training:
  n_envs: 64
  ppo:
    learning_rate:
    - 5.0e-05
    - 0.0
    ent_coef:
    - 0.0
    - 0.0
    clip_range: 0.2
    n_steps: 128
    batch_size: 512
    n_epochs: 10
    gamma: 0.99
    gae_lambda: 0.95
    vf_coef: 0.5
    max_grad_norm: 0.5
  policy:
    net_arch:
    - 64
    - 64
    activation: ReLU
    log_std_init: -2.3
    log_std_bounds:
    - -3.0
    - -0.51
  normalize:
    norm_obs: true
    norm_reward: true
    clip_obs: 10.0
  coopt:
    mean0: 0.0
    std0: 0.577
    lr: 0.001
  coopt_mb:
    lr: 0.002
    warm_start: &id001
      population: 512
      generations: 20
      elite_frac: 0.1
      std_floor: 0.1
      waypoints: 4
      demo_max_mm: 5.0
    demo_start:
      epochs: 30
      lr: 0.001
  coopt_mb_steady:
    lr: 5.0e-05
    warm_start: *id001
    demo_start:
      epochs: 30
      lr: 0.001
      freeze_obs_norm: true
      anchor:
        lr: 0.001
        decay: 1.0
        epochs: 1
  coopt_ws:
    lr: 0.002
    warm_start: *id001
  library:
    demo_start:
      episodes: 512
      epochs: 30
      lr: 0.001
  randomisation:
    enabled: false
    stiffness_abs: 0.05
    stiffness_rel: 0.1
    force_limit_rel: 0.05
    kappa_rel: 0.05
    tendon_offset_mm: 0.5
  safety:
    margin_mm: 3.0
    cost: 1.0
  evaluation:
    every: 50000
    randomised_episodes: 16
    seed: 1000
    snapshot_every: 500000
  checkpoint_every: 200000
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
