"""``policy_node``: the co-optimised PPO policy on the tendons (``docs/spec/ros.md``).

Loads a checkpoint (the policy from its numpy export when current, else SB3), checks at start-up
that it was trained for this arm, then at ``rate_hz`` runs the policy and publishes absolute
tendon displacements on ``/tendon_command``, every command through the command guard and the
re-synchronisation rule. An any-goal checkpoint serves goals on ``/goal_pose`` (plan, release,
heat, drive; ``/goal_status``); a scene on ``/scene`` replaces the obstacles. The full behaviour,
topics and QoS: ``docs/policy_node.md``; the parameters: ``config/params/policy_node.yaml``.

The node is glue: its callbacks parse the messages into mm and hand them to one
:class:`~origami_ros.control.policy_runtime.PolicyRuntime`, which decides, and publish what it
says through the outlet below.
"""
from __future__ import annotations

import json
import time
from types import SimpleNamespace

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.logging import LoggingSeverity
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from origami_ros.control.joint_state import parse_applied_command, parse_joint_states
from origami_ros.control.policy_runtime import PolicyRuntime
from origami_ros.envs.scene import SceneError
from origami_ros.model.params import ModelParams
from origami_ros.node_support.validation import pose_position, validate_array
from origami_ros.nodes.common import QOS_DEFAULT, QOS_LATCHED, OrigamiNode, run_node
from origami_ros.nodes.scene_topic import QOS_SCENE, scene_from_marker_array
from origami_ros.units import MM

#: /goal_status: reliable, transient-local, depth 10 (a late subscriber sees the recent history)
QOS_STATUS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


