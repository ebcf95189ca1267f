"""``episode_recorder``: one MCAP file per episode (``docs/spec/ros.md``, *episode_recorder*).

Glue over :mod:`origami_ros.recording` (:class:`~origami_ros.recording.EpisodeWriter`, the file
names and metadata of :mod:`~origami_ros.recording.episode_metadata`, the types and QoS of
:mod:`~origami_ros.recording.topic_choice`) and :class:`origami_ros.viz.replay.ReplayScene`
(``viz/scene``). Its full behaviour (topics, replays, mid-episode files, episodes, files and
shutdown, QoS, time stamps, errors): ``docs/episode_recorder.md``.
"""
from __future__ import annotations

import time
from pathlib import Path

from rclpy.qos import DurabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger

from origami_ros.node_support.process import StartupError
from origami_ros.nodes.common import QOS_LATCHED, OrigamiNode, run_node
from origami_ros.nodes.recorder_topics import LatestMessages, RecordedTopics
from origami_ros.nodes.scene_topic import scene_from_marker_array
from origami_ros.recording import EpisodeWriter, episode_metadata
from origami_ros.viz import foxglove_msgs
from origami_ros.viz.replay import ReplayScene


class EpisodeRecorder(OrigamiNode):
    """See the module docstring."""

    NODE_NAME = 'episode_recorder'

    def __init__(self, **kwargs: object) -> None:
        self.writer: EpisodeWriter | None = None
        super().__init__(self.NODE_NAME, **kwargs)
        # recorded under their resolved names (``tip_pose`` in namespace /arm1: /arm1/tip_pose)
        self.topics: list[str] = [self.resolve_topic_name(t) for t in self.params.topics]
        self.recorded = RecordedTopics(self, self.topics, self._on_message, self._on_new)
        self.recorded.set_given(self.params.topic_types)
        self.types, self.qos = self.recorded.types, self.recorded.qos
        self.latched_last: dict[str, tuple[bytes, int]] = {}
        # per topic, the publication time (ns) of the last message received: a caller that
        # stops the episode can first wait for a backlog to arrive (origami-calibrate record)
        self.last_publish_ns: dict[str, int] = {}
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
        self.replay: ReplayScene | None = None
        self.side = LatestMessages(self, self.topics, self._on_side)
        if self.params.scene:
            self._start_scene()
        self.recorded.discover()
        self._timer = self.create_timer(self.params.discovery_period, self._tick)
        self.params_ready()
        self.get_logger().info(
            f'episode_recorder: topics {self.topics} -> {self.params.output_dir}/'
            f'{self.params.file_prefix}_*.mcap' + (' (recording)' if self.params.auto_start else
                                                 ' (waiting for /start_episode)') + '; ready')
        if self.params.auto_start:
            self.start_episode()

    # parameters -------------------------------------------------------------------------
    def on_params_changed(self, names: list[str]) -> None:
        """Apply run-time parameter changes.

        Args:
            names: the changed parameters.
        """
        if 'topic_types' in names:
            self.recorded.set_given(self.params.topic_types)
        if 'warn_period' in names:
            self.warn_throttled.period = self.params.warn_period
        if 'discovery_period' in names:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(self.params.discovery_period, self._tick)

    # the 3-D scene and the mid-episode check --------------------------------------------
    def _on_side(self, topic: str, data: bytes) -> None:
        self.side.latest[topic] = bytes(data)
        if topic.endswith('/joint_states') and self.writer is not None \
                and self._first_tendons_mm is None:
            try:
                msg = deserialize_message(self.side.latest[topic], JointState)
            except Exception as e:  # pragma: no cover - a malformed message
                self.warn_throttled('joint_states', f'joint_states not decoded: {e}')
                return
            self._first_tendons_mm = episode_metadata.first_tendons_mm(msg.name, msg.position)

    def _start_scene(self) -> None:
        self.replay = ReplayScene(
            self.params.n_modules, self.params.frame_id, self.params.task, self.side.raw,
            self.side.decoded, lambda msg: scene_from_marker_array(
                msg, source=self.resolve_topic_name('scene')))
        self.scene_topic = self.resolve_topic_name('viz/scene')
        self.replay.warm_up()
        self._scene_timer = self.create_timer(1.0 / self.params.scene_rate_hz,
                                              self._write_scene)

    def _write_scene(self) -> None:
        w = self.writer
        if w is None or w.closed:
            return
        try:
            self.replay.update(self.warn_throttled)
        except ValueError as e:
            self.warn_throttled('scene', f'scene not drawn: {e}')
            return
        if not self.replay.ready:
            return      # a replay frame is drawn once the arm's plates and its tip are known
        t = self._now_ns()
        try:
            w.write(self.scene_topic, self.replay.scene.scene_update(t), t,
                    type_name=foxglove_msgs.SCENE_UPDATE)
        except Exception as e:
            self.warn_throttled('write/scene', f'writing the scene to {w.path} failed: {e}')

    # discovery / subscriptions -----------------------------------------------------------
    def _on_new(self, topic: str) -> None:
        if self.writer is not None:
            self._register(topic)

    def _register(self, topic: str) -> None:
        try:
            self.writer.add_topic(topic, self.types[topic], self.qos[topic])
        except Exception as e:
            self.warn_throttled(f'register/{topic}', f'cannot record {topic}: {e}')

    def _tick(self) -> None:
        try:
            if not self.recorded.complete:
                self.recorded.discover()
            if self._stop_at is not None and time.monotonic() >= self._stop_at:
                self._stop_at = None
                self.stop_episode('episode done')
        except Exception as e:  # never die
            self.warn_throttled('tick', f'recorder housekeeping failed: {e}')

    # messages ---------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _on_message(self, topic: str, data: bytes, info: object) -> None:
        if topic in self.side:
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
    def start_episode(self) -> Path:
        """Finish the current episode (if any) and start a new file; returns its path."""
        if self.writer is not None:
            self.stop_episode('new episode')
        path, self.episode_index = episode_metadata.next_episode_path(
            self.params.output_dir, self.params.file_prefix, self.episode_index)
        w = EpisodeWriter(path, chunk_size=int(self.params.chunk_size),
                          flush_period=self.params.flush_period,
                          metadata={'origami_ros': {'episode_index': str(self.episode_index - 1),
                                                    'node': self.get_fully_qualified_name()}})
        self.writer = w
        self._first_tendons_mm = None
        if self.replay is not None:
            self.replay.restart()
        for topic in self.recorded.subs:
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
            w.add_metadata('origami_episode', episode_metadata.episode_start_metadata(
                self._first_tendons_mm, self.params.mid_episode_mm))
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

    def _srv_start(self, request: Trigger.Request,
                   response: Trigger.Response) -> Trigger.Response:
        try:
            response.message = str(self.start_episode())
            response.success = True
        except Exception as e:
            response.success, response.message = False, f'cannot start an episode: {e}'
            self.warn_throttled('start', response.message)
        return response

    def _srv_stop(self, request: Trigger.Request,
                  response: Trigger.Response) -> Trigger.Response:
        path = self.stop_episode('stop_episode')
        response.success = path is not None
        response.message = str(path) if path is not None else 'not recording'
        return response

    def drain(self, limit: int = 1_000_000) -> int:
        """Write every message already received but not yet taken (:meth:`RecordedTopics.drain`).

        Returns:
            The number of messages taken.
        """
        recorded = getattr(self, 'recorded', None)
        return 0 if recorded is None else recorded.drain(limit)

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
