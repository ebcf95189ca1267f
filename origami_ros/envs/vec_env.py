"""Batched Stable-Baselines3 ``VecEnv``: all environments step with one ``solve_batch``."""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .core import ReachCore
from .reach_env import GoalSampling, OrigamiReachEnv
from .tasks import design

if TYPE_CHECKING:
    from collections.abc import Sequence

    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices

    from .randomisation import Randomisation


class OrigamiReachVecEnv(GoalSampling, VecEnv):
    """``num_envs`` arms of one task, stepped together (SB3 auto-reset semantics).

    ``stiffness``: a fixed design for all arms, or None (designs set by :meth:`set_designs`,
    e.g. by the co-optimiser at the start of each rollout). ``randomisation``, ``seed``,
    ``safety_margin_mm``, ``safety_cost``: see :class:`~origami_ros.envs.core.ReachCore`
    (``seed`` seeds the randomisation draws; :meth:`seed` re-seeds them). ``info`` per env as in
    :class:`~origami_ros.envs.reach_env.OrigamiReachEnv`, plus ``terminal_observation`` and
    ``episode`` (``r``, ``l``) at episode ends.
    """

    def __init__(self, num_envs: int, task: str = 'reach', n_modules: int = 5,
                 stiffness: str | Sequence[float] | None = None,
                 max_steps: int | None = None, randomisation: Randomisation | None = None,
                 seed: int | None = None, safety_margin_mm: float = 0.0, safety_cost: float = 0.0):
        proto = OrigamiReachEnv(task, n_modules, stiffness=stiffness, max_steps=max_steps)
        self.render_mode = None
        super().__init__(num_envs, proto.observation_space, proto.action_space)
        self.spec_task = proto.spec_task
        self.core = ReachCore(self.spec_task, num_envs, model=proto.core.model,
                              randomisation=randomisation, seed=seed,
                              safety_margin_mm=safety_margin_mm, safety_cost=safety_cost)
        self.fixed_design = stiffness is not None
        if stiffness is not None:
            self.core.set_stiffness(design(stiffness, n_modules)[None])
        self._actions = None
        self._collided = np.zeros(num_envs, dtype=bool)
        self._ep_ret = np.zeros(num_envs)
        self._ep_len = np.zeros(num_envs, dtype=np.int64)

    @property
    def episode_returns(self) -> np.ndarray:
        """The running return of each environment's current episode, (num_envs,) (a copy)."""
        return self._ep_ret.copy()

    # co-optimisation hook
    def set_designs(self, S: np.ndarray) -> None:
        """Per-env designs (num_envs, 3N); takes effect for the episodes after the next reset."""
        self.core.set_stiffness(np.asarray(S, dtype=np.float64).reshape(self.num_envs, -1))

    def reset(self) -> np.ndarray:
        """Reset every arm to the straight arm at D = 0; returns the observations."""
        self.core.reset()
        self._collided[:] = False
        self._ep_ret[:] = 0.0
        self._ep_len[:] = 0
        return self.core.observation()

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions (num_envs, 3) in [-1, 1] for :meth:`step_wait`."""
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """Step all arms with the stored actions; arms whose episode ended are reset.

        Returns:
            ``(observations, rewards, dones, infos)`` in SB3's VecEnv convention (the
            observation of a finished arm is its next episode's first; the last one is in
            ``infos[i]['terminal_observation']``).
        """
        r, term, trunc, info = self.core.step(self._actions)
        self._collided |= info['collision']
        self._ep_ret += r
        self._ep_len += 1
        done = term | trunc
        obs = self.core.observation()
        # per-env dicts from whole-batch conversions (Python floats and bools, as before)
        tip = info['tip_position']
        stiff = self.core.stiffness.copy()
        infos = [{'tip_position': ti, 'distance': di, 'collision': ci, 'converged': vi,
                  'success': si, 'stiffness': st}
                 for ti, st, di, ci, vi, si in zip(
                     tip, stiff, info['distance'].tolist(), info['collision'].tolist(),
                     info['converged'].tolist(), (info['success'] & ~self._collided).tolist())]
        idx = np.where(done)[0]
        for i in idx.tolist():
            infos[i]['terminal_observation'] = obs[i].copy()
            infos[i]['TimeLimit.truncated'] = bool(trunc[i])
            infos[i]['episode'] = {'r': float(self._ep_ret[i]), 'l': int(self._ep_len[i])}
        if len(idx):
            self.core.reset(idx)
            self._collided[idx] = False
            self._ep_ret[idx] = 0.0
            self._ep_len[idx] = 0
            obs[idx] = self.core.observation(idx)   # only the reset arms' rows
        return obs, r.astype(np.float32), done, infos

    def close(self) -> None:
        """Nothing to release (no subprocesses)."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list:
        """The attribute of this (shared) env, once per index."""
        return [getattr(self, attr_name) for _ in self._idx(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute on this (shared) env, for all indices alike."""
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: VecEnvIndices = None,
                   **kwargs: Any) -> list:
        """Call a method of this (shared) env, once per index; returns the results."""
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._idx(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """False for every index: the arms are not Gymnasium envs, nothing wraps them."""
        return [False for _ in self._idx(indices)]

    def seed(self, seed: int | None = None) -> list:
        """Re-seed the randomisation draws (one generator for all arms)."""
        if seed is not None:
            self.core.rng = np.random.default_rng(seed)
        return [seed for _ in range(self.num_envs)]

    def _idx(self, indices: VecEnvIndices):
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices
