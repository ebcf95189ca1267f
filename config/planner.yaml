# Settings of the inverse-design planner (origami_ros.design.planner.plan_reach; the method is
# described in docs/any_goal.md and the planner's module docstring). Read by
# origami_ros.design.settings.load_planner_settings; plan_reach's keyword arguments override the
# first group per call.

# --- per-call defaults (plan_reach keyword arguments) ---
time_limit_s: 10.0          # wall-clock budget of one goal, s
n_starts: 6                 # library entries the plain stage refines at least
force_margin: 0.2           # robust plans: every tendon below (1 - this) of the force limit
clearance_margin_mm: 1.0    # robust plans: path clearance beyond the 1 mm collision clearance
plain_clearance_mm: 0.5     # plain plans' path margin: at least the guard's shield margin
scenarios: 8                # perturbed arms each candidate is scored on (0: no scoring)
design_search_s: 6.0        # fragile plan: at most this long CMA-ES on its design, s

# --- robust stage ---
robust_time_share: 0.5      # share of the time limit the robust stage may use
robust_starts: 16           # robust library entries refined per round
robust_iter: 40             # their Levenberg-Marquardt iterations
continuation_step: 0.05     # force-margin step of the continuation from the plain plan

# --- scenario scoring ---
scenario_rel: 0.10          # relative stiffness error of a perturbed arm (half-width)
scenario_abs: 0.05          # absolute stiffness error (half-width)
scenario_tol_mm: 2.0        # a perturbed arm counts within this of the goal, mm
scenario_clearance_mm: 0.5  # ... with its path this far beyond the collision clearance, mm
scenario_iter: 5            # Gauss-Newton steps on D per perturbed arm
scenario_candidates: 3      # refine until this many starts converge; polish this many
scenario_scored: 6          # the converged candidates closest to the goal that are scored
scenario_good: 0.75         # a plan rated robust scores at least this
scenario_rounds: 2          # rounds of robust_starts library starts while the best is fragile

# --- design search (CMA-ES on a fragile plan's design) ---
design_search_sigma: 0.3    # initial step in the design range scaled to [-1, 1]
design_search_pop: 12       # designs a generation
design_search_patience: 24  # stop after this many generations in a row without a better score (0: only the budget / a perfect score)

# --- global fallback (CMA-ES over (S, D) when no library start gives a plan) ---
cma_tolx: 0.1               # stop once every CMA-ES step is below this (scaled [-1, 1]) ...
cma_patience: 10            # ... and the closest tip has not improved for this many generations (tolx 0: no stop)
cma_local_mm: 10.0          # start it at the closest collision-free candidate when that came this close, mm (0: always global)
cma_local_sigma: 0.05       # ... with this step (scaled [-1, 1]; the global start is the middle with 0.5)