class PolicyNode(OrigamiNode):
    """See the module docstring and ``docs/policy_node.md``.

    Args:
        policy: a policy object with ``act(obs)`` (default: loaded from the checkpoint).
        **kwargs: passed to ``rclpy.node.Node``.

    Raises:
        StartupError: a refused parameter, a missing checkpoint, one for another arm.
    """

    NODE_NAME = 'policy_node'

    def __init__(self, policy: object = None, **kwargs: object) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        self.n = p.n_modules
        self.pub_goal_status = None
        outlet = SimpleNamespace(
            command=self._publish, target=self._publish_target, goal_status=self._goal_status,
            episode_done=lambda d: self.pub_done.publish(Bool(data=d)),
            status=lambda text: self.pub_status.publish(String(data=text)),
            log=self._log, info_throttled=self._info_throttled, topic=self.resolve_topic_name)
        self.rt = rt = PolicyRuntime(p, outlet, self.warn_throttled, policy)
        q = QOS_DEFAULT
        self.pub_cmd = self.create_publisher(Float64MultiArray, 'tendon_command', q)
        self.pub_done = self.create_publisher(Bool, 'episode_done', QOS_LATCHED)
        self.pub_status = self.create_publisher(String, '~/status', QOS_LATCHED)
        self.create_subscription(JointState, 'joint_states', self._on_joint_states, q)
        # with arm_config the stiffness is the file's of /vsj_temperature (its curve)
        self.create_subscription(Float64MultiArray, 'vsj_stiffness' if rt.ctrl_arm is None
                                 else 'vsj_temperature', self._on_stiffness, q)
        self.create_subscription(PoseStamped, 'tip_pose', self._on_tip, q)
        self.create_subscription(Bool, 'collision', self._on_collision, q)
        self.create_subscription(Bool, 'stiffness_ready', self._on_ready, QOS_LATCHED)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, q)
        self.create_subscription(MarkerArray, 'scene', self._on_scene, QOS_SCENE)
        self.create_service(Trigger, '~/restart', self._on_restart)
        # an arm backend's latched fault (docs/arm_contract.md) ends the episode where it is
        self.create_subscription(String, 'arm_fault', self._on_arm_fault, QOS_LATCHED)
        self.pub_done.publish(Bool(data=False))
        if rt.any_goal:
            self.pub_target = self.create_publisher(Float64MultiArray, 'target_stiffness', q)
            self._goal_status_publisher()
            rt.start_session()
        rt.publish_status()
        self._timer = self.create_timer(1.0 / p.rate_hz, self._tick)
        self.params_ready()
        g = np.round(rt.ctl.goal_mm * MM, 4).tolist()
        self.get_logger().info(
            f'policy_node: checkpoint {rt.checkpoint} (task {rt.design["task"]}, {self.n} '
            f'modules, obs {rt.design["obs_size"]}), goal {g} m, {p.rate_hz:g} Hz, '
            f'{rt.ctl.max_steps} steps per episode, policy {rt.policy_kind}; '
            + ('any goal: waiting for /goal_pose' if rt.any_goal else
               f'waiting for {self.resolve_topic_name("stiffness_ready")}') + '; ready')
        rt.start_guard()
        if rt.any_goal and p.goal:
            rt.session.start_goal(rt.goal_from_params())

    # what the runtime holds, by the names the bringup and the tests read
    ctl = property(lambda self: self.rt.ctl)
    ready = property(lambda self: self.rt.ready)
    inference_times = property(lambda self: self.rt.inference_times)
    task = property(lambda self: self.rt.task)

    # inputs -----------------------------------------------------------------------------
    def _on_joint_states(self, msg: JointState) -> None:
        try:
            _, gamma = parse_joint_states(msg.name, msg.position, self.n)
            applied = parse_applied_command(msg.name, msg.position, self.rt.ctl.d_max_mm * MM)
        except ValueError as e:
            self.warn_throttled('joint_states/rejected',
                                f'{self.resolve_topic_name("joint_states")} rejected: {e}')
            return
        if self.rt.ctrl_arm is not None:             # the motors' frame -> the model's
            applied = self.rt.ctrl_arm.from_arm_mm(applied / MM) * MM
        self.rt.on_joint_states(gamma, applied / MM, time.monotonic())

    def _on_stiffness(self, msg: Float64MultiArray) -> None:
        """``/vsj_stiffness``, or with ``arm_config`` the file's stiffness of /vsj_temperature."""
        arm = self.rt.ctrl_arm
        topic = 'vsj_stiffness' if arm is None else 'vsj_temperature'
        arr, why, kind = validate_array(msg, 3 * self.n, 0.0 if arm is None else None, None,
                                        name=self.resolve_topic_name(topic))
        if arr is None:
            self.warn_throttled(f'{topic}/{kind}', f'{why}; ignored')
            return
        self.rt.ctl.set_stiffness(arr if arm is None else arm.stiffness(arr), time.monotonic())

    def _pose_position(self, msg: PoseStamped, topic: str, limit_m: float) -> np.ndarray | None:
        """The message's position (m) if finite, within ``limit_m`` and in our frame, else None."""
        p = msg.pose.position
        arr, why, kind = pose_position([p.x, p.y, p.z], msg.header.frame_id,
                                       self.params.frame_id, limit_m,
                                       self.resolve_topic_name(topic))
        if arr is None:
            self.warn_throttled(f'{topic}/{kind}', f'{why}; ignored')
        return arr

    def _on_tip(self, msg: PoseStamped) -> None:
        arr = self._pose_position(msg, 'tip_pose', 10.0)
        if arr is not None:
            self.rt.ctl.set_tip(arr / MM, time.monotonic())

    def _on_collision(self, msg: Bool) -> None:
        self.rt.ctl.set_collision(bool(msg.data), time.monotonic())

    def _on_ready(self, msg: Bool) -> None:
        self.rt.on_ready(bool(msg.data))

    def _on_goal(self, msg: PoseStamped) -> None:
        arr = self._pose_position(msg, 'goal_pose', 1.0)
        if arr is not None:
            self.rt.on_goal(arr / MM)

    def _on_scene(self, msg: MarkerArray) -> None:
        try:
            scene = scene_from_marker_array(msg, source=self.resolve_topic_name('scene'))
        except SceneError as e:
            self.rt.on_scene(None, error=str(e))
            return
        self.rt.on_scene(scene)

    def _on_arm_fault(self, msg: String) -> None:
        self.rt.on_arm_fault(msg.data)

    def _on_restart(self, request: Trigger.Request,
                 response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.rt.restart()
        return response

    # parameters -------------------------------------------------------------------------
    def check_params(self, params: object) -> str | None:
        """``d_max`` may not exceed the model's displacement range (config/model.yaml)."""
        d_max_m = ModelParams.from_config().d_max * MM
        if params.d_max > d_max_m:
            return (f'd_max = {params.d_max} refused: at most the model\'s d_max = {d_max_m:g} m '
                    f'(config/model.yaml), or 0 for that')
        return None

    def on_params_changed(self, names: list[str]) -> None:
        """Apply a run-time change to the timer, the controller and the any-goal session."""
        if 'rate_hz' in names:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / self.params.rate_hz, self._tick)
        self.rt.params = self.params
        self.rt.params_changed(names)

    # outputs ----------------------------------------------------------------------------
    def _tick(self) -> None:
        self.rt.tick(time.monotonic())

    def _publish(self, cmd_mm: np.ndarray) -> None:
        """Publish a command (mm, (3,), already clipped) on ``tendon_command``.

        At log level debug (``--log-level policy_node:=debug``) each is logged with its number,
        so what the node sent can be told from what a subscriber received (DDS delivers nothing
        a publisher sent before it matched a subscriber).
        """
        arm = self.rt.ctrl_arm
        wire = cmd_mm if arm is None else arm.to_arm_mm(cmd_mm)    # the motors' frame
        m = Float64MultiArray()
        m.data = [float(v) * MM for v in wire]
        self.pub_cmd.publish(m)
        log = self.get_logger()
        if log.is_enabled_for(LoggingSeverity.DEBUG):
            log.debug(f'tendon_command #{self.rt.commands_sent}: {list(m.data)} m')

    def _publish_target(self, stiffness: np.ndarray) -> None:
        m = Float64MultiArray()
        m.data = [float(v) for v in stiffness]
        self.pub_target.publish(m)

    def _goal_status_publisher(self):
        if self.pub_goal_status is None:
            self.pub_goal_status = self.create_publisher(String, 'goal_status', QOS_STATUS)
        return self.pub_goal_status

    def _goal_status(self, record: dict) -> None:
        self._goal_status_publisher().publish(String(data=json.dumps(record)))

    def _log(self, level: str, text: str) -> None:
        """A log line (one call site per severity: rclpy refuses two at one)."""
        if level == 'info':
            self.get_logger().info(text)
        elif level == 'warning':
            self.get_logger().warning(text)
        else:
            self.get_logger().error(text)

    def _info_throttled(self, text: str, period: float) -> None:
        # (rclpy's own per-call-site throttling: ThrottledLogger's info() would share a call
        # site with its warnings, which rclpy refuses)
        self.get_logger().info(text, throttle_duration_sec=period)

    def destroy_node(self) -> None:
        """Stop the planner thread (a running plan finishes within its time limit)."""
        if getattr(self, 'rt', None) is not None:
            self.rt.shutdown()
        return super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the node (console script ``policy_node``)."""
    return run_node(PolicyNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
