"""``live_view``: the arm in Foxglove, live, over the Foxglove WebSocket protocol.

Serves with ``foxglove-sdk`` (no ``foxglove_bridge``, no ROS install needed): open Foxglove,
*Open connection*, ``ws://<host>:<port>`` (default ``ws://127.0.0.1:8765``), and load
``config/foxglove_layout.json``. The scene is built by :class:`origami_ros.viz.scene.ArmScene`.

Subscriptions (relative names, so a namespace separates two arms; reliable, volatile, depth 10):
``plate_poses``, ``tip_pose``, ``joint_states``, ``vsj_stiffness``, ``vsj_temperature``,
``goal_pose`` and ``status_topic`` (default ``goal_status``, std_msgs/String with a JSON object:
the any-goal planner's status).

Foxglove channels (names resolved like topics: ``viz/scene`` is ``/viz/scene``, or
``/arm1/viz/scene`` in namespace ``/arm1``):

======================  =======================  ==================================================
channel                 schema                   content
======================  =======================  ==================================================
``viz/scene``           foxglove.SceneUpdate     plates, links, VSJ chords coloured by stiffness or
                        (protobuf)               temperature (``colour_by``), obstacles (the
                                                 task's, then those of ``/scene``), goal, tip,
                                                 trail; at ``scene_rate_hz``
``viz/tf``              foxglove.FrameTransforms ``frame_id`` -> ``plate_0..N``, ``tip``; with the
                        (protobuf)               scene
``viz/tip_goal``        JSON                     ``distance_mm``, ``tip_mm``, ``goal_mm``; per
                                                 ``tip_pose``
``viz/tendons``         JSON                     ``displacement_mm[3]``, ``tension[3]``; per
                                                 ``joint_states``
``viz/vsj``             JSON                     ``stiffness[3N]``, ``temperature_c[3N]``; per
                                                 ``vsj_temperature`` / ``vsj_stiffness``
``viz/planner_status``  JSON                     the status topic's JSON object (a non-JSON text
                                                 as ``{"text": ...}``); the latest re-sent each
                                                 second
======================  =======================  ==================================================

Load: the SDK serialises and sends in its own (Rust) threads; the node builds a channel's
messages only while a client subscribes to it (the scene at ``scene_rate_hz``, about 2 ms per
build, and a few small JSON objects per sim tick). ``benchmarks/bench_live_view.py`` measures
the sim tick with and without it.

Bad input (wrong lengths, NaN) is skipped with a rate-limited warning; nothing non-finite is sent.
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable

import foxglove
import numpy as np
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from visualization_msgs.msg import MarkerArray

from origami_ros.envs.tasks import load_task
from origami_ros.node_support.process import StartupError
from origami_ros.nodes.common import QOS_DEFAULT, OrigamiNode, run_node
from origami_ros.nodes.scene_topic import QOS_SCENE, SceneError, scene_from_marker_array
from origami_ros.viz import sdk
from origami_ros.viz.scene import ArmScene, tendon_state, tip_goal_distance, vsj_state

__all__ = ['LiveView', 'main', 'PLOT_SCHEMAS']

#: QoS of the planner's status topic (policy_node publishes it this way).
QOS_STATUS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _obj(props: dict) -> dict:
    return {'type': 'object', 'properties': props}


_NUM = {'type': 'number'}
_XYZ = _obj({'x': _NUM, 'y': _NUM, 'z': _NUM})
_ARR = {'type': 'array', 'items': _NUM}

#: JSON schemas of the plot channels (``{channel: (schema name, JSON schema)}``).
PLOT_SCHEMAS = {
    'viz/tip_goal': ('origami_ros.TipGoal', _obj({'distance_mm': _NUM, 'tip_mm': _XYZ,
                                                   'goal_mm': _XYZ})),
    'viz/tendons': ('origami_ros.Tendons', _obj({'displacement_mm': _ARR, 'tension': _ARR})),
    'viz/vsj': ('origami_ros.Vsj', _obj({'stiffness': _ARR, 'temperature_c': _ARR})),
    'viz/planner_status': ('origami_ros.PlannerStatus', {'type': 'object'}),
}


class LiveView(OrigamiNode):
    """See the module docstring."""

    NODE_NAME = 'live_view'

    def __init__(self, **kwargs: object) -> None:
        self.server = None
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        goal, obstacles = None, None
        if p.task:
            try:
                spec = load_task(p.task, p.n_modules)
            except (KeyError, ValueError, OSError) as e:
                raise StartupError(f'parameter task = {p.task!r} refused: {e}') from None
            goal, obstacles = np.asarray(spec.goal, float) * 1e-3, spec.obstacles
        self.scene = ArmScene(p.n_modules, frame_id=p.frame_id, colour_by=p.colour_by,
                              obstacles=obstacles, goal=goal, trail_length=p.trail_length)
        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=self.get_fully_qualified_name(),
                                                host=p.host, port=p.port, context=self.ctx)
        except Exception as e:  # the SDK raises its own error types (address in use, ...)
            raise StartupError(f'cannot serve on {p.host}:{p.port}: {e}') from None
        self.channel_names = {k: self.resolve_topic_name(k) for k in
                              ('viz/scene', 'viz/tf', *PLOT_SCHEMAS)}
        self.ch_scene = SceneUpdateChannel(self.channel_names['viz/scene'], context=self.ctx)
        self.ch_tf = FrameTransformsChannel(self.channel_names['viz/tf'], context=self.ctx)
        self.ch_plot = {
            k: foxglove.Channel(self.channel_names[k], context=self.ctx, message_encoding='json',
                                schema=foxglove.Schema(name=name, encoding='jsonschema',
                                                       data=json.dumps(schema).encode()))
            for k, (name, schema) in PLOT_SCHEMAS.items()}

        q = QOS_DEFAULT
        self.create_subscription(PoseArray, 'plate_poses', self._on_plates, q)
        self.create_subscription(PoseStamped, 'tip_pose', self._on_tip, q)
        self.create_subscription(JointState, 'joint_states', self._on_joints, q)
        self.create_subscription(Float64MultiArray, 'vsj_stiffness', self._on_stiffness, q)
        self.create_subscription(Float64MultiArray, 'vsj_temperature', self._on_temperature, q)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, q)
        # the planner publishes its status reliable + transient-local (depth 10): a late
        # live_view still gets the latest
        self.create_subscription(String, p.status_topic, self._on_status, QOS_STATUS)
        # the obstacles follow /scene (docs/scenes.md): the boxes the planner plans around
        self.create_subscription(MarkerArray, 'scene', self._on_scene, QOS_SCENE)
        self._status: dict | None = None
        self._status_sent = 0.0
        self._timer = self.create_timer(1.0 / p.scene_rate_hz, self._publish_scene)
        self.params_ready()
        self.get_logger().info(
            f'live_view: Foxglove WebSocket server on ws://{p.host}:{self.server.port} '
            f'(channels {", ".join(self.channel_names.values())}); colour by {p.colour_by}; ready')

    # parameters -------------------------------------------------------------------------
    def on_params_changed(self, names: list[str]) -> None:
        """Apply ``colour_by`` and ``scene_rate_hz`` changes.

        Args:
            names: the changed parameters.
        """
        if 'warn_period' in names:
            self.warn_throttled.period = self.params.warn_period
        if 'colour_by' in names:
            self.scene.colour_by = self.params.colour_by
        if 'scene_rate_hz' in names:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / self.params.scene_rate_hz,
                                            self._publish_scene)

    # inputs -----------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _on_plates(self, msg: PoseArray) -> None:
        try:
            self.scene.set_plate_poses(msg.poses)
        except ValueError as e:
            self.warn_throttled('plate_poses', f'plate_poses skipped: {e}')

    def _on_tip(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        tip = np.array([p.x, p.y, p.z])
        if not np.isfinite(tip).all():
            self.warn_throttled('tip_pose', 'tip_pose skipped: not finite')
            return
        self.scene.add_tip(tip)
        self._plot('viz/tip_goal', lambda: tip_goal_distance(tip, self.scene.goal))

    def _on_joints(self, msg: JointState) -> None:
        self._plot('viz/tendons', lambda: tendon_state(msg.name, msg.position, msg.effort))

    def _array(self, msg: Float64MultiArray, what: str) -> np.ndarray | None:
        a = np.asarray(msg.data, float)
        if a.shape != (3 * self.params.n_modules,) or not np.isfinite(a).all():
            self.warn_throttled(what, f'{what} skipped: expected {3 * self.params.n_modules} '
                                      f'finite values, got {a.size}')
            return None
        return a

    def _on_stiffness(self, msg: Float64MultiArray) -> None:
        a = self._array(msg, 'vsj_stiffness')
        if a is not None:
            self.scene.set_stiffness(a)

    def _on_temperature(self, msg: Float64MultiArray) -> None:
        a = self._array(msg, 'vsj_temperature')
        if a is not None:
            self.scene.set_temperature(a)
            self._plot('viz/vsj', lambda: vsj_state(self.scene.stiffness, a))

    def _on_scene(self, msg: MarkerArray) -> None:
        try:
            self.scene.set_obstacles(scene_from_marker_array(
                msg, source=self.resolve_topic_name('scene')))
        except SceneError as e:
            self.warn_throttled('scene/rejected', f'{e}; ignored')

    def _on_goal(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        g = np.array([p.x, p.y, p.z])
        if np.isfinite(g).all():
            self.scene.set_goal(g)
        else:
            self.warn_throttled('goal_pose', 'goal_pose skipped: not finite')

    def _on_status(self, msg: String) -> None:
        try:
            status = json.loads(msg.data)
        except ValueError:
            status = None
        if not isinstance(status, dict):
            status = {'text': msg.data}
        self._status = status
        self._send_status()

    def _send_status(self) -> None:
        # re-sent every second, so a client that subscribes later sees the current status
        if self._status is not None:
            self._status_sent = time.monotonic()
            self._plot('viz/planner_status', lambda: self._status)

    # output -----------------------------------------------------------------------------
    def _publish_scene(self) -> None:
        if time.monotonic() - self._status_sent >= 1.0:
            self._send_status()
        if self.scene.plate_poses is None:
            return
        ns = self._now_ns()
        if self.ch_scene.has_sinks():          # built only while a client subscribes
            self.ch_scene.log(sdk.scene_update(self.scene.scene_update(ns)), log_time=ns)
        if self.ch_tf.has_sinks():
            self.ch_tf.log(sdk.frame_transforms(self.scene.frame_transforms(ns)), log_time=ns)

    def _plot(self, channel: str, build: Callable[[], dict]) -> None:
        ch = self.ch_plot[channel]
        if ch.has_sinks():
            ch.log(build(), log_time=self._now_ns())

    def destroy_node(self) -> None:
        """Stop the WebSocket server, then destroy the node."""
        if self.server is not None:
            try:
                self.server.stop()
            except Exception as e:  # pragma: no cover - best effort during shutdown
                print(f'[WARN] [live_view]: stopping the server failed: {e}', flush=True)
            self.server = None
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the node (console script ``live_view``); returns the exit status."""
    return run_node(LiveView, args)


if __name__ == '__main__':
    raise SystemExit(main())
