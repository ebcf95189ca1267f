# Thermoplastic variable-stiffness joints (see origami_ros/sim/thermal.py for the curve's definition).
# Temperatures in degrees Celsius, time in seconds, stiffness in the model's relative units.
thermal:
  ambient: 25.0        # every VSJ starts (and resets) at ambient
  t_rigid: 25.0        # at or below: glassy plateau, stiffness s_rigid
  t_glass: 60.0        # glass transition: the stiffness is half-way, (s_rigid + s_soft) / 2
  t_soft: 75.0         # at or above: rubbery plateau, stiffness s_soft
  s_rigid: 2.5
  s_soft: 0.4
  tau: 5.0             # first-order lag of a joint's temperature behind its heater setpoint
  setpoint_min: 20.0   # safe heater range; setpoints outside are clamped with a warning
  setpoint_max: 90.0
