"""The 3-D scene of an episode file (``viz/scene``), from the latest arm messages (pure).

The episode recorder (``docs/episode_recorder.md``, *Replays*) keeps the latest raw message of
each input (``plate_poses``, ``tip_pose``, ``vsj_stiffness``, ``goal_pose``, ``scene``) and
draws a frame at ``scene_rate_hz``: :class:`ReplayScene` decodes the inputs only when it draws,
each ``/scene`` once, and samples the tip trail at that rate. The decoding (CDR to message) and
the reading of a ``/scene`` message are the caller's, so this module needs no rclpy.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from origami_ros.envs.scene import SceneError
from origami_ros.envs.tasks import load_task
from origami_ros.recording.msgdefs import message_definition, serialize, type_hash
from origami_ros.viz import foxglove_msgs
from origami_ros.viz.scene import ArmScene

Warn = Callable[[str, str], None]


class ReplayScene:
    """An :class:`ArmScene` fed from the latest raw messages of its inputs.

    Args:
        n_modules: the arm's modules.
        frame_id: the scene's frame.
        task: a task whose goal and walls are drawn until a ``/scene`` arrives ('' for none).
        raw: the latest raw (CDR) message of an input, by its name (None before one).
        decode: that message decoded, by the input's name (None before one).
        read_scene: the obstacles of a decoded ``/scene`` message (raises ``SceneError`` for
            a refused one).
    """

    INPUTS = ('plate_poses', 'tip_pose', 'vsj_stiffness', 'goal_pose', 'scene')

    def __init__(self, n_modules: int, frame_id: str, task: str,
                 raw: Callable[[str], bytes | None], decode: Callable[[str], Any],
                 read_scene: Callable[[Any], Any]) -> None:
        goal, obstacles = None, None
        if task:
            spec = load_task(task, n_modules)
            goal, obstacles = np.asarray(spec.goal, float) * 1e-3, spec.obstacles
        foxglove_msgs.register()
        self.n = int(n_modules)
        self.scene = ArmScene(self.n, frame_id=frame_id, obstacles=obstacles, goal=goal,
                              trail_length=300)
        self._raw, self._decode, self._read_scene = raw, decode, read_scene
        self._last_tip: bytes | None = None
        self._scene_drawn: bytes | None = None      # the /scene message the obstacles are from

    def warm_up(self) -> None:
        """Generate the scene types' CDR serializers now (rosbags does on first use).

        ~0.3 s for the scene's types: done at start-up, not in the first episode, where the
        stall would overflow the subscriptions' queues and lose messages.
        """
        warm = ArmScene(self.n, obstacles=[[0.0, -1.0, 1.0, -1.0, 1.0]], goal=(0.0, 0.0, 0.1))
        plates = np.tile(np.eye(4), (self.n + 1, 1, 1))
        plates[:, 2, 3] = np.arange(self.n + 1) * 0.04
        warm.set_plate_matrices(plates)
        warm.set_stiffness(np.ones(3 * self.n))
        warm.add_tip((0.0, 0.0, 0.2))
        serialize(foxglove_msgs.SCENE_UPDATE, warm.scene_update(0))
        message_definition(foxglove_msgs.SCENE_UPDATE)            # cached: schema and hash
        type_hash(foxglove_msgs.SCENE_UPDATE)

    def restart(self) -> None:
        """A new episode: the trail starts again."""
        self.scene.trail.clear()
        self._last_tip = None

    @property
    def ready(self) -> bool:
        """A frame is drawn once the arm's plates and its tip are known."""
        return self.scene.plate_poses is not None and bool(self.scene.trail)

    def update(self, warn: Warn) -> None:
        """Bring the scene to the latest inputs (raises ``ValueError`` for a bad message).

        Args:
            warn: ``warn(key, text)`` for a refused ``/scene`` (the obstacles drawn stay).
        """
        sc = self.scene
        plates = self._decode('plate_poses')
        if plates is not None:
            sc.set_plate_poses(plates.poses)
        stiff = self._decode('vsj_stiffness')
        if stiff is not None:
            sc.set_stiffness(stiff.data)
        raw_scene = self._raw('scene')
        if raw_scene is not None and raw_scene != self._scene_drawn:
            self._scene_drawn = raw_scene       # decoded once per new /scene
            try:
                sc.set_obstacles(self._read_scene(self._decode('scene')))
            except SceneError as e:   # the planner refuses it too: the obstacles stay
                warn('scene/rejected', f'{e}; the obstacles drawn stay')
        goal = self._decode('goal_pose')
        if goal is not None and np.isfinite([goal.pose.position.x, goal.pose.position.y,
                                             goal.pose.position.z]).all():
            p = goal.pose.position
            sc.set_goal((p.x, p.y, p.z))
        raw = self._raw('tip_pose')
        if raw is not None and raw != self._last_tip:      # the trail samples the tip
            self._last_tip = raw
            p = self._decode('tip_pose').pose.position
            sc.add_tip((p.x, p.y, p.z))
