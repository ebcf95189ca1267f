# Per-node ROS 2 parameters, in the --params-file format: used by the launch file
# (launch/origami_bringup.launch.py), by origami-bringup, and with
#   ros2 run origami_ros sim_node --ros-args --params-file config/nodes.yaml
# Only what differs from the nodes' defaults is listed (the defaults are declared once, in
# config/params/<node>.yaml; test/unit/test_config_files.py keeps repeats out); every parameter
# (type, range, description, default) is in docs/ros.md and `ros2 param describe`.
# Units: m, rad, s, degC, Hz (REP 103). The demo's overrides live in config/bringup.yaml.
# Keys are /**/<node> so the same file configures the nodes in any namespace (/arm1/sim_node).
/**/sim_node:
  ros__parameters:
    task: one_obstacle          # obstacles for /collision and /markers (the bringup uses the checkpoint's task)
    # the arm's own step guard (m): refuses a command more than this from the applied one, e.g. a
    # command in flight when /reset ran; at least policy_node's step_limit (the task's 5 mm):
    # origami-bringup and the launch file refuse less (origami_ros.nodes.check_cross_node)
    max_command_step: 0.005
/**/stiffness_scheduler:
  ros__parameters: {}
/**/policy_node:
  ros__parameters: {}
/**/episode_recorder:
  ros__parameters: {}
    # topics: not set here, so the default of config/params/episode_recorder.yaml applies: the
    # arm's state and command and the whole reconfiguration (heater setpoints, VSJ temperatures,
    # stiffness target, goal, planner status). Relative names: recorded in the
    # nodes' namespace (/arm1/tip_pose with namespace arm1).
