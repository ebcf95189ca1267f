"""``hardware_node``: the arm backend on the real devices (``docs/arm_contract.md``).

The glue of :class:`origami_ros.hardware.arm.HardwareArm` (servo bus, heater board, tracker,
estimator, faults): the same topics, types, units and QoS as ``sim_node`` (``/tip_pose``,
``/joint_states``, ``/plate_poses``, ``/vsj_stiffness``, ``/vsj_temperature``, ``/collision``,
``/markers``; ``/tendon_command`` and ``/vsj_heater_setpoints`` in; ``/reset``), plus the arm
contract's ``/diagnostics``, ``/tip_source`` and ``/arm_fault`` (:mod:`origami_ros.nodes.
arm_common`), and the tracker's ``PoseStamped`` in (``tracker.topic`` of the hardware config).

Measured: the tendon displacements (encoders), their commands (the goal registers read back),
tensions (motor currents), joint temperatures (thermistors), the tip (tracker, while fresh).
Estimated (the arm file's model at the measured displacements and temperatures): fold angles,
plate poses, stiffness, the collision flag, and the tip when the tracker is stale
(``/tip_source`` says which).

Start-up refuses (exit status 2, one line naming what is missing) without ``servo_port``,
``heater_port`` and ``arm_config``; then the servos' registers are written and read back before
torque goes on, and the tendons are homed: until homing is done nothing is published on the
state topics and every command is refused. Services: ``/reset`` (tendons back to zero in
``max_command_step`` steps is the policy's job: here the heaters go to ambient and off, and the
tendons are commanded to 0 only if that is within ``max_command_step``), ``~/clear_fault``
(std_srvs/Trigger: a person has fixed the fault; the devices are checked again and the arm
resumes from its measured state) and ``~/home`` (home again).

Faults (:mod:`origami_ros.hardware.faults`) end in the safe state: heaters off, tendons held (or
reported lost), ``/arm_fault`` set (the policy node ends its episode), an ERROR on
``/diagnostics`` naming the fault; every command is refused until ``~/clear_fault``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time

import numba
import numpy as np
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger

from origami_ros.calibration.arm_file import load_arm
from origami_ros.envs import collision
from origami_ros.envs.tasks import load_task
from origami_ros.hardware.arm import HardwareArm, StartError
from origami_ros.hardware.config import load_hardware_config
from origami_ros.node_support.process import StartupError
from origami_ros.node_support.validation import finite_or, validate_array
from origami_ros.nodes.arm_common import (
    ArmExtras,
    create_state_publishers,
    joint_state,
    plate_array,
    pose_msg,
    vsj_array_layout,
)
from origami_ros.nodes.common import QOS_DEFAULT, OrigamiNode, run_node
from origami_ros.nodes.sim_node import SimNode
from origami_ros.units import MM


class _ModelView:
    """What ``SimNode._markers`` reads of a simulator, for the estimated arm."""

    def __init__(self, task: str, n: int):
        self.eq = None
        self.obstacles = np.zeros((0, 5))
        self.goal_mm = None
        if task:
            t = load_task(task, n)
            self.goal_mm = np.asarray(t.goal, float)
            self.obstacles = collision.obstacle_arrays(t.obstacles)

    def segments(self):
        return collision.arm_segments(self.eq.plate_poses)

    def collides(self, clearance: float) -> bool:
        if self.obstacles.shape[0] == 0:
            return False
        return bool(collision.in_collision(self.eq.plate_poses, self.obstacles, clearance))


class HardwareNode(OrigamiNode):
    """See the module docstring."""

    NODE_NAME = 'hardware_node'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        self.n = p.n_modules
        numba.set_num_threads(1)
        missing = [f'-p {k}:=...' for k in ('servo_port', 'heater_port', 'arm_config')
                   if not getattr(p, k)]
        if missing:
            raise StartupError(f'hardware_node refuses to start without {", ".join(missing)} '
                               f'(nothing touches hardware by default; the nominal arm file is '
                               f'config/arm/nominal.yaml)')
        try:
            hw = load_hardware_config(p.hardware_config or None).with_ports(p.servo_port,
                                                                           p.heater_port)
            arm = load_arm(p.arm_config)
        except (ValueError, OSError) as e:
            raise StartupError(f'hardware_node: {e}') from None
        if arm.n_modules != self.n:
            raise StartupError(f'hardware_node: the arm file {p.arm_config} has '
                               f'{arm.n_modules} modules, n_modules is {self.n}')
        deadline = time.monotonic() + p.port_wait_s
        while p.port_wait_s > 0 and time.monotonic() < deadline and not all(
                os.path.exists(x) for x in (p.servo_port, p.heater_port)):
            time.sleep(0.1)
        self.hw = hw
        self._config_required = hw.tracker.required
        if p.tracker_required:
            hw = dataclasses.replace(hw, tracker=dataclasses.replace(hw.tracker, required=True))
        try:
            arm_obj = HardwareArm(hw, arm, home=p.home)
            summary = arm_obj.start()
        except StartError as e:
            raise StartupError(f'hardware_node: {e}') from None
        self.arm = arm_obj
        self.sim = _ModelView(p.task, self.n)          # for SimNode._markers
        self._markers_delete_all = True
        self._last_markers = -math.inf
        self._last_immediate = -math.inf

        q = QOS_DEFAULT
        create_state_publishers(self, q)
        self.extras = ArmExtras(self, p.diagnostics_rate_hz)
        self.create_subscription(Float64MultiArray, 'tendon_command', self._on_command, q)
        self.create_subscription(Float64MultiArray, 'vsj_heater_setpoints', self._on_setpoints,
                                 q)
        self.create_subscription(PoseStamped, hw.tracker.topic, self._on_tracker, q)
        self.create_service(Trigger, 'reset', self._on_reset)
        self.create_service(Trigger, '~/clear_fault', self._on_clear)
        self.create_service(Trigger, '~/home', self._on_home)
        self.tick_count = 0
        self.published = 0
        self.fault_log: list[dict] = []
        # the devices have their own thread (as ros2_control's hardware loop): the watchdogs of
        # the servos and the board must be fed every period whatever the executor is doing
        self._io = threading.RLock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending: np.ndarray | None = None
        self._thread = threading.Thread(target=self._loop, name='hardware_node:devices',
                                        daemon=True)
        self._thread.start()
        self.params_ready()
        self.get_logger().info(f'hardware_node: {summary}; arm file {p.arm_config}; '
                               + ('homing the tendons' if p.home else 'zeros trusted') + '; '
                               f'{p.rate_hz:g} Hz')

    def check_params(self, params) -> str | None:
        """Cross-parameter rules: the heater range must be ordered."""
        if not params.setpoint_min < params.setpoint_max:
            return (f'setpoint_min = {params.setpoint_min} / setpoint_max = '
                    f'{params.setpoint_max} refused: setpoint_min must be below setpoint_max')
        return None

    def on_params_changed(self, names):
        """Run-time changes: the task (markers, collision), whether the tracker is required."""
        if 'tracker_required' in names:
            with self._io:
                tr = dataclasses.replace(self.hw.tracker, required=bool(
                    self.params.tracker_required or self._config_required))
                self.arm.hw = dataclasses.replace(self.arm.hw, tracker=tr)
        if 'task' in names:
            self.sim = _ModelView(self.params.task, self.n)
            self._markers_delete_all = True

    # inputs -----------------------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray):
        d_max = self.arm.estimator.d_max * MM
        arr, why, kind = validate_array(msg, 3, 0.0, d_max, clamp=True,
                                        name=self.resolve_topic_name('tendon_command'), unit='m')
        if why:
            self.warn_throttled(f'tendon_command/{kind}',
                                why + ('' if arr is not None else '; ignored'))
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
            self._wake.set()

    def _on_setpoints(self, msg: Float64MultiArray):
        p = self.params
        arr, why, kind = validate_array(msg, 3 * self.n, p.setpoint_min, p.setpoint_max,
                                        clamp=True,
                                        name=self.resolve_topic_name('vsj_heater_setpoints'),
                                        unit='degC')
        if why:
            self.warn_throttled(f'vsj_heater_setpoints/{kind}', why)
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

    def _on_reset(self, request, response):
        self.arm.heaters_to_ambient()
        s = self.arm.state
        msg = 'heaters to ambient and off'
        if s is not None and not self.arm.supervisor.faulted and self.arm.homed:
            step = self.params.max_command_step
            if step <= 0 or np.all(s.command_mm <= step / MM + 1e-6):
                self._pending = np.zeros(3)
                self._wake.set()
                msg += '; tendons released'
            else:
                msg += (f'; tendons held at {np.round(s.command_mm, 2).tolist()} mm (more than '
                        f'max_command_step from 0: release them in steps)')
        response.success, response.message = True, f'reset: {msg}'
        self.get_logger().info(response.message)
        return response

    def _on_clear(self, request, response):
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
        self._wake.set()
        return response

    def _on_home(self, request, response):
        s = self.arm.state
        if self.arm.supervisor.faulted or s is None:
            response.success, response.message = False, 'cannot home: a fault is latched'
            return response
        with self._io:
            self.arm._write_mm(self.arm.homing.start(s.displacement_mm))
        response.success, response.message = True, 'homing again'
        return response

    # the period -------------------------------------------------------------------------
    def _loop(self):
        try:      # the device loop is the node's real-time part (best effort, as ros2_control)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -5)
        except (OSError, AttributeError):
            pass
        period = 1.0 / self.params.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            woke = self._wake.wait(timeout=max(0.0, nxt - time.monotonic()))
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                with self._io:
                    self._tick()
            except Exception as e:  # never end the device thread
                self.warn_throttled('loop/error', f'device loop: {type(e).__name__}: {e}')
            period = 1.0 / self.params.rate_hz
            now = time.monotonic()
            nxt = now + period if woke else max(nxt + period, now)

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

    def _publish(self, s, now):
        p = self.params
        stamp, frame = now.to_msg(), p.frame_id
        eq = s.eq
        tip = PoseStamped()
        tip.header.stamp, tip.header.frame_id = stamp, frame
        T = np.eye(4)
        from scipy.spatial.transform import Rotation  # noqa: PLC0415

        T[:3, :3] = Rotation.from_quat(s.tip_quat).as_matrix()
        T[:3, 3] = finite_or(s.tip_mm, 0.0)
        tip.pose = pose_msg(T)
        self.pub_tip.publish(tip)
        self.pub_js.publish(joint_state(stamp, frame, self.n, s.displacement_mm, eq.vsj_angles,
                                        s.stiffness, s.tension, s.command_mm))
        self.pub_plates.publish(plate_array(stamp, frame, eq.plate_poses))
        ms = vsj_array_layout(Float64MultiArray(), self.n)
        ms.data = finite_or(s.stiffness, 2.5).tolist()
        mt = vsj_array_layout(Float64MultiArray(), self.n)
        mt.data = finite_or(s.temperature_c, self.arm.ambient).tolist()
        self.pub_stiff.publish(ms)
        self.pub_temp.publish(mt)
        self.sim.eq = eq
        try:
            coll = self.sim.collides(p.clearance)
        except (ValueError, FloatingPointError):
            coll = False
        self.pub_coll.publish(Bool(data=coll))
        self.extras.source(s.tip_source)
        self.published += 1
        t = now.nanoseconds * 1e-9
        if p.marker_rate_hz > 0 and (t - self._last_markers >= 1.0 / p.marker_rate_hz):
            self._last_markers = t
            self.pub_markers.publish(SimNode._markers(self, stamp, frame))

    def fault_report(self) -> str:
        """The faults of this run as JSON (for the bringup and the recording)."""
        return json.dumps(self.fault_log)

    def destroy_node(self):
        """Heaters off, tendons held, ports closed."""
        if not hasattr(self, '_thread'):             # refused at start-up
            if hasattr(self, 'arm'):
                self.arm.close()
            return super().destroy_node()
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        try:
            with self._io:
                self.arm.close()
        except Exception as e:  # pragma: no cover - best effort
            self.get_logger().warning(f'closing the devices: {e}')
        return super().destroy_node()


def main(args=None):
    """Run the node (console script ``hardware_node``)."""
    return run_node(HardwareNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
