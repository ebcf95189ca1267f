# episode_recorder parameters, in generate_parameter_library's schema
# (origami_ros/param_schema.py reads it). Topic names are resolved in the node's namespace
# (relative names such as tip_pose follow a namespace; absolute ones do not).
episode_recorder:
  topics:
    type: string_array
    default_value: [tip_pose, joint_states, tendon_command, vsj_stiffness, collision, stiffness_ready]
    description: "Topics to record (relative names resolve in the node's namespace)."
    read_only: true
    validation:
      origami_ros::topic_names: []
      unique<>: []
  topic_types:
    type: string_array
    default_value: []
    description: "Optional types given up front, \"topic=pkg/msg/Type\" each; other topics take the type from the ROS graph. A change applies to topics not subscribed yet."
    validation:
      origami_ros::topic_types: []
  output_dir:
    type: string
    default_value: episodes
    description: "Directory of the episode files (created)."
    validation:
      origami_ros::not_blank: []
  file_prefix:
    type: string
    default_value: episode
    description: "File name prefix."
    validation:
      origami_ros::not_blank: []
  auto_start:
    type: bool
    default_value: true
    description: "Start an episode at start-up (else wait for start_episode)."
    read_only: true
  episode_done_topic:
    type: string
    default_value: episode_done
    description: "std_msgs/Bool topic whose true ends the episode after stop_delay (empty: don't listen)."
    read_only: true
  stop_delay:
    type: double
    default_value: 0.5
    description: "Keep recording this long after episode_done turns true (catches the final state; s)."
    validation:
      bounds<>: [0.0, 3600.0]
  chunk_size:
    type: int
    default_value: 262144
    description: "MCAP chunk size (uncompressed bytes)."
    validation:
      bounds<>: [1024, 67108864]
  flush_period:
    type: double
    default_value: 1.0
    description: "A chunk is closed and flushed to disk at least this often (what a killed process can lose; s)."
    validation:
      bounds<>: [0.01, 3600.0]
  discovery_period:
    type: double
    default_value: 0.5
    description: "How often topics without a known type are looked up in the graph (s)."
    validation:
      bounds<>: [0.01, 60.0]
  warn_period:
    type: double
    default_value: 2.0
    description: "Shortest interval between two warnings about the same problem (s)."
    validation:
      bounds<>: [0.0, 3600.0]
