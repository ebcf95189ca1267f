"""Clearing a latched fault of the real arm (:class:`~origami_ros.hardware.arm.HardwareArm`).

No rclpy. Called through :meth:`HardwareArm.clear_fault` (``hardware_node``'s ``~/clear_fault``).
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

from origami_ros.hardware import dxl_table as T
from origami_ros.hardware.faults import BY_NAME
from origami_ros.hardware.heater_board import HeaterCommError
from origami_ros.hardware.servo_bus import CommWatch, ServoError, tendon_state

if TYPE_CHECKING:
    from origami_ros.hardware.arm import HardwareArm

__all__ = ['clear_fault']


def clear_fault(arm: HardwareArm) -> str:
    """Clear the arm's latched fault once the devices answer again; '' or why not.

    The servos are re-checked (registers, torque on at goal = present position; a servo
    that rebooted has lost its turn count: it is recovered from the last position before
    the fault), the board's latched faults cleared, the heaters left off until new
    setpoints arrive, the host's checks reset. Nothing moves: the arm resumes from where
    it is measured.

    Args:
        arm: the arm, with a latched fault (else nothing is done).

    Returns:
        ``''`` when cleared (or nothing was latched), else why not.
    """
    if not arm.supervisor.faulted:
        return ''
    name = arm.supervisor.active.name
    now = time.monotonic()
    if BY_NAME[name].device == 'tracker' and arm.hw.tracker.required and \
            not arm.tracker.fresh(now):
        # cleared now, the next period would latch it again, before any episode could start
        return (f'tracker still stale ({arm.tracker.age(now):.2f} s, the limit is '
                f'{arm.hw.tracker.max_age_s:g} s): the fault stays until its poses arrive')
    try:
        if arm.port_lost or BY_NAME[name].device == 'servo_port':
            arm.bus.close()
            arm.bus.open()
            arm.port_lost = False
        r = arm.bus.read()
        if not r.ok:
            return f'servo bus still failing: {r.detail}'
        torque_off = [i for i, s in r.servos.items() if not s.torque or s.alert]
        for i in torque_off:
            if r.servos[i].alert:
                arm.bus.reboot(i)
                time.sleep(0.05)
        if torque_off:
            # torque was lost (shut down or rebooted: the turn count may be lost too, and
            # the tendon unwound): registers again, torque on where it is, homed again
            arm.bus.configure()
            arm.bus.enable_torque()
            rehome = True
        else:
            # the bus watchdog may have lapsed meanwhile (it refuses goals until cleared):
            # cleared, goal = present position, armed again
            for i in arm.bus.ids:
                arm.bus._write(i, T.BUS_WATCHDOG, 0)
            arm.bus.hold()
            for i in arm.bus.ids:
                arm.bus._write(i, T.BUS_WATCHDOG, arm.hw.servo_bus.watchdog_units)
            rehome = False
    except ServoError as e:
        return str(e)
    try:
        if BY_NAME[name].device == 'heater' and name == 'board_silent':
            arm.board.reopen()
        arm.board_state = arm.board.clear_faults()
        arm.board_state = arm.board.off()
        arm.board_last_ok = time.monotonic()
    except HeaterCommError as e:
        return f'heater board still failing: {e}'
    r = arm.bus.read()
    if not r.ok:
        return f'servo bus: {r.detail}'
    arm.last_positions = {i: s.position for i, s in r.servos.items()}
    arm.bus_last_ok = r.t
    arm.servo_watch = CommWatch(arm.hw.servo_bus.comm_fail_periods)
    arm.monitor.reset()
    arm.heating = False
    arm.setpoints[:] = arm.ambient
    arm.supervisor.clear()
    if rehome:
        disp, _, _ = tendon_state(arm.hw.servo_bus, r, arm.zeros)
        arm._write_mm(arm.homing.start(disp))
    return ''

