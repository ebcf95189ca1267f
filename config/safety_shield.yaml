# Command guard of the closed loop (origami_ros/guard/): what a controller sends is
# checked on the nominal model before it goes out. Used by the offline evaluations
# (origami-eval, origami-paper robustness, python -m origami_ros.design.evaluate,
# origami-reach) and by policy_node (parameter command_guard). Both parts can be switched off.
shield:
  enabled: true
  # the predicted arm keeps this much beyond the 1 mm collision clearance (mm); where it is
  # already closer, a command may not bring it closer
  margin_mm: 0.5
  # fractions of the proposed step tried (with one or two tendons held as well), largest first;
  # holding the command is always safe
  scales: [1.0, 0.5, 0.25]
  # forward kinematics of the measured chords must reproduce the measured tip to this (mm),
  # else the state is not trusted and the command is held
  fk_tolerance_mm: 1.0
  # predict also with the design scaled by 1 -+ ensemble_rel (a softer and a stiffer arm) and
  # keep the smallest predicted distance: the real arm's stiffness is never the design's
  ensemble_rel: 0.2
  # count a predicted approach to an obstacle 1 + approach_factor times: the real arm's motion
  # under stiffness error can exceed every predictor's. 1.0: with
  # 0, one_obstacle/any_goal + guard touched the wall once in 32 episodes at +-0.10 abs (a 2.5 mm
  # corrector step 1.9 mm from the goal, predicted 1.64 mm clear); with 1.0 none do, at no cost
  # in success on the 32-goal levels exact, +-0.05, +-0.10, +-0.15 abs and +-10 % of either
  # obstacle task (any-goal and coopt checkpoints). 0 = off (ablation row in docs/any_goal.md)
  approach_factor: 1.0
corrector:
  enabled: true
  # damped least squares on the measured tip error takes over this close to the goal (mm)
  radius_mm: 10.0
  gain: 0.8
  damping: 0.05
  # hold within this distance of the goal (mm)
  deadband_mm: 0.1
  # the Jacobian of the damped least squares: 'measured' = at the measured chords with the
  # tendon modes read from them (under stiffness error the nominal equilibrium of the
  # same command has other chords on their bounds and other stalled tendons, so its Jacobian
  # points the wrong way); 'nominal' = at the nominal model's equilibrium (the older corrector)
  jacobian: measured
  # a tendon whose measured face shortening is short of its command by more than this is
  # stalled, beyond it by more is slack (mm; above the 0.5 mm tendon zero offsets of training).
  # Within it, a tendon short of its command whose measured statics say it pulls at
  # >= stall_ratio of the force limit is stalled too
  tendon_tolerance_mm: 1.0
  stall_ratio: 0.9
  # once engaged, the corrector keeps the arm out to release_factor * radius_mm (hysteresis);
  # it also engages out there when the policy idles: idle_steps proposals in a row that move
  # no tendon more than idle_step_mm (mm) (a policy that stops 10-11 mm short on a perturbed
  # arm, seen on 2 of 32 held-out goals)
  release_factor: 2.0
  idle_steps: 3
  idle_step_mm: 0.25
  # judge each corrector step by the measured error it gave: undo a step that did not reduce
  # it and halve the step; double it after one that did (up to the step limit); hold the best
  # command once the step is below min_step_mm (mm)
  trust_region: true
  min_step_mm: 0.02
