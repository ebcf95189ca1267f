# mock_arm parameters: the arm backend for wiring checks (docs/arm_contract.md): commands echoed
# as states, as ros2_control's mock components do; no physics.
mock_arm:
  n_modules:
    type: int
    default_value: 5
    description: "Number of stacked origami modules N."
    read_only: true
    validation:
      bounds<>: [1, 20]
  rate_hz:
    type: double
    default_value: 50.0
    description: "Publishing rate (Hz)."
    validation:
      bounds<>: [1.0, 1000.0]
  frame_id:
    type: string
    default_value: base_link
    description: "frame_id of every stamped message."
    validation:
      origami_ros::not_blank: []
  task:
    type: string
    default_value: ""
    description: "Accepted for compatibility with sim_node (the mock has no obstacles: collision is always false)."
    validation:
      origami_ros::known_task: []
  ambient:
    type: double
    default_from: thermal.ambient
    description: "Start and reset temperature of every VSJ (degC)."
    validation:
      bounds<>: [-20.0, 60.0]
  max_command_step:
    type: double
    default_value: 0.0
    description: "Refuse a tendon_command more than this from the echoed one (m); 0: no limit."
    validation:
      bounds<>: [0.0, 0.17]
  diagnostics_rate_hz:
    type: double
    default_value: 2.0
    description: "Rate of diagnostics (Hz)."
    validation:
      bounds<>: [0.1, 100.0]
  warn_period:
    type: double
    default_value: 2.0
    description: "Shortest interval between two warnings about the same problem (s)."
    validation:
      bounds<>: [0.0, 3600.0]
