"""``sim_node``: the simulated origami manipulator (``docs/spec/ros.md``, *sim_node*).

Every tick (``rate_hz``) the :class:`~origami_ros.sim.simulator.Simulator` advances the joint
temperatures towards the heater setpoints, maps them to stiffness and solves the forward model
for the commanded tendon displacements; the node publishes the arm contract's state topics
(``docs/arm_contract.md``), the markers and the scene (``/scene``). Commands are checked
(range, NaN, ``max_command_step``) before the simulator sees them. The full behaviour, topics
and QoS: ``docs/sim_node.md``; the parameters: ``config/params/sim_node.yaml``.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numba
import numpy as np
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from origami_ros.control.scene_change import SceneCheck
from origami_ros.envs.scene import Scene, SceneError, load_scene, task_scene
from origami_ros.node_support.immediate_tick import ImmediateTicks
from origami_ros.node_support.process import StartupError
from origami_ros.node_support.validation import (
    finite_or,
    per_joint_count_error,
)
from origami_ros.nodes.arm_common import (
    model_statuses,
    read_array,
    wire_arm_contract,
)
from origami_ros.nodes.arm_markers import arm_markers, publish_arm_state, publish_tip_pose
from origami_ros.nodes.common import OrigamiNode, run_node
from origami_ros.nodes.scene_topic import (
    QOS_SCENE,
    scene_from_marker_array,
    scene_to_marker_array,
)
from origami_ros.sim import thermal
from origami_ros.sim.simulator import Simulator, thermal_params_for
from origami_ros.units import MM

#: How often the cold-stall warning may repeat, s.
COLD_STALL_PERIOD = 10.0


class SimNode(OrigamiNode):
    """The simulated manipulator (see the module docstring for topics and parameters).

    Args:
        **kwargs: passed to ``rclpy.node.Node`` (``namespace``, ``parameter_overrides``, ...).

    Raises:
        StartupError: a parameter is refused.
    """

    NODE_NAME = 'sim_node'

    def __init__(self, **kwargs: object) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        self.n = p.n_modules
        # one solve per tick: waking numba's worker threads (~5 ms on a busy 2-core machine)
        # costs more than the solve (~0.2 ms); the count is per thread: every callback's
        numba.set_num_threads(1)
        try:
            self.arm = None
            if p.arm_config:
                from origami_ros.calibration.arm_file import load_arm  # noqa: PLC0415

                self.arm = load_arm(p.arm_config)
            self.sim = Simulator(self.n, self._thermal_params(), p.initial_stiffness or None,
                                 p.task, arm=self.arm, seed=p.noise_seed)
        except (ValueError, OSError) as e:
            raise StartupError(f'sim_node: {e}') from None
        self.d_max_m = self.sim.d_max_mm * MM

        # the arm contract (docs/arm_contract.md), /diagnostics at 2 Hz
        self.extras = wire_arm_contract(self, 2.0, self._on_command, self._on_setpoints,
                                        self._on_reset)
        self.pub_scene = self.create_publisher(MarkerArray, 'scene', QOS_SCENE)
        self.scene = task_scene(p.task) if p.task else Scene(source='(no task)')
        if p.scene_file:
            why = self._apply_scene(p.scene_file)
            if why:
                raise StartupError(f'sim_node: parameter scene_file = {p.scene_file} refused: '
                                   f'{why}')
        self._publish_scene()
        self.create_subscription(MarkerArray, 'scene', self._on_scene, QOS_SCENE)

        self._timer, self._last_tick = None, None
        self._T_tip = np.eye(4)                      # the tip's transform, filled every tick
        self._immediate = ImmediateTicks()
        self._last_markers, self._markers_delete_all = -math.inf, True
        self.tick_count, self.refused_commands, self.solve_time = 0, 0, 0.0  # max_command_step
        self._make_timer()
        self.params_ready()
        self.get_logger().info(
            f'sim_node: {self.n} modules at {p.rate_hz:g} Hz, frame {p.frame_id}, task '
            f'{p.task or "(none)"}, tau {self.sim.thermal.params.tau:g} s, arm '
            f'{self.arm.name if self.arm is not None else "nominal"}; ready')

    # scene ------------------------------------------------------------------------------
    def _apply_scene(self, scene: Scene | str) -> str | None:
        """Use ``scene`` (or a scene file) unless the arm collides in it (then: the reason)."""
        if isinstance(scene, str):
            try:
                scene = load_scene(scene)
            except SceneError as e:
                return str(e)
        why = self.sim.use_scene(scene, self.params.clearance)
        if why is None:
            self.scene, self._markers_delete_all = scene, True
        return why

    def _publish_scene(self) -> None:
        self.pub_scene.publish(scene_to_marker_array(self.scene, self.params.frame_id,
                                                     self.get_clock().now().to_msg()))

    def _on_scene(self, msg: MarkerArray) -> None:
        try:
            scene = scene_from_marker_array(msg, source=self.resolve_topic_name('scene'))
        except SceneError as e:
            self.get_logger().warning(f'{e}; refused, the obstacles stay as they were')
            return
        if SceneCheck.same_obstacles(scene, self.scene):
            return                           # our own message, or no change
        why = self._apply_scene(scene)
        if why:
            self.get_logger().warning(f'new scene on {self.resolve_topic_name("scene")} '
                                      f'refused: {why}; the obstacles stay as they were')
            return
        self.get_logger().info(f'new scene: {len(scene)} box(es) from '
                               f'{self.resolve_topic_name("scene")}')
        self._publish_scene()

    @property
    def eq(self) -> Any:
        """The current equilibrium (:class:`origami_ros.model.forward.Equilibrium`)."""
        return self.sim.eq

    # parameters -------------------------------------------------------------------------
    def _thermal_params(self) -> thermal.ThermalParams:
        p = self.params
        return thermal_params_for(self.arm, tau=p.tau, ambient=p.ambient,
                                  setpoint_min=p.setpoint_min, setpoint_max=p.setpoint_max)

    def check_params(self, params: object) -> str | None:
        """Cross-parameter rules: heater range ordered, initial_stiffness of 1 or 3N values."""
        if not params.setpoint_min < params.setpoint_max:
            return (f'setpoint_min = {params.setpoint_min} / setpoint_max = '
                    f'{params.setpoint_max} refused: setpoint_min must be below setpoint_max')
        return per_joint_count_error('initial_stiffness', params.initial_stiffness,
                                     params.n_modules)

    def on_params_changed(self, names: list[str]) -> None:
        """Apply a run-time change (timer, task, thermal parameters)."""
        p = self.params
        if 'rate_hz' in names:
            self._make_timer()
            self.get_logger().info(f'rate_hz now {p.rate_hz:g} Hz')
        if 'task' in names:
            self.sim.set_task(p.task)
            self.scene = task_scene(p.task) if p.task else Scene(source='(no task)')
            self._markers_delete_all = True
            self._publish_scene()
        if 'scene_file' in names and p.scene_file:
            why = self._apply_scene(p.scene_file)
            if why:
                self.get_logger().warning(f'scene_file {p.scene_file} refused: {why}; the '
                                          f'obstacles stay as they were')
            else:
                self._publish_scene()
        if {'tau', 'ambient', 'setpoint_min', 'setpoint_max'} & set(names):
            self.sim.set_thermal_params(tau=p.tau, ambient=p.ambient,
                                        setpoint_min=p.setpoint_min,
                                        setpoint_max=p.setpoint_max)

    def _make_timer(self):
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._timer = self.create_timer(1.0 / self.params.rate_hz, self._tick)

    # inputs -----------------------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray):
        data = np.asarray(msg.data, float)
        mm = data.size == 3 and np.all(np.isfinite(data)) and np.any(data > self.d_max_m) and \
            np.all(data <= self.sim.d_max_mm)
        arr = read_array(self, msg, 'tendon_command', 3, 0.0, self.d_max_m, 'm',
                         rejected='; ignored, keeping the previous command',
                         hint=' (commands are in metres; was this in mm?)' if mm else '')
        if arr is None:
            return
        jump = self.sim.jumping_tendons(arr / MM, self.params.max_command_step / MM)
        if jump:
            self.refused_commands += 1
            self.warn_throttled('tendon_command/jump',
                                f'{self.resolve_topic_name("tendon_command")} '
                                f'{np.round(arr, 5).tolist()} m refused: more than '
                                f'max_command_step = {self.params.max_command_step:g} m from '
                                f'the applied command '
                                f'{np.round(self.sim.applied_command_mm * MM, 5).tolist()} m on '
                                f'tendon(s) {jump}; keeping the applied command')
            return
        if self.sim.command(arr / MM) and self.params.immediate_command and \
                self._immediate.allow(time.monotonic(), 1.0 / self.params.rate_hz,
                                      self.params.immediate_min_interval):
            self._tick()
            self._timer.reset()

    def _on_setpoints(self, msg: Float64MultiArray):
        p = self.params
        arr = read_array(self, msg, 'vsj_heater_setpoints', 3 * self.n, p.setpoint_min,
                         p.setpoint_max, 'degC', clamped=' to the safe heater range',
                         rejected='; ignored, keeping the previous setpoints')
        if arr is not None:
            self.sim.set_setpoints(arr)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.sim.reset()
        self._last_tick = None
        response.success = True
        response.message = (f'reset: tendons released, arm straight, VSJ temperatures and heater '
                            f'setpoints at ambient {self.params.ambient:g} degC')
        self.get_logger().info(response.message)
        self._publish(self.get_clock().now())
        return response

    # simulation -------------------------------------------------------------------------
    def _tick(self):
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        period = 1.0 / self.params.rate_hz
        dt = period if self._last_tick is None else min(max(t - self._last_tick, 0.0),
                                                         5.0 * period)
        self._last_tick = t
        res = self.sim.step(dt)
        if res.solved:
            self.solve_time = res.seconds
        if not res.ok:
            self.warn_throttled('solve/failed', f'{res.error}; keeping the last good '
                                                'equilibrium')
        self._publish(now)                           # /tip_pose first, the diagnosis after
        if self.params.cold_stall_warning and self.sim.cold_stall():
            self.warn_throttled('cold_stall', self.sim.cold_stall_warning(),
                                period=COLD_STALL_PERIOD)
        self.tick_count += 1

    # outputs ----------------------------------------------------------------------------
    def _publish(self, now: object) -> None:
        eq, sim, p = self.sim.eq, self.sim, self.params
        stamp = now.to_msg()
        # /tip_pose before anything else is read or built (the command-to-pose latency); the
        # sensors' noise is drawn in the same order as by sim.sense(): the tip first
        T_tip = self._T_tip
        T_tip[:3, :3] = eq.tip_rotation
        T_tip[:3, 3] = sim.sense_tip()
        publish_tip_pose(self, stamp, p.frame_id, T_tip)
        sensed = sim.sense_rest(T_tip[:3, 3].copy())   # the truth, plus the arm file's noise
        publish_arm_state(
            self, stamp, p.frame_id, tip_T=None, plate_poses=eq.plate_poses,
            displacement_mm=sensed['displacement_mm'], fold_angles=eq.vsj_angles,
            joint_stiffness=eq.stiffness, tension=sensed['tension'],
            command_mm=sim.applied_command_mm,
            stiffness=finite_or(sim.stiffness, sim.model.params.s_max),
            temperature_c=finite_or(sensed['temperature_c'], p.ambient),
            collided=self._collides())
        self.extras.source('model')
        if self.extras.due(now):      # every status is OK: only the rate decides (built then)
            self.extras.diagnostics(model_statuses(self.n, 'simulated', np.asarray(
                eq.tendon_displacement), sim.applied_command_mm, sensed['tension'],
                sim.thermal.temperature, sim.thermal.setpoint, 'model'), now)
        mr = p.marker_rate_hz
        t = now.nanoseconds * 1e-9
        if mr > 0 and (t - self._last_markers >= 1.0 / mr or t < self._last_markers):
            self._last_markers = t
            self.pub_markers.publish(arm_markers(self.sim, self.n, stamp, p.frame_id,
                                                 self._markers_delete_all))
            self._markers_delete_all = False

    def _collides(self) -> bool:
        try:
            return self.sim.collides(self.params.clearance)
        except (ValueError, FloatingPointError) as e:  # pragma: no cover - defensive
            self.warn_throttled('collision/error', f'collision check failed: {e}')
            return False


def main(args: list[str] | None = None) -> int:
    """Run the node (console script ``sim_node``) on the events executor (nodes/runner.py)."""
    return run_node(SimNode, args, default_executor='events')


if __name__ == '__main__':
    raise SystemExit(main())
