"""The arm's health, the ROS way: the statuses every backend puts on ``/diagnostics``. No rclpy.

Every backend (``sim``, ``mock``, ``hardware``) reports the same statuses under the same names
(``docs/arm_contract.md``), so a diagnostics aggregator, the live view and the recordings read
them alike; ``hardware_id`` says what stands behind each (``dynamixel ID 1``, ``simulated``):

* ``arm: servo bus``, ``arm: servo tendon_<k>`` (k = 1..3): the bus and each tendon's servo
  (displacement, command, tension; torque, hardware error on the hardware);
* ``arm: heater board``, ``arm: heater vsj_<module>_<face>`` (3N): each heater channel
  (temperature, setpoint, duty);
* ``arm: tracker``: the tip's source (``tracker`` / ``model``) and the pose's age;
* ``arm: safety``: OK, or an ERROR that names the latched fault, its detail and how the safe
  state was reached.

Levels are ``diagnostic_msgs/DiagnosticStatus``'s: OK 0, WARN 1, ERROR 2, STALE 3.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ['OK', 'WARN', 'ERROR', 'STALE', 'Status', 'status_names', 'fmt']

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}


@dataclass
class Status:
    """One ``diagnostic_msgs/DiagnosticStatus``."""

    name: str
    level: int
    message: str
    hardware_id: str
    values: dict[str, str] = field(default_factory=dict)


def fmt(v: object) -> str:
    """A value as the diagnostics' string (floats to 4 significant decimals, never 'nan')."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return 'unknown' if not math.isfinite(v) else f'{v:.6g}'
    return str(v)


def status_names(n_modules: int) -> list[str]:
    """Every status name of an arm of ``n_modules`` modules, in publishing order."""
    out = ['arm: servo bus'] + [f'arm: servo tendon_{k}' for k in (1, 2, 3)]
    out += ['arm: heater board'] + [f'arm: heater vsj_{j}_{f}' for j in range(1, n_modules + 1)
                                    for f in (1, 2, 3)]
    return out + ['arm: tracker', 'arm: safety']
