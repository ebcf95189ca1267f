name: off-arm
model: {kappa: 0.6, force_limit: 0.17}
stiffness_scale: [1.1, 0.9, 1.0, 1.05, 0.95, 1.0, 1.0, 1.1, 0.9, 1.0, 1.0, 1.0, 0.9, 1.1, 1.0]
tendon_offset_mm: [1.5, -1.0, 0.5]
