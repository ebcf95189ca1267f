# stiffness_scheduler parameters, in generate_parameter_library's schema
# (origami_ros/node_support/parameter_schema.py reads it).
stiffness_scheduler:
  n_modules:
    type: int
    default_value: 5
    description: "Number of origami modules N (3N VSJs)."
    read_only: true
    validation:
      bounds<>: [1, 20]
  arm_config:
    type: string
    default_value: ""
    description: "Arm file (docs/calibration.md): a target's heater setpoints are on its thermoplastic curve and stiffness_scale, and the joints are ready when its stiffness of the measured /vsj_temperature meets what those setpoints give (the target where a joint can reach it). Empty: the nominal curve and /vsj_stiffness. Start-up only."
    read_only: true
  target_stiffness:
    type: double_array
    default_value: []
    description: "Target stiffness: 1 value for every VSJ or 3N values ordered like S. Empty: use design_file (or wait for target_stiffness on the topic)."
    validation:
      element_bounds<>: [0.4, 2.5]
  design_file:
    type: string
    default_value: ""
    description: "A checkpoint's design.json (key 'stiffness') or the checkpoint directory holding it; used when target_stiffness is empty."
    validation:
      origami_ros::design_file: []
  tolerance:
    type: double
    default_value: 0.02
    description: "A VSJ is at its target when |stiffness - target| <= tolerance (at most 0.2, a tenth of the stiffness range: a wider one calls any stiffness ready)."
    validation:
      bounds<>: [1.0e-6, 0.2]
  settle_time:
    type: double
    default_value: 1.0
    description: "How long every VSJ must stay within tolerance before stiffness_ready turns true (s)."
    validation:
      bounds<>: [0.0, 600.0]
  load_threshold:
    type: double
    default_value: 0.001
    description: "A tendon tension above this means the tendons carry load: stiffness changes wait (model units per mm)."
    validation:
      bounds<>: [0.0, 1.0]
  displacement_threshold:
    type: double
    default_value: 0.0005
    description: "A tendon displacement above this means the tendon is not released: stiffness changes wait (m; at most 5 mm: a tendon pulled further is loaded)."
    validation:
      bounds<>: [0.0, 0.005]
  input_timeout:
    type: double
    default_value: 1.0
    description: "joint_states older than this cannot prove the tendons are released (the scheduler waits); vsj_stiffness older than this makes stiffness_ready false (s; at most 10 s)."
    validation:
      bounds<>: [0.01, 10.0]
  startup_timeout:
    type: double
    default_value: 10.0
    description: "After start, stiffness_ready stays unpublished (undecided) until the first vsj_stiffness arrives, for at most this long (s); then it is false. A restarted scheduler whose joints meet the target so never publishes a false readiness."
    validation:
      bounds<>: [0.0, 3600.0]
  rate_hz:
    type: double
    default_value: 20.0
    description: "Rate of the readiness check (Hz)."
    validation:
      bounds<>: [0.5, 1000.0]
  republish_period:
    type: double
    default_value: 1.0
    description: "Applied setpoints are republished this often (keeps late-starting heaters/simulators in step; s, 0: only on change)."
    validation:
      bounds<>: [0.0, 3600.0]
  warn_period:
    type: double
    default_value: 2.0
    description: "Shortest interval between two warnings about the same problem (s)."
    validation:
      bounds<>: [0.0, 3600.0]
