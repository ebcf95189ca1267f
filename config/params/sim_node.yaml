# sim_node parameters, in generate_parameter_library's schema (origami_ros/node_support/
# parameter_schema.py reads it; the tables of docs/ros.md, `ros2 param describe` and the refusal
# messages come from here).
sim_node:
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
    description: "Simulation and publishing rate (Hz)."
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
    description: "Task in config/tasks.yaml whose obstacles and goal are used for collision and markers; empty: no obstacles, no goal."
    validation:
      origami_ros::known_task: []
  arm_config:
    type: string
    default_value: ""
    description: "Arm file (docs/calibration.md, schema of config/arm/nominal.yaml) whose physics (model overrides, thermal curve and time constant, stiffness_scale, tendon offsets) and sensor noise the node simulates; empty: the nominal arm. With an arm file its thermal block replaces tau. Start-up only."
    read_only: true
  noise_seed:
    type: int
    default_value: 0
    description: "Seed of the simulated sensors' noise (the arm file's sensors block). Start-up only."
    read_only: true
  scene_file:
    type: string
    default_value: ""
    description: "Scene file (docs/scenes.md) whose boxes replace the task's obstacles; empty: the task's walls. A scene received on /scene replaces it; a scene the arm already collides in is refused."
  tau:
    type: double
    default_from: thermal.tau
    description: "Time constant of the VSJ temperature lag behind the heater setpoint (s); default from config/thermal.yaml."
    validation:
      bounds<>: [0.001, 1000.0]
  ambient:
    type: double
    default_from: thermal.ambient
    description: "Ambient temperature: start and reset value of every VSJ temperature and heater setpoint (degC); default from config/thermal.yaml."
    validation:
      bounds<>: [-20.0, 60.0]
  setpoint_min:
    type: double
    default_from: thermal.setpoint_min
    description: "Lowest safe heater setpoint; lower setpoints are clamped with a warning (degC); default from config/thermal.yaml."
    validation:
      bounds<>: [0.0, 150.0]
  setpoint_max:
    type: double
    default_from: thermal.setpoint_max
    description: "Highest safe heater setpoint; higher setpoints are clamped with a warning (degC); default from config/thermal.yaml. Must be above setpoint_min."
    validation:
      bounds<>: [0.0, 150.0]
  initial_stiffness:
    type: double_array
    default_value: []
    description: "Optional start stiffness (1 value for all VSJs, or 3N): the joints start at (and the heaters hold) the temperatures of these stiffnesses. Empty: all joints at ambient. Start-up only."
    read_only: true
    validation:
      element_bounds<>: [0.4, 2.5]
  clearance:
    type: double
    default_value: 1.0
    description: "Collision clearance (link radius) for collision (mm)."
    validation:
      bounds<>: [0.0, 100.0]
  immediate_command:
    type: bool
    default_value: true
    description: "Run a tick (solve and publish) as soon as a changed tendon_command arrives and restart the rate_hz period from there, so the command-to-pose latency is the solve time, not up to one period (capped by immediate_min_interval)."
  immediate_min_interval:
    type: double
    default_value: 0.5
    description: "Least time between two ticks run on a command's arrival (immediate_command), in periods of rate_hz: with 0.5 every command at least half a period after the previous one is solved on arrival and the node never ticks more than twice a period; 1.0 (the older cap) makes about half of the commands of a stream at rate_hz with a random phase wait for the timer."
    validation:
      bounds<>: [0.0, 10.0]
  max_command_step:
    type: double
    default_value: 0.0
    description: "Refuse (keep the applied command, rate-limited warning) a tendon_command that differs from the command the arm applies (tendon_<k>_command) by more than this on any tendon (m): the arm's own guard against a jump, e.g. a command still in flight when /reset ran. 0: no limit. At least policy_node's step limit (origami-bringup and the launch file refuse less); config/nodes.yaml sets 0.005."
    validation:
      bounds<>: [0.0, 0.17]
  marker_rate_hz:
    type: double
    default_value: 10.0
    description: "Rate of markers (Hz; 0 disables them)."
    validation:
      bounds<>: [0.0, 1000.0]
  cold_stall_warning:
    type: bool
    default_value: true
    description: "Warn (at most every 10 s) when a tendon command stalls every pulled tendon at the force limit while all joints are rigid (cold, not heated): the tip does not move until the joints are heated (vsj_heater_setpoints, or a stiffness_scheduler target)."
  warn_period:
    type: double
    default_value: 2.0
    description: "Shortest interval between two warnings about the same problem (s)."
    validation:
      bounds<>: [0.0, 3600.0]
