"""``episode_recorder``: one MCAP file per episode (``docs/spec/ros.md``, *episode_recorder*).

Records the topics of the ``topics`` parameter (default: the arm's state and command and the
whole reconfiguration: ``vsj_heater_setpoints``, ``vsj_temperature``, ``target_stiffness``,
``goal_pose``, ``goal_status``), each with the type its publishers advertise in the ROS graph
(looked up every ``discovery_period`` until a publisher exists; ``topic_types`` can name types
up front), to ``<output_dir>/<file_prefix>_<YYYYmmdd-HHMMSS>_<index>.mcap`` in the ROS 2 profile
(:class:`origami_ros.recording.EpisodeWriter`: CDR messages as received, ``ros2msg`` schemas,
rosbag2's ``offered_qos_profiles`` and ``topic_type_hash`` channel metadata and its ``rosbag2``
metadata record, zstd chunks). Readable by ``ros2 bag info``, Foxglove, ``rosbags`` and
``origami-bag-info``. An ``output_dir`` that cannot be created or written is refused when it is
set (start-up: exit status 2; at run time: the set is refused), naming the reason.

Replays: with ``scene`` (default) the file also holds ``viz/scene``
(``foxglove_msgs/msg/SceneUpdate`` at ``scene_rate_hz``, built by
:class:`origami_ros.viz.scene.ArmScene` from ``plate_poses``, ``tip_pose``, ``vsj_stiffness``,
``goal_pose`` and the obstacles: the ``task``'s walls until a ``/scene`` arrives, then the
boxes of the latest ``/scene``, as the planner avoids them; the tip trail sampled at that rate),
so an episode dropped into Foxglove shows the arm moving, with the layout of the live view
(``config/foxglove_layout.json``).

Mid-episode files: each file gets a metadata record ``origami_episode`` when it is finished:
``starts_mid_episode`` is ``true`` when its first ``joint_states`` show a tendon pulled by more
than ``mid_episode_mm`` (an episode starts from released tendons, so the recorder was started or
restarted during one), ``false`` when released, ``unknown`` without ``joint_states``; with the
first displacements and the reason.

Episodes: one starts at start-up with ``auto_start``, and on ``/start_episode`` (finishing the
current one first); one ends on ``/stop_episode``, ``stop_delay`` seconds after
``episode_done_topic`` turns true (the policy node's ``/episode_done``), and on shutdown. Both
services are ``std_srvs/Trigger``; the response message is the file's path. The path of every
finished file is published on ``~/last_episode`` (std_msgs/String, transient-local).

Files are written as ``*.mcap.partial`` and renamed when finished; SIGINT / SIGTERM finish the
current file properly (``run_node`` destroys the node, which first writes every message already
received, :meth:`EpisodeRecorder.drain`, then closes it): nothing received is lost. A chunk is
flushed at least every ``flush_period`` s, so even a killed process loses at most the last chunk
(``origami-bag-info --recover`` rebuilds such a file).

QoS: like ``ros2 bag record``, a topic is subscribed reliable unless a publisher is best-effort,
and transient-local when every publisher is (so ``/stiffness_ready`` delivers its latched value).
The last message of every transient-local topic is also written at the start of each later
episode (stamped with the episode's start), so each file holds the latched state it began with.

Time stamps: log time = receive time on the node's clock (ns), publish time = the DDS source
time stamp. Errors (a topic with several types, an unknown type, a failed write) are rate-limited
warnings; the node never dies of them.
"""
from __future__ import annotations

import time
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from origami_ros.envs.tasks import load_task
from origami_ros.node_support.process import StartupError
from origami_ros.nodes.common import QOS_DEFAULT, QOS_LATCHED, OrigamiNode, run_node
from origami_ros.nodes.scene_topic import QOS_SCENE, SceneError, scene_from_marker_array
from origami_ros.recording import EpisodeWriter, import_message, normalize_type
from origami_ros.recording.msgdefs import message_definition, serialize, type_hash
from origami_ros.viz import foxglove_msgs
from origami_ros.viz.scene import ArmScene

# History depth of every recording subscription (at least; more if a publisher offers more):
# 100 messages = 2 s at the sim's 50 Hz, so a stall of the recorder itself (a scene encoded, a
# file rolled over, a loaded machine) queues messages instead of dropping them, where the
# topics' default depth of 10 would lose any stall longer than 0.2 s.
RECORD_DEPTH = 100


