# The physical arm's devices (docs/hardware.md): the Dynamixel servo bus of the tendons, the heater
# board of the VSJs and the tip tracker. Read by origami_ros.hardware.config (every key is checked;
# a bad value is refused naming the key). Ports are deliberately empty: the hardware backend
# refuses to start until a person names them (--port / --heater-port, or the node parameters).
servo_bus:
  port: ""                     # e.g. /dev/ttyUSB0 (U2D2); required for --backend hardware
  baud: 1000000                # 57600 .. 4000000, the servos' Baud Rate register must match
  latency_timer_ms: 16         # USB-serial latency (FTDI default 16; 1 after `echo 1 > .../latency_timer`)
  mode: current_based_position # or extended_position (then the current limit is not enforced by the mode)
  bus_watchdog_ms: 100         # servos stop when the host is silent this long (20 ms units, 20..2540)
  return_delay_us: 0           # Return Delay Time register (2 us units), checked before torque on
  comm_fail_periods: 3         # consecutive failed reads (timeout / corrupt) that make a fault
  current_unit_ma: 2.69        # X-series Present Current / Current Limit unit (XM430: 2.69 mA)
  max_current_limit: 1193      # the model's largest Current Limit register value (XM430-W350)
  tension_per_amp: 0.1         # tendon tension (model units per mm) per A of motor current (calibrated)
  position_jump_mm: 100.0      # a present position this far from the last one in one period: position lost
  profile_velocity_mm_s: 0.0   # tendon speed cap written to Profile Velocity (0: the servo's own top speed, XM430-W350 ~48 mm/s on a 10 mm spool)
  tendons:                     # one per tendon, in the model's order (tendon_1..3)
    - {id: 1, spool_radius_mm: 10.0, direction: 1, gear: 1.0, zero: 0}
    - {id: 2, spool_radius_mm: 10.0, direction: 1, gear: 1.0, zero: 0}
    - {id: 3, spool_radius_mm: 10.0, direction: 1, gear: 1.0, zero: 0}
heater_board:
  port: ""                     # e.g. /dev/ttyACM0; required for --backend hardware
  baud: 115200
  watchdog_ms: 150             # the board switches every heater off when the host is silent this long
  read_timeout_ms: 20          # one request's reply
  comm_fail_s: 0.08            # no valid reply for this long: board silent (a fault)
  hard_max_c: 100.0            # any reading above: runaway, whatever the setpoint
  runaway_margin_c: 15.0       # above setpoint + margin and still rising: runaway
  runaway_window_s: 0.5        # ... "still rising" measured over this window
  no_rise_c: 2.0               # heating must raise the temperature this much ...
  watch_period_s: 20.0         # ... within this period (3-D printer firmware's heating watch)
  hysteresis_c: 4.0            # "heating" = temperature below setpoint by more than this
  thermistor_min_c: -10.0      # readings outside [min, max]: thermistor open or shorted
  thermistor_max_c: 150.0
tracker:
  topic: tracker/tip_pose      # geometry_msgs/PoseStamped, in the tracker's own frame (relative name)
  frame_id: tracker            # the frame the tracker's poses must carry
  # fixed transform tracker frame -> base_link: p_base = R(rotation_xyzw) p_tracker + translation_m
  translation_m: [0.0, 0.0, 0.0]
  rotation_xyzw: [0.0, 0.0, 0.0, 1.0]
  max_age_s: 0.2               # older: stale, the model's estimate is published instead (WARN)
  required: false              # true: a stale tracker ends the episode in the safe state
homing:
  slack_mm: 3.0                # first unwind this far (tendon slack, tension ~0)
  step_mm: 0.25                # then pull in steps of this ...
  threshold_tension: 0.01      # ... until the tension passes this (model units per mm): the zero
  max_travel_mm: 20.0          # no threshold within this travel: homing fails (tendon off the spool?)
jog:
  step_mm: 0.5                 # origami-jog's step
  max_step_mm: 2.0
