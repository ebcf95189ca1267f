"""The real arm's ``/diagnostics`` statuses, one group per device (no rclpy).

:func:`arm_statuses` is :meth:`origami_ros.hardware.arm.HardwareArm.statuses`: the servo bus
and each servo, the heater board and each channel, the tracker and the safety supervisor, each a
:class:`~origami_ros.hardware.diagnostics.Status`. A device that holds the latched fault is
``ERROR``; the parts behind a faulted device are ``STALE``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from origami_ros.hardware import dxl_table as T
from origami_ros.hardware.diagnostics import ERROR, OK, STALE, WARN, Status

if TYPE_CHECKING:
    from origami_ros.hardware.arm import HardwareArm

__all__ = ['arm_statuses']


def arm_statuses(arm: HardwareArm, t: float) -> list[Status]:
    """The arm's statuses at monotonic time ``t`` (ages are measured to it)."""
    sup = arm.supervisor
    fault = sup.active
    comp = {fault.component} | {o.component for o in sup.others} if fault else set()
    return [*_servo_statuses(arm, t, comp), *_board_statuses(arm, t, comp),
            _tracker_status(arm, t, comp), _safety_status(arm)]


def _servo_statuses(arm: HardwareArm, t: float, comp: set) -> list[Status]:
    """The bus, then one status per tendon's servo."""
    hw = arm.hw.servo_bus
    bus_ok = arm.bus_error == '' and not arm.port_lost
    bus_level = ERROR if 'servo bus' in comp else (OK if bus_ok else WARN)
    age = t - arm.bus_last_ok if arm.bus_last_ok is not None else float('inf')
    out = [Status('arm: servo bus', bus_level,
                  arm.bus_error or (f'homing: {arm.homing.phase}' if not arm.homed else 'ok'),
                  f'dynamixel bus {hw.port}',
                  {'port': hw.port, 'baud': hw.baud, 'last_read_age_s': round(age, 3),
                   'homed': arm.homed, 'homing': arm.homing.phase,
                   'failed_reads': arm.servo_watch.failed,
                   'watchdog_lapses': arm.watchdog_lapses, 'late_replies': arm.late_replies,
                   'commands_written': arm.commands_written})]
    s = arm.state
    fault = arm.supervisor.active
    for k, tc in enumerate(hw.tendons):
        r = arm.bus.last.get(tc.id)
        name = f'servo {tc.id}'
        vals = {'id': tc.id, 'model': T.X_SERIES.get(arm.bus.models.get(tc.id), '?')}
        if r is None:
            out.append(Status(f'arm: servo tendon_{k + 1}', STALE, 'no reading',
                              f'dynamixel ID {tc.id}', vals))
            continue
        vals.update(torque=r.torque, hardware_error=f'0x{r.hw_error:02x}',
                    hardware_error_names=','.join(T.hw_error_names(r.hw_error)),
                    position_counts=r.position, goal_counts=r.goal, current_units=r.current,
                    zero_counts=arm.zeros[k])
        if s is not None:
            vals.update(displacement_mm=float(s.displacement_mm[k]),
                        command_mm=float(s.command_mm[k]), tension=float(s.tension[k]))
        level = ERROR if name in comp else (STALE if 'servo bus' in comp else OK)
        msg = 'ok' if level == OK else (fault.detail if name in comp else 'bus unreadable')
        out.append(Status(f'arm: servo tendon_{k + 1}', level, msg, f'dynamixel ID {tc.id}',
                          vals))
    return out


def _board_statuses(arm: HardwareArm, t: float, comp: set) -> list[Status]:
    """The heater board, then one status per heater channel."""
    sup, st, hb = arm.supervisor, arm.board_state, arm.hw.heater_board
    board_level = ERROR if 'heater board' in comp else (WARN if arm.board_error else OK)
    bvals = {'port': hb.port, 'watchdog_ms': hb.watchdog_ms}
    if st is not None:
        bvals.update(enabled=st.flag('enabled'), watchdog_lapsed=st.flag('watchdog_lapsed'),
                     fault_latched=st.flag('fault_latched'), uptime_ms=st.uptime_ms)
    if arm.board_last_ok is not None:
        bvals['last_reply_age_s'] = round(t - arm.board_last_ok, 3)
    out = [Status('arm: heater board', board_level, arm.board_error or 'ok',
                  f'heater board {hb.port}', bvals)]
    for i in range(3 * arm.n):
        j, f = divmod(i, 3)
        name = f'heater vsj_{j + 1}_{f + 1}'
        vals = {}
        if st is not None:
            c = st.channels[i]
            vals = {'temperature_c': c.temperature_c, 'setpoint_c': c.setpoint_c,
                    'duty': round(c.duty, 3), 'flags': c.flags}
        level = ERROR if name in comp else (STALE if 'heater board' in comp else OK)
        msg = 'ok' if level == OK else (
            next((e.detail for e in [sup.active, *sup.others] if e.component == name), '')
            if name in comp else 'board unreadable')
        out.append(Status(f'arm: {name}', level, msg, f'heater channel {i}', vals))
    return out


def _tracker_status(arm: HardwareArm, t: float, comp: set) -> Status:
    s, tr = arm.state, arm.hw.tracker
    src = s.tip_source if s is not None else 'model'
    level = ERROR if 'tracker' in comp else (WARN if arm.tracker_warn else OK)
    return Status('arm: tracker', level, arm.tracker_warn or 'tracker fresh',
                  f'tracker {tr.topic}',
                  {'source': src, 'age_s': round(arm.tracker.age(t), 3),
                   'max_age_s': tr.max_age_s, 'required': tr.required,
                   'received': arm.tracker.received})


def _safety_status(arm: HardwareArm) -> Status:
    sup = arm.supervisor
    fault = sup.active
    if fault is None:
        return Status('arm: safety', OK, 'no fault', 'origami arm', {'fault': ''})
    return Status('arm: safety', ERROR, sup.summary(), 'origami arm',
                  {'fault': fault.name, 'detail': fault.detail, 'component': fault.component,
                   'safe_state': sup.safe, 'heaters': sup.heaters, 'tendons': sup.tendons,
                   'detected_wall': f'{fault.wall:.6f}',
                   'safe_state_s': '' if sup.safe_t is None else f'{sup.safe_t - fault.t:.4f}',
                   'others': ','.join(o.name for o in sup.others)})
