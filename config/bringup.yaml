# origami-bringup (make demo): one episode of a shipped checkpoint on the simulated arm.
# Node parameters come from config/nodes.yaml; the overrides below are applied on top of them for
# the demo only.
bringup:
  task: one_obstacle           # the default checkpoint is <checkpoints>/<task>/<design>
  design: coopt
  out: out/bringup             # episode recordings
  timeout_s: 180.0             # whole run, start-up included
  final_wait_s: 0.3            # after the last policy step, before reading the final state
  overrides:
    sim_node:
      # Fast heaters for the demo: the VSJ temperature lag is 5 s by default (config/thermal.yaml);
      # 0.1 s lets /stiffness_ready come within ~2 s and makes the joints settle exactly on the
      # design stiffness before the policy starts, as in the offline evaluation.
      tau: 0.1
      marker_rate_hz: 0.0      # nobody watches RViz in the demo
    stiffness_scheduler:
      settle_time: 1.0         # with tau 0.1 s: 10 time constants, stiffness error < 1e-4
  # --backend emulated: the hardware backend on the device emulators (docs/hardware.md). As for
  # the simulator, demo-speed heaters (tau) and, to match, a 1 s heating watch period. The
  # emulators are a Python process on a shared machine, not firmware: a loaded 2-core CI machine
  # stalls it for half a second and more, so the communication checks here tolerate a second of
  # silence (a real bench: config/hardware.yaml, 3 periods / 80 ms) and the board's watchdog is
  # set 60 ms past that, so a dead board is still off within 100 ms of its detection.
  emulated:
    tau: 0.1                   # the emulated heaters' closed-loop time constant (s)
    start_timeout_s: 120.0     # for the emulators' process to open its ports
    hardware:                  # merged into config/hardware.yaml
      servo_bus: {bus_watchdog_ms: 2000, latency_timer_ms: 30.0, comm_fail_periods: 15}
      heater_board: {watch_period_s: 1.0, read_timeout_ms: 60.0, comm_fail_s: 1.0,
                     watchdog_ms: 1060}
    hardware_node:
      marker_rate_hz: 0.0
