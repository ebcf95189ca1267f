# device_emulators parameters: the emulated lab bench (docs/hardware.md): a Dynamixel bus and a
# heater board on pseudo-terminals (links servo_bus and heater_board in `directory`), backed by
# the arm file's model, and the tracker's PoseStamped. Faults are injected on emulator/inject.
device_emulators:
  arm_config:
    type: string
    default_value: ""
    description: "The emulated (true) arm's file; empty: config/arm/nominal.yaml."
    read_only: true
  hardware_config:
    type: string
    default_value: ""
    description: "The hardware configuration the devices are built to (IDs, spools, tracker topic/frame/transform); empty: config/hardware.yaml."
    read_only: true
  directory:
    type: string
    default_value: ""
    description: "Directory of the port links servo_bus and heater_board (created); empty: a new temporary directory (its path is logged and published on emulator/ports)."
    read_only: true
  tau:
    type: double
    default_value: 0.0
    description: "Closed-loop time constant of the emulated heaters (s); 0: the arm file's thermal tau."
    read_only: true
    validation:
      bounds<>: [0.0, 1000.0]
  tracker_rate_hz:
    type: double
    default_value: 50.0
    description: "Rate of the emulated tracker's poses (Hz)."
    validation:
      bounds<>: [1.0, 1000.0]
  seed:
    type: int
    default_value: 0
    description: "Seed of the emulated sensor noise (the arm file's sensors block)."
    read_only: true
    validation:
      bounds<>: [0, 2147483647]
