"""``sim_node``: the simulated origami manipulator (``docs/spec/ros.md``, *sim_node*).

Every tick (``rate_hz``) it advances the VSJ temperatures towards the heater setpoints (first-order
lag, :mod:`origami_ros.sim.thermal`), maps them to stiffness through the thermoplastic curve,
solves the forward model for the commanded tendon displacements warm-started from its last
equilibrium (quasi-static, :class:`origami_ros.model.ForwardModel`) and publishes the state.

Subscriptions (reliable, volatile, depth 10):

=========================  ==========================  ============================================
topic                      type                        content
=========================  ==========================  ============================================
``/tendon_command``        std_msgs/Float64MultiArray  3 absolute tendon displacements, m, in
                                                       [0, 0.170]; outside: clamped with a warning
``/vsj_heater_setpoints``  std_msgs/Float64MultiArray  3N heater setpoints, °C, ordered like S
                                                       (module 1 faces 1-3, module 2, ...); outside
                                                       [setpoint_min, setpoint_max]: clamped
=========================  ==========================  ============================================

Wrong length, NaN or infinity: the message is rejected (the previous command stays) with a
rate-limited warning naming the problem. With ``max_command_step`` > 0 (``config/nodes.yaml``:
5 mm) a command further than that from the applied command on any tendon is refused the same way:
the arm's own guard of the re-synchronisation rule, as a motor controller with a step limit has,
e.g. against a command still in flight when ``/reset`` ran. It is a second layer: the policy
node never sends such a command when it knows the arm's state (the tests check its commands
themselves, not only what the arm did with them).

Publications (reliable, volatile, depth 10; stamped messages carry ``frame_id``):

==================  ===============================  ==============================================
``/tip_pose``       geometry_msgs/PoseStamped        tip (centre of the last plate's top face), m
``/joint_states``   sensor_msgs/JointState           ``tendon_1..3``: position = achieved
                                                     displacement (m), effort = tension (model
                                                     units per mm); ``vsj_<module>_<face>``:
                                                     position = fold angle gamma (rad), effort =
                                                     elastic hinge moment s*gamma (model units)
``/plate_poses``    geometry_msgs/PoseArray          N+1 plate poses (bottom-face centres, base
                                                     first), m
``/vsj_stiffness``  std_msgs/Float64MultiArray       3N stiffness (model units), layout N x 3
``/vsj_temperature`` std_msgs/Float64MultiArray      3N temperatures, °C, layout N x 3
``/collision``      std_msgs/Bool                    arm closer than ``clearance`` to an obstacle
                                                     of the task
``/markers``        visualization_msgs/MarkerArray   ns ``links`` (vertical links and VSJ chords),
                                                     ``plates`` (plate outlines), ``obstacles``,
                                                     ``goal``; at ``marker_rate_hz``
==================  ===============================  ==============================================

``/joint_states`` also carries ``tendon_<k>_command`` (position = the command this state was
solved for, m, i.e. the motor setpoint the arm applies, acknowledged in the same message as the
state it produced; effort = tension). It equals the last ``/tendon_command`` except while a
solve fails. ``policy_node`` checks every command against it (the re-synchronisation rule,
:mod:`origami_ros.control.resync`).

Service ``/reset`` (std_srvs/Trigger): tendons released (command 0), straight arm, joint
temperatures and heater setpoints back to ``ambient``.

Names are relative (``tip_pose``, ``reset``, ...): the table's absolute names are those of the
default namespace; ``-r __ns:=/arm1`` gives ``/arm1/tip_pose`` etc.

Cold joints: at ambient every VSJ is rigid (2.5) and a pull stalls at the force limit without
moving the tip; the node then warns (rate-limited) that the joints must be heated first
(``/vsj_heater_setpoints``, or the ``stiffness_scheduler``).

Scene (``docs/scenes.md``): the obstacles are the ``task``'s walls, or the boxes of the scene
file ``scene_file`` (parameter; a file the arm already collides in is refused at start-up), or
the last scene received on ``/scene`` (visualization_msgs/MarkerArray of ``CUBE`` markers,
reliable, transient-local; :mod:`origami_ros.nodes.scene_topic`). A received scene in which the
arm, as it is now, comes closer than ``clearance`` to a box is refused with a warning naming the
box, and the obstacles stay as they were. The node publishes the obstacles it uses on ``/scene``
(transient-local: recorders, RViz and the planner see them) at start-up and on every change;
its own message coming back is recognised and ignored. ``/collision`` and ``/markers`` follow
the scene.

The simulation itself (model, thermal state, collision, reset) is
:class:`origami_ros.sim.simulator.Simulator`; this node is its ROS glue.

Choices: with ``immediate_command`` (default) a changed tendon command is solved and published at
once and the next periodic tick follows one period later, so the rate stays ``rate_hz`` while the
command-to-pose latency drops from up to one period to the solve time. The thermal state advances
by the measured time between ticks (node clock, capped at 5 periods), so the lag follows real
time even when a tick is late; heaters can also cool (a setpoint
below the current temperature is followed with the same lag). A solve that raises or does not
converge keeps the last good equilibrium (warning, rate-limited) and is retried next tick from
it. When neither the command nor the stiffness changed and the last solve converged the solve is
skipped. The solver runs single-threaded (``numba.set_num_threads(1)``): for one solve per tick
that is much faster than waking numba's worker threads. Nothing non-finite is ever published
(every outgoing array is checked).
"""
from __future__ import annotations

