"""The tip tracker: poses mapped to ``base_link``, an age limit, the model when stale. No rclpy.

The tracker (motion capture, or a camera and a marker) publishes ``geometry_msgs/PoseStamped`` in
its own frame; a fixed transform (``config/hardware.yaml`` ``tracker``: translation and rotation,
``p_base = R p_tracker + t``) maps it to ``base_link``. :class:`TipTracker` keeps the last pose
and when it arrived; :meth:`TipTracker.tip` gives the tracked tip while it is younger than
``max_age_s`` and the model's estimate otherwise, with the source (``tracker`` / ``model``)
so the node can publish it. A pose in another frame, or not finite, is refused (the reason is
returned for a rate-limited warning).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from origami_ros.hardware.config import TrackerConfig

__all__ = ['TipTracker']


class TipTracker:
    """See the module docstring."""

    def __init__(self, cfg: TrackerConfig):
        self.cfg = cfg
        self.R = Rotation.from_quat(np.asarray(cfg.rotation_xyzw, float))
        self.t_m = np.asarray(cfg.translation_m, float)
        self.last_mm: np.ndarray | None = None
        self.last_quat: np.ndarray | None = None
        self.last_t: float | None = None
        self.received = 0

    def to_base(self, position_m: np.ndarray,
                quat_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A tracker-frame pose -> ``base_link`` (position mm, quaternion xyzw)."""
        p = self.R.apply(np.asarray(position_m, float)) + self.t_m
        q = (self.R * Rotation.from_quat(np.asarray(quat_xyzw, float))).as_quat(canonical=True)
        return p * 1e3, q

    def update(self, frame_id: str, position_m: np.ndarray, quat_xyzw: np.ndarray,
               t: float) -> str:
        """A pose received at ``t`` s; '' when taken, else why it was refused."""
        if frame_id != self.cfg.frame_id:
            return (f'tracker pose in frame {frame_id!r}, expected {self.cfg.frame_id!r} '
                    f'(tracker.frame_id); ignored')
        vals = list(position_m) + list(quat_xyzw)
        if not all(math.isfinite(v) for v in vals):
            return 'tracker pose not finite; ignored'
        if abs(np.linalg.norm(quat_xyzw) - 1.0) > 1e-2:
            return f'tracker orientation {list(quat_xyzw)} is not a unit quaternion; ignored'
        self.last_mm, self.last_quat = self.to_base(position_m, quat_xyzw)
        self.last_t = t
        self.received += 1
        return ''

    def age(self, t: float) -> float:
        """Age of the last pose at ``t`` s (inf before the first)."""
        return math.inf if self.last_t is None else max(0.0, t - self.last_t)

    def fresh(self, t: float) -> bool:
        """Whether the last pose is younger than ``max_age_s`` at ``t``."""
        return self.age(t) <= self.cfg.max_age_s

    def tip(self, t: float, model_mm: np.ndarray,
            model_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
        """``(position mm, quaternion xyzw, source)``: the tracker's if fresh, else the model's."""
        if self.fresh(t):
            return self.last_mm.copy(), self.last_quat.copy(), 'tracker'
        return np.asarray(model_mm, float), np.asarray(model_quat, float), 'model'
