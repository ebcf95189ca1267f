"""Offline episodes (``origami-eval --mcap``) written like the ROS nodes' recordings.

:func:`write_offline_episode` turns an :class:`origami_ros.evaluation.rollout.Episode` into an MCAP
file in the ROS 2 profile with the topics, types and units the nodes publish, so an offline
evaluation and a recorded closed-loop episode can be opened side by side (Foxglove, ``rosbags``):

* ``/tip_pose`` (geometry_msgs/msg/PoseStamped, m, ``frame_id``): one per step, index 0 = the
  straight arm. The offline episode keeps tip positions only, so the orientation is the identity
  (the metadata says so);
* ``/tendon_command`` (std_msgs/msg/Float64MultiArray, m): the commanded displacements of steps
  1..T, each stamped just before the pose it leads to;
* ``/collision`` (std_msgs/msg/Bool): per pose;
* ``/viz/scene`` (foxglove_msgs/msg/SceneUpdate): the 3-D scene of every step, as the recorder
  writes it (:class:`origami_ros.viz.scene.ArmScene`: the arm, chords coloured by the design's
  stiffness, obstacles, goal, tip trail), so the file opens in Foxglove as a 3-D replay. The
  episode keeps tip positions only, so the arm of each step is solved again with the forward
  model from the commands, warm-started like the environment; the scene is written only when
  every re-solved tip is the recorded one (to 1e-6 mm), else the metadata says why not.

Steps are ``period_s`` apart (the policy's 10 Hz by default) from ``start_ns`` (default: now).
A metadata record ``origami_eval`` carries the episode summary.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.model import ForwardModel
from origami_ros.recording.mcap_writer import EpisodeWriter
from origami_ros.units import MM
from origami_ros.viz import foxglove_msgs

if TYPE_CHECKING:
    from origami_ros.evaluation.rollout import Episode
from origami_ros.viz.scene import ArmScene

__all__ = ['write_offline_episode']



def replay_plate_poses(ep: Episode, n_modules: int) -> tuple[np.ndarray | None, str]:
    """The plate poses of every step of an offline episode, solved again from its commands.

    Args:
        ep: the episode (``commands`` (T+1, 3) mm, ``tips`` (T+1, 3) mm, ``stiffness`` (3N,)).
        n_modules: N.

    Returns:
        ``((T+1, N+1, 4, 4) transforms in mm, '')``, or ``(None, why not)`` when the episode
        has no stiffness or a re-solved tip is not the recorded one.
    """
    stiffness = getattr(ep, 'stiffness', None)
    if stiffness is None:
        return None, 'the episode has no stiffness'
    fm = ForwardModel(n_modules=int(n_modules))
    S = np.asarray(stiffness, float)
    cmds = np.asarray(ep.commands, float).reshape(-1, 3)
    tips = np.asarray(ep.tips, float).reshape(-1, 3)
    eq = fm.solve(cmds[0], S)
    out = []
    for k in range(len(tips)):
        eq = fm.solve(cmds[min(k, len(cmds) - 1)], S, start=eq)
        err = float(np.linalg.norm(np.asarray(eq.tip_position) - tips[k]))
        if not err <= 1e-6:
            return None, f'step {k}: the re-solved tip is {err:.3g} mm from the recorded one'
        out.append(np.asarray(eq.plate_poses, float).copy())
    return np.asarray(out), ''


def write_offline_episode(ep: Episode, path: str | Path, n_modules: int = 5,
                          period_s: float = 0.1, frame_id: str = 'base_link',
                          start_ns: int | None = None) -> Path:
    """Write an offline episode as an MCAP file (see the module docstring).

    Args:
        ep: an :class:`origami_ros.evaluation.rollout.Episode` (or an object with its fields).
        path: output file.
        n_modules: N.
        period_s: time between steps, s.
        frame_id: frame of the stamped messages and the scene.
        start_ns: time of step 0, ns since the epoch (default: now).

    Returns:
        The path.
    """
    t0 = time.time_ns() if start_ns is None else int(start_ns)
    dt = int(round(float(period_s) * 1e9))
    tips = np.asarray(ep.tips, dtype=float).reshape(-1, 3)
    cmds = np.asarray(ep.commands, dtype=float).reshape(-1, 3)
    coll = np.asarray(ep.collisions, dtype=bool).reshape(-1)
    try:
        summary = ep.summary()
    except Exception:  # pragma: no cover - a bare episode-like object
        summary = {}
    meta = {'source': 'origami-eval (offline, ReachCore)', 'n_modules': str(int(n_modules)),
            'period_s': repr(float(period_s)), 'tip_orientation': 'not recorded (identity)',
            'summary': json.dumps(summary)}
    topics = {'/tip_pose': 'geometry_msgs/msg/PoseStamped',
              '/tendon_command': 'std_msgs/msg/Float64MultiArray',
              '/collision': 'std_msgs/msg/Bool'}
    plates, why = replay_plate_poses(ep, n_modules)
    scene = None
    if plates is not None:
        foxglove_msgs.register()
        topics['/viz/scene'] = foxglove_msgs.SCENE_UPDATE
        goal = getattr(ep, 'goal', None)
        scene = ArmScene(int(n_modules), frame_id=frame_id,
                         obstacles=getattr(ep, 'obstacles', None),
                         goal=None if goal is None else np.asarray(goal, float) * MM)
        scene.set_stiffness(ep.stiffness)
        plates[..., :3, 3] *= MM
    meta['scene'] = 'viz/scene written' if scene is not None else f'no scene: {why}'
    with EpisodeWriter(path, topics, metadata={'origami_eval': meta}) as w:
        for k in range(len(tips)):
            t = t0 + k * dt
            if k > 0 and k < len(cmds):
                w.write('/tendon_command', {'layout': {'dim': [], 'data_offset': 0},
                                            'data': [float(v) * MM for v in cmds[k]]}, t - 1)
            sec, nsec = divmod(t, 1_000_000_000)
            x, y, z = (float(v) * MM for v in tips[k])
            w.write('/tip_pose', {
                'header': {'stamp': {'sec': int(sec), 'nanosec': int(nsec)},
                           'frame_id': frame_id},
                'pose': {'position': {'x': x, 'y': y, 'z': z},
                         'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}}, t)
            w.write('/collision', {'data': bool(coll[k]) if k < len(coll) else False}, t)
            if scene is not None:
                scene.set_plate_matrices(plates[k])
                scene.add_tip(tips[k] * MM)
                w.write('/viz/scene', scene.scene_update(t), t)
    return Path(path)
