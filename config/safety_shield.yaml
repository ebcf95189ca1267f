# Command guard of the closed loop (origami_ros/safety_shield.py): what a controller sends is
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
  # count a predicted approach to an obstacle 1 + approach_factor times (ablation knob; 0 = off)
  approach_factor: 0.0
corrector:
  enabled: true
  # damped least squares on the measured tip error takes over this close to the goal (mm)
  radius_mm: 10.0
  gain: 0.8
  damping: 0.05
  # hold within this distance of the goal (mm)
  deadband_mm: 0.1
