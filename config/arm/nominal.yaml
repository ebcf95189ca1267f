# The nominal arm (docs/spec/calibration.md): every key optional, a missing key is the nominal
# value of config/model.yaml / config/thermal.yaml. Copy this file for your arm, then fit it:
#   origami-calibrate plan / record / fit  (docs/calibration.md)
name: nominal
n_modules: 5
model:
  kappa: 0.5
  force_limit: 0.15
thermal:
  t_glass: 60.0
  s_rigid: 2.5
  s_soft: 0.4
  tau: 5.0
stiffness_scale: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
tendon_offset_mm: [0.0, 0.0, 0.0]
sensors:
  tip_noise_mm: 0.0
  temperature_noise_c: 0.0
  tension_noise_rel: 0.0
