"""The episode recorder's subscriptions of the topics it records (rclpy glue).

Which type and QoS each topic is subscribed with is :mod:`origami_ros.recording.topic_choice`
(like ``ros2 bag record``); this module looks the topics up in the graph until each has a
publisher (or a type given in ``topic_types``), subscribes them raw, and takes at shutdown what
their histories still hold (:meth:`RecordedTopics.drain`); :class:`LatestMessages` keeps the
latest raw message of the side inputs (the replay scene's, joint_states).
``docs/episode_recorder.md``.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from origami_ros.nodes.common import QOS_DEFAULT
from origami_ros.nodes.scene_topic import QOS_SCENE
from origami_ros.recording import import_message, normalize_type
from origami_ros.recording.topic_choice import RECORD_DEPTH, graph_type, recording_qos


class RecordedTopics:
    """Subscriptions of ``topics`` (resolved names) on ``node``, made as they are discovered.

    Args:
        node: the recorder (an ``OrigamiNode``: ``warn_throttled``).
        topics: the topics to record.
        on_message: ``on_message(topic, raw data, message info)`` for every message.
        on_new: ``on_new(topic)`` once a topic is subscribed (its type and QoS known).
    """

    def __init__(self, node: Node, topics: list[str],
                 on_message: Callable[[str, bytes, Any], None],
                 on_new: Callable[[str], None]) -> None:
        self.node, self.topics = node, topics
        self._on_message, self._on_new = on_message, on_new
        self.types: dict[str, str] = {}          # topic -> pkg/msg/Type once subscribed
        self.qos: dict[str, QoSProfile] = {}
        self.subs: dict[str, Any] = {}
        self.given: dict[str, str] = {}

    def set_given(self, items: Iterable[str]) -> None:
        """The ``topic_types`` parameter: ``topic=pkg/msg/Type`` entries."""
        given = {}
        for item in items:
            t, typ = item.split('=', 1)
            given[self.node.resolve_topic_name(t)] = normalize_type(typ)
        self.given = given

    @property
    def complete(self) -> bool:
        """Every topic is subscribed."""
        return len(self.subs) >= len(self.topics)

    def subscription_qos(self, topic: str) -> QoSProfile:
        """The QoS a topic is recorded with (``topic_choice.recording_qos``)."""
        chosen = recording_qos(self.node.get_publishers_info_by_topic(topic),
                               ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL)
        if chosen is None:
            return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
                              reliability=QOS_DEFAULT.reliability,
                              durability=QOS_DEFAULT.durability)
        best_effort, transient_local, depth = chosen
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=depth,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local
            else DurabilityPolicy.VOLATILE)

    def _type(self, topic: str) -> str | None:
        typ = self.given.get(topic)
        if typ is None:
            node = self.node
            typ, why = graph_type(node.get_publishers_info_by_topic(topic),
                                  node.get_subscriptions_info_by_topic(topic),
                                  (node.get_name(), node.get_namespace()))
            if typ is None and 'several' in why:
                node.warn_throttled(f'type/{topic}', f'{topic}: {why}; not recorded '
                                    f'(name one with topic_types)')
        return typ

    def discover(self) -> None:
        """Subscribe every topic not yet subscribed whose type is known now."""
        node = self.node
        for topic in self.topics:
            if topic in self.subs:
                continue
            typ = self._type(topic)
            if typ is None:
                continue
            try:
                typ = normalize_type(typ)
                cls = import_message(typ)
            except ValueError as e:
                node.warn_throttled(f'type/{topic}', f'{topic}: {e}; not recorded')
                continue
            qos = self.subscription_qos(topic)
            try:
                self.subs[topic] = node.create_subscription(
                    cls, topic, lambda data, info, t=topic: self._on_message(t, data, info), qos,
                    raw=True)
            except Exception as e:  # pragma: no cover - defensive
                node.warn_throttled(f'sub/{topic}', f'cannot subscribe {topic}: {e}')
                continue
            self.types[topic] = typ
            self.qos[topic] = qos
            node.get_logger().info(f'recording {topic} ({typ}, {qos.reliability.name.lower()}, '
                                   f'{qos.durability.name.lower()})')
            self._on_new(topic)

    def drain(self, limit: int = 1_000_000) -> int:
        """Take every message already received but not yet handed to a callback.

        DDS keeps what arrived in each subscription's history (depth at least
        :data:`RECORD_DEPTH`) until the executor takes it; at shutdown the spin loop stops, so
        without this whatever the executor had not taken yet (seconds of every topic on a busy
        machine) would never reach the file. Takes from every recording subscription until it
        is empty (the executor's own ``take_message``), at most ``limit`` messages in all, and
        hands each to ``on_message``.

        Returns:
            The number of messages taken.
        """
        n = 0
        for topic, sub in list(self.subs.items()):
            while n < limit:
                try:
                    with sub.handle:
                        got = sub.handle.take_message(sub.msg_type, sub.raw)
                except Exception:  # pragma: no cover - a destroyed subscription
                    break
                if got is None:
                    break
                self._on_message(topic, got[0], got[1])
                n += 1
        return n


#: the side inputs: the replay scene's (``viz.replay.ReplayScene.INPUTS``) and joint_states
SIDE_INPUTS = {'plate_poses': PoseArray, 'tip_pose': PoseStamped,
               'vsj_stiffness': Float64MultiArray, 'goal_pose': PoseStamped,
               'joint_states': JointState, 'scene': MarkerArray}


class LatestMessages:
    """The latest raw message of each side input, decoded only when used.

    The scene's inputs and joint_states (for the mid-episode check) are kept as raw CDR bytes
    and decoded when used (the scene at ``scene_rate_hz``, joint_states once per file), so the
    50 Hz topics cost no Python deserialization. Recorded topics come through the recorder's
    message callback (which calls ``on_side`` too); the others get a raw subscription of their
    own, calling ``on_side(topic, data)``.
    """

    def __init__(self, node: Node, recorded: Iterable[str],
                 on_side: Callable[[str, bytes], None]) -> None:
        self.node = node
        self.types = {node.resolve_topic_name(k): v for k, v in SIDE_INPUTS.items()}
        self.latest: dict[str, bytes] = {}
        recorded = set(recorded)
        for topic, cls in self.types.items():
            if topic not in recorded:
                qos = QOS_SCENE if cls is MarkerArray else QOS_DEFAULT   # /scene is latched
                node.create_subscription(cls, topic, lambda data, t=topic: on_side(t, data),
                                         qos, raw=True)

    def __contains__(self, topic: str) -> bool:
        return topic in self.types

    def raw(self, name: str) -> bytes | None:
        """The latest raw message of an input (by its unresolved name), None before one."""
        return self.latest.get(self.node.resolve_topic_name(name))

    def decoded(self, name: str) -> Any:
        """The latest message of an input, decoded (None before one)."""
        topic = self.node.resolve_topic_name(name)
        data = self.latest.get(topic)
        return None if data is None else deserialize_message(data, self.types[topic])
