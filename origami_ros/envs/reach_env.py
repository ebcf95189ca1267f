"""Gymnasium environment ``origami_ros/OrigamiReach-v0`` (one arm)."""
from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .core import ReachCore
from .goals import HINT_SIZE
from .tasks import design, load_task


def extend_observation_space(space: spaces.Box, n: int) -> spaces.Box:
    """``space`` with ``n`` unbounded-ish (±1e4) entries appended (the any-goal plan hint, mm)."""
    lo = np.concatenate([space.low, np.full(n, -1e4, dtype=np.float32)])
    hi = np.concatenate([space.high, np.full(n, 1e4, dtype=np.float32)])
    return spaces.Box(lo, hi, dtype=np.float32)


class GoalSampling:
    """``set_goal_sampler`` of the environments over a :class:`~origami_ros.envs.core.ReachCore`.

    The environment has ``core`` and ``observation_space``; call before wrapping (VecNormalize
    reads the observation space).
    """

    def set_goal_sampler(self, library: object, seed: int = 0) -> None:
        """Any-goal episodes: goal, design and plan hint drawn from ``library`` at every reset.

        Args:
            library: a :class:`~origami_ros.envs.goals.GoalLibrary`; the observation grows by
                its plan hint.
            seed: seed of the draws.
        """
        self.core.set_goal_sampler(library, seed)
        self.observation_space = extend_observation_space(self.observation_space, HINT_SIZE)


class OrigamiReachEnv(GoalSampling, gym.Env):
    """Reach a goal around obstacles with a tendon-driven origami arm.

    Args:
        task: ``reach``, ``one_obstacle`` or ``two_obstacles``.
        n_modules: number of modules (default 5).
        stiffness: a fixed design (3N values or a config name such as ``S4``); ``None`` means the
            design comes from outside (the co-optimiser calls :meth:`set_design`; until then the
            centre of the stiffness range is used).
        max_steps: episode length override.
        randomisation: per-episode model error
            (:class:`~origami_ros.envs.randomisation.Randomisation`, None = the exact design);
            ``reset(seed=...)`` seeds its draws.
        safety_margin_mm, safety_cost: training-only near-obstacle cost (see ``ReachCore``).
        scene: a :class:`~origami_ros.envs.scene.Scene` whose boxes replace the task's
            obstacles (``docs/scenes.md``), or None.

    Action: change of the three tendon displacements, scaled: ``a in [-1, 1]^3`` maps to
    ``±action_max_mm`` (5 mm). Observation: see :func:`origami_ros.envs.tasks.build_observation`.
    ``info``: ``tip_position`` (mm), ``distance`` (mm), ``collision``, ``success`` (the tip within
    3 mm of the goal with no collision in the episode), ``stiffness``, ``converged``.
    """

    metadata = {'render_modes': []}

    def __init__(self, task: str = 'reach', n_modules: int = 5, stiffness: object = None,
                 max_steps: int | None = None, randomisation: object = None,
                 safety_margin_mm: float = 0.0, safety_cost: float = 0.0,
                 scene: object = None):
        super().__init__()
        over = {} if max_steps is None else {'max_steps': int(max_steps)}
        self.spec_task = load_task(task, n_modules=n_modules, **over)
        if scene is not None:
            self.spec_task = dataclasses.replace(self.spec_task, obstacles=tuple(scene.boxes))
        self.core = ReachCore(self.spec_task, 1, randomisation=randomisation,
                              safety_margin_mm=safety_margin_mm, safety_cost=safety_cost)
        self.fixed_design = stiffness is not None
        if stiffness is not None:
            self.core.set_stiffness(design(stiffness, n_modules)[None])
        p = self.core.model.params
        n = n_modules
        lo = np.concatenate([np.zeros(3), np.full(3 * n, p.s_min), np.full(3 * n, p.b_min),
                             np.full(6, -1e4)])
        hi = np.concatenate([np.full(3, p.d_max), np.full(3 * n, p.s_max),
                             np.full(3 * n, p.b_ini + 1e-6), np.full(6, 1e4)])
        self.observation_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32),
                                            dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._collided = False

    def set_design(self, stiffness: np.ndarray) -> None:
        """Use this design from the next reset on."""
        self.core.set_stiffness(np.asarray(stiffness, dtype=np.float64)[None])

    def reset(self, *, seed: int | None = None,
              options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode on the straight arm at D = 0.

        Args:
            seed: seeds the randomisation draws (and Gymnasium's ``np_random``).
            options: ``{'stiffness': design}`` sets the design first (see :meth:`set_design`).

        Returns:
            ``(observation, info)``; info holds ``stiffness`` and ``tip_position`` (mm).
        """
        super().reset(seed=seed)
        if seed is not None:
            self.core.rng = np.random.default_rng(seed)
        if options and 'stiffness' in options:
            self.set_design(options['stiffness'])
        self.core.reset()
        self._collided = False
        return self.core.observation()[0], {'stiffness': self.core.stiffness[0].copy(),
                                            'tip_position': self.core.eq.tip_position[0].copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Move the tendons by ``action`` (3,) in [-1, 1] (times ``action_max_mm``).

        Returns:
            ``(observation, reward, terminated, truncated, info)`` (see the class docstring).
        """
        r, term, trunc, info = self.core.step(np.asarray(action, dtype=np.float64)[None])
        self._collided |= bool(info['collision'][0])
        out = {k: (v[0].copy() if np.ndim(v) > 1 else v[0].item()) for k, v in info.items()}
        out['success'] = bool(out['success']) and not self._collided
        out['stiffness'] = self.core.stiffness[0].copy()
        return self.core.observation()[0], float(r[0]), bool(term[0]), bool(trunc[0]), out