import math
import time

import numba
import numpy as np
from geometry_msgs.msg import Point, PoseArray, PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, ColorRGBA, Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from origami_ros.envs.collision import box_arrays, box_poses
from origami_ros.envs.scene import Scene, SceneError, load_scene, start_collision, task_scene
from origami_ros.node_support.immediate_tick import ImmediateTicks
from origami_ros.node_support.process import StartupError
from origami_ros.node_support.validation import finite_or, validate_array
from origami_ros.nodes.arm_common import (
    ArmExtras,
    create_state_publishers,
    model_statuses,
    pose_msg,
    vsj_array_layout,
)
from origami_ros.nodes.common import QOS_DEFAULT, OrigamiNode, run_node
from origami_ros.nodes.scene_topic import (
    QOS_SCENE,
    scene_from_marker_array,
    scene_to_marker_array,
)
from origami_ros.sim import thermal
from origami_ros.sim.simulator import Simulator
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

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        self.n = p.n_modules
        # The model's kernels are numba-parallel over the batch axis; for the one solve per
        # tick, waking worker threads costs more (~5 ms on a busy 2-core machine) than the
        # solve (~0.2 ms). The thread count is per calling thread: every callback runs here.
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
        self.tendon_names = [f'tendon_{k}' for k in (1, 2, 3)]
        self.command_names = [f'tendon_{k}_command' for k in (1, 2, 3)]
        self.vsj_names = [f'vsj_{j}_{k}' for j in range(1, self.n + 1) for k in (1, 2, 3)]

        q = QOS_DEFAULT
        create_state_publishers(self, q)
        self.create_subscription(Float64MultiArray, 'tendon_command', self._on_command, q)
        self.create_subscription(Float64MultiArray, 'vsj_heater_setpoints', self._on_setpoints,
                                 q)
        self.create_service(Trigger, 'reset', self._on_reset)
        # the arm contract's /diagnostics, /tip_source, /arm_fault (docs/arm_contract.md)
        self.extras = ArmExtras(self, 2.0)
        self.pub_scene = self.create_publisher(MarkerArray, 'scene', QOS_SCENE)
        self.scene = task_scene(p.task) if p.task else Scene(source='(no task)')
        if p.scene_file:
            why = self._apply_scene_file(p.scene_file)
            if why:
                raise StartupError(f'sim_node: parameter scene_file = {p.scene_file} refused: '
                                   f'{why}')
        self._publish_scene()
        self.create_subscription(MarkerArray, 'scene', self._on_scene, QOS_SCENE)

        self._timer = None
        self._immediate = ImmediateTicks()
        self._last_tick: float | None = None
        self._last_markers = -math.inf
        self._markers_delete_all = True
        self.tick_count = 0
        self.refused_commands = 0       # commands refused by max_command_step
        self.solve_time = 0.0
        self._make_timer()
        self.params_ready()
        self.get_logger().info(
            f'sim_node: {self.n} modules at {p.rate_hz:g} Hz, frame {p.frame_id}, task '
            f'{p.task or "(none)"}, tau {self.sim.thermal.params.tau:g} s, arm '
            f'{self.arm.name if self.arm is not None else "nominal"}; ready')

    # scene ------------------------------------------------------------------------------
    def _apply_scene(self, scene: Scene) -> str | None:
        """Use ``scene`` unless the arm, as it is now, collides in it (then: the reason)."""
        why = start_collision(scene, self.sim.eq.plate_poses, self.params.clearance)
        if why:
            return why
        self.scene = scene
        self.sim.obstacles = box_arrays(scene)
        self._markers_delete_all = True
        return None

    def _apply_scene_file(self, path: str) -> str | None:
        try:
            return self._apply_scene(load_scene(path))
        except SceneError as e:
            return str(e)

    def _publish_scene(self) -> None:
        self.pub_scene.publish(scene_to_marker_array(self.scene, self.params.frame_id,
                                                     self.get_clock().now().to_msg()))

    def _on_scene(self, msg: MarkerArray) -> None:
        try:
            scene = scene_from_marker_array(msg, source=self.resolve_topic_name('scene'))
        except SceneError as e:
            self.get_logger().warning(f'{e}; refused, the obstacles stay as they were')
            return
        new, old = box_arrays(scene), box_arrays(self.scene)
        if new.shape == old.shape and np.allclose(new, old, rtol=0.0, atol=1e-9):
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
    def eq(self):
        """The current equilibrium (:class:`origami_ros.model.forward.Equilibrium`)."""
        return self.sim.eq

    # parameters -------------------------------------------------------------------------
    def _thermal_params(self) -> thermal.ThermalParams:
        p = self.params
        if self.arm is not None:   # the arm file's curve and time constant are the arm's physics
            return thermal.ThermalParams.from_config(
                None, **{**dict(self.arm.thermal), 'ambient': p.ambient,
                         'setpoint_min': p.setpoint_min, 'setpoint_max': p.setpoint_max})
        return thermal.ThermalParams.from_config(tau=p.tau, ambient=p.ambient,
                                                 setpoint_min=p.setpoint_min,
                                                 setpoint_max=p.setpoint_max)

    def check_params(self, params) -> str | None:
        """Cross-parameter rules: heater range ordered, initial_stiffness of 1 or 3N values."""
        if not params.setpoint_min < params.setpoint_max:
            return (f'setpoint_min = {params.setpoint_min} / setpoint_max = '
                    f'{params.setpoint_max} refused: setpoint_min must be below setpoint_max')
        n = 3 * params.n_modules
        if len(params.initial_stiffness) not in (0, 1, n):
            return (f'initial_stiffness = {params.initial_stiffness} refused: need 1 or '
                    f'3*n_modules = {n} values, got {len(params.initial_stiffness)}')
        return None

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
            why = self._apply_scene_file(p.scene_file)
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
        arr, why, kind = validate_array(msg, 3, 0.0, self.d_max_m, clamp=True,
                                        name=self.resolve_topic_name('tendon_command'), unit='m')
        if why:
            hint = ''
            data = np.asarray(msg.data, float)
            if arr is not None and np.any(data > self.d_max_m) and \
                    np.all(data <= self.sim.d_max_mm):
                hint = ' (commands are in metres; was this in mm?)'
            verdict = '; ignored, keeping the previous command' if arr is None else ''
            self.warn_throttled(f'tendon_command/{kind}', f'{why}{hint}{verdict}')
        if arr is not None:
            jump = self.sim.jumping_tendons(arr / MM, self.params.max_command_step / MM)
            if jump:
                applied = np.round(self.sim.applied_command_mm * MM, 5).tolist()
                self.refused_commands += 1
                self.warn_throttled('tendon_command/jump',
                                    f'{self.resolve_topic_name("tendon_command")} '
                                    f'{np.round(arr, 5).tolist()} m refused: more than '
                                    f'max_command_step = {self.params.max_command_step:g} m from '
                                    f'the applied command {applied} m on tendon(s) {jump}; '
                                    f'keeping the applied command')
                return
            changed = self.sim.command(arr / MM)
            if changed and self.params.immediate_command:
                if self._immediate.allow(time.monotonic(), 1.0 / self.params.rate_hz,
                                         self.params.immediate_min_interval):
                    self._tick()
                    self._timer.reset()

    def _on_setpoints(self, msg: Float64MultiArray):
        p = self.params
        arr, why, kind = validate_array(msg, 3 * self.n, p.setpoint_min, p.setpoint_max,
                                        clamp=True,
                                        name=self.resolve_topic_name('vsj_heater_setpoints'),
                                        unit='degC')
        if why:
            verdict = '; ignored, keeping the previous setpoints' if arr is None else \
                ' to the safe heater range'
            self.warn_throttled(f'vsj_heater_setpoints/{kind}', why + verdict)
        if arr is not None:
            self.sim.set_setpoints(arr)

    def _on_reset(self, request, response):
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
        if self.params.cold_stall_warning and self.sim.cold_stall():
            self.warn_throttled(
                'cold_stall',
                f'tendon command {np.round(self.sim.command_mm * MM, 4).tolist()} m stalls at '
                f'the force limit: every joint is rigid at '
                f'{float(np.min(self.sim.thermal.temperature)):.0f} degC, so the tip does not '
                f'move. Heat the joints first (vsj_heater_setpoints, or a stiffness_scheduler '
                f'target)', period=COLD_STALL_PERIOD)
        self._publish(now)
        self.tick_count += 1

    # outputs ----------------------------------------------------------------------------
    def _publish(self, now):
        eq, sim, p = self.sim.eq, self.sim, self.params
        stamp = now.to_msg()
        frame = p.frame_id
        sensed = sim.sense()   # the truth, plus the arm file's sensor noise

        T_tip = np.eye(4)
        T_tip[:3, :3] = eq.tip_rotation
        T_tip[:3, 3] = sensed['tip_mm']
        tip = PoseStamped()
        tip.header.stamp, tip.header.frame_id = stamp, frame
        tip.pose = pose_msg(T_tip)

        js = JointState()
        js.header.stamp, js.header.frame_id = stamp, frame
        js.name = self.tendon_names + self.vsj_names + self.command_names
        gam = np.asarray(eq.vsj_angles, float).reshape(-1)
        s = np.asarray(eq.stiffness, float).reshape(-1)
        tension = sensed['tension']
        pos = np.concatenate([sensed['displacement_mm'] * MM, gam,
                              sim.applied_command_mm * MM])
        eff = np.concatenate([tension, s * gam, tension])
        js.position = finite_or(pos, 0.0).tolist()
        js.effort = finite_or(eff, 0.0).tolist()

        pa = PoseArray()
        pa.header.stamp, pa.header.frame_id = stamp, frame
        pa.poses = [pose_msg(T) for T in eq.plate_poses]

        ms = vsj_array_layout(Float64MultiArray(), self.n)
        ms.data = finite_or(sim.stiffness, sim.model.params.s_max).tolist()
        mt = vsj_array_layout(Float64MultiArray(), self.n)
        mt.data = finite_or(sensed['temperature_c'], p.ambient).tolist()

        self.pub_tip.publish(tip)
        self.pub_js.publish(js)
        self.pub_plates.publish(pa)
        self.pub_stiff.publish(ms)
        self.pub_temp.publish(mt)
        self.pub_coll.publish(Bool(data=self._collides()))
        self.extras.source('model')
        self.extras.diagnostics(model_statuses(
            self.n, 'simulated', np.asarray(eq.tendon_displacement), sim.applied_command_mm,
            tension, sim.thermal.temperature, sim.thermal.setpoint, 'model'), now)

        mr = p.marker_rate_hz
        t = now.nanoseconds * 1e-9
        if mr > 0 and (t - self._last_markers >= 1.0 / mr or t < self._last_markers):
            self._last_markers = t
            self.pub_markers.publish(self._markers(stamp, frame))

    def _collides(self) -> bool:
        try:
            return self.sim.collides(self.params.clearance)
        except (ValueError, FloatingPointError) as e:  # pragma: no cover - defensive
            self.warn_throttled('collision/error', f'collision check failed: {e}')
            return False

    def _markers(self, stamp, frame) -> MarkerArray:
        out = MarkerArray()
        if self._markers_delete_all:
            d = Marker()
            d.header.stamp, d.header.frame_id = stamp, frame
            d.action = Marker.DELETEALL
            out.markers.append(d)
            self._markers_delete_all = False

        def base(ns, mid, mtype, rgba):
            m = Marker()
            m.header.stamp, m.header.frame_id = stamp, frame
            m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
            m.pose.orientation.w = 1.0
            m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
            m.frame_locked = True
            return m

        p0, p1 = self.sim.segments()
        n_links = 6 * self.n if p0.shape[0] >= 6 * self.n else p0.shape[0]

        def lines(m, a, b):
            pts = []
            for u, v in zip(a, b):
                pts.append(Point(x=float(u[0]) * MM, y=float(u[1]) * MM, z=float(u[2]) * MM))
                pts.append(Point(x=float(v[0]) * MM, y=float(v[1]) * MM, z=float(v[2]) * MM))
            m.points = pts
            return m

        links = base('links', 0, Marker.LINE_LIST, (0.9, 0.6, 0.1, 1.0))
        links.scale.x = 0.002  # 2 mm line width (link diameter)
        out.markers.append(lines(links, p0[:n_links], p1[:n_links]))
        if p0.shape[0] > n_links:
            plates = base('plates', 0, Marker.LINE_LIST, (0.3, 0.5, 0.9, 1.0))
            plates.scale.x = 0.0015
            out.markers.append(lines(plates, p0[n_links:], p1[n_links:]))
        for i, (c, size, yaw) in enumerate(zip(*box_poses(self.sim.obstacles))):
            m = base('obstacles', i, Marker.CUBE, (0.8, 0.1, 0.1, 0.5))
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) * MM for v in c)
            m.pose.orientation.z, m.pose.orientation.w = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
            # a wall (0 thick) is drawn 0.5 mm thick (/scene carries the exact sizes)
            m.scale.x, m.scale.y, m.scale.z = (0.0005 if v == 0.0 else max(float(v) * MM, 1e-4)
                                               for v in size)
            out.markers.append(m)
        if self.sim.goal_mm is not None:
            g = base('goal', 0, Marker.SPHERE, (0.1, 0.8, 0.2, 0.8))
            g.pose.position.x, g.pose.position.y, g.pose.position.z = \
                (float(v) * MM for v in self.sim.goal_mm)
            g.scale.x = g.scale.y = g.scale.z = 0.005
            out.markers.append(g)
        return out


def main(args=None):
    """Run the node (console script ``sim_node``)."""
    return run_node(SimNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
