# live_view parameters, in generate_parameter_library's schema (origami_ros/node_support/parameter_schema.py
# reads it). Topic names are resolved in the node's namespace.
live_view:
  host:
    type: string
    default_value: 127.0.0.1
    description: "Address the Foxglove WebSocket server binds to (0.0.0.0: every interface)."
    read_only: true
    validation:
      origami_ros::not_blank: []
  port:
    type: int
    default_value: 8765
    description: "Port of the Foxglove WebSocket server (0: any free port, logged at start-up)."
    read_only: true
    validation:
      bounds<>: [0, 65535]
  n_modules:
    type: int
    default_value: 5
    description: "Number of stacked origami modules N (must match sim_node's)."
    read_only: true
    validation:
      bounds<>: [1, 20]
  task:
    type: string
    default_value: ""
    description: "Task in config/tasks.yaml whose obstacles and goal are drawn (empty: none; goal_pose overrides the goal)."
    read_only: true
  frame_id:
    type: string
    default_value: base_link
    description: "Frame of the scene and parent of the plate_<i> / tip transforms."
    read_only: true
    validation:
      origami_ros::not_blank: []
  colour_by:
    type: string
    default_value: stiffness
    description: "What colours the VSJ chords: stiffness (blue rigid ... red soft) or temperature (blue cold ... red hot)."
    validation:
      one_of<>: [[stiffness, temperature]]
  scene_rate_hz:
    type: double
    default_value: 10.0
    description: "Rate of the 3-D scene and transforms (Hz; the plot channels follow their topics)."
    validation:
      bounds<>: [0.5, 100.0]
  trail_length:
    type: int
    default_value: 500
    description: "Tip positions kept for the trail."
    read_only: true
    validation:
      bounds<>: [1, 100000]
  status_topic:
    type: string
    default_value: goal_status
    description: "std_msgs/String topic with the planner's JSON status (shown on the planner_status channel)."
    read_only: true
    validation:
      origami_ros::not_blank: []
  warn_period:
    type: double
    default_value: 2.0
    description: "Shortest interval between two warnings about the same problem (s)."
    validation:
      bounds<>: [0.0, 3600.0]
