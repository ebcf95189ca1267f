"""Offline episodes (``origami-eval --mcap``) written like the ROS nodes' recordings.

:func:`write_offline_episode` turns an :class:`origami_ros.evaluation.Episode` into an MCAP file
in the ROS 2 profile with the topics, types and units the nodes publish, so an offline evaluation
and a recorded closed-loop episode can be opened side by side (Foxglove, ``rosbags``):

* ``/tip_pose`` (geometry_msgs/msg/PoseStamped, m, ``frame_id``): one per step, index 0 = the
  straight arm. The offline episode keeps tip positions only, so the orientation is the identity
  (the metadata says so);
* ``/tendon_command`` (std_msgs/msg/Float64MultiArray, m): the commanded displacements of steps
  1..T, each stamped just before the pose it leads to;
* ``/collision`` (std_msgs/msg/Bool): per pose.

Steps are ``period_s`` apart (the policy's 10 Hz by default) from ``start_ns`` (default: now).
A metadata record ``origami_eval`` carries the episode summary.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .mcap_writer import EpisodeWriter

__all__ = ['write_offline_episode']

MM = 1e-3


def write_offline_episode(ep, path: str | Path, n_modules: int = 5,
                          period_s: float = 0.1, frame_id: str = 'base_link',
                          start_ns: int | None = None) -> Path:
    """Write ``ep`` to ``path`` (see the module docstring); returns the path."""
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
    return Path(path)
