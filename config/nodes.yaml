# Per-node ROS 2 parameters, in the --params-file format: used by the launch file
# (launch/origami_bringup.launch.py), by origami-bringup, and with
#   ros2 run origami_ros sim_node --ros-args --params-file config/nodes.yaml
# Only what differs from, or is worth seeing next to, the nodes' built-in defaults is listed; every
# parameter (type, range, description) is in docs/ros.md and `ros2 param describe`.
# Units: m, rad, s, degC, Hz (REP 103). The demo's overrides live in config/bringup.yaml.
# Keys are /**/<node> so the same file configures the nodes in any namespace (/arm1/sim_node).
/**/sim_node:
  ros__parameters:
    n_modules: 5
    rate_hz: 50.0
    frame_id: base_link
    task: one_obstacle          # obstacles for /collision and /markers (the bringup uses the checkpoint's task)
    marker_rate_hz: 10.0
    # the arm's own step guard (m): refuses a command more than this from the applied one, e.g. a
    # command in flight when /reset ran; at least policy_node's step_limit (the task's 5 mm):
    # origami-bringup and the launch file refuse less (origami_ros.nodes.check_cross_node)
    max_command_step: 0.005
/**/stiffness_scheduler:
  ros__parameters:
    n_modules: 5
    tolerance: 0.02
    settle_time: 1.0
    input_timeout: 1.0
/**/policy_node:
  ros__parameters:
    n_modules: 5
    rate_hz: 10.0
    input_timeout: 0.5
    wait_state_updates: 2
    stop_on_collision: true
    # a command the arm does not apply (refused, e.g. sim_node max_command_step below step_limit,
    # or lost) is re-sent after this long, and this long after that the episode ends with
    # 'command_unapplied' and the node holds until ~/restart (s; docs/safety.md)
    unapplied_timeout: 1.0
/**/episode_recorder:
  ros__parameters:
    # topics: not set here, so the default of config/params/episode_recorder.yaml applies: the
    # arm's state and command and the whole reconfiguration (heater setpoints, VSJ temperatures,
    # stiffness target, goal, planner status). Relative names: recorded in the
    # nodes' namespace (/arm1/tip_pose with namespace arm1).
    output_dir: episodes
    file_prefix: episode
    auto_start: true
    episode_done_topic: episode_done