class EpisodeRecorder(OrigamiNode):
    """See the module docstring."""

    NODE_NAME = 'episode_recorder'

    def __init__(self, **kwargs) -> None:
        self.writer: EpisodeWriter | None = None
        super().__init__(self.NODE_NAME, **kwargs)
        # recorded under their resolved names (``tip_pose`` in namespace /arm1: /arm1/tip_pose)
        self.topics: list[str] = [self.resolve_topic_name(t) for t in self.params.topics]
        self.types: dict[str, str] = {}          # topic -> pkg/msg/Type once subscribed
        self.qos: dict[str, QoSProfile] = {}
        self.latched_last: dict[str, tuple[bytes, int]] = {}
        # per topic, the publication time (ns) of the last message received: a caller that
        # stops the episode can first wait for a backlog to arrive (origami-calibrate record)
        self.last_publish_ns: dict[str, int] = {}
        self._subs = {}
        self._given = self._topic_types()
        self.episode_index = 0
        self.finished: list[Path] = []
        self._stop_at: float | None = None
        try:
            Path(self.params.output_dir).expanduser().mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StartupError(
                f'parameter output_dir = {self.params.output_dir} refused: {e}') from None

        self.pub_last = self.create_publisher(String, '~/last_episode', QOS_LATCHED)
        self.create_service(Trigger, 'start_episode', self._srv_start)
        self.create_service(Trigger, 'stop_episode', self._srv_stop)
        done = self.params.episode_done_topic
        if done:
            self.create_subscription(Bool, done, self._on_done, QOS_LATCHED)
        self._first_tendons_mm: list[float] | None = None
        self.scene: ArmScene | None = None
        self._side_inputs()
        if self.params.scene:
            self._start_scene()
        self._discover()
        self._timer = self.create_timer(self.params.discovery_period, self._tick)
        self.params_ready()
        self.get_logger().info(
            f'episode_recorder: topics {self.topics} -> {self.params.output_dir}/'
            f'{self.params.file_prefix}_*.mcap' + (' (recording)' if self.params.auto_start else
                                                 ' (waiting for /start_episode)') + '; ready')
        if self.params.auto_start:
            self.start_episode()

    # parameters -------------------------------------------------------------------------
    def _topic_types(self) -> dict[str, str]:
        given = {}
        for item in self.params.topic_types:
            t, typ = item.split('=', 1)
            given[self.resolve_topic_name(t)] = normalize_type(typ)
        return given

    def on_params_changed(self, names: list[str]) -> None:
        """Apply run-time parameter changes.

        Args:
            names: the changed parameters.
        """
        if 'topic_types' in names:
            self._given = self._topic_types()
        if 'warn_period' in names:
            self.warn_throttled.period = self.params.warn_period
        if 'discovery_period' in names:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(self.params.discovery_period, self._tick)

    # the 3-D scene and the mid-episode check --------------------------------------------
    def _side_inputs(self) -> None:
        # The scene's inputs and joint_states (for the mid-episode check) are kept as the latest
        # raw CDR bytes and decoded only when used (the scene at scene_rate_hz, joint_states once
        # per file), so the 50 Hz topics cost no Python deserialization. Recorded topics come
        # through _on_message; the others get a raw subscription of their own.
        names = {'plate_poses': PoseArray, 'tip_pose': PoseStamped,
                 'vsj_stiffness': Float64MultiArray, 'goal_pose': PoseStamped,
                 'joint_states': JointState, 'scene': MarkerArray}
        self._side_types = {self.resolve_topic_name(k): v for k, v in names.items()}
        self._latest: dict[str, bytes] = {}
        self._scene_drawn: bytes | None = None      # the /scene message the obstacles are from
        for topic, cls in self._side_types.items():
            if topic not in self.topics:
                qos = QOS_SCENE if cls is MarkerArray else QOS_DEFAULT   # /scene is latched
                self.create_subscription(cls, topic, lambda data, t=topic: self._on_side(t, data),
                                         qos, raw=True)

    def _on_side(self, topic: str, data: bytes) -> None:
        self._latest[topic] = bytes(data)
        if topic.endswith('/joint_states') and self.writer is not None \
                and self._first_tendons_mm is None:
            try:
                msg = deserialize_message(self._latest[topic], JointState)
            except Exception as e:  # pragma: no cover - a malformed message
                self.warn_throttled('joint_states', f'joint_states not decoded: {e}')
                return
            pos = dict(zip(msg.name, msg.position))
            self._first_tendons_mm = [float(pos.get(f'tendon_{k}', 0.0)) * 1e3
                                      for k in (1, 2, 3)]

    def _decoded(self, name: str) -> Any:
        topic = self.resolve_topic_name(name)
        data = self._latest.get(topic)
        return None if data is None else deserialize_message(data, self._side_types[topic])

    def _start_scene(self) -> None:
        goal, obstacles = None, None
        if self.params.task:
            spec = load_task(self.params.task, self.params.n_modules)
            goal, obstacles = np.asarray(spec.goal, float) * 1e-3, spec.obstacles
        foxglove_msgs.register()
        self.scene = ArmScene(self.params.n_modules, frame_id=self.params.frame_id,
                              obstacles=obstacles, goal=goal, trail_length=300)
        self.scene_topic = self.resolve_topic_name('viz/scene')
        self._last_tip: bytes | None = None
        # rosbags generates a type's CDR serializer on its first use (~0.3 s for the scene's
        # types): do it now, not in the first episode, where the stall would overflow the
        # subscriptions' queues (depth 10 = 0.2 s at 50 Hz) and lose messages
        warm = ArmScene(self.params.n_modules, obstacles=[[0.0, -1.0, 1.0, -1.0, 1.0]],
                        goal=(0.0, 0.0, 0.1))
        plates = np.tile(np.eye(4), (self.params.n_modules + 1, 1, 1))
        plates[:, 2, 3] = np.arange(self.params.n_modules + 1) * 0.04
        warm.set_plate_matrices(plates)
        warm.set_stiffness(np.ones(3 * self.params.n_modules))
        warm.add_tip((0.0, 0.0, 0.2))
        serialize(foxglove_msgs.SCENE_UPDATE, warm.scene_update(0))
        message_definition(foxglove_msgs.SCENE_UPDATE)            # cached: schema and hash
        type_hash(foxglove_msgs.SCENE_UPDATE)
        self._scene_timer = self.create_timer(1.0 / self.params.scene_rate_hz,
                                              self._write_scene)

    def _update_scene(self) -> None:
        sc = self.scene
        plates = self._decoded('plate_poses')
        if plates is not None:
            sc.set_plate_poses(plates.poses)
        stiff = self._decoded('vsj_stiffness')
        if stiff is not None:
            sc.set_stiffness(stiff.data)
        raw_scene = self._latest.get(self.resolve_topic_name('scene'))
        if raw_scene is not None and raw_scene != self._scene_drawn:
            self._scene_drawn = raw_scene       # decoded once per new /scene
            try:
                sc.set_obstacles(scene_from_marker_array(
                    self._decoded('scene'), source=self.resolve_topic_name('scene')))
            except SceneError as e:   # the planner refuses it too: the obstacles stay
                self.warn_throttled('scene/rejected', f'{e}; the obstacles drawn stay')
        goal = self._decoded('goal_pose')
        if goal is not None and np.isfinite([goal.pose.position.x, goal.pose.position.y,
                                             goal.pose.position.z]).all():
            p = goal.pose.position
            sc.set_goal((p.x, p.y, p.z))
        raw = self._latest.get(self.resolve_topic_name('tip_pose'))
        if raw is not None and raw != self._last_tip:      # the trail samples the tip
            self._last_tip = raw
            p = self._decoded('tip_pose').pose.position
            sc.add_tip((p.x, p.y, p.z))

    def _write_scene(self) -> None:
        w = self.writer
        if w is None or w.closed:
            return
        try:
            self._update_scene()
        except ValueError as e:
            self.warn_throttled('scene', f'scene not drawn: {e}')
            return
        if self.scene.plate_poses is None or not self.scene.trail:
            return      # a replay frame is drawn once the arm's plates and its tip are known
        t = self._now_ns()
        try:
            w.write(self.scene_topic, self.scene.scene_update(t), t,
                    type_name=foxglove_msgs.SCENE_UPDATE)
        except Exception as e:
            self.warn_throttled('write/scene', f'writing the scene to {w.path} failed: {e}')

    def _episode_start_metadata(self) -> dict[str, str]:
        first = self._first_tendons_mm
        if first is None:
            return {'starts_mid_episode': 'unknown',
                    'reason': 'no joint_states in the file'}
        mid = max(first) > self.params.mid_episode_mm
        return {'starts_mid_episode': 'true' if mid else 'false',
                'first_tendon_displacement_mm': ', '.join(f'{v:.3f}' for v in first),
                'reason': (f'the first joint_states show a tendon pulled by more than '
                           f'{self.params.mid_episode_mm:g} mm: the episode began before this '
                           f'file (recorder restarted during it)') if mid else
                          'the tendons were released when the file began'}

    # discovery / subscriptions -----------------------------------------------------------
    def _graph_type(self, topic: str) -> tuple[str | None, str]:
        # The publishers' type, else that of another node's subscription (subscribing before the
        # first publisher appears catches its first message: the sim subscribes tendon_command
        # long before the policy's first command). This node's own subscriptions (episode_done,
        # the scene's inputs) do not count, so they are not recorded without a publisher.
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            me = (self.get_name(), self.get_namespace())
            infos = [i for i in self.get_subscriptions_info_by_topic(topic)
                     if (i.node_name, i.node_namespace) != me]
        types = sorted({i.topic_type for i in infos})
        if not types:
            return None, 'no publisher yet'
        if len(types) > 1:
            return None, f'several types {types}'
        return types[0], ''

    def _subscription_qos(self, topic: str) -> QoSProfile:
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
                              reliability=QOS_DEFAULT.reliability,
                              durability=QOS_DEFAULT.durability)
        rel = ReliabilityPolicy.RELIABLE
        if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
            rel = ReliabilityPolicy.BEST_EFFORT
        dur = DurabilityPolicy.VOLATILE
        if all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos):
            dur = DurabilityPolicy.TRANSIENT_LOCAL
        depth = max(RECORD_DEPTH, max(int(i.qos_profile.depth or 0) for i in infos))
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel,
                          durability=dur)

    def _discover(self) -> None:
        for topic in self.topics:
            if topic in self._subs:
                continue
            typ = self._given.get(topic)
            if typ is None:
                typ, why = self._graph_type(topic)
                if typ is None:
                    if 'several' in why:
                        self.warn_throttled(f'type/{topic}', f'{topic}: {why}; not recorded '
                                            f'(name one with topic_types)')
                    continue
            try:
                typ = normalize_type(typ)
                cls = import_message(typ)
            except ValueError as e:
                self.warn_throttled(f'type/{topic}', f'{topic}: {e}; not recorded')
                continue
            qos = self._subscription_qos(topic)
            try:
                self._subs[topic] = self.create_subscription(
                    cls, topic, lambda data, info, t=topic: self._on_message(t, data, info), qos,
                    raw=True)
            except Exception as e:  # pragma: no cover - defensive
                self.warn_throttled(f'sub/{topic}', f'cannot subscribe {topic}: {e}')
                continue
            self.types[topic] = typ
            self.qos[topic] = qos
            self.get_logger().info(f'recording {topic} ({typ}, {qos.reliability.name.lower()}, '
                                   f'{qos.durability.name.lower()})')
            if self.writer is not None:
                self._register(topic)

    def _register(self, topic: str) -> None:
        try:
            self.writer.add_topic(topic, self.types[topic], self.qos[topic])
        except Exception as e:
            self.warn_throttled(f'register/{topic}', f'cannot record {topic}: {e}')

    def _tick(self) -> None:
        try:
            if len(self._subs) < len(self.topics):
                self._discover()
            if self._stop_at is not None and time.monotonic() >= self._stop_at:
                self._stop_at = None
                self.stop_episode('episode done')
        except Exception as e:  # never die
            self.warn_throttled('tick', f'recorder housekeeping failed: {e}')

    # messages ---------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _on_message(self, topic: str, data: bytes, info) -> None:
        if topic in self._side_types:
            self._on_side(topic, data)
        t = self._now_ns()
        pub = 0
        try:
            pub = int(info.get('source_timestamp') or 0) if isinstance(info, dict) else 0
        except Exception:  # pragma: no cover
            pub = 0
        pub = pub or t
        self.last_publish_ns[topic] = pub
        if self.qos.get(topic) is not None and \
                self.qos[topic].durability == DurabilityPolicy.TRANSIENT_LOCAL:
            self.latched_last[topic] = (bytes(data), pub)
        w = self.writer
        if w is None or w.closed:
            return
        try:
            w.write(topic, data, t, pub)
        except Exception as e:
            self.warn_throttled(f'write/{topic}', f'writing {topic} to {w.path} failed: {e}')

    def _on_done(self, msg: Bool) -> None:
        if msg.data and self.writer is not None and self._stop_at is None:
            self._stop_at = time.monotonic() + self.params.stop_delay
            self.get_logger().info(f'episode done; finishing {self.writer.path.name} in '
                                   f'{self.params.stop_delay:g} s')

    # episodes ---------------------------------------------------------------------------
    def _next_path(self) -> Path:
        d = Path(self.params.output_dir).expanduser()
        d.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
        while True:
            p = d / f'{self.params.file_prefix}_{stamp}_{self.episode_index:03d}.mcap'
            self.episode_index += 1
            if not p.exists() and not p.with_name(p.name + '.partial').exists():
                return p

    def start_episode(self) -> Path:
        """Finish the current episode (if any) and start a new file; returns its path."""
        if self.writer is not None:
            self.stop_episode('new episode')
        path = self._next_path()
        w = EpisodeWriter(path, chunk_size=int(self.params.chunk_size),
                          flush_period=self.params.flush_period,
                          metadata={'origami_ros': {'episode_index': str(self.episode_index - 1),
                                                    'node': self.get_fully_qualified_name()}})
        self.writer = w
        self._first_tendons_mm = None
        if self.scene is not None:
            self.scene.trail.clear()
            self._last_tip = None
        for topic in self._subs:
            self._register(topic)
        t = self._now_ns()
        for topic, (data, pub) in self.latched_last.items():
            try:
                w.write(topic, data, t, pub)
            except Exception as e:
                self.warn_throttled(f'write/{topic}', f'writing {topic} failed: {e}')
        self._stop_at = None
        self.get_logger().info(f'episode started: {path}')
        return path

    def stop_episode(self, why: str = '') -> Path | None:
        """Finish the current file; returns its path (None when not recording)."""
        w, self.writer = self.writer, None
        self._stop_at = None
        if w is None:
            return None
        try:
            w.add_metadata('origami_episode', self._episode_start_metadata())
            path = w.close()
        except Exception as e:
            self.warn_throttled('close', f'finishing {w.path} failed: {e}')
            return None
        self.finished.append(path)
        counts = ', '.join(f'{k} {v}' for k, v in w.counts.items())
        dur = 0.0 if w.first_ns is None else (w.last_ns - w.first_ns) * 1e-9
        self.get_logger().info(f'episode finished{f" ({why})" if why else ""}: {path} '
                               f'({w.message_count} messages in {dur:.2f} s: {counts})')
        try:
            self.pub_last.publish(String(data=str(path)))
        except Exception:  # pragma: no cover - during shutdown
            pass
        return path

    def _srv_start(self, request, response):
        try:
            response.message = str(self.start_episode())
            response.success = True
        except Exception as e:
            response.success, response.message = False, f'cannot start an episode: {e}'
            self.warn_throttled('start', response.message)
        return response

    def _srv_stop(self, request, response):
        path = self.stop_episode('stop_episode')
        response.success = path is not None
        response.message = str(path) if path is not None else 'not recording'
        return response

    def drain(self, limit: int = 1_000_000) -> int:
        """Write every message already received but not yet handed to a callback.

        DDS keeps what arrived in each subscription's history (depth at least
        :data:`RECORD_DEPTH`) until the executor takes it; at shutdown the spin loop stops, so
        without this whatever the executor had not taken yet (seconds of every topic on a busy
        machine) would never reach the file. Takes from every recording subscription until it
        is empty (the executor's own ``take_message``), at most ``limit`` messages in all.

        Returns:
            The number of messages taken.
        """
        n = 0
        for topic, sub in list(getattr(self, '_subs', {}).items()):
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

    def destroy_node(self) -> None:
        """Write what was received (:meth:`drain`), finish the episode file, destroy the node."""
        try:
            if getattr(self, 'writer', None) is not None:
                n = self.drain()
                if n:
                    self.get_logger().info(f'shutdown: {n} messages received but not yet '
                                           f'written were written')
                self.stop_episode('shutdown')
        except Exception as e:  # pragma: no cover
            print(f'[WARN] [episode_recorder]: finishing the episode failed: {e}', flush=True)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the node (console script ``episode_recorder``).

    Args:
        args: command line (default ``sys.argv``).

    Returns:
        The exit status.
    """
    return run_node(EpisodeRecorder, args)


if __name__ == '__main__':
    raise SystemExit(main())
