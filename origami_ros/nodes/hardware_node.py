"""``hardware_node``: the arm backend on the real devices (``docs/arm_contract.md``).

The glue of :class:`origami_ros.hardware.arm.HardwareArm` (servo bus, heater board, tracker,
estimator, faults): the same topics, types, units and QoS as ``sim_node``, plus the arm
contract's ``/diagnostics``, ``/tip_source`` and ``/arm_fault``, the tracker's ``PoseStamped``
in, and the services ``/reset``, ``~/clear_fault`` and ``~/home``. Nothing starts without
``servo_port``, ``heater_port`` and ``arm_config``; nothing is published before homing is done;
a fault ends in the safe state. The devices run in their own thread
(:class:`~origami_ros.hardware.startup.DeviceLoop`). The full behaviour:
``docs/hardware_node.md``; the parameters: ``config/params/hardware_node.yaml``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time

import numba
import numpy as np
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from origami_ros.hardware.model_view import ModelView
from origami_ros.hardware.startup import DeviceLoop, open_arm
from origami_ros.node_support.validation import finite_or
from origami_ros.nodes.arm_common import (
    read_array,
    wire_arm_contract,
)
from origami_ros.nodes.arm_markers import arm_markers, publish_arm_state
from origami_ros.nodes.common import QOS_DEFAULT, OrigamiNode, run_node
from origami_ros.units import MM


class HardwareNode(OrigamiNode):
    """See the module docstring."""

    NODE_NAME = 'hardware_node'

    def __init__(self, **kwargs: object) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        self.n = p.n_modules
        numba.set_num_threads(1)
        self.hw, self.arm, summary = open_arm(p)
        self._config_required = self.hw.tracker.required
        self.sim = ModelView(p.task, self.n)          # what the markers and /collision read
        self._markers_delete_all = True
        self._last_markers = -math.inf

        self.extras = wire_arm_contract(self, p.diagnostics_rate_hz, self._on_command,
                                        self._on_setpoints, self._on_reset)
        self.create_subscription(PoseStamped, self.hw.tracker.topic, self._on_tracker,
                                 QOS_DEFAULT)
        self.create_service(Trigger, '~/clear_fault', self._on_clear)
        self.create_service(Trigger, '~/home', self._on_home)
        self.tick_count = 0
        self.published = 0
        self.fault_log: list[dict] = []
        self._pending: np.ndarray | None = None
        self._loop = DeviceLoop(self._tick, lambda: 1.0 / self.params.rate_hz,
                                lambda e: self.warn_throttled(
                                    'loop/error', f'device loop: {type(e).__name__}: {e}'))
        self._io = self._loop.lock
        self.params_ready()
        self.get_logger().info(f'hardware_node: {summary}; arm file {p.arm_config}; '
                               + ('homing the tendons' if p.home else 'zeros trusted') + '; '
                               f'{p.rate_hz:g} Hz')

    def check_params(self, params: object) -> str | None:
        """Cross-parameter rules: the heater range must be ordered."""
        if not params.setpoint_min < params.setpoint_max:
            return (f'setpoint_min = {params.setpoint_min} / setpoint_max = '
                    f'{params.setpoint_max} refused: setpoint_min must be below setpoint_max')
        return None

    def on_params_changed(self, names: list[str]) -> None:
        """Run-time changes: the task (markers, collision), whether the tracker is required."""
        if 'tracker_required' in names:
            with self._io:
                tr = dataclasses.replace(self.hw.tracker, required=bool(
                    self.params.tracker_required or self._config_required))
                self.arm.hw = dataclasses.replace(self.arm.hw, tracker=tr)
        if 'task' in names:
            self.sim = ModelView(self.params.task, self.n)
            self._markers_delete_all = True

    # inputs -----------------------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray):
        d_max = self.arm.estimator.d_max * MM
        arr = read_array(self, msg, 'tendon_command', 3, 0.0, d_max, 'm', rejected='; ignored')
        if arr is None:
            return
        s = self.arm.state
        step = self.params.max_command_step
        if step > 0 and s is not None:
            # the held command is the goal register read back: one encoder count of slack
            tol = max(t.mm_per_count for t in self.hw.servo_bus.tendons) + 1e-6
            jump = [k + 1 for k in range(3) if abs(arr[k] / MM - s.command_mm[k]) > step / MM
                    + tol]
            if jump:
                self.warn_throttled('tendon_command/jump',
                                    f'tendon_command {np.round(arr, 5).tolist()} m refused: more '
                                    f'than max_command_step = {step:g} m from the held command '
                                    f'{np.round(s.command_mm * MM, 5).tolist()} m on tendon(s) '
                                    f'{jump}')
                return
        if self.arm.supervisor.faulted or not self.arm.homed:
            why = ('a fault is latched (~/clear_fault)' if self.arm.supervisor.faulted else
                   f'homing ({self.arm.homing.phase}) has not finished')
            self.warn_throttled('tendon_command/refused', f'tendon_command refused: {why}')
            return
        self._pending = arr / MM            # written by the device thread, at once
        if self.params.immediate_command:
            self._loop.wake()

    def _on_setpoints(self, msg: Float64MultiArray):
        p = self.params
        arr = read_array(self, msg, 'vsj_heater_setpoints', 3 * self.n, p.setpoint_min,
                         p.setpoint_max, 'degC')
        if arr is None:
            return
        if self.arm.supervisor.faulted:
            self.warn_throttled('setpoints/fault', 'vsj_heater_setpoints ignored: a fault is '
                                'latched, the heaters stay off until ~/clear_fault')
            return
        self.arm.set_setpoints(arr)

    def _on_tracker(self, msg: PoseStamped):
        p, o = msg.pose.position, msg.pose.orientation
        why = self.arm.tracker_pose(msg.header.frame_id, [p.x, p.y, p.z],
                                    [o.x, o.y, o.z, o.w], time.monotonic())
        if why:
            self.warn_throttled('tracker/refused', why)

    def _on_reset(self, request: Trigger.Request,
                 response: Trigger.Response) -> Trigger.Response:
        self.arm.heaters_to_ambient()
        s = self.arm.state
        msg = 'heaters to ambient and off'
        if s is not None and not self.arm.supervisor.faulted and self.arm.homed:
            step = self.params.max_command_step
            if step <= 0 or np.all(s.command_mm <= step / MM + 1e-6):
                self._pending = np.zeros(3)
                self._loop.wake()
                msg += '; tendons released'
            else:
                msg += (f'; tendons held at {np.round(s.command_mm, 2).tolist()} mm (more than '
                        f'max_command_step from 0: release them in steps)')
        response.success, response.message = True, f'reset: {msg}'
        self.get_logger().info(response.message)
        return response

    def _on_clear(self, request: Trigger.Request,
                 response: Trigger.Response) -> Trigger.Response:
        sup = self.arm.supervisor
        if not sup.faulted:
            response.success, response.message = True, 'no fault latched'
            return response
        name = sup.active.name
        with self._io:
            self._pending = None
            why = self.arm.clear_fault()
        if why:
            response.success, response.message = False, f'{name} not cleared: {why}'
            self.get_logger().warning(response.message)
        else:
            response.success = True
            response.message = (f'{name} cleared by request; resuming from the measured state'
                                + (' after homing again' if not self.arm.homed else ''))
            self.get_logger().info(response.message)
            self.extras.set_fault('')
        self._loop.wake()
        return response

    def _on_home(self, request: Trigger.Request,
                 response: Trigger.Response) -> Trigger.Response:
        s = self.arm.state
        if self.arm.supervisor.faulted or s is None:
            response.success, response.message = False, 'cannot home: a fault is latched'
            return response
        with self._io:
            self.arm._write_mm(self.arm.homing.start(s.displacement_mm))
        response.success, response.message = True, 'homing again'
        return response

    # the period -------------------------------------------------------------------------
    def _tick(self):
        cmd, self._pending = self._pending, None
        if cmd is not None:
            why = self.arm.command(cmd)
            if why:
                self.warn_throttled('tendon_command/refused', f'tendon_command: {why}')
        try:
            s = self.arm.step()
        except Exception as e:  # a driver bug must not end the node: it is a fault
            self.warn_throttled('step/error', f'hardware step failed: {type(e).__name__}: {e}')
            self.arm._fault('servo_silent' if 'servo' in str(e) else 'board_silent',
                            f'driver error {type(e).__name__}: {e}', 'servo bus',
                            time.monotonic())
            s = None
        self.tick_count += 1
        now = self.get_clock().now()
        sup = self.arm.supervisor
        if sup.faulted:
            self.extras.set_fault(f'{sup.active.name}: {sup.active.detail}')
            if sup.history and sup.history[-1] not in self.fault_log:
                self.fault_log.append(sup.history[-1])
            self.warn_throttled.error('fault', sup.summary())
        if self.arm.tracker_warn and self.arm.homed:
            self.warn_throttled('tracker/stale', self.arm.tracker_warn)
        if self.arm.homing.failed:
            self.warn_throttled.error('homing', f'homing failed: {self.arm.homing.error}')
        if s is not None and s.valid and self.arm.homed:
            self._publish(s, now)
        self.extras.diagnostics(self.arm.statuses(), now)

    def _publish(self, s: object, now: object) -> None:
        p = self.params
        stamp, eq = now.to_msg(), s.eq
        from scipy.spatial.transform import Rotation  # noqa: PLC0415
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(s.tip_quat).as_matrix()
        T[:3, 3] = finite_or(s.tip_mm, 0.0)
        self.sim.eq = eq
        try:
            coll = self.sim.collides(p.clearance)
        except (ValueError, FloatingPointError):
            coll = False
        publish_arm_state(self, stamp, p.frame_id, tip_T=T, plate_poses=eq.plate_poses,
                          displacement_mm=s.displacement_mm, fold_angles=eq.vsj_angles,
                          joint_stiffness=s.stiffness, tension=s.tension,
                          command_mm=s.command_mm, stiffness=finite_or(s.stiffness, 2.5),
                          temperature_c=finite_or(s.temperature_c, self.arm.ambient),
                          collided=coll)
        self.extras.source(s.tip_source)
        self.published += 1
        t = now.nanoseconds * 1e-9
        if p.marker_rate_hz > 0 and (t - self._last_markers >= 1.0 / p.marker_rate_hz):
            self._last_markers = t
            self.pub_markers.publish(arm_markers(self.sim, self.n, stamp, p.frame_id,
                                                 self._markers_delete_all))
            self._markers_delete_all = False

    def fault_report(self) -> str:
        """The faults of this run as JSON (for the bringup and the recording)."""
        return json.dumps(self.fault_log)

    def destroy_node(self) -> None:
        """Heaters off, tendons held, ports closed."""
        if not hasattr(self, '_loop'):               # refused at start-up
            if hasattr(self, 'arm'):
                self.arm.close()
            return super().destroy_node()
        self._loop.stop()
        try:
            with self._io:
                self.arm.close()
        except Exception as e:  # pragma: no cover - best effort
            self.get_logger().warning(f'closing the devices: {e}')
        return super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the node (console script ``hardware_node``)."""
    return run_node(HardwareNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
