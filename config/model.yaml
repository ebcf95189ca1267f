# Forward model parameters (docs/spec/model.md). Lengths in mm, angles in degrees here
# (converted to radians by origami_ros.model.params), stiffness unitless (paper's relative values).
r: 17.8979            # circumradius of the joint-point triangle
h: 32.0               # distance between bottom and top joint planes at rest
phi_deg: 10.0         # pre-twist of the top joints at rest
b_min: 4.0            # smallest chord of a folded diagonal
plate_thickness: 1.5
protrusion: 2.0
outline_margin: 3.0   # plate outline circumradius = r + outline_margin (collision only)
kappa: 0.5            # spherical-joint bending stiffness
s_min: 0.4            # VSJ stiffness range
s_max: 2.5
force_limit: 0.15     # F_l, model units per mm
d_max: 170.0          # tendon displacement range [0, d_max] mm
clearance: 1.0        # collision clearance (link radius), mm
# Solver numerics (see origami_ros.model.solver docstring)
solver:
  substep_mm: 5.0     # largest tendon change per internal continuation increment
  max_iter: 60        # Newton iterations per increment
  tol_kkt: 1.0e-9     # stationarity / complementarity tolerance (model units per mm)
  tol_feas: 1.0e-8    # tendon-constraint tolerance (mm)
