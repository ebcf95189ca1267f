"""The estimated arm as the markers and the collision check read it (no rclpy).

:class:`ModelView` is what ``hardware_node`` draws and checks instead of a simulator: the task's
goal and obstacles and the estimator's latest equilibrium (:mod:`origami_ros.nodes.arm_markers`
reads ``segments()``, ``obstacles`` and ``goal_mm``, as of a
:class:`~origami_ros.sim.simulator.Simulator`).
"""
from __future__ import annotations

import numpy as np

from origami_ros.envs import collision
from origami_ros.envs.tasks import load_task

__all__ = ['ModelView']


class ModelView:
    """The task's goal and obstacles and the latest estimated equilibrium (``eq``).

    Args:
        task: the task's name (empty: no goal, no obstacles).
        n: the arm's modules.
    """

    def __init__(self, task: str, n: int):
        self.eq = None
        self.obstacles = np.zeros((0, 5))
        self.goal_mm = None
        if task:
            t = load_task(task, n)
            self.goal_mm = np.asarray(t.goal, float)
            self.obstacles = collision.obstacle_arrays(t.obstacles)

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """The arm's segments at ``eq`` (:func:`~origami_ros.envs.collision.arm_segments`)."""
        return collision.arm_segments(self.eq.plate_poses)

    def collides(self, clearance: float) -> bool:
        """Whether the arm at ``eq`` comes closer than ``clearance`` (mm) to an obstacle."""
        if self.obstacles.shape[0] == 0:
            return False
        return bool(collision.in_collision(self.eq.plate_poses, self.obstacles, clearance))
