# hardware_node parameters (origami_ros/param_schema.py reads it): the arm backend on the real
# devices (docs/hardware.md, docs/arm_contract.md). Nothing is opened by default: it refuses to
# start without servo_port, heater_port and arm_config.
hardware_node:
  n_modules:
    type: int
    default_value: 5
    description: "Number of stacked origami modules N (must match the arm file's n_modules)."
    read_only: true
    validation:
      bounds<>: [1, 20]
  rate_hz:
    type: double
    default_value: 50.0
    description: "Control period: one servo read, one heater exchange, one estimate and the state published per period (Hz)."
    validation:
      bounds<>: [1.0, 500.0]
  frame_id:
    type: string
    default_value: base_link
    description: "frame_id of every stamped message."
    validation:
      origami_ros::not_blank: []
  task:
    type: string
    default_value: ""
    description: "Task in config/tasks.yaml whose obstacles and goal are used for collision and markers; empty: none."
    validation:
      origami_ros::known_task: []
  arm_config:
    type: string
    default_value: ""
    description: "The arm file (docs/spec/calibration.md): the model the estimator solves, the force limit (current limit), the thermoplastic curve. Required: the node refuses to start without it (config/arm/nominal.yaml is the nominal arm)."
    read_only: true
  hardware_config:
    type: string
    default_value: ""
    description: "The hardware configuration (servo IDs, spools, directions, gear, baud, watchdogs, heater checks, tracker topic/transform/age); empty: config/hardware.yaml."
    read_only: true
  servo_port:
    type: string
    default_value: ""
    description: "Serial port of the Dynamixel bus (e.g. /dev/ttyUSB0); overrides servo_bus.port. Required."
    read_only: true
  heater_port:
    type: string
    default_value: ""
    description: "Serial port of the heater board (e.g. /dev/ttyACM0); overrides heater_board.port. Required."
    read_only: true
  port_wait_s:
    type: double
    default_value: 0.0
    description: "Wait this long for the port paths to appear before refusing (s; the launch file's backend:=emulated starts the emulators beside this node)."
    read_only: true
    validation:
      bounds<>: [0.0, 600.0]
  home:
    type: bool
    default_value: true
    description: "Home the tendons at start-up (slack, then the tension threshold) before any command is accepted; false trusts the configured zeros."
    read_only: true
  tracker_required:
    type: bool
    default_value: false
    description: "The episode needs the tracker: a stale tracker is a fault (safe state) instead of a WARN with the model's estimate; or'ed with tracker.required of the hardware config. May change at run time (an episode that needs the tracker sets it)."

  setpoint_min:
    type: double
    default_from: thermal.setpoint_min
    description: "Lowest heater setpoint; lower ones are clamped with a warning (degC)."
    validation:
      bounds<>: [0.0, 150.0]
  setpoint_max:
    type: double
    default_from: thermal.setpoint_max
    description: "Highest heater setpoint; higher ones are clamped with a warning (degC)."
    validation:
      bounds<>: [0.0, 150.0]
  max_command_step:
    type: double
    default_value: 0.0
    description: "Refuse a tendon_command more than this from the command the servos hold (m); 0: no limit (config/nodes.yaml sets 0.005)."
    validation:
      bounds<>: [0.0, 0.17]
  immediate_command:
    type: bool
    default_value: true
    description: "Run a period (read, estimate, publish) as soon as a command was written (at most one extra per period)."
  clearance:
    type: double
    default_value: 1.0
    description: "Collision clearance for collision (mm), on the estimated plate poses."
    validation:
      bounds<>: [0.0, 100.0]
  marker_rate_hz:
    type: double
    default_value: 10.0
    description: "Rate of markers (Hz; 0 disables them)."
    validation:
      bounds<>: [0.0, 1000.0]
  diagnostics_rate_hz:
    type: double
    default_value: 2.0
    description: "Rate of diagnostics (Hz; a level change is published at once)."
    validation:
      bounds<>: [0.1, 100.0]
  warn_period:
    type: double
    default_value: 2.0
    description: "Shortest interval between two warnings about the same problem (s)."
    validation:
      bounds<>: [0.0, 3600.0]
