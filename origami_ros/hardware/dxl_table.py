"""The X-series (XM430 / XL430) control table entries this package uses, Protocol 2.0.

Addresses and sizes from ROBOTIS' e-Manual (XM430-W350 control table). EEPROM entries (below 64)
can only be written with torque off. The driver reads one block, :data:`STATE_BLOCK`, per control
period with a group sync read: torque enable .. present position.
"""
from __future__ import annotations

# EEPROM
MODEL_NUMBER = (0, 2)
FIRMWARE_VERSION = (6, 1)
ID = (7, 1)
BAUD_RATE = (8, 1)
RETURN_DELAY_TIME = (9, 1)       # 2 us units
DRIVE_MODE = (10, 1)
OPERATING_MODE = (11, 1)
HOMING_OFFSET = (20, 4)
TEMPERATURE_LIMIT = (31, 1)
MAX_VOLTAGE_LIMIT = (32, 2)
MIN_VOLTAGE_LIMIT = (34, 2)
CURRENT_LIMIT = (38, 2)          # current_unit_ma units
MAX_POSITION_LIMIT = (48, 4)
MIN_POSITION_LIMIT = (52, 4)
SHUTDOWN = (63, 1)
# RAM
TORQUE_ENABLE = (64, 1)
LED = (65, 1)
STATUS_RETURN_LEVEL = (68, 1)
HARDWARE_ERROR_STATUS = (70, 1)
BUS_WATCHDOG = (98, 1)           # 20 ms units; 0 off; 255 (-1) after it lapsed
GOAL_CURRENT = (102, 2)
PROFILE_ACCELERATION = (108, 4)  # 214.577 rev/min^2 units; 0: the servo's maximum
PROFILE_VELOCITY = (112, 4)      # VELOCITY_UNIT_RPM units; 0: the servo's maximum speed
GOAL_POSITION = (116, 4)
MOVING = (122, 1)
PRESENT_CURRENT = (126, 2)       # signed
PRESENT_VELOCITY = (128, 4)      # signed
PRESENT_POSITION = (132, 4)      # signed, multi-turn in extended modes
PRESENT_INPUT_VOLTAGE = (144, 2)
PRESENT_TEMPERATURE = (146, 1)

#: Profile Velocity / Present Velocity unit, rev/min
VELOCITY_UNIT_RPM = 0.229

#: the block read every period: TORQUE_ENABLE (64) .. PRESENT_POSITION (132 + 4)
STATE_BLOCK = (64, 136 - 64)

#: XM430-W350's model number
XM430_W350 = 1020
#: model numbers the driver accepts (XM430-W350, XM430-W210, XL430-W250, XM540-W270)
X_SERIES = {1020: 'XM430-W350', 1030: 'XM430-W210', 1060: 'XL430-W250', 1120: 'XM540-W270'}

#: Hardware Error Status bits
HW_ERROR_BITS = {0: 'input voltage', 2: 'overheating', 3: 'motor encoder',
                 4: 'electrical shock', 5: 'overload'}
#: status packet error numbers (bits 0..6 of the error field; bit 7 = hardware alert)
STATUS_ERRORS = {1: 'result fail', 2: 'instruction error', 3: 'CRC error', 4: 'data range error',
                 5: 'data length error', 6: 'data limit error', 7: 'access error'}
ALERT_BIT = 0x80


def hw_error_names(bits: int) -> list[str]:
    """The names of the set Hardware Error Status bits."""
    return [name for b, name in HW_ERROR_BITS.items() if bits & (1 << b)]


def offset(entry: tuple[int, int], block: tuple[int, int] = STATE_BLOCK) -> int:
    """Offset of a control-table entry inside a read block."""
    return entry[0] - block[0]
