# Reaching tasks and environment settings (docs/spec/tasks.md). Lengths in mm.
# goal_region: box (mm) from which goals are drawn at run time (any-goal planner/policy,
# docs/spec/tasks.md "Any goal"); not every goal in it is reachable.
# Obstacles: [x0, y_lo, y_hi, z_lo, z_hi] -- a rectangle in the plane x = x0.
# The y ranges and the first obstacle's z range are this project's choice (the paper gives
# the planes and the second obstacle's z range).
tasks:
  reach:
    goal: [-50.0, 0.0, 50.0]
    goal_region: {x: [-70.0, -30.0], y: [-20.0, 20.0], z: [30.0, 70.0]}
    obstacles: []
  one_obstacle:
    goal: [-50.0, 0.0, 50.0]
    goal_region: {x: [-70.0, -30.0], y: [-20.0, 20.0], z: [30.0, 70.0]}
    obstacles:
      - [-25.0, -30.0, 30.0, 0.0, 50.0]
  two_obstacles:
    goal: [-50.0, 0.0, 50.0]
    goal_region: {x: [-70.0, -30.0], y: [-20.0, 20.0], z: [30.0, 70.0]}
    obstacles:
      - [-25.0, -30.0, 30.0, 0.0, 50.0]
      - [-60.0, -30.0, 30.0, 135.0, 200.0]
env:
  n_modules: 5
  max_steps: 100            # episode length
  action_max_mm: 5.0        # largest change of each tendon per step
  d_max_mm: 170.0           # commanded displacements are kept in [0, d_max]
  success_mm: 3.0
  terminate_on_collision: true
  reward: {r_c: 10.0, r_s: 1.0, r_d: 1.0}
# Fixed-stiffness designs. S1/S4 are the paper's 4-module sets; *_5 extend them by one module.
designs:
  S1: [1.37, 1.65, 0.66, 1.30, 0.64, 0.97, 0.68, 2.28, 0.76, 0.42, 1.23, 1.06]
  S4: [2.50, 0.80, 0.80, 2.50, 0.80, 0.80, 2.50, 0.80, 0.80, 2.50, 0.80, 0.80]
  S1_5: [1.37, 1.65, 0.66, 1.30, 0.64, 0.97, 0.68, 2.28, 0.76, 0.42, 1.23, 1.06, 1.37, 1.65, 0.66]
  S4_5: [2.50, 0.80, 0.80, 2.50, 0.80, 0.80, 2.50, 0.80, 0.80, 2.50, 0.80, 0.80, 2.50, 0.80, 0.80]
