# policy_node parameters, in generate_parameter_library's schema
# (origami_ros/node_support/parameter_schema.py reads it).
policy_node:
  checkpoint:
    type: string
    default_value: ""
    description: "Checkpoint directory (policy.zip, vecnormalize.pkl, design.json, config.yaml). Empty: the shipped checkpoints/one_obstacle/coopt."
    read_only: true
  arm_config:
    type: string
    default_value: ""
    description: "Arm file (docs/calibration.md) the controller uses as its model: the planner and the command guard plan and guard on its model, the observation's and the guard's stiffness is its curve at the measured /vsj_temperature, and tendon commands cross to the arm as D - tendon_offset_mm (reported commands back as + offset). Give the stiffness_scheduler the same file. Empty: the nominal model. Start-up only."
    read_only: true
  n_modules:
    type: int
    default_value: 5
    description: "Number of origami modules of the arm; the checkpoint must have been trained for it."
    read_only: true
    validation:
      bounds<>: [1, 20]
  rate_hz:
    type: double
    default_value: 10.0
    description: "Policy step rate (Hz)."
    validation:
      bounds<>: [0.1, 1000.0]
  input_timeout:
    type: double
    default_value: 0.5
    description: "Inputs older than this are stale: the node holds its last command (s). At most 5 s: a step must see the arm's state, not an old one."
    validation:
      bounds<>: [0.01, 5.0]
  goal:
    type: double_array
    default_value: []
    description: "Goal position (x, y, z) in frame_id (m). Empty: the checkpoint task's goal. goal_pose overrides it."
    validation:
      origami_ros::empty_or_fixed_size: [3]
      element_bounds<>: [-1.0, 1.0]
  frame_id:
    type: string
    default_value: base_link
    description: "Frame of tip_pose and goal_pose."
    validation:
      origami_ros::not_blank: []
  max_steps:
    type: int
    default_value: 0
    description: "Policy steps per episode; 0: the task's max_steps (config/tasks.yaml); -1: no limit."
    validation:
      bounds<>: [-1, 10000000]
  step_limit:
    type: double
    default_value: 0.005
    description: "Largest change of a tendon command per step, and largest difference from the arm's measured displacement (m); from 0.1 mm to 10 mm, and in effect at most the task's action_max (config/tasks.yaml, 5 mm: a full action)."
    validation:
      bounds<>: [0.0001, 0.01]
  d_max:
    type: double
    default_value: 0.0
    description: "Commands are clamped to [0, d_max] (m); 0: the model's d_max (config/model.yaml). At most the model's d_max. Read-only: a range lowered under a loaded arm cannot be obeyed at once without a jump, so it is set at start-up."
    read_only: true
    validation:
      bounds<>: [0.0, 1.0]
  resync_tolerance:
    type: double
    default_value: 0.0001
    description: "During an episode, any applied command received (tendon_<k>_command in joint_states) further than this from both the last and the previous command means the arm's state jumped (reset, restart, another publisher): the episode ends and the tendons are released (m)."
    validation:
      bounds<>: [0.0, 0.005]
  unapplied_timeout:
    type: double
    default_value: 1.0
    description: "While an episode runs or the tendons are released, states that keep showing another applied command (tendon_<k>_command) than the last one sent for this long: it is re-sent once (if still within step_limit of the applied command); not applied this long after that, the episode ends (episode_done, status 'done: command_unapplied: ...') and the node holds, sending nothing, until ~/restart (any goal: a new goal) (s). No off: an arm that refuses or loses commands never stalls an episode for ever."
    validation:
      bounds<>: [0.1, 3600.0]
  wait_state_updates:
    type: int
    default_value: 2
    description: "States of the last command the arm must report before the next step: joint_states whose tendon_<k>_command is that command, and as many tip_pose updates (0: step on whatever is latest)."
    validation:
      bounds<>: [0, 1000]
  stop_on_collision:
    type: bool
    default_value: true
    description: "End the episode when collision is true (as the training environment does)."
  command_guard:
    type: bool
    default_value: true
    description: "Pass every policy command through the command guard (origami_ros/guard/, settings in config/safety_shield.yaml): a shield that predicts the arm on the nominal model and keeps its clearance, and a terminal corrector on the measured tip error. false: the policy's command as it is."
    read_only: true
  warn_period:
    type: double
    default_value: 2.0
    description: "Shortest interval between two warnings about the same problem (s)."
    validation:
      bounds<>: [0.0, 3600.0]
  scene_file:
    type: string
    default_value: ""
    description: "Scene file (docs/scenes.md) whose boxes replace the task's obstacles for the planner and the guard; empty: the task's walls. A scene on /scene replaces it; a scene the arm already collides in is refused."
    read_only: true
  planner_time_limit:
    type: double
    default_value: 10.0
    description: "Any-goal checkpoints: time limit of the planner for a new goal (s); it runs in a worker thread."
    validation:
      bounds<>: [0.1, 600.0]
  release_tolerance:
    type: double
    default_value: 0.0005
    description: "Any-goal checkpoints: a tendon counts as released when its measured displacement is below this (m)."
    validation:
      bounds<>: [0.0, 0.01]
  stiffness_tolerance:
    type: double
    default_value: 0.02
    description: "Any-goal checkpoints: with stiffness_ready true, the episode may start once every measured VSJ stiffness is within this of the plan's (as the scheduler's default tolerance; model units; at most 0.2, a tenth of the stiffness range)."
    validation:
      bounds<>: [0.0, 0.2]
  arrival_hold_steps:
    type: int
    default_value: 3
    description: "The episode ends on arrival (done_reason 'arrived') once the measured tip was within the task's success_mm (3 mm) of the goal in the states of this many consecutive commands; the arm then holds its last command (docs/goals.md). 0: only max_steps (or a collision) ends an episode."
    validation:
      bounds<>: [0, 1000]
