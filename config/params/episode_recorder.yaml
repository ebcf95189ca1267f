# episode_recorder parameters, in generate_parameter_library's schema
# (origami_ros/node_support/parameter_schema.py reads it). Topic names are resolved in the node's namespace
# (relative names such as tip_pose follow a namespace; absolute ones do not).
episode_recorder:
  topics:
    type: string_array
    default_value: [tip_pose, joint_states, tendon_command, vsj_stiffness, vsj_temperature, vsj_heater_setpoints, target_stiffness, goal_pose, goal_status, collision, stiffness_ready, episode_done, scene]
    description: "Topics to record (relative names resolve in the node's namespace): the arm's state, the command, and the reconfiguration (heater setpoints, VSJ temperatures, stiffness target, goal, planner status) and the scene (/scene boxes), so an episode reads back whole."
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
    description: "Directory of the episode files (created; a path that cannot be created or written is refused when set)."
    validation:
      origami_ros::creatable_dir: []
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
    default_value: 2.0
    description: "Keep recording this long after episode_done turns true (catches the final state, and a fault whose first symptom ended the episode, e.g. a broken heater wire: the joint's lost stiffness ends it, the host's no-rise check names it ~1 s later on the emulated bench; s)."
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
  scene:
    type: bool
    default_value: true
    description: "Also write the 3-D scene (viz/scene, foxglove_msgs/msg/SceneUpdate, built from plate_poses, tip_pose, vsj_stiffness, goal_pose and the obstacles: the task's walls, then the boxes of the latest /scene) so an episode file opens in Foxglove as a 3-D replay."
    read_only: true
  scene_rate_hz:
    type: double
    default_value: 10.0
    description: "Rate of the recorded scene (Hz)."
    validation:
      bounds<>: [0.5, 100.0]
  n_modules:
    type: int
    default_value: 5
    description: "Number of stacked origami modules N (for the scene; must match sim_node's)."
    read_only: true
    validation:
      bounds<>: [1, 20]
  task:
    type: string
    default_value: ""
    description: "Task in config/tasks.yaml whose obstacles and goal the scene draws (empty: none; goal_pose overrides the goal)."
    read_only: true
    validation:
      origami_ros::known_task: []
  frame_id:
    type: string
    default_value: base_link
    description: "Frame of the recorded scene (the arm's base, sim_node's frame_id)."
    read_only: true
    validation:
      origami_ros::not_blank: []
  mid_episode_mm:
    type: double
    default_value: 0.5
    description: "A file whose first joint_states show a tendon pulled by more than this (mm) starts mid-episode (the recorder was restarted during one): its metadata says so."
    validation:
      bounds<>: [0.0, 170.0]
