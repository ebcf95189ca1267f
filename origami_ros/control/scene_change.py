"""Whether a controller accepts a new scene: the arm, as the model predicts it now, is clear.

No rclpy. ``policy_node`` refuses a scene in which the arm (the model at the applied command and
the measured stiffness) already comes closer than the clearance to a box (``docs/scenes.md``).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from origami_ros.envs.collision import box_arrays
from origami_ros.envs.scene import start_collision

__all__ = ['SceneCheck']


class SceneCheck:
    """The model-side check of a new scene (the model is built on first use)."""

    def __init__(self, n_modules: int):
        self.n = n_modules
        self._model = None

    @staticmethod
    def same_obstacles(scene: Any, obstacles: Any) -> bool:
        """Whether ``scene`` holds the obstacles already avoided (to 1e-9 mm)."""
        new, old = box_arrays(scene), box_arrays(obstacles)
        return new.shape == old.shape and bool(np.allclose(new, old, rtol=0.0, atol=1e-9))

    def why_refused(self, scene: Any, applied_mm: Any, stiffness: Any) -> str | None:
        """Why the arm cannot be in ``scene`` (or None).

        Args:
            scene: the new scene.
            applied_mm: (3,) the command the arm applies, mm (None: the straight arm).
            stiffness: (3N,) the measured stiffness (None: 1 everywhere).
        """
        from origami_ros.model import ForwardModel  # noqa: PLC0415 - lazy: numba kernels
        if self._model is None:
            self._model = ForwardModel(n_modules=self.n)
        m = self._model
        d = np.zeros(3) if applied_mm is None else np.clip(np.asarray(applied_mm, float), 0.0,
                                                           m.params.d_max)
        S = np.full(m.n_stiffness, 1.0) if stiffness is None else np.clip(
            np.asarray(stiffness, float), m.params.s_min, m.params.s_max)
        eq = m.solve(d, S)
        return start_collision(scene, eq.plate_poses, m.params.clearance)
